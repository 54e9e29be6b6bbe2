"""Actor and critic networks (separate parameters, one optimizer each) and action distributions."""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from brax.training.distribution import NormalTanhDistribution


class MLP(nn.Module):
    """Swish MLP with a linear output layer (Brax PPO's network shape).

    ``dtype`` is the compute dtype of the hidden layers (inputs, matmuls, activations); the
    output layer computes in float32 (where the output's rounding matters most, as in the usual
    mixed-precision recipe), and parameters stay float32 (so do their gradients and optimizer
    states).
    """

    hidden_sizes: Sequence[int]
    output_size: int
    output_scale: float = 1.0
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """``[..., in] -> [..., output_size]`` (float32)."""
        for width in self.hidden_sizes:
            x = nn.swish(nn.Dense(width, kernel_init=nn.initializers.lecun_uniform(), dtype=self.dtype)(x))
        init = nn.initializers.variance_scaling(self.output_scale, "fan_in", "uniform")
        return nn.Dense(self.output_size, kernel_init=init, dtype=jnp.float32)(x)  # casts x up


class CategoricalDistribution:
    """Categorical over ``num_actions`` from logits; same interface as Brax's distributions.

    The "raw" action is the int32 index itself (no post-processing).
    """

    def __init__(self, num_actions: int):
        self.param_size = num_actions

    def sample_no_postprocessing(self, logits: jax.Array, seed: jax.Array) -> jax.Array:
        """``[..., n]`` logits -> ``[...]`` int32 indices."""
        return jax.random.categorical(seed, logits).astype(jnp.int32)

    def postprocess(self, raw_action: jax.Array) -> jax.Array:
        return raw_action

    def mode(self, logits: jax.Array) -> jax.Array:
        """``[..., n]`` -> ``[...]`` most likely index."""
        return jnp.argmax(logits, axis=-1).astype(jnp.int32)

    def log_prob(self, logits: jax.Array, raw_action: jax.Array) -> jax.Array:
        """``[..., n]``, ``[...]`` -> ``[...]`` log pi(a)."""
        log_p = jax.nn.log_softmax(logits)
        return jnp.take_along_axis(log_p, raw_action[..., None], axis=-1)[..., 0]

    def entropy(self, logits: jax.Array, seed: jax.Array) -> jax.Array:
        """``[..., n]`` -> ``[...]`` exact entropy (``seed`` unused, for interface parity)."""
        del seed
        log_p = jax.nn.log_softmax(logits)
        return -jnp.sum(jnp.exp(log_p) * log_p, axis=-1)


@dataclasses.dataclass(frozen=True)
class ActorCritic:
    """The actor, the critics and the action distribution the actor parameterises.

    The critics are ``num_critics`` copies of one MLP whose parameters are stacked along a
    leading axis (``[K, ...]`` leaves) and applied with ``jax.vmap``: one critic of the penalized
    reward r - lambda c (the paper's Algorithm 1), or a reward critic and a cost critic
    (Lagrangian PPO: Stooke, Achiam & Abbeel 2020). Stacked, the two run as batched matrix
    products rather than two networks' worth of kernels.

    Attributes:
      actor: module mapping normalised obs ``[..., obs]`` to distribution parameters.
      critic: the module of one critic, ``[..., obs] -> [..., 1]``.
      distribution: ``NormalTanhDistribution`` (continuous) or ``CategoricalDistribution``.
      discrete: whether actions are integer indices.
      num_critics: K, 1 or 2.
    """

    actor: MLP
    critic: MLP
    distribution: object
    discrete: bool
    num_critics: int = 1

    def init_critics(self, key: jax.Array, dummy_obs: jax.Array):
        """The K critics' parameters, each from its own key, stacked: ``[K, ...]`` leaves."""
        return jax.vmap(self.critic.init, in_axes=(0, None))(jax.random.split(key, self.num_critics), dummy_obs)

    def values(self, critic_params, normalized_obs: jax.Array) -> jax.Array:
        """``[..., obs] -> [..., K]`` the K critics' values."""
        out = jax.vmap(self.critic.apply, in_axes=(0, None))(critic_params, normalized_obs)  # [K, ..., 1]
        return jnp.moveaxis(out[..., 0], 0, -1)


def make_actor_critic(
    action_size: int,
    num_discrete_actions: int | None,
    policy_hidden_sizes: Sequence[int],
    value_hidden_sizes: Sequence[int],
    critic_dtype: Any = jnp.float32,
    num_critics: int = 1,
) -> ActorCritic:
    """Builds the actor (tanh-Gaussian, or categorical when ``num_discrete_actions``) and the
    ``num_critics`` critics.

    ``critic_dtype`` is the critics' compute dtype (bfloat16: mixed precision, float32
    parameters); the actor always computes in float32, as PPO's probability ratios need it.
    """
    if num_discrete_actions:
        distribution = CategoricalDistribution(num_discrete_actions)
    else:
        distribution = NormalTanhDistribution(event_size=action_size)
    # A small last layer starts the policy near its prior (mean 0, softplus std ~ 0.7).
    actor = MLP(tuple(policy_hidden_sizes), distribution.param_size, output_scale=0.01)
    critic = MLP(tuple(value_hidden_sizes), 1, dtype=critic_dtype)
    return ActorCritic(actor, critic, distribution, bool(num_discrete_actions), num_critics)
