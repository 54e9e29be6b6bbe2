"""PNG plots of runs and sweeps, from synthetic run folders (no training needed)."""

import io
import json
import math
import pathlib

import numpy as np
import pytest
from PIL import Image

from rcpo_jax.host import evals, plots
from rcpo_jax.host.results import is_sweep, load_sweep

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_valid_png(path: pathlib.Path):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, path
    image = Image.open(io.BytesIO(data))
    image.verify()
    pixels = np.asarray(Image.open(io.BytesIO(data)).convert("L"), np.float32)
    assert pixels.shape[0] > 100 and pixels.shape[1] > 100
    assert pixels.std() > 1.0, f"{path} is blank"


def write_run(run_dir: pathlib.Path, iterations=30, chunk=5, alpha=0.25, seed=0, cost_limit=None, evaluated=()):
    """A run folder like the CLI writes: config.json and metrics.jsonl (the ``evaluated``
    iterations' rows with the ``eval/`` values)."""
    rng = np.random.default_rng(seed)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps({"env": "bandit", "cost": "square"}))
    rows = []
    for k in range(1, iterations + 1):
        wall = 0.1 * chunk * math.ceil(k / chunk)  # rows of one chunk share their wall time
        rows.append(
            {
                "iteration": k,
                "env_steps": 16 * k,
                "steps_this_run": 16 * k,
                "wall_time": wall,
                "episode_reward": None if k == 1 else float(np.tanh(k / 10) + 0.05 * rng.normal()),
                "constraint_estimate": float(0.5 * np.exp(-k / 10) + 0.2),
                "cost_limit": alpha if cost_limit is None else cost_limit,
                "lagrange_multiplier": float(0.02 * k),
            }
        )
        if k in evaluated:
            rows[-1].update({name: 1.0 for name in evals.EVAL_METRICS})
            rows[-1].update({evals.EVAL_RETURN: float(np.tanh(k / 8)), evals.EVAL_J_C: float(0.4 * np.exp(-k / 10))})
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return rows


def test_plot_run_writes_the_four_panels_and_the_combined_figure(tmp_path):
    write_run(tmp_path / "run")
    paths = plots.plot_run(tmp_path / "run")
    names = [p.name for p in paths]
    assert names == ["training.png", "reward.png", "constraint.png", "lambda.png", "steps_per_second.png"]
    for path in paths:
        assert path.parent == tmp_path / "run" / "plots"
        assert_valid_png(path)


def test_an_evaluated_run_gets_its_evaluations_plotted_too(tmp_path):
    write_run(tmp_path / "run", evaluated=(10, 20, 30))
    paths = plots.plot_run(tmp_path / "run")
    assert [p.name for p in paths][-1] == "eval.png" and len(paths) == 6
    for path in paths:
        assert_valid_png(path)


def test_command_plots_any_run_folder(tmp_path, capsys):
    write_run(tmp_path / "a")
    write_run(tmp_path / "b")
    assert plots.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out.split()
    assert str(tmp_path / "a" / "plots" / "training.png") in out
    assert (tmp_path / "b" / "plots" / "lambda.png").exists()
    with pytest.raises(SystemExit):
        plots.main([str(tmp_path / "missing")])
    assert "no metrics.jsonl" in capsys.readouterr().err


def test_steps_per_second_is_per_chunk_and_restarts_with_a_resumed_segment():
    # Two chunks of 2 iterations (16 steps each) at 1 s and 3 s, then a resume at wall 0.
    env_steps = np.array([16, 32, 48, 64, 80, 96], float)
    wall = np.array([1, 1, 3, 3, 0.5, 0.5], float)
    this_run = np.array([16, 32, 48, 64, 16, 32], float)
    steps, rate = plots.steps_per_second(env_steps, wall, this_run)
    np.testing.assert_array_equal(steps, [32, 64, 96])
    np.testing.assert_allclose(rate, [32.0, 16.0, 64.0])


def test_pareto_mask_keeps_only_the_non_dominated_members():
    reward = np.array([1.0, 0.5, 0.4, 0.9, np.nan, 1.0])
    cost = np.array([1.0, 0.25, 0.3, 1.0, 0.0, 0.9])
    np.testing.assert_array_equal(plots.pareto_mask(reward, cost), [False, True, False, False, False, True])


def write_sweep(sweep_dir: pathlib.Path, evaluated=(), legacy=False):
    """A sweep folder like the CLI writes (``legacy``: its results named as before the
    evaluations, ``final_reward`` and ``final_cost``)."""
    members, results = [], []
    settings = [("rcpo", 0.1, 0.0), ("rcpo", 0.4, 0.0), ("fixed_lambda", 0.25, 1.0)]
    for seed in range(2):
        for i, (kind, alpha, lam) in enumerate(settings):
            group = f"rcpo_alpha{alpha:g}" if kind == "rcpo" else f"fixed_lambda{lam:g}"
            label = f"RCPO alpha={alpha:g}" if kind == "rcpo" else f"fixed lambda={lam:g}"
            name = f"{group}_seed{seed}"
            rows = write_run(sweep_dir / "members" / name, seed=seed + 10 * i, cost_limit=alpha, evaluated=evaluated)
            members.append({"name": name, "group": group, "label": label, "kind": kind, "cost_limit": alpha})
            reward, cost = rows[-1]["episode_reward"], rows[-1]["constraint_estimate"] + 0.1 * i
            results.append(
                {
                    "member": name,
                    "group": group,
                    "label": label,
                    "kind": kind,
                    "cost_limit": alpha,
                    **({"final_reward": reward, "final_cost": cost} if legacy else {}),
                    **({} if legacy else {"train_episode_reward": reward, "train_J_C": cost}),
                    "eval_return": rows[-1].get(evals.EVAL_RETURN),
                    "eval_J_C": rows[-1].get(evals.EVAL_J_C),
                }
            )
    (sweep_dir / "sweep.json").write_text(json.dumps({"members": members}))
    (sweep_dir / "results.json").write_text(json.dumps(results))
    (sweep_dir / "config.json").write_text(json.dumps({"env": "bandit", "cost": "square"}))


def test_sweep_folder_gets_one_figure_of_all_members_and_a_pareto_plot(tmp_path, capsys):
    write_sweep(tmp_path / "sweep")
    assert is_sweep(tmp_path / "sweep")
    assert plots.main([str(tmp_path / "sweep")]) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(tmp_path / "sweep" / "plots" / n) for n in ("sweep.png", "pareto.png")]
    for name in printed:
        assert_valid_png(pathlib.Path(name))


@pytest.mark.parametrize("legacy", [False, True], ids=["now", "written_before_the_evaluations"])
def test_an_evaluated_sweep_gets_the_members_evaluations_and_a_pareto_plot_of_them(tmp_path, legacy):
    write_sweep(tmp_path / "sweep", evaluated=() if legacy else (15, 30), legacy=legacy)
    paths = plots.plot_sweep(tmp_path / "sweep")
    assert [p.name for p in paths] == ["sweep.png", "pareto.png"] + ([] if legacy else ["eval.png"])
    for path in paths:
        assert_valid_png(path)
    _, results, _ = load_sweep(tmp_path / "sweep")
    figure = plots.plot_pareto(results)
    expected = "final training J_C (dashed: alpha)" if legacy else "final eval J_C (dashed: alpha)"
    assert figure.axes[0].get_xlabel() == expected


def test_a_sweep_cut_short_is_plotted_from_what_its_members_logged(tmp_path):
    write_sweep(tmp_path / "sweep")
    (tmp_path / "sweep" / "results.json").unlink()  # killed before the end
    (tmp_path / "sweep" / "members" / "fixed_lambda1_seed1" / "metrics.jsonl").write_text("")
    members, results, member_metrics = load_sweep(tmp_path / "sweep")
    assert len(members) == 6 and results == []
    assert sorted(member_metrics) == sorted(m["name"] for m in members if m["name"] != "fixed_lambda1_seed1")
    paths = plots.plot_sweep(tmp_path / "sweep")
    assert [p.name for p in paths] == ["sweep.png"]
    assert_valid_png(paths[0])


def test_plotting_failure_at_the_end_of_a_run_is_reported_not_raised(tmp_path):
    import types

    out = io.StringIO()
    ctx = types.SimpleNamespace(run_dir=tmp_path / "empty")
    plots.PlotOnEnd(stream=out).on_end(ctx, None, {})
    assert "plots: not written" in out.getvalue()


def test_an_empty_metrics_log_is_reported_as_such(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.jsonl").write_text("")
    with pytest.raises(SystemExit):
        plots.main([str(run_dir)])
    err = capsys.readouterr().err
    assert f"{run_dir / 'metrics.jsonl'} has no rows yet" in err, err
