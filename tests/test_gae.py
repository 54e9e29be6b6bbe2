"""compute_gae against a NumPy double-loop reference (optax-style)."""

import jax
import numpy as np
import pytest

from rcpo_jax.core.gae import compute_gae, critic_gae, max_truncations_per_env, successor_values


def reference_gae(rewards, values, next_values, terminations, truncations, discount, lam):
    """Definition by double loop: A_t = sum_{l>=0} (gamma lam)^l delta_{t+l}, stopping after the
    first episode boundary (termination or truncation) at or after t."""
    T, B = rewards.shape
    advantages = np.zeros((T, B))
    for b in range(B):
        for t in range(T):
            total, weight = 0.0, 1.0
            for u in range(t, T):
                delta = rewards[u, b] + discount * (1 - terminations[u, b]) * next_values[u, b] - values[u, b]
                total += weight * delta
                if terminations[u, b] or truncations[u, b]:
                    break
                weight *= discount * lam
            advantages[t, b] = total
    return advantages


def random_batch(seed, T=9, B=5):
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(T, B))
    values = rng.normal(size=(T, B))
    next_values = rng.normal(size=(T, B))
    # Where the episode continues, the successor's value is the next step's value.
    terminations = (rng.random((T, B)) < 0.15).astype(np.float64)
    truncations = ((rng.random((T, B)) < 0.15) & (terminations == 0)).astype(np.float64)
    done = np.maximum(terminations, truncations)
    next_values[:-1] = np.where(done[:-1] > 0, next_values[:-1], values[1:])
    return rewards, values, next_values, terminations, truncations


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("discount,lam", [(0.99, 0.95), (0.9, 1.0), (0.5, 0.0)])
@pytest.mark.parametrize("jit", [False, True])
def test_gae_matches_numpy_reference(seed, discount, lam, jit):
    batch = random_batch(seed)
    fn = jax.jit(compute_gae, static_argnums=(5, 6)) if jit else compute_gae
    advantages, targets = fn(*[np.float32(x) for x in batch], discount, lam)
    expected = reference_gae(*batch, discount, lam)
    np.testing.assert_allclose(np.asarray(advantages), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(targets), expected + batch[1], rtol=1e-5, atol=1e-5)


def test_truncation_bootstraps_but_termination_does_not():
    """One step, reward 1, V(s)=0, V(s')=10: truncation gives 1 + gamma*10, termination gives 1."""
    ones, zeros = np.ones((1, 1), np.float32), np.zeros((1, 1), np.float32)
    next_values = np.full((1, 1), 10.0, np.float32)
    truncated, _ = compute_gae(ones, zeros, next_values, zeros, ones, 0.9, 0.95)
    terminated, _ = compute_gae(ones, zeros, next_values, ones, zeros, 0.9, 0.95)
    assert float(truncated[0, 0]) == pytest.approx(1.0 + 0.9 * 10.0)
    assert float(terminated[0, 0]) == pytest.approx(1.0)


def test_episode_boundary_cuts_the_recursion():
    """A step right after a truncation belongs to a new episode and must not leak into it."""
    rewards = np.array([[0.0], [100.0]], np.float32)
    values = np.zeros((2, 1), np.float32)
    next_values = np.zeros((2, 1), np.float32)
    truncations = np.array([[1.0], [0.0]], np.float32)
    advantages, _ = compute_gae(rewards, values, next_values, np.zeros_like(rewards), truncations, 0.9, 1.0)
    assert float(advantages[0, 0]) == 0.0
    assert float(advantages[1, 0]) == 100.0


def episode_stream(seed, steps, envs, episode_length, obs_size=3, p_terminate=0.1):
    """Observations of ``envs`` auto-reset envs over ``steps`` steps as the training wrappers
    record them: ``obs[t]``, ``next_obs[t]`` (the final observation where step t ended its
    episode), terminations and time-limit truncations (Brax's EpisodeWrapper counter)."""
    rng = np.random.default_rng(seed)
    current = rng.normal(size=(envs, obs_size))
    counter = np.zeros(envs, int)
    obs, next_obs = np.zeros((steps, envs, obs_size)), np.zeros((steps, envs, obs_size))
    term, trunc = np.zeros((steps, envs)), np.zeros((steps, envs))
    for t in range(steps):
        obs[t] = current
        successor = rng.normal(size=(envs, obs_size))
        counter += 1
        term[t] = rng.random(envs) < p_terminate
        trunc[t] = (counter >= episode_length) & (term[t] == 0)
        next_obs[t] = successor
        done = (term[t] + trunc[t]) > 0
        counter[done] = 0
        current = np.where(done[:, None], rng.normal(size=(envs, obs_size)), successor)
    return obs, next_obs, term, trunc


def toy_value(x):
    return jax.numpy.tanh(x @ jax.numpy.array([0.5, -1.0, 2.0])) + jax.numpy.sum(x**2, axis=-1)


@pytest.mark.parametrize("steps,episode_length", [(12, 3), (12, 4), (7, 100), (10, 1), (1, 1), (20, 5)])
def test_successor_values_match_a_value_pass_over_every_next_obs(steps, episode_length):
    obs, next_obs, term, trunc = episode_stream(0, steps, 6, episode_length)
    bound = max_truncations_per_env(steps, episode_length)
    assert trunc.sum(axis=0).max() <= bound
    values, next_values = jax.jit(successor_values, static_argnums=(0, 4))(
        toy_value, *[np.float32(x) for x in (obs, next_obs, trunc)], bound
    )
    expected = np.asarray(toy_value(np.float32(next_obs)))
    not_terminated = term == 0
    np.testing.assert_allclose(np.asarray(values), np.asarray(toy_value(np.float32(obs))), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(next_values)[not_terminated], expected[not_terminated], rtol=1e-6)
    # and so the same GAE as with V over every next_obs
    rewards = np.random.default_rng(1).normal(size=term.shape)
    full = compute_gae(*[np.float32(x) for x in (rewards, values, expected, term, trunc)], 0.97, 0.95)
    fast = compute_gae(*[np.float32(x) for x in (rewards, values, next_values, term, trunc)], 0.97, 0.95)
    np.testing.assert_allclose(np.asarray(fast[0]), np.asarray(full[0]), rtol=1e-5, atol=1e-5)


def test_successor_values_with_too_small_a_bound_miss_truncations():
    """The bound is load-bearing: one fewer than an env's truncations leaves one wrong."""
    obs, next_obs, term, trunc = episode_stream(0, 12, 6, 3, p_terminate=0.0)
    assert trunc[:-1].sum(axis=0).max() == 3
    _, next_values = successor_values(toy_value, *[np.float32(x) for x in (obs, next_obs, trunc)], 2)
    assert not np.allclose(np.asarray(next_values), np.asarray(toy_value(np.float32(next_obs))))


def test_max_truncations_per_env_counts_whole_and_started_episodes():
    assert max_truncations_per_env(80, 1000) == 1
    assert max_truncations_per_env(12, 3) == 4
    assert max_truncations_per_env(13, 3) == 5
    assert max_truncations_per_env(10, 1000, action_repeat=4) == 1
    assert max_truncations_per_env(10, 8, action_repeat=4) == 5  # 2 env steps per episode


def test_critic_gae_matches_the_reference_per_critic_with_a_terminal_bootstrap():
    """``critic_gae``: the reward critic as ``compute_gae``; the cost critic of a "mean" constraint
    treats a termination as a cut that bootstraps from its terminal value (the cost of going on)."""
    rewards, values, next_values, terminations, truncations = random_batch(7)
    costs, cost_values, cost_next = (x + 1.0 for x in random_batch(8)[:3])
    terminal = np.array([0.0, 3.5])
    stack = lambda a, b: np.float32(np.stack([a, b], axis=-1))  # noqa: E731
    advantages, targets = critic_gae(
        stack(rewards, costs),
        stack(values, cost_values),
        stack(next_values, cost_next),
        np.float32(terminations),
        np.float32(truncations),
        np.float32(terminal),
        (False, True),
        0.9,
        0.95,
    )
    reward_want = reference_gae(rewards, values, next_values, terminations, truncations, 0.9, 0.95)
    cost_next_boot = np.where(terminations > 0, terminal[1], cost_next)
    cost_want = reference_gae(
        costs,
        cost_values,
        cost_next_boot,
        np.zeros_like(terminations),
        np.maximum(truncations, terminations),
        0.9,
        0.95,
    )
    np.testing.assert_allclose(np.asarray(advantages[..., 0]), reward_want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(advantages[..., 1]), cost_want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(targets), np.asarray(advantages) + stack(values, cost_values), atol=1e-5)


def test_a_terminal_bootstrap_removes_the_cost_advantage_of_quitting():
    """One step at the average cost rate c, V_C = c / (1 - gamma) everywhere: ending the episode
    there gives the cost critic's advantage 0 with the bootstrap, -gamma c / (1 - gamma) without."""
    c, gamma = 0.3, 0.9
    v = np.full((1, 1, 1), c / (1 - gamma), np.float32)
    ones, zeros = np.ones((1, 1), np.float32), np.zeros((1, 1), np.float32)
    cost = np.full((1, 1, 1), c, np.float32)
    with_boot, _ = critic_gae(cost, v, v, ones, zeros, np.float32([c / (1 - gamma)]), (True,), gamma, 0.95)
    without, _ = critic_gae(cost, v, v, ones, zeros, np.float32([0.0]), (False,), gamma, 0.95)
    assert float(with_boot[0, 0, 0]) == pytest.approx(0.0, abs=1e-6)
    assert float(without[0, 0, 0]) == pytest.approx(-gamma * c / (1 - gamma), rel=1e-5)
