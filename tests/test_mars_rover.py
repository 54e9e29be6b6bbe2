"""End-to-end: RCPO on the Mars rover (preset ``mars_rover_crater``, a small rim map) learns a
policy that reaches the goal while its crater probability stays under alpha.

Reference numbers of the preset's map (``envs.mars_rover.constrained_optimum``, alpha = 0.05):
the unconstrained optimum takes the rim (P(crater) ~ 0.22), the route one row up has
P(crater) ~ 0.027, and the CMDP optimum mixes them with P(crater) = 0.05 and lambda* = 0.63.
"""

import jax
import numpy as np
import pytest

from rcpo_jax import envs
import rcpo_jax
from rcpo_jax.envs import mars_rover
from rcpo_jax.core.presets import load_preset

NUM_EVAL_EPISODES = 8192


@pytest.fixture(scope="module")
def preset_config():
    # 400 of the preset's 800 iterations: enough on this map (measured: the policy leaves the rim
    # after 270-330 iterations for seeds 0-2), and it keeps the test within CI time.
    return rcpo_jax.RCPOConfig.from_dict(load_preset("mars_rover_crater")).replace(num_timesteps=400 * 64 * 16 * 8)


def rates_of(cfg, state):
    env = envs.make(cfg.env, cfg.cost, **dict(cfg.env_kwargs))
    # The constrained optimum is a mixture of routes, so evaluate the stochastic policy.
    policy = rcpo_jax.make_policy(cfg, state, deterministic=False)
    return jax.jit(
        lambda key: mars_rover.monte_carlo_rates(
            env, policy, key, num_episodes=NUM_EVAL_EPISODES, horizon=cfg.episode_length, policy_takes_key=True
        )
    )(jax.random.PRNGKey(123))


def test_reference_optimum_of_the_preset_map(preset_config):
    cfg = preset_config
    base = mars_rover.MarsRover(**dict(cfg.env_kwargs))
    optimum = jax.jit(lambda: mars_rover.constrained_optimum(base, cfg.cost_limit, horizon=50))()
    assert float(optimum["crater_prob"]) == pytest.approx(cfg.cost_limit, abs=1e-3)
    assert 0.3 < float(optimum["lambda_star"]) < 2.0
    assert float(optimum["goal_prob"]) > 0.9


@pytest.mark.slow
def test_rcpo_mars_rover_is_feasible_and_reaches_the_goal(preset_config):
    cfg = preset_config
    state, metrics = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    rates = rates_of(cfg, state)
    alpha = cfg.cost_limit
    sigma = np.sqrt(alpha * (1 - alpha) / NUM_EVAL_EPISODES)
    assert float(rates["crater_prob"]) <= alpha + 3 * sigma, rates
    assert float(rates["goal_prob"]) >= 0.9, rates
    # The multiplier had to rise above lambda* to push the policy off the rim.
    assert float(np.max(metrics["lagrange_multiplier"])) > 0.63
    # Early on the constraint was violated (the unconstrained rim route): lambda did real work.
    assert float(np.max(metrics["constraint_estimate"][10:100])) > alpha
