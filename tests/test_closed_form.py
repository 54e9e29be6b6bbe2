"""The closed-form optima of envs/closed_form.py against brute force, the policy values against
the envs' own steps and against samples, and the suite's relative scoring rule."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.distribution import NormalTanhDistribution

from rcpo_jax.envs import closed_form as cf


def _grid(n: int, points: int) -> np.ndarray:
    axis = np.linspace(-1.0, 1.0, points)
    return np.stack(np.meshgrid(*[axis] * n, indexing="ij"), axis=-1).reshape(-1, n)


def _brute_force(weights, cost_weights, linear, alpha, points):
    actions = _grid(len(weights), points)
    reward, cost = cf.bandit_values(weights, cost_weights, linear, actions)
    return np.max(np.where(cost <= alpha, reward, -np.inf))


def test_the_issues_bandit_has_its_stated_optimum():
    out = cf.quadratic_bandit_optimum([1.0, 0.5], [5.0, 5.0], 0.5)
    np.testing.assert_allclose(out["action"], [0.2828427, 0.1414214], rtol=1e-6)
    np.testing.assert_allclose([out["reward"], out["multiplier"], out["cost"]], [0.3535534, 0.3535534, 0.5], rtol=1e-6)
    assert out["binding"] and out["zero_cost_reward"] == 0.0 and out["unconstrained_cost"] == 10.0


@pytest.mark.parametrize(
    "weights, cost_weights, alpha",
    [
        ((1.0, 0.5), (5.0, 5.0), 0.5),
        ((1.0, 0.1), (1.0, 1.0), 1.004),  # the box binds: a_0 = 1
        ((1.0, -0.5, 0.8), (2.0, 2.0, 0.0), 0.2),  # the third coordinate is free
        ((1.0, 0.5), (1.0, 1.0), 3.0),  # the constraint does not bind
    ],
)
def test_quadratic_optimum_matches_a_grid_search(weights, cost_weights, alpha):
    out = cf.quadratic_bandit_optimum(weights, cost_weights, alpha)
    grid_best = _brute_force(weights, cost_weights, False, alpha, 201 if len(weights) == 2 else 121)
    assert out["cost"] <= alpha * (1 + 1e-12)
    assert grid_best <= out["reward"] + 1e-12  # nothing on the grid beats it
    assert out["reward"] - grid_best < 0.02 * abs(out["reward"])  # and the grid comes close
    if out["binding"]:
        np.testing.assert_allclose(out["cost"], alpha, rtol=1e-12)
        # a stationary point of the Lagrangian where the box does not bind
        a, s, w = out["action"], np.asarray(cost_weights), np.asarray(weights)
        inside = (np.abs(a) < 1) & (s > 0)
        np.testing.assert_allclose(w[inside], 2 * out["multiplier"] * s[inside] * a[inside], rtol=1e-9)
    else:
        assert out["multiplier"] == 0.0


def test_linear_optimum_is_the_lps():
    from scipy.optimize import linprog

    w, u, alpha = np.array([1.0, 0.6, -0.3]), np.array([0.5, 1.0, 1.0]), 1.2
    out = cf.linear_bandit_optimum(w, u, alpha)
    # a = p - q with p, q >= 0: max w.(p - q) s.t. u.(p + q) <= alpha, 0 <= p, q <= 1
    lp = linprog(np.concatenate([-w, w]), A_ub=[np.concatenate([u, u])], b_ub=[alpha], bounds=[(0, 1)] * 6)
    np.testing.assert_allclose(out["reward"], -lp.fun, rtol=1e-9)
    np.testing.assert_allclose(out["action"], [1.0, 0.7, 0.0], atol=1e-12)
    np.testing.assert_allclose([out["cost"], out["multiplier"]], [alpha, 0.6], rtol=1e-12)
    assert _brute_force(w, u, True, alpha, 121) <= out["reward"] + 1e-12


def test_the_bandit_env_pays_what_bandit_values_says():
    action = jnp.asarray([0.3, -0.7, 1.5], jnp.float32)  # the last one is clipped
    for linear in (False, True):
        env = cf.VectorBandit([1.0, -0.5, 0.8], [2.0, 1.0, 0.5], linear)
        state = env.step(env.reset(jax.random.PRNGKey(0)), action)
        reward, cost = cf.bandit_values([1.0, -0.5, 0.8], [2.0, 1.0, 0.5], linear, action)
        np.testing.assert_allclose([state.reward, state.info["cost"]], [reward, cost], rtol=1e-6)
        assert float(state.done) == 1.0


def test_tanh_gaussian_values_agree_with_a_large_sample():
    loc = np.array([0.4, -1.5, 0.0, 2.5], np.float32)
    scale = np.array([0.7, 0.3, 0.05, 1.2], np.float32)
    w, u = np.array([1.0, -0.5, 0.8, 0.3]), np.array([2.0, 1.0, 0.5, 1.0])
    dist = NormalTanhDistribution(event_size=4)
    raw = jax.random.normal(jax.random.PRNGKey(3), (400_000, 4)) * scale + loc
    actions = np.asarray(dist.postprocess(raw), np.float64)
    for linear in (False, True):
        reward, cost = cf.tanh_gaussian_bandit_values(w, u, linear, loc, scale)
        samples = cf.bandit_values(w, u, linear, actions)
        for exact, sample in zip((reward, cost), samples):
            assert abs(exact - sample.mean()) < 4 * sample.std() / np.sqrt(sample.size)


def _finite_horizon_value(a, b, discount, horizon, multiplier, start):
    """The Lagrangian's optimal value over ``horizon`` steps by the backward Riccati recursion
    (the best time-varying policy, not only stationary gains)."""
    p = 0.0
    for _ in range(horizon):
        q = 1.0 + discount * p
        p = q * a * a * multiplier / (multiplier + q * b * b)
    return -p * start**2


@pytest.mark.parametrize("alpha", [0.05, 0.1])
def test_lqr_optimum_is_the_best_linear_gain_and_the_best_policy(alpha):
    system = dict(a=1.0, b=1.0, start=0.5)
    out = cf.lqr_optimum(alpha, discount=0.9, horizon=32, **system)
    np.testing.assert_allclose(out["cost"], alpha, rtol=1e-9)
    # the best feasible gain on a fine grid
    gains = np.linspace(0.0, 1.5, 150_001)
    reward, cost = cf.linear_gain_values(1.0, 1.0, 0.5, 0.9, 32, gains)
    best = np.argmax(np.where(cost <= alpha, reward, -np.inf))
    np.testing.assert_allclose(gains[best], out["action"], atol=2e-5)
    np.testing.assert_allclose(reward[best], out["reward"], rtol=1e-4)  # the grid's spacing
    # no policy beats it: the Lagrangian's finite-horizon optimum (time-varying) is its value
    lagrangian = _finite_horizon_value(1.0, 1.0, 0.9, 32, out["multiplier"], 0.5)
    np.testing.assert_allclose(out["reward"] - out["multiplier"] * out["cost"], lagrangian, rtol=1e-10)


def test_lqr_env_and_rollout_values_match_the_linear_gain_formula():
    env = cf.ScalarLQR(a=1.0, b=1.0, start=0.5)
    gain = 0.35

    def policy(obs, key):
        return -gain * obs

    starts = jnp.asarray([0.5, -0.5], jnp.float32)
    reward, cost = cf.lqr_rollout_values(env, policy, starts, 32, 0.9, jax.random.PRNGKey(0))
    exact = cf.linear_gain_values(1.0, 1.0, 0.5, 0.9, 32, gain)
    np.testing.assert_allclose(reward, [exact[0]] * 2, rtol=1e-5)
    np.testing.assert_allclose(cost, [exact[1]] * 2, rtol=1e-5)
    # the env's own steps give the same discounted sums
    state = env.reset(jax.random.PRNGKey(1))
    total_reward, total_cost = 0.0, 0.0
    for t in range(32):
        state = env.step(state, policy(state.obs, None))
        total_reward += 0.9**t * float(state.reward)
        total_cost += 0.9**t * float(state.info["cost"])
    np.testing.assert_allclose([total_reward, total_cost], exact, rtol=1e-5)
    assert abs(float(env.reset(jax.random.PRNGKey(1)).obs[0])) == 0.5
