"""experiments/lambda_dynamics.py's figures from sweep folders (the MJX plain-vs-PID comparison),
on a hand-made folder whose violation area is known."""

import json

import pytest

from experiments import lambda_dynamics


def _member(folder, name, group, kind, alpha, rows, seed=0):
    (folder / "members" / name).mkdir(parents=True)
    (folder / "members" / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return dict(
        name=name,
        group=group,
        kind=kind,
        seed=seed,
        cost_limit=alpha,
        lambda_init=0.0,
        learn_lambda=kind == "rcpo",
        label=group,
        index=0,
    )


def test_violation_area_counts_each_iterations_env_steps_above_alpha(tmp_path):
    alpha = 0.12

    # J_C is 0.1 above alpha for the first 5 of 10 iterations of 2,000 env steps: area 1e-3.
    # The second seed logged only 8 iterations (cut by a time limit): both are cut to 8.
    def rows(iterations, peak):
        return [
            dict(
                constraint_estimate=alpha + (0.1 if k < 5 else -0.02),
                lagrange_multiplier=peak * min(k, 5) / 5,
                episode_reward=float(k),
                env_steps=2000.0 * (k + 1),
            )
            for k in range(iterations)
        ]

    members = [
        _member(tmp_path, "rcpo_alpha0.12_seed0", "rcpo_alpha0.12", "rcpo", alpha, rows(10, 1.0)),
        _member(tmp_path, "rcpo_alpha0.12_seed1", "rcpo_alpha0.12", "rcpo", alpha, rows(8, 2.0)),
        _member(tmp_path, "rcpo_alpha0.25_seed0", "rcpo_alpha0.25", "rcpo", 0.25, rows(10, 9.0)),
        _member(tmp_path, "fixed_lambda1_seed0", "fixed_lambda1", "fixed_lambda", alpha, rows(10, 9.0)),
    ]
    (tmp_path / "sweep.json").write_text(json.dumps({"members": members}))
    figures = lambda_dynamics.summarize_folder(tmp_path, "rcpo_alpha0.12")
    assert figures["members"] == ["rcpo_alpha0.12_seed0", "rcpo_alpha0.12_seed1"]
    assert figures["iterations"] == 8 and figures["env_steps"] == 16_000
    assert figures["violation_area"] == pytest.approx([1e-3, 1e-3])
    assert figures["max_lambda"] == pytest.approx([1.0, 2.0])
    with pytest.raises(ValueError, match="several alphas"):
        lambda_dynamics.summarize_folder(tmp_path)
    # a baseline group is summarised the same way (the unconstrained reference's area)
    baseline = lambda_dynamics.summarize_folder(tmp_path, "fixed_lambda1")
    assert baseline["members"] == ["fixed_lambda1_seed0"] and baseline["iterations"] == 10
    assert baseline["violation_area"] == pytest.approx([1e-3])
    with pytest.raises(ValueError, match="no logged member in group nosuch"):
        lambda_dynamics.summarize_folder(tmp_path, "nosuch")
    with pytest.raises(ValueError, match="no logged RCPO member"):
        lambda_dynamics.summarize_folder(_only_baselines(tmp_path))


def test_several_folders_pool_their_members(tmp_path):
    # seeds 0 and 1 of one setting run as two sweeps: pooled, each keeps its own figures
    alpha = 0.25
    rows = lambda excess: [
        dict(
            constraint_estimate=alpha + excess,
            lagrange_multiplier=1.0,
            episode_reward=1.0,  # noqa: E731
            env_steps=1000.0 * (k + 1),
        )
        for k in range(4)
    ]
    folders = []
    for seed, excess in enumerate((0.1, 0.3)):
        folder = tmp_path / f"part{seed}"
        members = [_member(folder, f"rcpo_alpha0.25_seed{seed}", "rcpo_alpha0.25", "rcpo", alpha, rows(excess), seed)]
        (folder / "sweep.json").write_text(json.dumps({"members": members}))
        (folder / "config.json").write_text(json.dumps({"env": "toy", "seed": seed, "cost_limit": alpha}))
        folders.append(folder)
    figures = lambda_dynamics.summarize_folder(folders)
    assert figures["members"] == ["rcpo_alpha0.25_seed0", "rcpo_alpha0.25_seed1"]
    assert figures["violation_area"] == pytest.approx([4e-4, 1.2e-3])
    assert figures["violation_area_mean"] == pytest.approx(8e-4)
    assert lambda_dynamics.summarize_folder(f"{folders[0]}+{folders[1]}") == figures
    single = lambda_dynamics.summarize_folder(folders[0])
    assert single["members"] == ["rcpo_alpha0.25_seed0"]
    # the same seed twice is one sample, not two; another setting is not the same comparison
    with pytest.raises(ValueError, match="seed 0 is already in an earlier folder"):
        lambda_dynamics.summarize_folder([folders[0], folders[0]])
    (folders[1] / "config.json").write_text(json.dumps({"env": "toy", "seed": 1, "cost_limit": 0.5}))
    with pytest.raises(ValueError, match=r"config differs in \['cost_limit'\]"):
        lambda_dynamics.summarize_folder(folders)


def _only_baselines(tmp_path):
    folder = tmp_path / "baselines"
    members = [
        _member(
            folder,
            "fixed_lambda0_seed0",
            "fixed_lambda0",
            "fixed_lambda",
            0.1,
            [dict(constraint_estimate=0.2, lagrange_multiplier=0.0, episode_reward=1.0, env_steps=10.0)],
        )
    ]
    (folder / "sweep.json").write_text(json.dumps({"members": members}))
    return folder
