"""The host loop's summary: a single run's feasibility is judged on the last tenth of its
iterations, not on the last iteration's estimate, and the summary says so."""

import types

import pytest

from rcpo_jax import RCPOConfig
from rcpo_jax.host import runner
from rcpo_jax.host.sweep import COST_METRIC


def _rows(costs, first=1):
    return [{"iteration": first + i, COST_METRIC: cost, "steps_this_run": 10} for i, cost in enumerate(costs)]


def test_tail_is_the_last_tenth_of_the_iterations_rounded_up():
    assert runner.TailCosts.of_run(20).first == 19
    assert runner.TailCosts.of_run(25).first == 23  # ceil(2.5) = 3 iterations
    assert runner.TailCosts.of_run(1).first == 1


def test_summary_feasibility_averages_the_tail_not_the_last_row():
    cfg = RCPOConfig(
        env="bandit",
        cost="square",
        cost_limit=0.25,
        num_envs=4,
        batch_size=4,
        num_minibatches=1,
        unroll_length=1,
        episode_length=1,
        num_timesteps=80,
        lambda_lr=1e-4,
    )
    assert cfg.num_iterations == 20
    ctx = types.SimpleNamespace(compile_seconds=1.0, train_seconds=2.0)
    # the last iteration alone is under alpha, the tail's mean is over it
    rows = _rows([0.1] * 18 + [0.6, 0.2])
    tail = runner.TailCosts.of_run(cfg.num_iterations)
    tail.add(rows[:10])
    tail.add(rows[10:])
    summary = runner._summary(cfg, ctx, rows[-1:], tail, 3.0, None)
    assert summary["final_cost"] == pytest.approx(0.4)
    assert summary["feasible"] is False
    assert "iterations 19 to the end" in summary["feasible_basis"] and "2 finite values" in summary["feasible_basis"]
    # a tail without any finite estimate says nothing about feasibility
    empty = runner.TailCosts.of_run(cfg.num_iterations)
    empty.add(_rows([None] * 20))
    assert runner._summary(cfg, ctx, rows[-1:], empty, 3.0, None)["feasible"] is None
