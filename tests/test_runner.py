"""The host loop: the chunk plan that ends a chunk at every evaluated iteration, the evaluations
of the state there (their rows equal an evaluation of that state made apart), and the summary:
feasibility judged on the final evaluation, or without one on the last tenth of the iterations'
training estimates, the summary saying which."""

import math
import types

import jax
import numpy as np
import pytest

import rcpo_jax
from rcpo_jax import RCPOConfig, envs
from rcpo_jax.host import evals, runner
from rcpo_jax.host.hooks import Hook
from rcpo_jax.host.sweep import COST_METRIC
import tiny_bandit


def _rows(costs, first=1):
    return [{"iteration": first + i, COST_METRIC: cost, "steps_this_run": 10} for i, cost in enumerate(costs)]


def _ctx():
    return types.SimpleNamespace(compile_seconds=1.0, train_seconds=2.0, eval_seconds=0.5)


def _config():
    """The tiny bandit with 4 envs in one minibatch: 20 iterations of 4 env steps."""
    sizes = dict(num_envs=4, batch_size=4, num_minibatches=1, num_timesteps=80)
    cfg = tiny_bandit.config(cost_limit=0.25, lambda_lr=1e-4, **sizes)
    assert cfg.num_iterations == 20
    return cfg


def test_tail_is_the_last_tenth_of_the_iterations_rounded_up():
    assert runner.TailCosts.of_run(20).first == 19
    assert runner.TailCosts.of_run(25).first == 23  # ceil(2.5) = 3 iterations
    assert runner.TailCosts.of_run(1).first == 1


def test_without_an_evaluation_feasibility_averages_the_training_tail_not_the_last_row():
    cfg = _config().replace(num_evals=0)
    # the last iteration alone is under alpha, the tail's mean is over it
    rows = _rows([0.1] * 18 + [0.6, 0.2])
    tail = runner.TailCosts.of_run(cfg.num_iterations)
    tail.add(rows[:10])
    tail.add(rows[10:])
    summary = runner._summary(cfg, _ctx(), rows[-1:], tail, 3.0, None)
    assert summary["final_eval"] is None
    assert summary["train_final_cost"] == pytest.approx(0.4)
    assert summary["feasible"] is False and summary["train_feasible"] is False
    assert summary["feasible_basis"].startswith("train_feasible_basis (no evaluation): mean constraint_estimate")
    basis = summary["train_feasible_basis"]
    assert "iterations 19 to the end" in basis and "2 finite values" in basis
    assert summary["env_steps_per_second"] == pytest.approx(10 / 2.0)  # training seconds only
    # a tail without any finite estimate says nothing about feasibility
    empty = runner.TailCosts.of_run(cfg.num_iterations)
    empty.add(_rows([None] * 20))
    assert runner._summary(cfg, _ctx(), rows[-1:], empty, 3.0, None)["feasible"] is None


def test_with_an_evaluation_feasibility_is_the_final_evaluations():
    """The training tail is over alpha, the final evaluation under it: the run is feasible by
    its evaluation, and the summary keeps the training figures under train_ names."""
    cfg = _config()
    rows = _rows([0.6] * 20)
    tail = runner.TailCosts.of_run(cfg.num_iterations)
    tail.add(rows)
    values = {name: 0.5 for name in evals.EVAL_METRICS}
    evaluated = {**rows[-1], "env_steps": 80.0, **values, evals.EVAL_J_C: 0.2, evals.EVAL_LENGTH: 1.0}
    summary = runner._summary(cfg, _ctx(), [evaluated], tail, 3.0, None, [evaluated], 16)
    final = summary["final_eval"]
    assert final["J_C"] == 0.2 and final["cost_limit"] == 0.25 and final["J_C_over_alpha"] == pytest.approx(0.8)
    assert final["feasible"] is True and summary["feasible"] is True and summary["train_feasible"] is False
    assert (final["iteration"], final["env_steps"], final["num_episodes"]) == (20, 80, 16)
    assert (final["EpRet"], final["EpCost"], final["EpLen"]) == (0.5, 0.5, 1.0)
    assert summary["feasible_basis"] == "final_eval: mean J_C of 16 deterministic episodes after iteration 20 <= alpha"
    assert summary["train_final_cost"] == pytest.approx(0.6)


def _evenly(num_iterations, count):
    return RCPOConfig(num_timesteps=num_iterations * RCPOConfig().env_steps_per_iteration, num_evals=count)


@pytest.mark.parametrize("num_iterations", [8, 61, 122, 152, 305, 320, 1500])
@pytest.mark.parametrize("count", [0, 1, 4, 10])
def test_the_chunk_plan_ends_a_chunk_at_every_evaluation_in_few_programs(num_iterations, count):
    stops = _evenly(num_iterations, count).eval_iterations
    plan = runner.chunk_plan(num_iterations, 10, stops)
    ends = set(np.cumsum(plan).tolist())
    assert sum(plan) == num_iterations and max(plan) <= 10
    assert set(stops) <= ends
    assert len(set(plan)) <= 2  # compiled programs
    if len(stops) <= 1:  # nothing to stop at before the end: one program, chunk_length's, as before
        assert set(plan) == {runner.chunk_length(num_iterations, 10)}
    else:  # not every chunk tiny: at most twice as many as an even split into chunks of <= 10
        assert len(plan) <= 2 * len(stops) * math.ceil(max(np.diff([0, *stops])) / 10)


def test_the_chunk_plan_of_a_resumed_run_continues_the_uninterrupted_one():
    stops = _evenly(152, 10).eval_iterations
    full = runner.chunk_plan(152, 10, stops)
    assert set(full) == {7, 8}
    ends = np.cumsum(full).tolist()
    for start in ends[:-1]:  # a checkpoint falls on a chunk end
        assert runner.chunk_plan(152, 10, stops, start) == full[ends.index(start) + 1 :]
    resumed = runner.chunk_plan(152, 10, stops, 15)  # another chunking (--log-every changed)
    assert sum(resumed) == 152 - 15 and set(stops) - {s for s in stops if s <= 15} <= set(15 + np.cumsum(resumed))


class _Recorder(Hook):
    """Each chunk's rows and, at each evaluated chunk end, a host copy of the state's learner."""

    def __init__(self):
        self.rows, self.learners = [], {}

    def on_chunk(self, ctx, state, rows):
        self.rows.append(list(rows))
        if evals.is_evaluated(rows[-1]):
            self.learners[int(rows[-1]["iteration"])] = jax.tree.map(np.asarray, state.learner)


@pytest.mark.parametrize("deterministic", [True, False])
def test_evaluations_come_exactly_at_the_eval_iterations_and_equal_an_evaluation_of_the_state(deterministic):
    """7 iterations, 3 evaluations (after 3, 5 and 7; chunks of 3 and 2 iterations): each
    evaluated row holds what evaluate_policy gives for that state's policy (its mode, or
    samples with deterministic_eval off) with the evaluation's key, and the bandit's J_C is its
    return squared (reward a, cost a^2; for the mode, whose episodes all take one action)."""
    cfg = tiny_bandit.config(
        7, num_evals=3, num_eval_envs=16, normalize_observations=False, deterministic_eval=deterministic
    )
    assert cfg.eval_iterations == (3, 5, 7)
    assert runner.chunk_plan(cfg.num_iterations, 5, cfg.eval_iterations) == (3, 2, 2)
    recorder = _Recorder()
    summary = runner.run_training(cfg, None, [recorder], log_every=5)
    rows = [row for chunk in recorder.rows for row in chunk]
    assert [r["iteration"] for r in rows] == list(range(1, 8))
    assert [r["iteration"] for r in rows if evals.is_evaluated(r)] == [3, 5, 7]
    assert all(not any(k.startswith("eval/") for k in r) for r in rows if r["iteration"] not in (3, 5, 7))
    assert [chunk[-1]["iteration"] for chunk in recorder.rows] == [3, 5, 7]
    for row in rows[2], rows[4], rows[6]:
        k = int(row["iteration"])
        policy = rcpo_jax.make_policy(cfg, recorder.learners[k], deterministic=deterministic)
        apart = rcpo_jax.evaluate_policy(cfg, policy, 16, evals.eval_key(cfg.seed, k))
        assert row[evals.EVAL_RETURN] == pytest.approx(apart["reward_mean"], rel=1e-5)  # float32 means
        assert row[evals.EVAL_J_C] == pytest.approx(apart["constraint_mean"], rel=1e-5)
        assert row[evals.EVAL_LENGTH] == apart["length_mean"] == 1.0
        assert row["eval/violation_rate"] == apart["violation_rate"]
        if deterministic:
            assert row[evals.EVAL_J_C] == pytest.approx(row[evals.EVAL_RETURN] ** 2, rel=1e-5)
        else:  # samples spread: E[a^2] > E[a]^2
            assert row[evals.EVAL_J_C] > row[evals.EVAL_RETURN] ** 2
    assert summary["final_eval"]["return_mean"] == rows[-1][evals.EVAL_RETURN]
    policy_name = "deterministic" if deterministic else "stochastic"
    assert summary["final_eval"]["policy"] == policy_name
    assert summary["feasible_basis"].startswith(f"final_eval: mean J_C of 16 {policy_name} episodes")
    assert summary["final_eval"]["num_episodes"] == 16 and summary["eval_seconds"] >= 0.0


def test_num_evals_0_runs_no_evaluation_and_judges_the_training_estimate():
    cfg = tiny_bandit.config(4, num_evals=0)
    recorder = _Recorder()
    summary = runner.run_training(cfg, None, [recorder], log_every=2)
    assert [len(chunk) for chunk in recorder.rows] == [2, 2]
    assert not any(k.startswith("eval/") for chunk in recorder.rows for r in chunk for k in r)
    assert summary["final_eval"] is None and summary["eval_seconds"] == 0.0
    assert summary["feasible"] == summary["train_feasible"]
    assert summary["feasible_basis"].startswith("train_feasible_basis (no evaluation)")


def test_a_custom_env_without_its_env_is_one_clear_error_before_any_compile():
    cfg = tiny_bandit.config(2).replace(env="custom", cost_limit=0.25, constraint="mean")
    trainer = rcpo_jax.make_trainer(cfg, envs.make("bandit", cost="square"))
    started = []

    class Started(Hook):
        def on_start(self, ctx, state):
            started.append(True)

    with pytest.raises(ValueError, match=r"^env: evaluations of a custom env need the env"):
        runner.run_training(cfg, None, [Started()], trainer=trainer)
    assert started == []
