"""Turning a training state into a jittable policy, as rcpo-jax's ``policy(obs, key)`` or as
Brax's ``make_inference_fn(params)(obs, key) -> (action, extras)``."""

from __future__ import annotations

from typing import Callable, Optional

import jax

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.rollout import normalize
from rcpo_jax.core.train import make_networks, require_env
from rcpo_jax.core.types import TrainState


def inference_params(state) -> tuple:
    """``(normalizer, actor parameters, critic parameters)`` of a ``TrainState`` or its
    ``LearnerState``: the layout of Brax PPO's ``params`` (normaliser, policy, value)."""
    learner = state.learner if isinstance(state, TrainState) else state
    return learner.normalizer, learner.actor_params, learner.critic_params


def make_inference_fn(cfg: RCPOConfig, env=None) -> Callable:
    """Brax PPO's ``make_inference_fn`` for ``cfg``'s networks.

    Args:
      cfg: the run's config (network sizes, normalisation).
      env: the unbatched env (``rcpo_jax.envs.build_env(cfg)`` builds it by name).

    Returns:
      ``make_inference(params, deterministic=False)`` -> jittable
      ``inference(obs [..., obs], key) -> (action [..., action_size], extras)``, ``params`` as
      ``inference_params`` gives them. ``deterministic``: the distribution's mode (tanh of the
      Gaussian mean, or the argmax; ``key`` unused, ``extras`` empty), else a sample with
      ``extras`` ``{"log_prob": [...], "raw_action": [..., action_size]}`` as Brax's.
    """
    networks = make_networks(cfg, require_env(env))

    def make_inference(params, deterministic: bool = False) -> Callable:
        normalizer, actor_params = params[0], params[1]

        def inference(obs: jax.Array, key: Optional[jax.Array]):
            dist_params = networks.actor.apply(actor_params, normalize(obs, normalizer, cfg.normalize_observations))
            if deterministic:
                return networks.distribution.mode(dist_params), {}
            raw = networks.distribution.sample_no_postprocessing(dist_params, key)
            extras = {"log_prob": networks.distribution.log_prob(dist_params, raw), "raw_action": raw}
            return networks.distribution.postprocess(raw), extras

        return inference

    return make_inference


def make_policy(cfg: RCPOConfig, state, env=None, deterministic: bool = True) -> Callable:
    """Returns ``policy(obs, key=None) -> action`` with the observation normaliser applied.

    Args:
      cfg: the run's config (network sizes, normalisation).
      state: a ``TrainState``, or its ``learner`` (a ``LearnerState``); the policy is its
        ``actor_params``.
      env: the unbatched env (``rcpo_jax.envs.build_env(cfg)`` builds it by name).
      deterministic: the distribution's mode (tanh of the Gaussian mean, or the argmax) if true,
        else a sample, which needs ``key``.

    Returns:
      A jittable function ``[..., obs] -> [..., action_size]`` (or ``[...]`` int32 if discrete).
    """
    inference = make_inference_fn(cfg, env)(inference_params(state), deterministic)

    def policy(obs: jax.Array, key: Optional[jax.Array] = None) -> jax.Array:
        return inference(obs, key)[0]

    return policy
