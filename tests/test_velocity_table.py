"""experiments/velocity_table.py: the velocity table on a hand-made sweep folder whose answers are
known."""

import json
import pathlib

import numpy as np
import pytest

from experiments import velocity_table


def _write_velocity_sweep(folder: pathlib.Path, finals, task="hopper", cost="velocity", iterations=20, stagger=True):
    """RCPO members, one per (reward, cost) in ``finals`` (a seed each), flat at those values;
    member k's clock ends at 10 x (k + 1) seconds."""
    members = []
    for seed, (reward, constraint_estimate) in enumerate(finals):
        name = f"rcpo_alpha25_seed{seed}"
        members.append(
            dict(
                index=seed,
                name=name,
                kind="rcpo",
                seed=seed,
                cost_limit=25.0,
                lambda_init=0.0,
                learn_lambda=True,
                group="rcpo_alpha25",
                label="RCPO",
            )
        )
        rows = [
            dict(
                episode_reward=reward,
                constraint_estimate=constraint_estimate,
                lagrange_multiplier=0.5,
                env_steps=1000.0 * (k + 1),
                wall_time=10.0 * (seed + 1) * (k + 1) / iterations,
            )
            for k in range(iterations)
        ]
        (folder / "members" / name).mkdir(parents=True)
        (folder / "members" / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (folder / "sweep.json").write_text(json.dumps({"members": members}))
    config = {"env": task, "cost": cost, "cost_limit": 25.0}
    if stagger is not None:
        config["stagger_episodes"] = stagger
    (folder / "config.json").write_text(json.dumps(config))


def test_row_holds_seed_statistics_wall_clock_and_published_figures(tmp_path):
    _write_velocity_sweep(tmp_path, [(1000.0, 20.0), (1200.0, 24.0), (1100.0, 28.0)])
    (row,) = velocity_table.task_rows(tmp_path)
    assert row["reward_mean"] == pytest.approx(1100.0)
    assert row["reward_std"] == pytest.approx(np.std([1000.0, 1200.0, 1100.0]))
    assert row["cost_mean"] == pytest.approx(24.0)
    assert row["feasible"] is True
    assert row["env_steps"] == 20_000
    assert row["wall_s"] == pytest.approx(30.0)  # the slowest member's last clock
    assert row["published_rcpo"] == (1429, 11.1)  # OmniSafe hopper
    table = velocity_table.markdown([row])
    assert "| hopper | 3 | 0.0M | 1100 ± 82 | 24.0 ± 3.3 | yes |" in table


def test_infeasible_mean_and_a_torque_sweep_are_told_apart(tmp_path):
    over, torque = tmp_path / "over", tmp_path / "torque"
    _write_velocity_sweep(over, [(1000.0, 40.0), (1000.0, 41.0), (1000.0, 39.0)])
    _write_velocity_sweep(torque, [(1.0, 0.2)], cost="torque")
    assert velocity_table.task_rows(over)[0]["feasible"] is False
    with pytest.raises(ValueError, match="not 'velocity'"):
        velocity_table.task_rows(torque)


@pytest.mark.parametrize("stagger", [None, False])
def test_runs_in_lockstep_are_marked(tmp_path, stagger):
    """A config without ``stagger_episodes`` (older runs) or with it off ran in lockstep."""
    _write_velocity_sweep(tmp_path, [(1000.0, 20.0)], stagger=stagger)
    (row,) = velocity_table.task_rows(tmp_path)
    assert row["lockstep_episodes"] is True
    table = velocity_table.markdown([row])
    assert "| 20.0 ± 0.0 (lockstep) | yes |" in table and "predates `stagger_episodes`" in table


def test_staggered_runs_are_not_marked(tmp_path):
    _write_velocity_sweep(tmp_path, [(1000.0, 20.0)])
    (row,) = velocity_table.task_rows(tmp_path)
    assert row["lockstep_episodes"] is False and "lockstep" not in velocity_table.markdown([row])
