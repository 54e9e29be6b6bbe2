"""The normalized multiplier update is scale-free, and a few members of the CMDP suite
(experiments/cmdp_suite.py) are solved by the default update.

Scale invariance: the same random CMDP with its penalty and alpha multiplied by 0.01, 1 and 100
(``random_cmdp`` draws the same instance for every ``cost_scale``), trained with the same config and
seed, must give the same relative trajectory: lambda x scale and J_C / alpha agree across scales.
The paper's update fails the same check (its lambda moves by eta1 x (J_C - alpha), in the cost's
units), which shows that the check can fail.
"""

import importlib.util
import pathlib

import numpy as np
import pytest

from rcpo_jax.envs import finite_cmdp

REPO = pathlib.Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("cmdp_suite", REPO / "experiments" / "cmdp_suite.py")
suite = importlib.util.module_from_spec(spec)
spec.loader.exec_module(suite)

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


def test_the_papers_update_depends_on_the_cost_scale():
    lam, ratio = relative_trajectories("paper")
    assert np.max(np.abs(lam[2] - lam[1])) > 0.5 * np.max(np.abs(lam[1]))
    assert np.max(np.abs(ratio[2] - ratio[1])) > 0.05


def test_the_default_solves_suite_members_at_both_extreme_cost_scales():
    """Two random members of the suite, penalties at scale 0.01 and 100, one seed each, at the
    suite's budget: the final stochastic policy, evaluated exactly, is feasible within 3% of the
    cost range and within 10% of the optimum's return (the suite's scoring rule)."""
    instances = [suite.random_instances(16, 0)[i] for i in (9, 5)]  # scale 0.01 and 100
    rows = suite.train_random("normalized", instances, seeds=1, iterations=suite.RANDOM_ITERATIONS)
    for row in rows:
        assert row["solved"], row
