"""Carried and collected data: the trajectory batch and the training state."""

from __future__ import annotations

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
      cost: ``[B]`` penalty c_t from ``info["cost"]``.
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


class Minibatch(NamedTuple):
    """Flattened transitions for the SGD steps, ``[N, ...]`` (``[M, N, ...]`` stacked as
    minibatches).

    Attributes:
      normalized_obs: ``[N, obs_size]`` observations through the iteration's normaliser.
      raw_action: ``[N, action_size]`` or ``[N]`` int32, as in ``Transition``.
      log_prob: ``[N]`` behaviour log-probabilities.
      advantage: ``[N]`` GAE advantages of the penalized reward.
      value_target: ``[N]`` the critic's regression targets.
    """

    normalized_obs: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array
    advantage: jax.Array
    value_target: jax.Array


@struct.dataclass
class SGDCarry:
    """What the SGD scan carries across minibatch steps.

    Attributes:
      actor_params, critic_params, actor_opt_state, critic_opt_state: as in ``TrainState``.
      key: PRNG key for the entropy samples.
      diagnostic_sums: ``{name: []}`` running sums of the per-step loss diagnostics.
    """

    actor_params: Any
    critic_params: Any
    actor_opt_state: Any
    critic_opt_state: Any
    key: jax.Array
    diagnostic_sums: Any


@struct.dataclass
class EpisodeStats:
    """Per-env running sums of the current episode, ``[B]`` each."""

    reward: jax.Array
    cost: jax.Array
    discounted_cost: jax.Array
    discount_power: jax.Array
    length: jax.Array


@struct.dataclass
class TrainState:
    """Everything a run carries from one iteration to the next.

    Attributes:
      actor_params, critic_params: network parameters theta and v.
      actor_opt_state, critic_opt_state, lambda_opt_state: the three optax states.
      lagrange_multiplier: ``[]`` lambda, always in [0, lambda_max].
      lagrange_integral: ``[]`` the integral term of lambda's update: I in lambda units ("paper";
        equal to lambda unless the PID terms are on) or log mu_I ("normalized").
      smoothed_constraint: ``[]`` moving average the PID terms read: of J_C ("paper") or of the
        normalized violation ("normalized"); NaN before any estimate.
      multiplier_scale: ``[]`` kappa, lambda's unit in the "normalized" update (NaN until set).
      constraint_gap_scale: ``[]`` the "normalized" update's largest |J_C - alpha| so far.
      normalizer: running observation statistics (brax ``running_statistics``).
      env_state: batched ``brax.envs.State`` of the ``num_envs`` envs.
      episode_stats: running sums of each env's current episode.
      cost_limit: ``[]`` alpha of this run (an array, so runs with different limits vmap).
      learn_lambda: ``[]`` bool; false for the reward-shaping baseline with lambda held fixed.
      last_constraint_estimate: ``[]`` latest J_C estimate (reused if none is available).
      last_episode_reward: ``[]`` mean reward of the latest completed episodes (NaN before any).
      rng: PRNG key for the next iteration.
      iteration: ``[]`` int32 count k of completed iterations.
    """

    actor_params: Any
    critic_params: Any
    actor_opt_state: Any
    critic_opt_state: Any
    lambda_opt_state: Any
    lagrange_multiplier: jax.Array
    lagrange_integral: jax.Array
    smoothed_constraint: jax.Array
    multiplier_scale: jax.Array
    constraint_gap_scale: jax.Array
    normalizer: RunningStatisticsState
    env_state: Any
    episode_stats: EpisodeStats
    cost_limit: jax.Array
    learn_lambda: jax.Array
    last_constraint_estimate: jax.Array
    last_episode_reward: jax.Array
    rng: jax.Array
    iteration: jax.Array
