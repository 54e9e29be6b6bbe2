"""Carried and collected data: the trajectory batch and the training state with its parts.

``TrainState`` nests three ``flax.struct`` parts beside four ``[]`` scalars:

  learner     LearnerState      the networks' parameters, their Adam states, the normaliser
  multiplier  MultiplierState   lambda and what its update carries, alpha, learn_lambda
  envs        EnvsState         the batched env state and each env's running episode sums
                                (the one part sharded over devices; ``parallel.SHARDED_FIELDS``)
  last_constraint_estimate, last_episode_reward, rng, iteration

Code that lists state fields (``guard.GUARDED_STATE_FIELDS``, the checkpoints' finite-field
check) names them by dotted path, ``"learner.actor_params"``; ``state_field`` reads one.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
from brax.training.acme.running_statistics import RunningStatisticsState
from flax import struct


class Transition(NamedTuple):
    """One rollout step for every env; stacked time-major as ``[T, B, ...]``.

    Attributes:
      obs: ``[B, obs_size]`` raw (unnormalised) observation s_t.
      raw_action: ``[B, action_size]`` pre-squash Gaussian sample (continuous) or ``[B]`` int32
        index (discrete); what ``log_prob`` is evaluated on.
      log_prob: ``[B]`` log pi(raw_action | s_t) under the behaviour policy.
      reward: ``[B]`` r_t as the env returned it (unscaled).
      cost: ``[B]`` penalty c_t from ``info["cost"]`` (``[B, K]`` for K costs).
      termination: ``[B]`` 1.0 where the episode ended for a reason other than the time limit.
      truncation: ``[B]`` 1.0 where the episode hit ``episode_length``.
      next_obs: ``[B, obs_size]`` successor observation, the pre-reset final one at episode ends.
    """

    obs: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array
    reward: jax.Array
    cost: jax.Array
    termination: jax.Array
    truncation: jax.Array
    next_obs: jax.Array


@struct.dataclass
class EpisodeStats:
    """Per-env running sums of the current episode, ``[B]`` each (the costs' ``[B, K]`` for K costs)."""

    reward: jax.Array
    cost: jax.Array
    discounted_cost: jax.Array
    discount_power: jax.Array
    length: jax.Array


@struct.dataclass
class LearnerState:
    """The actor-critic learner: what the SGD epochs update, and the observation normaliser they
    read (updated once per iteration, before them).

    Attributes:
      actor_params, critic_params: network parameters theta and v.
      actor_opt_state, critic_opt_state: their optax (Adam) states.
      normalizer: running observation statistics (brax ``running_statistics``).
      actor_step_scale: ``[]`` float32 factor on the actor's rate, 1 unless ``target_kl``
        adapts it (``sgd.adapted_step_scale``).
    """

    actor_params: Any
    critic_params: Any
    actor_opt_state: Any
    critic_opt_state: Any
    normalizer: RunningStatisticsState
    actor_step_scale: jax.Array


@struct.dataclass
class MultiplierState:
    """Lambda and everything its update (``lagrange.multiplier_step``) reads and writes.

    Attributes (``[]`` each, but ``opt_state``; with K costs ``[K]`` each, one per constraint,
    but ``learn_lambda`` and ``rule_index``, which the K share: ``lagrange.PerConstraint``):
      value: lambda, always in [0, lambda_max] ("paper") or [0, lambda_max x kappa]
        ("normalized"); the next iteration's penalized reward reads it.
      integral: the integral term: lambda itself for "paper" (Algorithm 1 has no other term),
        log mu_I for "normalized".
      smoothed: the "normalized" update's moving average of the violation v (NaN before the
        first estimate, and always for "paper").
      kappa: lambda's unit in the "normalized" update, reward spread / cost spread of the first
        rollout with a cost spread (NaN until then, and always for "paper").
      gap_scale: the "normalized" update's G, the (decayed) largest |J_C - alpha| so far (0
        before any).
      opt_state: the "paper" update's SGD state (its step count indexes eta1(k)).
      adam_state: the "ppo_lag" update's Adam moments (``optax.scale_by_adam`` of lambda).
      smoothed_cost: the "pid_lag" update's moving average of J_C, the D term's (0 before the
        first estimate, as Stooke et al.'s code starts it).
      cost_limit: alpha of this run (an array, so runs with different limits vmap).
      learn_lambda: bool; false for the reward-shaping baseline with lambda held fixed.
      rule_index: int32, which of a sweep's rules updates this member (``lagrange.MixedRule``;
        0 and unread in a trainer of one rule).

    Every rule's fresh state holds every field, so members of different rules stack and vmap.
    """

    value: jax.Array
    integral: jax.Array
    smoothed: jax.Array
    kappa: jax.Array
    gap_scale: jax.Array
    opt_state: Any
    adam_state: Any
    smoothed_cost: jax.Array
    cost_limit: jax.Array
    learn_lambda: jax.Array
    rule_index: jax.Array


@struct.dataclass
class EnvsState:
    """The ``num_envs`` training envs, ``[B, ...]`` leaves (sharded along ``B`` over devices).

    Attributes:
      env_state: batched ``brax.envs.State`` of the training env (``rollout.wrap_for_training``).
      episode_stats: running sums of each env's current episode.
    """

    env_state: Any
    episode_stats: EpisodeStats


@struct.dataclass
class TrainState:
    """Everything a run carries from one iteration to the next.

    Attributes:
      learner: parameters, optimizer states and normaliser (``LearnerState``).
      multiplier: lambda and its update's state (``MultiplierState``).
      envs: the training envs and their running episode sums (``EnvsState``).
      last_constraint_estimate: ``[]`` (``[K]``) latest J_C estimate (reused if none is available).
      last_episode_reward: ``[]`` mean reward of the latest completed episodes (NaN before any).
      rng: PRNG key for the next iteration.
      iteration: ``[]`` int32 count k of completed iterations.
    """

    learner: LearnerState
    multiplier: MultiplierState
    envs: EnvsState
    last_constraint_estimate: jax.Array
    last_episode_reward: jax.Array
    rng: jax.Array
    iteration: jax.Array


def state_field(state, path: str):
    """The part of ``state`` at the dotted ``path`` (``"multiplier.value"``, ``"envs"``)."""
    return functools.reduce(getattr, path.split("."), state)


def replace_state_field(state, path: str, value):
    """``state`` with the part at the dotted ``path`` replaced by ``value`` (a new state)."""
    name, _, rest = path.partition(".")
    return state.replace(**{name: replace_state_field(getattr(state, name), rest, value) if rest else value})
