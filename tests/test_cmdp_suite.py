"""The normalized multiplier update is scale-free, and a few members of the CMDP suite
(experiments/cmdp_suite.py) are solved by the default update.

Scale invariance: the same random CMDP with its penalty and alpha multiplied by 0.01, 1 and 100
(``random_cmdp`` draws the same instance for every ``cost_scale``), trained with the same config and
seed, must give the same relative trajectory: lambda x scale and J_C / alpha agree across scales.
The paper's update fails the same check (its lambda moves by eta1 x (J_C - alpha), in the cost's
units), which shows that the check can fail.
"""

import numpy as np
import pytest

from experiments import cmdp_suite as suite
from rcpo_jax.envs import finite_cmdp


SCALES = np.array([0.01, 1.0, 100.0])
ITERATIONS = 40


def relative_trajectories(method: str):
    instances = [finite_cmdp.random_cmdp(4, 6, 3, suite.DISCOUNT, cost_scale=s) for s in SCALES]
    alphas = np.array([i.cost_limit for i in instances])
    _, _, metrics, _ = suite.train_group(suite.random_config(method, ITERATIONS), instances, seeds=1)
    lam = np.asarray(metrics["lagrange_multiplier"]) * SCALES[:, None]
    ratio = np.asarray(metrics["constraint_estimate"]) / alphas[:, None]
    return lam, ratio


@pytest.fixture(scope="module")
def normalized_run():
    return relative_trajectories("normalized")


def test_normalized_update_gives_the_same_relative_trajectory_at_every_cost_scale(normalized_run):
    lam, ratio = normalized_run
    assert np.all(lam[:, -1] > 0)  # lambda did move
    for scale in (0, 2):
        np.testing.assert_allclose(lam[scale], lam[1], rtol=1e-3, atol=1e-6)
        np.testing.assert_allclose(ratio[scale], ratio[1], rtol=1e-3)


@pytest.mark.slow  # the contrast; the normalized update's invariance stays in the fast suite
def test_the_papers_update_depends_on_the_cost_scale():
    lam, ratio = relative_trajectories("paper")
    assert np.max(np.abs(lam[2] - lam[1])) > 0.5 * np.max(np.abs(lam[1]))
    assert np.max(np.abs(ratio[2] - ratio[1])) > 0.05


def test_the_default_solves_suite_members_at_both_extreme_cost_scales():
    """Two random members of the suite, penalties at scale 0.01 and 100, one seed each, at the
    suite's budget: the final stochastic policy, evaluated exactly, is feasible within 3% of the
    cost range and within 10% of the optimum's return (the suite's former rule, ``range_solved``)."""
    instances = [suite.random_instances(16, 0)[i] for i in (9, 5)]  # scale 0.01 and 100
    rows = suite.train_random("normalized", instances, seeds=1, iterations=suite.RANDOM_ITERATIONS)
    for row in rows:
        assert row["range_solved"], row


def test_relative_score_follows_the_stated_thresholds():
    reference = {"reward": 1.0, "cheapest_reward": 0.8, "binding": True}  # the budget buys 0.2
    assert suite.relative_score(0.995, 0.5 * 1.05, 0.5, reference)["solved"]
    assert not suite.relative_score(0.995, 0.5 * 1.06, 0.5, reference)["feasible"]
    assert not suite.relative_score(0.995, 0.5 * 0.89, 0.5, reference)["on_limit"]
    assert suite.relative_score(0.995, 0.5 * 0.89, 0.5, {**reference, "binding": False})["on_limit"]
    # 5% of the smaller scale: of the 0.2 the budget buys, not of |J_R*| = 1
    assert suite.relative_score(0.991, 0.5, 0.5, reference)["near_optimal"]
    assert not suite.relative_score(0.989, 0.5, 0.5, reference)["near_optimal"]
    # a negative optimum: 5% of |J_R*| where that is smaller than what the budget buys
    lqr = {"reward": -0.2, "cheapest_reward": -2.0, "binding": True}
    assert suite.relative_score(-0.209, 1.0, 1.0, lqr)["near_optimal"]
    assert not suite.relative_score(-0.211, 1.0, 1.0, lqr)["near_optimal"]


def test_every_closed_form_member_has_a_binding_optimum_at_its_alpha():
    for member in suite.CLOSED_FORM:
        optimum = member.optimum()
        assert optimum["binding"], member
        np.testing.assert_allclose(optimum["cost"], member.alpha, rtol=1e-9)
        assert optimum["cheapest_reward"] < optimum["reward"]


def test_the_default_method_overrides_nothing_and_added_methods_reach_every_member():
    assert suite.method_overrides("default", "vector_bandit") == {}
    assert suite.closed_form_config("lqr", "default", 2).lambda_update == suite.RCPOConfig().lambda_update
    suite.add_method("no_kd", {"pid_kd": 0.0})
    try:
        for group in ("quadratic_n2", "lqr"):
            assert suite.closed_form_config(group, "no_kd", 2).pid_kd == 0.0
    finally:
        del suite.METHODS["no_kd"]
    with pytest.raises(ValueError, match="pid_kdd"):
        suite.add_method("typo", {"pid_kdd": 0.0})


@pytest.mark.parametrize("group", ["quadratic_n2", pytest.param("lqr", marks=pytest.mark.slow)])
def test_closed_form_members_train_and_score_end_to_end(group, monkeypatch):
    """The pipeline on two members x two seeds, a few iterations: every row has finite values of
    the stochastic policy and of its mode and the scores that follow from them (no claim about
    learning at this budget)."""
    monkeypatch.setattr(suite, "EVAL_EPISODES", 512)
    members = [m for m in suite.CLOSED_FORM if m.group == group]
    rows = suite.train_closed_form("default", members, seeds=2, iterations=4)
    assert [(r["member"], r["seed"]) for r in rows] == [(m.name, s) for m in members for s in range(2)]
    for row in rows:
        values = [row[k] for k in ("reward", "cost", "mode_reward", "mode_cost", "cost_ratio", "mode_cost_ratio")]
        assert np.all(np.isfinite(values)), row
        assert row["iterations"] == 4
        verdict = suite.relative_score(row["mode_reward"], row["mode_cost"], row["cost_limit"], members[0].optimum())
        assert row["mode_feasible"] == verdict["feasible"]
    if group == "lqr":  # the two seeds learn differently, the sample is of the stochastic policy
        assert rows[0]["stochastic_cost_se"] > 0 and rows[0]["cost"] != rows[1]["cost"]
    table = suite.member_table(rows)
    assert all(m.name in table for m in members) and "mode" in table
