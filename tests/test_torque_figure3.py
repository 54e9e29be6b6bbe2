"""experiments/torque_figure3.py: the Figure 3 table and issue 7's success test, on hand-made
sweep folders whose answers are known."""

import json
import pathlib

import numpy as np
import pytest
import tiny_bandit
from experiments import torque_figure3 as figure3


def _write_sweep(
    folder: pathlib.Path,
    finals: dict,
    alpha: float = 0.25,
    iterations: int = 20,
    first_seed: int = 0,
    config_extra: dict = None,
):
    """A sweep folder whose member (group, seed) ends at reward r and J_C c: finals maps
    (kind, lambda_init) to a list of (r, c) per seed; the curves ramp linearly to the final value
    over the first half, then stay there."""
    members = []
    for kind, lam in finals:
        group = f"rcpo_alpha{alpha:g}" if kind == "rcpo" else f"fixed_lambda{lam:g}"
        for seed, (reward, cost) in enumerate(finals[(kind, lam)], start=first_seed):
            name = f"{group}_seed{seed}"
            members.append(
                dict(
                    index=len(members),
                    name=name,
                    kind=kind,
                    seed=seed,
                    cost_limit=alpha,
                    lambda_init=lam,
                    learn_lambda=kind == "rcpo",
                    group=group,
                    label=group,
                )
            )
            ramp = np.minimum(np.arange(1, iterations + 1) / (iterations / 2), 1.0)
            rows = [
                dict(
                    episode_reward=float(reward * f),
                    constraint_estimate=float(1.0 - (1.0 - cost) * f),
                    lagrange_multiplier=lam,
                    env_steps=1000.0 * (k + 1),
                )
                for k, f in enumerate(ramp)
            ]
            (folder / "members" / name).mkdir(parents=True)
            (folder / "members" / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (folder / "sweep.json").write_text(json.dumps({"members": members}))
    config = {"env": "toy", "cost": "torque", "cost_limit": alpha, "seed": first_seed, **(config_extra or {})}
    (folder / "config.json").write_text(json.dumps(config))


def test_table_and_success_when_rcpo_matches_the_best_feasible_fixed_lambda(tmp_path):
    _write_sweep(
        tmp_path,
        {
            ("rcpo", 0.0): [(10.0, 0.24), (10.2, 0.25), (9.8, 0.26)],
            ("fixed_lambda", 0.0): [(20.0, 0.6)] * 3,  # unconstrained: infeasible
            ("fixed_lambda", 1.0): [(9.0, 0.2), (9.1, 0.21), (8.9, 0.19)],  # best feasible
            ("fixed_lambda", 8.0): [(2.0, 0.05)] * 3,  # over-penalised
        },
    )
    task = figure3.load_sweep(tmp_path)
    groups = {g["group"]: g for g in task["groups"]}
    # tail_mean over the last 10% (2 of 20 iterations): the plateau values.
    assert groups["rcpo_alpha0.25"]["reward_mean"] == pytest.approx(10.0)
    assert groups["rcpo_alpha0.25"]["cost_mean"] == pytest.approx(0.25)
    assert groups["fixed_lambda0"]["feasible"] is False
    assert groups["fixed_lambda8"]["feasible"] is True
    verdict = figure3.verdict(task["groups"])
    assert verdict["best_feasible_fixed"] == "fixed_lambda1"
    assert verdict["rcpo_alpha0.25"] == {
        "feasible": True,
        "reward_at_least_best_feasible_fixed": True,
        "success": True,
        "outcome": "clear",
        "seeds_feasible": "2/3",
    }


def test_a_success_that_needs_the_noise_allowances_says_so(tmp_path):
    # One of three RCPO seeds diverged (J_C 0.8, reward -20): the mean J_C 0.43 and reward 13 pass
    # only within 2 standard errors of alpha and of the best fixed lambda's 29.
    _write_sweep(
        tmp_path,
        {
            ("rcpo", 0.0): [(30.0, 0.25), (-20.0, 0.8), (29.0, 0.24)],
            ("fixed_lambda", 0.3): [(29.0, 0.2), (30.0, 0.21), (28.0, 0.2)],
        },
    )
    verdict = figure3.verdict(figure3.load_sweep(tmp_path)["groups"])["rcpo_alpha0.25"]
    assert verdict["success"] is True
    assert verdict["outcome"] == "within noise" and verdict["seeds_feasible"] == "2/3"


def test_a_feasible_rcpo_run_with_no_finished_episode_is_not_a_clear_success(tmp_path):
    # As halfcheetah cut short: J_C is estimated from the rollout, but no episode ended, so the
    # reward is unknown (NaN in the metrics); the verdict must not claim the reward comparison.
    _write_sweep(tmp_path, {("rcpo", 0.0): [(float("nan"), 0.2)] * 3, ("fixed_lambda", 1.0): [(9.0, 0.2)] * 3})
    verdict = figure3.verdict(figure3.load_sweep(tmp_path)["groups"])["rcpo_alpha0.25"]
    assert verdict["reward_at_least_best_feasible_fixed"] is None
    assert verdict["outcome"] == "within noise" and verdict["seeds_feasible"] == "3/3"


def test_failure_when_rcpo_is_infeasible_or_below_the_best_fixed_lambda(tmp_path):
    infeasible, worse = tmp_path / "a", tmp_path / "b"
    _write_sweep(
        infeasible, {("rcpo", 0.0): [(10.0, 0.40), (10.0, 0.41), (10.0, 0.39)], ("fixed_lambda", 1.0): [(9.0, 0.2)] * 3}
    )
    _write_sweep(worse, {("rcpo", 0.0): [(5.0, 0.2), (5.1, 0.2), (4.9, 0.2)], ("fixed_lambda", 1.0): [(9.0, 0.2)] * 3})
    a = figure3.verdict(figure3.load_sweep(infeasible)["groups"])["rcpo_alpha0.25"]
    b = figure3.verdict(figure3.load_sweep(worse)["groups"])["rcpo_alpha0.25"]
    assert a["feasible"] is False and a["success"] is False and a["outcome"] == "fails"
    assert b["feasible"] is True and b["reward_at_least_best_feasible_fixed"] is False and b["success"] is False


def test_a_sweep_cut_short_reports_what_it_logged(tmp_path):
    _write_sweep(tmp_path, {("rcpo", 0.0): [(1.0, 0.2)], ("fixed_lambda", 0.0): [(2.0, 0.5)]}, iterations=6)
    empty = tmp_path / "members" / "fixed_lambda0_seed0" / "metrics.jsonl"
    empty.write_text("")
    task = figure3.load_sweep(tmp_path)
    rows = {r["member"]: r for r in task["rows"]}
    assert rows["fixed_lambda0_seed0"]["status"] == "no iterations logged"
    assert rows["rcpo_alpha0.25_seed0"]["env_steps"] == 6000
    figure3.plot([task], tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size > 0


def test_sweeps_over_other_seeds_pool_into_one_task(tmp_path):
    # Seeds 0-1 and 2-3 of one setting run as two sweeps: pooled they are one 4-seed task, which
    # decides what neither half does (alone, each half's RCPO group has one infeasible seed of 2).
    first, second = tmp_path / "s0", tmp_path / "s2"
    _write_sweep(first, {("rcpo", 0.0): [(10.0, 0.24), (10.0, 0.3)], ("fixed_lambda", 1.0): [(9.0, 0.2)] * 2})
    _write_sweep(
        second, {("rcpo", 0.0): [(10.0, 0.22), (10.0, 0.24)], ("fixed_lambda", 1.0): [(9.0, 0.2)] * 2}, first_seed=2
    )
    task = figure3.load_sweep(f"{first}+{second}")
    groups = {g["group"]: g for g in task["groups"]}
    assert groups["rcpo_alpha0.25"]["seeds"] == 4 and groups["fixed_lambda1"]["seeds"] == 4
    assert groups["rcpo_alpha0.25"]["cost_mean"] == pytest.approx((0.24 + 0.3 + 0.22 + 0.24) / 4)
    assert len(task["rows"]) == 8 and task["folder"] == f"{first}+{second}"
    assert figure3.verdict(task["groups"])["rcpo_alpha0.25"]["seeds_feasible"] == "3/4"
    figure3.plot([task], tmp_path / "f.png")


def test_pooling_refuses_other_settings_and_repeated_seeds(tmp_path):
    base, other, same_seeds = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    finals = {("rcpo", 0.0): [(10.0, 0.24)]}
    _write_sweep(base, finals)
    _write_sweep(other, finals, first_seed=1, config_extra={"lambda_lr": 0.5})
    _write_sweep(same_seeds, finals)
    with pytest.raises(ValueError, match=r"config differs in \['lambda_lr'\]"):
        figure3.load_sweep(f"{base}+{other}")
    with pytest.raises(ValueError, match="seed 0 is already in an earlier folder"):
        figure3.load_sweep(f"{base}+{same_seeds}")
    # a field one folder's config lacks is a difference too (configs of one version have them all)
    lacking = tmp_path / "d"
    _write_sweep(lacking, finals, first_seed=1, config_extra={"flat_optimizer_state": True})
    with pytest.raises(ValueError, match=r"config differs in \['flat_optimizer_state'\]"):
        figure3.load_sweep(f"{base}+{lacking}")


def test_a_folder_without_its_config_is_refused_by_name(tmp_path):
    _write_sweep(tmp_path, {("rcpo", 0.0): [(10.0, 0.24)]})
    (tmp_path / "config.json").unlink()
    with pytest.raises(ValueError, match="no config.json"):
        figure3.load_sweep(tmp_path)


def test_a_single_run_reads_as_a_one_member_sweep_and_pools_with_a_sweep(tmp_path):
    """A resumable single run (seed 0) pooled with a one-jit sweep of seed 1 at the same
    settings: one RCPO group of two seeds, named as a sweep names its members."""
    from rcpo_jax.host import cli

    flags = [*tiny_bandit.BANDIT, *tiny_bandit.QUIET, "--num-timesteps", "160", "--no-normalize-observations"]
    single, sweep = tmp_path / "single", tmp_path / "sweep"
    assert cli.main(flags + ["--run-dir", str(single)]) == 0
    assert cli.main(flags + ["--seed", "1", "--seeds", "1", "--run-dir", str(sweep)]) == 0
    alone = figure3.load_sweep(single)
    assert [r["member"] for r in alone["rows"]] == [f"{alone['groups'][0]['group']}_seed0"]
    assert alone["rows"][0]["env_steps"] == 160
    task = figure3.load_sweep(f"{single}+{sweep}")
    assert len(task["groups"]) == 1 and task["groups"][0]["seeds"] == 2
    assert task["groups"][0]["group"].startswith("rcpo_alpha")
