"""envs/finite_cmdp.py: the occupancy LP against brute force over deterministic policies, exact
evaluation against the env's own rollouts, the mixture-action env and the scoring rule."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rcpo_jax.envs import finite_cmdp
from rcpo_jax.envs.costs import COST_KEY

GAMMA = 0.8


def small_cmdp(seed=3, states=3, actions=2):
    rng = np.random.default_rng(seed)
    return finite_cmdp.CMDPTables(
        transitions=rng.dirichlet(np.ones(states), size=(states, actions)),
        reward=rng.uniform(size=(states, actions)),
        cost=rng.uniform(size=(states, actions)),
        start=rng.dirichlet(np.ones(states)),
    )


def deterministic_values(tables):
    """(J_R, J_C) of every deterministic stationary policy."""
    s, a = tables.reward.shape
    out = []
    for choice in itertools.product(range(a), repeat=s):
        policy = np.eye(a)[list(choice)]
        out.append(finite_cmdp.policy_values(tables, GAMMA, policy))
    return np.array(out)


def hull_optimum(points, alpha):
    """max J_R over mixtures of two deterministic policies with J_C <= alpha: the occupancy
    measures of stationary policies are the convex hull of the deterministic ones', and with one
    constraint an optimum mixes at most two of them."""
    best = -np.inf
    for (r1, c1), (r2, c2) in itertools.product(points, repeat=2):
        if c1 <= alpha:
            best = max(best, r1)
        if (c1 - alpha) * (c2 - alpha) < 0:
            w = (alpha - c2) / (c1 - c2)
            best = max(best, w * r1 + (1 - w) * r2)
    return best


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lp_optimum_matches_brute_force(seed):
    tables = small_cmdp(seed)
    points = deterministic_values(tables)
    cheapest, greedy = points[:, 1].min(), points[points[:, 0].argmax(), 1]
    alpha = cheapest + 0.4 * (greedy - cheapest)
    solution = finite_cmdp.solve_cmdp(tables, GAMMA, alpha)
    assert solution["reward"] == pytest.approx(hull_optimum(points, alpha), rel=1e-6)
    assert solution["cost"] <= alpha + 1e-7
    assert solution["cheapest_cost"] == pytest.approx(cheapest, rel=1e-6)
    assert solution["unconstrained_reward"] == pytest.approx(points[:, 0].max(), rel=1e-6)
    # the returned policy is a distribution per state, worth what the LP says
    np.testing.assert_allclose(solution["policy"].sum(axis=1), 1.0)
    assert finite_cmdp.policy_values(tables, GAMMA, solution["policy"])[0] == pytest.approx(solution["reward"])


def test_infeasible_limit_is_refused():
    tables = small_cmdp()
    cheapest = deterministic_values(tables)[:, 1].min()
    with pytest.raises(ValueError, match="cost_limit"):
        finite_cmdp.solve_cmdp(tables, GAMMA, 0.5 * cheapest)


def test_exact_values_match_the_envs_own_rollouts():
    tables = small_cmdp(states=4, actions=3)
    rng = np.random.default_rng(0)
    policy = rng.dirichlet(np.ones(3), size=4)
    reward, cost = finite_cmdp.policy_values(tables, GAMMA, policy)
    env = finite_cmdp.FiniteCMDP(finite_cmdp.as_device_tables(tables))
    log_policy = jnp.log(jnp.asarray(policy, jnp.float32))

    def episode(key):
        def one(carry, step_key):
            state, weight, totals = carry
            action = jax.random.categorical(step_key, log_policy[state.pipeline_state])
            state = env.step(state, action)
            totals = totals + weight * jnp.stack([state.reward, state.info[COST_KEY]])
            return (state, weight * GAMMA, totals), None

        reset_key, run_key = jax.random.split(key)
        init = (env.reset(reset_key), jnp.float32(1.0), jnp.zeros(2))
        (_, _, totals), _ = jax.lax.scan(one, init, jax.random.split(run_key, 80))
        return totals

    totals = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(1), 20000))
    mean, err = np.mean(totals, axis=0), np.std(totals, axis=0) / np.sqrt(totals.shape[0])
    assert abs(mean[0] - reward) < 4 * err[0] + 1e-3
    assert abs(mean[1] - cost) < 4 * err[1] + 1e-3


def test_mixture_action_env_plays_the_mixture():
    tables = small_cmdp(states=2, actions=2)
    env = finite_cmdp.MixtureActionCMDP(finite_cmdp.as_device_tables(tables))
    state = env.reset(jax.random.PRNGKey(0))
    s = int(state.pipeline_state)
    moved = env.step(state, jnp.array([0.5]))  # weights (0.25, 0.75)
    expected = 0.25 * tables.reward[s, 0] + 0.75 * tables.reward[s, 1]
    assert float(moved.reward) == pytest.approx(expected, rel=1e-6)
    assert (
        not hasattr(finite_cmdp.FiniteCMDP(tables), "num_discrete_actions")
        or finite_cmdp.FiniteCMDP(tables).num_discrete_actions == 2
    )
    assert env.num_discrete_actions is None
    with pytest.raises(ValueError, match="2 base actions"):
        finite_cmdp.MixtureActionCMDP(small_cmdp(actions=3))


def test_mixture_base_probabilities_match_monte_carlo():
    loc, scale = np.array([0.0, 1.2, -2.0]), np.array([0.7, 0.3, 1.5])
    probs = finite_cmdp.mixture_base_probabilities(loc, scale)
    x = np.random.default_rng(0).normal(loc, scale, size=(200000, 3))
    np.testing.assert_allclose(probs[:, 1], np.mean(0.5 * (1 + np.tanh(x)), axis=0), atol=3e-3)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0)


def test_tanh_gaussian_expectation_matches_monte_carlo_and_the_deterministic_limit():
    loc, scale = np.array([0.0, 1.2, -2.0]), np.array([0.7, 0.3, 1.5])
    squared = finite_cmdp.tanh_gaussian_expectation(np.square, loc, scale)
    x = np.random.default_rng(1).normal(loc, scale, size=(200000, 3))
    np.testing.assert_allclose(squared, np.mean(np.tanh(x) ** 2, axis=0), atol=3e-3)
    assert finite_cmdp.tanh_gaussian_expectation(np.square, 0.4, 1e-9) == pytest.approx(np.tanh(0.4) ** 2)
    assert squared.shape == (3,) and finite_cmdp.tanh_gaussian_expectation(np.square, 0.4, 0.5).shape == ()


def test_random_cmdp_binds_and_scales_linearly():
    unit = finite_cmdp.random_cmdp(5, 6, 3, 0.9, cost_scale=1.0)
    hundred = finite_cmdp.random_cmdp(5, 6, 3, 0.9, cost_scale=100.0)
    opt = unit.optimum
    assert opt["cheapest_cost"] < unit.cost_limit < opt["unconstrained_cost"]
    assert opt["reward"] < opt["unconstrained_reward"]
    np.testing.assert_allclose(hundred.tables.cost, 100.0 * unit.tables.cost)
    assert hundred.cost_limit == pytest.approx(100.0 * unit.cost_limit, rel=1e-9)
    assert hundred.optimum["reward"] == pytest.approx(opt["reward"], rel=1e-6)


def test_score():
    optimum = {"reward": 10.0, "cheapest_reward": 0.0, "cheapest_cost": 1.0, "unconstrained_cost": 3.0}
    assert finite_cmdp.score(9.1, 2.05, optimum, 2.0)["solved"]  # 2.5% over, 9% short
    assert not finite_cmdp.score(9.1, 2.07, optimum, 2.0)["feasible"]  # 3.5% of the range over
    assert not finite_cmdp.score(8.9, 1.5, optimum, 2.0)["near_optimal"]
    assert finite_cmdp.score(8.9, 1.5, optimum, 2.0)["reward_gap"] == pytest.approx(0.11)
