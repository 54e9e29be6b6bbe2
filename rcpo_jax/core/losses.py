"""Actor and critic losses on a minibatch of flattened transitions."""

from __future__ import annotations

from typing import Dict, Tuple

import jax
import jax.numpy as jnp

from rcpo_jax.core.networks import ActorCritic
from rcpo_jax.core.parallel import DataParallel


def actor_loss(
    actor_params,
    networks: ActorCritic,
    normalized_obs: jax.Array,
    raw_actions: jax.Array,
    behaviour_log_probs: jax.Array,
    advantages: jax.Array,
    key: jax.Array,
    clip_epsilon: float,
    entropy_cost: float,
    normalize_advantage: bool,
    parallel: DataParallel = DataParallel(),
) -> Tuple[jax.Array, Dict[str, jax.Array]]:
    """PPO clipped surrogate on the penalized-reward advantage, minus an entropy bonus.

    L = -mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A)) - entropy_cost * mean(H[pi]),
    rho = pi_theta(a|s) / pi_behaviour(a|s). This is the gradient of eq. 8 of Tessler, Mankowitz
    & Mannor (2019) with the PPO base learner of the paper's MuJoCo experiments.

    Args:
      normalized_obs: ``[N, obs]``; raw_actions: ``[N, act]`` or ``[N]`` int32;
      behaviour_log_probs, advantages: ``[N]``.
      parallel: under ``shard_map``, the rows are this device's share of the minibatch and the
        advantages are normalised with the whole minibatch's mean and std.

    Returns:
      ``(loss [], diagnostics)``: the loss is -surrogate - entropy_cost x entropy; the
      diagnostics are the entropy, the approximate KL and the clip fraction.
    """
    dist_params = networks.actor.apply(actor_params, normalized_obs)
    log_probs = networks.distribution.log_prob(dist_params, raw_actions)
    if normalize_advantage:
        advantages = parallel.standardize(advantages)
    log_ratio = log_probs - behaviour_log_probs
    ratio = jnp.exp(log_ratio)
    surrogate = jnp.minimum(ratio * advantages, jnp.clip(ratio, 1 - clip_epsilon, 1 + clip_epsilon) * advantages)
    entropy = networks.distribution.entropy(dist_params, key).mean()
    loss = -surrogate.mean() - entropy_cost * entropy
    diagnostics = {
        "entropy": entropy,
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_fraction": jnp.mean(jnp.abs(ratio - 1.0) > clip_epsilon),
    }
    return loss, diagnostics


def critic_loss(
    critic_params,
    networks: ActorCritic,
    normalized_obs: jax.Array,
    value_targets: jax.Array,
) -> Tuple[jax.Array, Dict[str, jax.Array]]:
    """Value regression 0.5 * mean((V(s) - R_hat)^2) onto GAE targets of r - lambda c
    (Algorithm 1 line 7).

    Args:
      normalized_obs: ``[N, obs]``; value_targets: ``[N]``.

    Returns:
      ``(loss [], {})``: the loss is the only diagnostic (logged as ``critic_loss``).
    """
    values = networks.value(critic_params, normalized_obs)
    loss = 0.5 * jnp.mean(jnp.square(values - value_targets))
    return loss, {}
