"""The MLP's compute dtype: a bfloat16 critic (mixed precision) against the float32 one."""

import jax
import jax.numpy as jnp
import pytest

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.networks import MLP, make_actor_critic


def test_bfloat16_mlp_keeps_float32_parameters_gradients_and_outputs():
    """Same parameters, bfloat16 compute: the values agree with float32 to bfloat16's ~3
    significant digits, and everything the optimizer sees stays float32."""
    obs = jax.random.normal(jax.random.PRNGKey(0), (512, 27))
    full, half = MLP((256,) * 5, 1), MLP((256,) * 5, 1, dtype=jnp.bfloat16)
    params = full.init(jax.random.PRNGKey(1), obs)
    assert jax.tree.map(lambda x: x.dtype, half.init(jax.random.PRNGKey(1), obs)) == jax.tree.map(
        lambda x: x.dtype, params
    )  # float32 parameters either way
    v_full, v_half = full.apply(params, obs), half.apply(params, obs)
    assert v_half.dtype == jnp.float32
    scale = float(jnp.std(v_full))
    assert float(jnp.max(jnp.abs(v_half - v_full))) < 0.05 * scale
    assert float(jnp.max(jnp.abs(v_half - v_full))) > 0  # it did compute in bfloat16
    grads = jax.grad(lambda p: jnp.mean(half.apply(p, obs) ** 2))(params)
    assert all(g.dtype == jnp.float32 for g in jax.tree.leaves(grads))


def test_critic_dtype_applies_to_the_critic_only():
    networks = make_actor_critic(8, None, (32,), (64,), critic_dtype=jnp.bfloat16)
    assert networks.critic.dtype == jnp.bfloat16 and networks.actor.dtype == jnp.float32


def test_critic_dtype_is_validated():
    with pytest.raises(ValueError, match="critic_dtype: must be one of .*float32.*bfloat16"):
        RCPOConfig(critic_dtype="float16")
