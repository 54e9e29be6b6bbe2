"""Environment wrapping, the envs' initial state and on-device data collection with ``lax.scan``:
``init_envs`` resets the batched training env, ``make_unroll`` steps it ``T`` times,
``make_collect`` runs the ``U`` unrolls of one iteration."""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional, Tuple, Union

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers import training as brax_training
from brax.training.acme import running_statistics

from rcpo_jax.core.gae import steps_per_episode
from rcpo_jax.core.lagrange import episode_constraint_values
from rcpo_jax.core.networks import ActorCritic
from rcpo_jax.core.parallel import DataParallel, sample_shard_rows
from rcpo_jax.core.types import EnvsState, EpisodeStats, TrainState, Transition

COST_KEY = "cost"
FINAL_OBS_KEY = "final_obs"
NONFINITE_KEY = "nonfinite"  # > 0 where ResetNonfiniteEnvs reset the env in this step: NONFINITE_* bits
NONFINITE_PHYSICS, NONFINITE_REWARD, NONFINITE_COST = 1.0, 2.0, 4.0
"""What ``info["nonfinite"]`` adds up: physics or observation non-finite; else the reward; the cost."""


class RecordFinalObs(Wrapper):
    """Keeps the successor observation in ``info["final_obs"]`` before the auto-reset replaces
    ``obs``, so a time-limit truncation can bootstrap from the true final state."""

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info[FINAL_OBS_KEY] = state.obs
        return state

    def step(self, state: State, action: jax.Array) -> State:
        next_state = self.env.step(state, action)
        next_state.info[FINAL_OBS_KEY] = next_state.obs
        return next_state


class ResetNonfiniteEnvs(Wrapper):
    """Ends the episode of each env whose physics, observation, reward or cost went non-finite,
    so the auto-reset outside this wrapper replaces it by its reset state and one diverged
    simulation cannot poison the batch.

    Goes between ``RecordFinalObs`` and Brax's ``AutoResetWrapper``, so the auto-reset's own
    ``where`` over the physics state does the replacement (a second pass after it, a ``where`` and
    a finiteness test per ``mjx.Data`` leaf, would add many fused kernels to every env step:
    ``bench/fusions.py`` counts them). The step is recorded as a termination with reward and
    cost 0, a finite successor observation (the reset one) and ``info["nonfinite"] > 0``, so
    neither GAE nor the episode sums see a NaN. ``info["nonfinite"]`` says what was non-finite:
    ``NONFINITE_PHYSICS``, or (physics and observation finite) the sum of ``NONFINITE_REWARD``
    and ``NONFINITE_COST`` for the reward and the cost, so the host can tell an env whose
    reward or cost function returns NaN or inf (an error of the run) from a diverged simulation.

    Physics arrays tested: for an MJX state (it has ``qpos`` and ``qvel``) the integrated state
    ``qpos``, ``qvel``, ``act``; every other ``mjx.Data`` field is recomputed from them in the next
    step, so a divergence shows there (and in the observation) in the step it happens. For any
    other ``pipeline_state`` (pure-JAX envs) every float leaf.

    Works on batched envs (after ``VmapWrapper``): ``[B, ...]`` states, ``info["nonfinite"]`` ``[B]``.
    """

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info[NONFINITE_KEY] = jnp.zeros_like(state.done)
        return state

    def step(self, state: State, action: jax.Array) -> State:
        next_state = self.env.step(state, action)
        num_envs = next_state.done.shape[0]
        if COST_KEY not in next_state.info:
            raise ValueError(
                f"env {type(_unwrapped(self.env)).__name__}: its step() must write the step's cost "
                f"to info[{COST_KEY!r}] (info has {sorted(next_state.info)})"
            )
        physics_ok = _finite_per_env(
            (_integrated_physics(next_state.pipeline_state), next_state.obs, next_state.info[FINAL_OBS_KEY]), num_envs
        )
        reward_ok = _finite_per_env(next_state.reward, num_envs)
        cost_ok = _finite_per_env(next_state.info[COST_KEY], num_envs)
        ok = physics_ok & reward_ok & cost_ok
        code = jnp.where(
            physics_ok,
            NONFINITE_REWARD * (~reward_ok) + NONFINITE_COST * (~cost_ok),
            NONFINITE_PHYSICS,
        )
        mask = ok.reshape((num_envs,) + (1,) * (next_state.obs.ndim - 1))
        info = dict(next_state.info)
        info[COST_KEY] = jnp.where(per_env(ok, info[COST_KEY]), info[COST_KEY], 0.0)
        info[FINAL_OBS_KEY] = jnp.where(mask, info[FINAL_OBS_KEY], info["first_obs"])
        info["truncation"] = jnp.where(ok, info["truncation"], 0.0)
        info[NONFINITE_KEY] = code.astype(next_state.done.dtype)
        return next_state.replace(
            reward=jnp.where(ok, next_state.reward, 0.0),
            done=jnp.where(ok, next_state.done, 1.0),
            info=info,
        )


def _unwrapped(env):
    """The innermost env under Brax's wrappers."""
    while hasattr(env, "env"):
        env = env.env
    return env


def nonfinite_parts(code: jax.Array) -> Tuple[jax.Array, jax.Array, jax.Array]:
    """``(reset, reward, cost)`` 0/1 floats of ``info["nonfinite"]`` (any shape): the env was
    reset as non-finite, for a non-finite reward, for a non-finite cost (physics finite)."""
    reset = (code > 0).astype(jnp.float32)
    reward = (jnp.floor(code / NONFINITE_REWARD) % 2 == 1).astype(jnp.float32)
    cost = (code >= NONFINITE_COST).astype(jnp.float32)
    return reset, reward, cost


def _integrated_physics(pipeline_state):
    """The arrays a diverged simulation shows up in first: ``(qpos, qvel, act)`` of an MJX state,
    else the whole ``pipeline_state``."""
    if hasattr(pipeline_state, "qpos") and hasattr(pipeline_state, "qvel"):
        return (pipeline_state.qpos, pipeline_state.qvel, getattr(pipeline_state, "act", None))
    return pipeline_state


def wrap_for_training(env: Env, episode_length: int, action_repeat: int) -> Env:
    """Brax's training wrappers (vmap, episode limit, auto-reset) plus ``RecordFinalObs`` and
    ``ResetNonfiniteEnvs``.

    The result takes ``[B]`` keys in ``reset`` and ``[B, ...]`` actions in ``step``.
    """
    env = brax_training.VmapWrapper(env)
    env = brax_training.EpisodeWrapper(env, episode_length, action_repeat)
    env = RecordFinalObs(env)
    env = ResetNonfiniteEnvs(env)
    return brax_training.AutoResetWrapper(env)


STEPS_KEY = "steps"  # Brax's EpisodeWrapper: the episode's env steps so far (action_repeat per agent step)


def stagger_episodes(env_state: State, key: jax.Array, episode_length: int, action_repeat: int) -> State:
    """Starts each env's episode at a random point of its time limit (``stagger_episodes``).

    Draws every env's step counter uniformly from ``{0, action_repeat, ...}`` below
    ``episode_length``, so time-limit truncations, which would otherwise all come in the same
    step, are spread over the episode length and each iteration's rollout sees every phase of an
    episode. Only the counter changes; the physics is the reset state's.

    Args:
      env_state: batched reset state of ``wrap_for_training``'s env, ``info["steps"]`` ``[B]``.
      key: PRNG key.

    Returns:
      ``env_state`` with ``info["steps"]`` ``[B]`` (its dtype) replaced by the drawn counters.
    """
    steps = env_state.info[STEPS_KEY]
    agent_steps = jax.random.randint(key, steps.shape, 0, steps_per_episode(episode_length, action_repeat))
    return env_state.replace(info={**env_state.info, STEPS_KEY: (agent_steps * action_repeat).astype(steps.dtype)})


def per_env(values: jax.Array, like: jax.Array) -> jax.Array:
    """``[B]`` per-env ``values`` shaped to broadcast against ``like`` (``[B]``, or ``[B, K]`` for
    K costs: the env's value for each of its costs)."""
    return values.reshape(values.shape + (1,) * (like.ndim - values.ndim))


def zero_episode_stats(num_envs: int, cost_shape: Tuple[int, ...] = ()) -> EpisodeStats:
    """Fresh per-env sums, ``[B]`` each (the costs' ``[B, *cost_shape]``: ``[B, K]`` for K
    costs); every field its own buffer so the state can be donated."""
    zeros = lambda shape=(): jnp.zeros((num_envs,) + shape, jnp.float32)  # noqa: E731
    return EpisodeStats(zeros(), zeros(cost_shape), zeros(cost_shape), jnp.ones((num_envs,), jnp.float32), zeros())


class CompletedEpisodes(NamedTuple):
    """Per-env sums ``[B]`` over the episodes that ended during a rollout, the count of env
    steps reset as non-finite (physics, observation, reward or cost), and of those the steps
    whose reward, and whose cost, was the non-finite part; ``train_step`` sums them over the envs."""

    count: jax.Array
    reward: jax.Array
    constraint: jax.Array
    nonfinite_resets: jax.Array
    nonfinite_rewards: jax.Array
    nonfinite_costs: jax.Array


def _finite_per_env(tree, num_envs: int) -> jax.Array:
    """``[B]`` bool: every float leaf of the batched ``tree`` is finite for that env."""
    ok = jnp.ones((num_envs,), bool)
    for leaf in jax.tree.leaves(tree):
        leaf = jnp.asarray(leaf)
        if jnp.issubdtype(leaf.dtype, jnp.floating) and leaf.ndim >= 1 and leaf.shape[0] == num_envs:
            ok &= jnp.all(jnp.isfinite(leaf.reshape(num_envs, -1)), axis=1)
    return ok


class RolloutCarry(NamedTuple):
    """What the unroll scan carries: the envs, the completed episodes' per-env sums ``[B]``
    and the PRNG key of the policy's samples."""

    envs: EnvsState
    completed: CompletedEpisodes
    key: jax.Array


def strongly_typed(tree, dtypes=None):
    """Leaves cast to ``dtypes`` (default: their own) without JAX's weak types.

    Brax envs mix Python floats into their states, so ``reset`` and ``step`` return leaves that
    differ in dtype or weak type; a carried state with one fixed signature keeps ``train_step``
    to a single compilation.
    """
    dtypes = dtypes if dtypes is not None else jax.tree.map(lambda x: jnp.asarray(x).dtype, tree)
    return jax.tree.map(lambda x, d: jnp.asarray(x, d) + jnp.zeros((), d), tree, dtypes)


def zero_actions(env: Env, num_envs: int) -> jax.Array:
    """``[B]`` int32 (an env with ``num_discrete_actions``) or ``[B, action_size]`` float32 zeros:
    an action batch of the right type, for tracing ``env.step``."""
    if getattr(env, "num_discrete_actions", None):
        return jnp.zeros((num_envs,), jnp.int32)
    return jnp.zeros((num_envs, env.action_size), jnp.float32)


def init_envs(
    env: Env, key: jax.Array, num_envs: int, episode_length: int, action_repeat: int, stagger: bool
) -> EnvsState:
    """The ``num_envs`` envs of ``wrap_for_training``'s ``env`` reset from ``key``, each env's
    step counter drawn if ``stagger`` (``stagger_episodes``), with the dtypes ``env.step``
    returns (``strongly_typed``), and zero episode sums; ``[B, ...]`` leaves."""
    env_state = env.reset(jax.random.split(key, num_envs))
    if stagger:
        # fold_in, not another split: the run's other streams stay those of an unstaggered run
        env_state = stagger_episodes(env_state, jax.random.fold_in(key, 1), episode_length, action_repeat)
    step_dtypes = jax.tree.map(lambda t: t.dtype, jax.eval_shape(env.step, env_state, zero_actions(env, num_envs)))
    cost_shape = env_state.info[COST_KEY].shape[1:]  # () for one cost, (K,) for K
    return EnvsState(
        env_state=strongly_typed(env_state, step_dtypes), episode_stats=zero_episode_stats(num_envs, cost_shape)
    )


def make_policy_sampler(
    networks: ActorCritic, normalize_observations: bool, parallel: DataParallel = DataParallel()
) -> Callable:
    """Returns ``sample(actor_params, normalizer, obs [B, obs], key) -> (env_action, raw, log_prob)``.

    Under ``shard_map`` (``parallel.sharded``) ``obs`` is this device's rows of the global batch
    and each row gets the sample the unsharded run would draw for it (``sample_shard_rows``).
    """

    def sample(actor_params, normalizer, obs, key):
        normalized = normalize(obs, normalizer, normalize_observations)
        dist_params = networks.actor.apply(actor_params, normalized)
        raw_action = sample_shard_rows(networks.distribution, dist_params, key, parallel)
        log_prob = networks.distribution.log_prob(dist_params, raw_action)
        return networks.distribution.postprocess(raw_action), raw_action, log_prob

    return sample


def normalize(obs: jax.Array, normalizer, enabled: bool) -> jax.Array:
    """``[..., obs]`` observations normalised by the running statistics (identity if disabled)."""
    if not enabled:
        return obs
    return running_statistics.normalize(obs, normalizer)


def add_step(
    stats: EpisodeStats, reward: jax.Array, cost: jax.Array, discount: float, alive: Optional[jax.Array] = None
) -> EpisodeStats:
    """The running episode sums after one more agent step: reward, cost, the discounted cost
    (one discount per agent step) and the length.

    Args:
      stats: the sums so far, ``[B]`` each.
      reward, cost: ``[B]`` the step's reward and penalty c_t.
      discount: gamma.
      alive: ``[B]`` 1.0 for an episode still running, 0.0 for one that ended (its sums stay as
        they are: evaluation); ``None``: every env is running (training, which resets them).

    K costs: ``cost`` and the cost sums are ``[B, K]``.
    """
    power = per_env(stats.discount_power, cost)
    if alive is None:
        return EpisodeStats(
            reward=stats.reward + reward,
            cost=stats.cost + cost,
            discounted_cost=stats.discounted_cost + power * cost,
            discount_power=stats.discount_power * discount,
            length=stats.length + 1.0,
        )
    return EpisodeStats(
        reward=stats.reward + alive * reward,
        cost=stats.cost + per_env(alive, cost) * cost,
        discounted_cost=stats.discounted_cost + per_env(alive, cost) * power * cost,
        discount_power=jnp.where(alive > 0, stats.discount_power * discount, stats.discount_power),
        length=stats.length + alive,
    )


def make_unroll(
    env: Env,
    networks: ActorCritic,
    unroll_length: int,
    discount: float,
    constraint: Union[str, Tuple[str, ...]],
    normalize_observations: bool,
    parallel: DataParallel = DataParallel(),
    full_episode_steps: int = 1,
) -> Callable:
    """Returns ``unroll(actor_params, normalizer, carry) -> (carry, Transition [T, B, ...])``.

    Runs ``unroll_length`` steps of the batched training env with the stochastic policy and keeps
    each env's running episode sums, adding finished episodes to ``carry.completed`` (``[B]``
    per-env sums; ``B`` is the per-device env count when sharded). An episode counts there if it
    terminated, or was truncated after ``full_episode_steps`` agent steps (``steps_per_episode``):
    one truncated sooner started part-way through its time limit (``stagger_episodes``) and is
    not a sample of J_C; nor is one ended by a non-finite reset. ``constraint``: the kind, or
    K kinds of an env that writes ``[K]`` costs (the cost sums, ``carry.completed.constraint``
    and the transitions' costs are then ``[B, K]``).
    """
    sample = make_policy_sampler(networks, normalize_observations, parallel)

    def step(actor_params, normalizer, carry: RolloutCarry, _):
        key, action_key = jax.random.split(carry.key)
        state = carry.envs.env_state
        # Named scopes label the kernels in a profile (bench/profile_step.py); no runtime cost.
        with jax.named_scope("policy"):
            action, raw_action, log_prob = sample(actor_params, normalizer, state.obs, action_key)
        with jax.named_scope("env_step"):
            next_state = env.step(state, action)
        reset_bad, reward_bad, cost_bad = nonfinite_parts(next_state.info[NONFINITE_KEY])
        cost = next_state.info[COST_KEY]
        truncation = next_state.info["truncation"]
        done = next_state.done
        stats = add_step(carry.envs.episode_stats, next_state.reward, cost, discount)
        finished = episode_constraint_values(stats.cost, stats.discounted_cost, stats.length, constraint)
        # an episode cut short by a non-finite reset, or by a time limit it started part-way
        # through (stagger_episodes), is not a sample of J_C
        cut_short = truncation * (stats.length < full_episode_steps)
        ended = done * (1.0 - reset_bad) * (1.0 - cut_short)
        # per-env sums, reduced once after the rollout: elementwise adds fuse with the episode
        # sums above, four reductions per env step would not (fewer kernels per step)
        completed = CompletedEpisodes(
            count=carry.completed.count + ended,
            reward=carry.completed.reward + ended * stats.reward,
            constraint=carry.completed.constraint + per_env(ended, finished) * finished,
            nonfinite_resets=carry.completed.nonfinite_resets + reset_bad,
            nonfinite_rewards=carry.completed.nonfinite_rewards + reward_bad,
            nonfinite_costs=carry.completed.nonfinite_costs + cost_bad,
        )
        keep = 1.0 - done
        stats = EpisodeStats(
            reward=stats.reward * keep,
            cost=stats.cost * per_env(keep, stats.cost),
            discounted_cost=stats.discounted_cost * per_env(keep, stats.cost),
            discount_power=jnp.where(done > 0, 1.0, stats.discount_power),
            length=stats.length * keep,
        )
        transition = Transition(
            obs=state.obs,
            raw_action=raw_action,
            log_prob=log_prob,
            reward=next_state.reward,
            cost=cost,
            termination=done * (1.0 - truncation),
            truncation=truncation,
            next_obs=next_state.info[FINAL_OBS_KEY],
        )
        return RolloutCarry(EnvsState(next_state, stats), completed, key), transition

    def unroll(actor_params, normalizer, carry: RolloutCarry) -> Tuple[RolloutCarry, Transition]:
        return jax.lax.scan(lambda c, x: step(actor_params, normalizer, c, x), carry, None, length=unroll_length)

    return unroll


def make_collect(unroll: Callable, unrolls_per_iteration: int) -> Callable:
    """Returns ``collect(state, key) -> (RolloutCarry, Transition [U, T, B, ...])``: the
    ``U = unrolls_per_iteration`` consecutive unrolls of one iteration with ``state``'s policy,
    from ``state.envs``, with no episode completed yet (``unroll`` from ``make_unroll``)."""

    def collect(state: TrainState, key: jax.Array) -> Tuple[RolloutCarry, Transition]:
        stats = state.envs.episode_stats  # [B] per env; the J_C sums [B, K] for K costs, as the costs'
        zeros = {
            n: jnp.zeros_like(stats.cost if n == "constraint" else stats.reward) for n in CompletedEpisodes._fields
        }
        carry = RolloutCarry(state.envs, CompletedEpisodes(**zeros), key)
        learner = state.learner
        return jax.lax.scan(
            lambda c, _: unroll(learner.actor_params, learner.normalizer, c), carry, None, length=unrolls_per_iteration
        )

    return collect
