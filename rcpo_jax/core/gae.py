"""Generalized advantage estimation with time-limit truncation kept apart from termination."""

from __future__ import annotations

from typing import Callable, Tuple

import jax
import jax.numpy as jnp

from rcpo_jax.core.types import Transition


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminations: jax.Array,
    truncations: jax.Array,
    discount: float,
    gae_lambda: float,
) -> Tuple[jax.Array, jax.Array]:
    """GAE(gamma, lambda) over a time-major batch of segments.

    ``next_values[t]`` is V of the true successor of step t: the next observation, or the final
    observation of the episode when it ended at t (before any auto-reset). A terminated step
    (``terminations[t] = 1``) does not bootstrap; a truncated step (time limit) bootstraps from
    ``next_values[t]`` like any other, and in both cases the advantage recursion is cut at the
    episode boundary. The segment's last step bootstraps from ``next_values[-1]``.

    delta_t = r_t + gamma * (1 - term_t) * V(s'_t) - V(s_t)
    A_t = delta_t + gamma * lambda * (1 - term_t) * (1 - trunc_t) * A_{t+1}

    Args:
      rewards, values, next_values, terminations, truncations: ``[T, B]`` float arrays.
      discount: gamma in [0, 1).
      gae_lambda: lambda in [0, 1]; 1 gives the Monte-Carlo advantage (bootstrapped at the end).

    Returns:
      ``(advantages, value_targets)``, each ``[T, B]``; ``value_targets = advantages + values``.
    """
    deltas = rewards + discount * (1.0 - terminations) * next_values - values
    continues = (1.0 - terminations) * (1.0 - truncations)

    def backward(next_advantage, step):
        delta, cont = step
        advantage = delta + discount * gae_lambda * cont * next_advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(deltas[0]), (deltas, continues), reverse=True)
    return advantages, advantages + values


def steps_per_episode(episode_length: int, action_repeat: int = 1) -> int:
    """Agent steps of an episode that runs to its time limit: ``ceil(episode_length /
    action_repeat)`` (Brax's ``EpisodeWrapper`` adds ``action_repeat`` to the step counter per
    agent step and truncates once it reaches ``episode_length``)."""
    return max(-(-episode_length // action_repeat), 1)


def max_truncations_per_env(num_steps: int, episode_length: int, action_repeat: int = 1) -> int:
    """The most time-limit truncations one env can have in ``num_steps`` consecutive env steps.

    Brax's ``EpisodeWrapper`` truncates when an episode's step counter (``action_repeat`` per env
    step, reset to 0 after every episode end) reaches ``episode_length``, so two truncations of
    one env are at least ``steps_per_episode`` env steps apart, whatever step the first episode
    started at (``stagger_episodes``).
    """
    return -(-num_steps // steps_per_episode(episode_length, action_repeat))


def successor_values(
    value_of,
    obs: jax.Array,
    next_obs: jax.Array,
    truncations: jax.Array,
    max_truncations: int,
) -> Tuple[jax.Array, jax.Array]:
    """``(V(s_t), V(s'_t))`` for ``compute_gae`` with one value pass over ``obs`` instead of two.

    Along consecutive env steps the successor ``next_obs[t]`` of a step that did not end its
    episode is ``obs[t + 1]``, so ``V(s'_t) = V(obs[t + 1])`` there, and the last step's is
    ``V(next_obs[-1])``. Only truncated steps need ``V`` of their own ``next_obs`` (the final
    observation before the auto-reset): at most ``max_truncations`` per env
    (``max_truncations_per_env``), gathered and evaluated apart. At a terminated step the result
    is ``V`` of the reset observation, which ``compute_gae`` multiplies by 0.

    Args:
      value_of: ``[N, obs] -> [N]`` values, or ``[N, K]`` of K critics (any leading shape).
      obs, next_obs: ``[S, B, obs]``: ``S`` consecutive steps of ``B`` envs, time-major.
      truncations: ``[S, B]``, 1 where the step hit the time limit.
      max_truncations: static bound on truncations per env in the ``S`` steps; too small a
        bound gives wrong values at the truncations past it.

    Returns:
      ``values``, ``next_values``: ``[S, B]`` (``[S, B, K]``); ``next_values`` equals
      ``value_of(next_obs)`` at every step that was not a termination.
    """
    num_steps = obs.shape[0]
    values = value_of(obs)
    last = value_of(next_obs[-1:])
    next_values = jnp.concatenate([values[1:], last], axis=0)
    num_truncations = min(max_truncations, num_steps - 1)  # the last step's is exact already
    if num_truncations <= 0:
        return values, next_values

    def per_env(truncated, env_next_obs, env_next_values):
        # the first ``num_truncations`` truncated steps of this env (padding: step 0, kept only
        # if it was truncated itself)
        (steps,) = jnp.nonzero(truncated[:-1] > 0, size=num_truncations, fill_value=0)
        fresh = value_of(env_next_obs[steps])  # [n] or [n, K]
        keep = (truncated[steps] > 0).reshape((-1,) + (1,) * (fresh.ndim - 1))
        fixed = jnp.where(keep, fresh, env_next_values[steps])
        return env_next_values.at[steps].set(fixed)

    next_values = jax.vmap(per_env, in_axes=(1, 1, 1), out_axes=1)(truncations, next_obs, next_values)
    return values, next_values


def critic_gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminations: jax.Array,
    truncations: jax.Array,
    terminal_values: jax.Array,
    bootstrap_terminations: Tuple[bool, ...],
    discount: float,
    gae_lambda: float,
) -> Tuple[jax.Array, jax.Array]:
    """``compute_gae`` for each of K critics, each with its own signal.

    A critic whose ``bootstrap_terminations`` entry is true treats a termination as the end of
    the data, not of its signal: it bootstraps there from its ``terminal_values`` entry instead
    of 0, and the advantage recursion is cut as at a truncation. The cost critic of a "mean"
    constraint does so with the cost of continuing at the policy's average rate, so that ending
    an episode early does not lower the cost the actor sees (an average over a shorter episode
    is no smaller).

    Args:
      rewards, values, next_values: ``[T, B, K]``, time-major; ``next_values`` as for
        ``compute_gae``.
      terminations, truncations: ``[T, B]``, shared by the critics.
      terminal_values: ``[K]`` value after a termination, for the critics that bootstrap there.
      bootstrap_terminations: static, K bools.
      discount, gae_lambda: GAE's gamma and lambda.

    Returns:
      ``(advantages, value_targets)``, ``[T, B, K]`` each.
    """
    boot = jnp.asarray(bootstrap_terminations, jnp.float32)  # [K]
    term = terminations[..., None]  # [T, B, 1]
    next_values = jnp.where(term * boot > 0, terminal_values, next_values)
    per_critic = jax.vmap(compute_gae, in_axes=(-1, -1, -1, -1, -1, None, None), out_axes=-1)
    return per_critic(
        rewards,
        values,
        next_values,
        term * (1.0 - boot) + jnp.zeros_like(rewards),
        jnp.maximum(truncations[..., None], term * boot) + jnp.zeros_like(rewards),
        discount,
        gae_lambda,
    )


def advantages_and_targets(
    value_of: Callable,
    data: Transition,
    rewards: jax.Array,
    terminal_values: jax.Array,
    bootstrap_terminations: Tuple[bool, ...],
    max_truncations: int,
    discount: float,
    gae_lambda: float,
) -> Tuple[jax.Array, jax.Array]:
    """GAE of each of K critics for each unroll of an iteration's ``U`` consecutive unrolls of
    the same envs, with the critics' values before the SGD epochs (``advantage_refresh``
    "iteration").

    One value pass over all ``U T`` steps' observations (``successor_values``), plus the final
    observations of the (few) truncated steps, then ``critic_gae`` per unroll.

    Args:
      value_of: ``[N, obs_size]`` raw observations -> ``[N, K]`` values (any leading shape).
      data: the ``Transition`` ``[U, T, B, ...]``.
      rewards: ``[U, T, B, K]`` each critic's signal (scaled).
      terminal_values, bootstrap_terminations: as for ``critic_gae``.
      max_truncations: static bound on one env's truncations in the ``U T`` steps
        (``max_truncations_per_env``).
      discount, gae_lambda: GAE's gamma and lambda.

    Returns:
      ``(advantages, value_targets)``, ``[U, T, B, K]`` each.
    """
    num_steps = data.reward.shape[0] * data.reward.shape[1]
    as_steps = lambda x: x.reshape((num_steps,) + x.shape[2:])  # noqa: E731
    values, next_values = successor_values(
        value_of, as_steps(data.obs), as_steps(data.next_obs), as_steps(data.truncation), max_truncations
    )
    as_unrolls = lambda x: x.reshape(rewards.shape)  # noqa: E731
    gae = jax.vmap(critic_gae, in_axes=(0, 0, 0, 0, 0, None, None, None, None))
    return gae(
        rewards,
        as_unrolls(values),
        as_unrolls(next_values),
        data.termination,
        data.truncation,
        terminal_values,
        bootstrap_terminations,
        discount,
        gae_lambda,
    )
