"""PPO's KL-adaptive actor rate (``RCPOConfig.target_kl``, rsl_rl's adaptive schedule): the
actor's step shrinks while approx_kl is over twice the target and regrows under half of it,
never above ``actor_lr`` nor under ``MIN_ACTOR_STEP_SCALE`` of it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rcpo_jax
from rcpo_jax.core.sgd import MIN_ACTOR_STEP_SCALE, adapted_step_scale
from tiny_bandit import config


def _run(iterations, **changes):
    cfg = config(iterations, **changes)
    state, metrics = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    return cfg, state, jax.device_get(metrics)


def _reference_scale(scale, kl, target):
    """NumPy reference of one adaptation."""
    if kl > 2 * target:
        scale = scale / 1.5
    elif kl < target / 2:
        scale = scale * 1.5
    return float(np.clip(scale, MIN_ACTOR_STEP_SCALE, 1.0))


@pytest.mark.parametrize("scale, kl", [(1.0, 0.05), (1.0, 0.001), (0.5, 0.001), (0.5, 0.015), (0.011, 0.5), (0.9, 0.0)])
def test_adapted_step_scale_matches_the_reference(scale, kl):
    got = float(adapted_step_scale(jnp.float32(scale), jnp.float32(kl), 0.01))
    np.testing.assert_allclose(got, _reference_scale(scale, kl, 0.01), rtol=1e-6)


def test_a_tiny_target_shrinks_the_actor_step_to_its_floor_and_keeps_the_critic():
    cfg, state, metrics = _run(12, target_kl=1e-12)
    # every step past the first of an iteration is over 2 x 1e-12: the factor falls to the floor
    scale = float(state.learner.actor_step_scale)
    assert MIN_ACTOR_STEP_SCALE * (1 - 1e-6) <= scale <= 1.5 * MIN_ACTOR_STEP_SCALE
    assert metrics["actor_step_scale"][-1] < 0.1
    _, free_state, free_metrics = _run(12)
    assert "actor_step_scale" not in free_metrics
    assert float(free_state.learner.actor_step_scale) == 1.0
    # the critic's Adam took the same number of steps either way
    counts = [int(x) for x in jax.tree.leaves(state.learner.critic_opt_state) if np.ndim(x) == 0]
    free_counts = [int(x) for x in jax.tree.leaves(free_state.learner.critic_opt_state) if np.ndim(x) == 0]
    assert counts and counts == free_counts


def test_a_loose_target_gives_the_constant_rate_run():
    _, state, metrics = _run(3, target_kl=1e6)
    _, free_state, _ = _run(3)
    np.testing.assert_array_equal(metrics["actor_step_scale"], 1.0)
    for a, b in zip(jax.tree.leaves(state.learner.actor_params), jax.tree.leaves(free_state.learner.actor_params)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("value", [0.0, -0.1, float("nan"), float("inf")])
def test_target_kl_out_of_range_names_the_field(value):
    with pytest.raises(ValueError, match="target_kl: must be"):
        config(1, target_kl=value)
