"""Evaluation of a trained policy on fresh episodes: reward, the constraint J_C vs alpha, and the
violation rate, all episodes vmapped and stepped on the device.

``evaluate_policy(cfg, policy, num_episodes, key)`` needs only a policy (e.g.
``rcpo_jax.make_policy(cfg, state)``); the command that evaluates a run folder's checkpoint is
``rcpo_jax.host.evaluate``.
"""

from __future__ import annotations

import inspect
from typing import Any, Callable, Dict, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.wrappers import training as brax_training

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.lagrange import episode_constraint_values
from rcpo_jax.core.rollout import COST_KEY, add_step, normalize
from rcpo_jax.core.train import make_networks, require_env
from rcpo_jax.core.types import EpisodeStats


def accepts_key(policy: Callable) -> bool:
    """Whether ``policy`` takes a PRNG key after the observation (``make_policy``'s do)."""
    try:
        params = list(inspect.signature(policy).parameters.values())
    except (TypeError, ValueError):
        return True
    if any(p.kind == p.VAR_POSITIONAL for p in params):
        return True
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 2


class EvalCarry(NamedTuple):
    """The evaluation loop's state; ``[B]`` per episode unless noted.

    Attributes:
      state: the batched env state.
      alive: 1.0 while the episode has not ended.
      episode: the episode sums so far, as training keeps them (``rollout.add_step``); its
        ``length`` counts agent steps.
      t: ``[]`` loop iteration.
      key: PRNG key for the policy's samples.
    """

    state: Any
    alive: jax.Array
    episode: EpisodeStats
    t: jax.Array
    key: jax.Array


MAX_EPISODES = 1_000_000
"""Most episodes one evaluation takes: they run at once, vmapped, so each is memory on the device."""
MAX_EPISODE_LENGTH = 2**31 - 1
"""Longest episode: the step counter is an int32 on the device."""


def make_episode_runner(
    cfg: RCPOConfig, policy_fn: Callable, num_episodes: int, env=None, episode_length: Optional[int] = None
) -> Callable:
    """Returns the jittable ``run(params, key) -> per-episode arrays``: ``make_evaluator`` for a
    policy whose parameters are an argument, so ``jax.vmap(run)`` evaluates several members of a
    sweep at once.

    The env is wrapped as in training (vmap, Brax's episode limit with ``action_repeat``) but
    without auto-reset: each of the ``num_episodes`` envs plays one episode from its own reset;
    after an env is done its later steps are masked out, and the loop stops once all are done or
    after ``episode_length`` agent steps.

    Args:
      cfg: the run's config (env, constraint, discount, episode_length, action_repeat).
      policy_fn: jittable ``policy_fn(params, obs [B, obs], key) -> action [B, ...]``.
      num_episodes: B, the number of parallel episodes.
      env: the unbatched constrained env (``rcpo_jax.envs.build_env(cfg, num_worlds=B)`` by name).
      episode_length: override of ``cfg.episode_length`` (agent steps = length / action_repeat).

    Returns:
      ``run(params, key)`` -> dict of ``[B]`` arrays: ``reward`` (undiscounted return),
      ``cost_sum``, ``discounted_cost``, ``length`` (env steps), ``constraint`` (J_C of the episode).
    """
    if not (isinstance(num_episodes, int) and 1 <= num_episodes <= MAX_EPISODES):
        raise ValueError(f"num_episodes: must be an integer in [1, {MAX_EPISODES}], got {num_episodes!r}")
    length = cfg.episode_length if episode_length is None else int(episode_length)
    if not 1 <= length <= MAX_EPISODE_LENGTH:
        raise ValueError(f"episode_length: must be an integer in [1, 2**31 - 1], got {episode_length!r}")
    constraint = cfg.constraint_kinds
    discount = cfg.discount
    base_env = require_env(env)
    batched = brax_training.EpisodeWrapper(brax_training.VmapWrapper(base_env), length, cfg.action_repeat)
    max_steps = -(-length // cfg.action_repeat)  # agent steps until the episode limit

    def run(params, key: jax.Array) -> Dict[str, jax.Array]:
        reset_key, loop_key = jax.random.split(key)
        state = batched.reset(jax.random.split(reset_key, num_episodes))
        zeros = jnp.zeros((num_episodes,), jnp.float32)
        ones = jnp.ones((num_episodes,), jnp.float32)
        costs = jnp.zeros_like(state.info[COST_KEY], jnp.float32)  # [B], or [B, K] for K costs
        carry = EvalCarry(
            state=state,
            alive=ones,
            episode=EpisodeStats(zeros, costs, costs, ones, zeros),
            t=jnp.zeros((), jnp.int32),
            key=loop_key,
        )

        def cond(c: EvalCarry):
            return (c.t < max_steps) & jnp.any(c.alive > 0)

        def body(c: EvalCarry) -> EvalCarry:
            key, action_key = jax.random.split(c.key)
            nxt = batched.step(c.state, policy_fn(params, c.state.obs, action_key))
            episode = add_step(c.episode, nxt.reward, nxt.info[COST_KEY], discount, alive=c.alive)
            return EvalCarry(state=nxt, alive=c.alive * (1.0 - nxt.done), episode=episode, t=c.t + 1, key=key)

        episode = jax.lax.while_loop(cond, body, carry).episode
        return {
            "reward": episode.reward,
            "cost_sum": episode.cost,
            "discounted_cost": episode.discounted_cost,
            "length": episode.length * cfg.action_repeat,
            "constraint": episode_constraint_values(episode.cost, episode.discounted_cost, episode.length, constraint),
        }

    return run


def make_evaluator(
    cfg: RCPOConfig, policy: Callable, num_episodes: int, env=None, episode_length: Optional[int] = None
) -> Callable:
    """Returns the jittable ``run(key) -> per-episode arrays`` behind ``evaluate_policy``: the
    episodes of ``make_episode_runner`` with a fixed ``policy``.

    Args:
      cfg, num_episodes, env, episode_length: as for ``make_episode_runner``.
      policy: jittable ``policy(obs [B, obs], key) -> action [B, ...]`` (or ``policy(obs)``).

    Returns:
      ``run(key)`` -> ``make_episode_runner``'s dict of ``[B]`` arrays.
    """
    with_key = accepts_key(policy)
    run = make_episode_runner(
        cfg,
        lambda _, obs, key: policy(obs, key) if with_key else policy(obs),
        num_episodes,
        env,
        episode_length,
    )
    return lambda key: run(None, key)


def make_learner_evaluator(cfg: RCPOConfig, num_episodes: int, env=None, deterministic: bool = True) -> Callable:
    """Returns the jittable ``evaluate(learner, key, deterministic=None) -> per-episode arrays``
    of the policy a ``LearnerState`` deploys (``actor_params`` through its normaliser): the
    evaluation of a training state, vmappable over a sweep's members (``jax.vmap(evaluate)``).

    Args:
      cfg, num_episodes, env: as for ``make_episode_runner``.
      deterministic: the policy's mode (tanh of the Gaussian mean, or the argmax), as Brax's
        ``deterministic_eval``; else samples. A call's own ``deterministic`` (a ``[]`` bool
        array) overrides it, so ``jax.vmap`` over ``jnp.array([True, False])`` runs both
        policies in one scan, from the same resets.

    Returns:
      ``evaluate(learner, key, deterministic=None)`` -> ``make_episode_runner``'s dict of
      ``[B]`` arrays.
    """
    networks = make_networks(cfg, require_env(env))

    def policy_fn(params, obs, key):
        learner, use_mode = params
        dist_params = networks.actor.apply(
            learner.actor_params, normalize(obs, learner.normalizer, cfg.normalize_observations)
        )
        mode = networks.distribution.mode(dist_params)
        if use_mode is True:  # a Python bool picks its policy when traced; an array, on each call
            return mode
        sample = networks.distribution.postprocess(networks.distribution.sample_no_postprocessing(dist_params, key))
        return sample if use_mode is False else jnp.where(use_mode, mode, sample)

    run = make_episode_runner(cfg, policy_fn, num_episodes, env)
    default_mode = bool(deterministic)

    def evaluate(learner, key: jax.Array, deterministic=None) -> Dict[str, jax.Array]:
        return run((learner, default_mode if deterministic is None else deterministic), key)

    return evaluate


def episode_metrics(episodes: Dict[str, jax.Array], cost_limit) -> Dict[str, jax.Array]:
    """The ``eval/`` metrics of ``[B]`` episodes (``make_episode_runner``'s dict), ``[]`` each,
    computed on the device (so they vmap over members): Brax's ``eval/episode_reward``, its
    standard deviation and ``eval/avg_episode_length``, OmniSafe's EpRet, EpCost (the episode's
    summed cost) and EpLen, the constraint J_C as the config defines it (``eval/J_C``) and the share
    of episodes over ``cost_limit`` (``[]``). K costs (``[B, K]`` costs, ``[K]`` alphas): the cost,
    J_C and violation metrics are ``[K]``, one per constraint."""
    reward, constraint, length = episodes["reward"], episodes["constraint"], episodes["length"]
    return {
        "eval/episode_reward": jnp.mean(reward),
        "eval/episode_reward_std": jnp.std(reward),
        "eval/episode_cost": jnp.mean(episodes["cost_sum"], axis=0),
        "eval/episode_length": jnp.mean(length),
        "eval/avg_episode_length": jnp.mean(length),
        "eval/std_episode_length": jnp.std(length),
        "eval/J_C": jnp.mean(constraint, axis=0),
        "eval/J_C_std": jnp.std(constraint, axis=0),
        "eval/violation_rate": jnp.mean((constraint > cost_limit).astype(jnp.float32), axis=0),
    }


def summarize(episodes: Dict[str, np.ndarray], cost_limit: float, constraint: str) -> Dict[str, Any]:
    """Scalars of per-episode arrays: means, standard deviations, the violation rate.

    Args:
      episodes: ``[B]`` arrays as ``make_evaluator``'s ``run`` returns them.
      cost_limit: alpha.
      constraint: "mean", "sum" or "discounted" (reported, already applied).

    Returns:
      ``reward_mean``, ``reward_std``, ``constraint_mean`` (J_C), ``constraint_std``,
      ``cost_limit``, ``constraint`` (the kind), ``feasible`` (J_C mean <= alpha),
      ``violation_rate`` (fraction of episodes with J_C > alpha), ``length_mean``,
      ``num_episodes`` and ``episodes`` (the per-episode lists).
    """
    values = {k: np.asarray(v, np.float64) for k, v in episodes.items()}
    constraint_values = values["constraint"]
    if constraint_values.ndim > 1:  # K constraints: their [K] figures as lists, feasible if all are
        alpha = np.asarray(cost_limit, np.float64)
        means = constraint_values.mean(axis=0)
        per_constraint = {
            "constraint_mean": means.tolist(),
            "constraint_std": constraint_values.std(axis=0).tolist(),
            "cost_limit": alpha.tolist(),
            "feasible": bool(np.all(means <= alpha)),
            "feasible_per_constraint": (means <= alpha).tolist(),
            "violation_rate": np.mean(constraint_values > alpha, axis=0).tolist(),
        }
    else:
        per_constraint = {
            "constraint_mean": float(constraint_values.mean()),
            "constraint_std": float(constraint_values.std()),
            "cost_limit": float(cost_limit),
            "feasible": bool(constraint_values.mean() <= cost_limit),
            "violation_rate": float(np.mean(constraint_values > cost_limit)),
        }
    return {
        "num_episodes": int(values["reward"].size),
        "reward_mean": float(values["reward"].mean()),
        "reward_std": float(values["reward"].std()),
        "constraint": constraint,
        **per_constraint,
        "length_mean": float(values["length"].mean()),
        "episodes": {k: v.tolist() for k, v in values.items()},
    }


def evaluate_policy(
    cfg: RCPOConfig,
    policy: Callable,
    num_episodes: int,
    key,
    env=None,
    cost_limit: Optional[float] = None,
    episode_length: Optional[int] = None,
) -> Dict[str, Any]:
    """Runs ``policy`` on ``num_episodes`` fresh episodes (vmapped, jitted) and summarizes them.

    Each episode runs for ``episode_length`` (default the config's) or until done. J_C of an
    episode follows the config's constraint: "mean" = average penalty per step, "sum" = total,
    "discounted" = sum of discount^t c_t.

    Args:
      cfg: the run's config.
      policy: jittable ``policy(obs [B, obs], key) -> action`` (deterministic: ignores the key),
        e.g. ``rcpo_jax.make_policy(cfg, state)``, or ``policy(obs)``.
      num_episodes: number of episodes B.
      key: PRNG key for the resets (and a stochastic policy's samples).
      env: the unbatched env (``rcpo_jax.envs.build_env(cfg, num_worlds=num_episodes)`` by name).
      cost_limit: alpha to judge violations against (default the config's).

    Returns:
      ``summarize``'s dict.
    """
    run = jax.jit(make_evaluator(cfg, policy, num_episodes, env, episode_length))
    episodes = jax.device_get(run(key))
    alpha = cfg.resolved_cost_limit if cost_limit is None else cost_limit
    return summarize(episodes, alpha, cfg.resolved_constraint)
