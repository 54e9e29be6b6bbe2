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


def value_loss(values: jax.Array, value_targets: jax.Array) -> Tuple[jax.Array, Dict[str, jax.Array]]:
    """Value regression of K critics, sum_k 0.5 * mean((V_k(s) - R_k)^2) (Algorithm 1 line 7 for
    the penalized critic). The critics' parameters are separate, so each one's gradient is its
    own term's.

    Args:
      values: ``[N, K]`` the critics' values; value_targets: ``[N, K]`` (constants).

    Returns:
      ``(loss [], diagnostics)``: ``critic_loss`` of the first critic (the reward's, or the
      penalized reward's) and, with two or more, ``cost_critic_loss`` of the cost critics (summed).
    """
    per_critic = 0.5 * jnp.mean(jnp.square(values - value_targets), axis=0)  # [K]
    info = {"critic_loss": per_critic[0]}
    if per_critic.shape[0] > 1:  # the cost critics' losses summed (one cost critic: its own)
        info["cost_critic_loss"] = jnp.sum(per_critic[1:])
    return jnp.sum(per_critic), info


def critic_loss(
    critic_params,
    networks: ActorCritic,
    normalized_obs: jax.Array,
    value_targets: jax.Array,
) -> Tuple[jax.Array, Dict[str, jax.Array]]:
    """``value_loss`` of the critics at ``critic_params`` on fixed targets.

    Args:
      normalized_obs: ``[N, obs]``; value_targets: ``[N, K]``.

    Returns:
      ``value_loss``'s ``(loss [], diagnostics)``.
    """
    return value_loss(networks.values(critic_params, normalized_obs), value_targets)
