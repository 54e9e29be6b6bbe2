"""Turning a training state into a jittable policy."""

from __future__ import annotations

from typing import Callable, Optional

import jax

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.rollout import normalize
from rcpo_jax.core.train import build_env, make_networks
from rcpo_jax.core.types import TrainState


def make_policy(cfg: RCPOConfig, state, env=None, deterministic: bool = True) -> Callable:
    """Returns ``policy(obs, key=None) -> action`` with the observation normaliser applied.

    Args:
      cfg: the run's config (network sizes, normalisation).
      state: a ``TrainState``, or its ``learner`` (a ``LearnerState``); the policy is its
        ``deployed_actor_params`` (the tail average where ``policy_average_fraction`` > 0).
      env: the unbatched env, if not buildable from ``cfg`` (custom envs).
      deterministic: the distribution's mode (tanh of the Gaussian mean, or the argmax) if true,
        else a sample, which needs ``key``.

    Returns:
      A jittable function ``[..., obs] -> [..., action_size]`` (or ``[...]`` int32 if discrete).
    """
    networks = make_networks(cfg, build_env(cfg, env))
    learner = state.learner if isinstance(state, TrainState) else state
    actor_params, normalizer = learner.deployed_actor_params, learner.normalizer

    def policy(obs: jax.Array, key: Optional[jax.Array] = None) -> jax.Array:
        dist_params = networks.actor.apply(actor_params, normalize(obs, normalizer, cfg.normalize_observations))
        if deterministic:
            return networks.distribution.mode(dist_params)
        raw = networks.distribution.sample_no_postprocessing(dist_params, key)
        return networks.distribution.postprocess(raw)

    return policy
