"""``make_trainer`` / ``make_train``: the pure-functional RCPO trainer.

One iteration (``train_step``), all on the device:
  rollout (lax.scan) -> penalized reward r - lambda c -> GAE -> actor and critic SGD
  (lax.scan over epochs x minibatches, one optimizer each) -> lambda step from the J_C estimate.
``train(key)`` is ``init`` followed by a ``lax.scan`` of ``train_step``, so it can be jitted and
vmapped over seeds.

With ``num_devices != 1`` (or an explicit ``mesh``) the same ``train_step`` runs inside
``shard_map``, data-parallel over the mesh (``rcpo_jax.core.parallel``, docs/multidevice.md).
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, Callable, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
import optax
from brax.training.acme import running_statistics, specs
from jax.sharding import Mesh

import envs
from rcpo_jax.core import parallel
from rcpo_jax.core.config import RCPOConfig, check_divisible_by_devices
from rcpo_jax.core.guard import guard_update
from rcpo_jax.core.gae import compute_gae, max_truncations_per_env, steps_per_episode, successor_values
from rcpo_jax.host.cpu import trainer_deadlock_warning
from rcpo_jax.core.lagrange import (
    MultiplierRule,
    MultiplierUpdate,
    bounded_penalized_reward,
    initial_integral,
    lambda_unit,
    multiplier_step,
    penalized_reward,
    project_actor_params,
    rollout_constraint_estimate,
    rollout_spread,
)
from rcpo_jax.core.losses import actor_loss, critic_loss
from rcpo_jax.core.networks import ActorCritic, make_actor_critic
from rcpo_jax.core.rollout import (
    CompletedEpisodes,
    RolloutCarry,
    make_unroll,
    normalize,
    stagger_episodes,
    wrap_for_training,
    zero_episode_stats,
)
from rcpo_jax.core.schedules import as_schedule, per_update_schedule
from rcpo_jax.core.types import Minibatch, SGDCarry, TrainState, Transition

Metrics = Dict[str, jax.Array]

@dataclasses.dataclass(frozen=True)
class Trainer:
    """The pieces of one configured RCPO run.

    Attributes:
      config: the validated ``RCPOConfig``.
      env: the batched, auto-resetting training env.
      networks: actor, critic and action distribution.
      init: ``(key, cost_limit=None, lambda_init=None, learn_lambda=None) -> TrainState``; the
        optional arguments default to the config's ``cost_limit``, ``lambda_init``, ``learn_lambda``.
      train_step: ``TrainState -> (TrainState, metrics)``, one RCPO iteration; metrics are ``[]``.
      train: same arguments as ``init`` -> ``(TrainState, metrics)``; metrics are
        ``[num_iterations]``.
      mesh: the 1-D device mesh of a data-parallel trainer, ``None`` for one device. Its
        ``init`` then returns the state already placed (env state sharded, the rest
        replicated) and ``train_step`` expects it so.
      state_sharding: the ``TrainState`` of ``NamedSharding`` s of that placement (``None``
        for one device).
      collect: ``(TrainState, key) -> (RolloutCarry, Transition [U, T, B, ...])``, the data
        collection of one ``train_step`` (``U`` unrolls of ``T`` steps of the ``B`` envs) as it
        runs there, for timing it apart (``bench/throughput.py``); ``None`` when data-parallel.
    """

    config: RCPOConfig
    env: object
    networks: ActorCritic
    init: Callable
    train_step: Callable
    train: Callable
    mesh: Optional[Mesh] = None
    state_sharding: Any = None
    collect: Optional[Callable] = None

    @property
    def num_devices(self) -> int:
        """Devices the trainer runs on."""
        return 1 if self.mesh is None else self.mesh.size


def build_env(cfg: RCPOConfig, env=None, num_worlds: Optional[int] = None):
    """The unbatched constrained env: ``env`` if given, else ``envs.make(cfg.env, cfg.cost)``.

    ``num_worlds`` (``physics_impl="warp"`` only): how many envs one vmapped call steps, which
    sizes Warp's contact buffer; default ``cfg.num_envs``.
    """
    if env is not None:
        return env
    if cfg.physics_impl == "jax":
        return envs.make(cfg.env, cost=cfg.cost, **dict(cfg.env_kwargs))
    return envs.make(cfg.env, cost=cfg.cost, physics_impl=cfg.physics_impl,
                     num_worlds=cfg.num_envs if num_worlds is None else num_worlds,
                     **dict(cfg.env_kwargs))


def observation_size(env) -> int:
    """Observation length of an unbatched env, found by tracing ``reset`` (Brax's own
    ``observation_size`` runs an eager MJX reset, which is slow on a CPU)."""
    return int(jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1])


def make_networks(cfg: RCPOConfig, env) -> ActorCritic:
    """The actor-critic for ``env`` (categorical if it declares ``num_discrete_actions``)."""
    return make_actor_critic(
        env.action_size, getattr(env, "num_discrete_actions", None),
        cfg.policy_hidden_sizes, cfg.value_hidden_sizes, critic_dtype=jnp.dtype(cfg.critic_dtype),
    )


def _adam(cfg: RCPOConfig, rate) -> optax.GradientTransformation:
    schedule = per_update_schedule(rate, cfg.sgd_updates_per_iteration)
    adam = optax.adam(schedule)
    if cfg.max_grad_norm is not None:
        adam = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), adam)
    # Flat: the moments of every parameter array in one vector, so each SGD step updates them
    # in a few large kernels rather than a few per array (a launch-bound cost on a GPU).
    return optax.flatten(adam) if cfg.flat_optimizer_state else adam


def _strongly_typed(tree, dtypes=None):
    """Leaves cast to ``dtypes`` (default: their own) without JAX's weak types.

    Brax envs mix Python floats into their states, so ``reset`` and ``step`` return leaves that
    differ in dtype or weak type; a carried state with one fixed signature keeps ``train_step``
    to a single compilation.
    """
    dtypes = dtypes if dtypes is not None else jax.tree.map(lambda x: jnp.asarray(x).dtype, tree)
    return jax.tree.map(lambda x, d: jnp.asarray(x, d) + jnp.zeros((), d), tree, dtypes)


def trainer_mesh(cfg: RCPOConfig, mesh: Optional[Mesh] = None) -> Optional[Mesh]:
    """The mesh a trainer for ``cfg`` runs on: ``mesh`` if given (its size must be the resolved
    ``num_devices``), else one over the first ``num_devices`` devices, or ``None`` (the
    single-device trainer) for ``num_devices = 1``.

    Raises:
      ValueError naming the field if the devices do not exist or do not divide the batch.
    """
    if mesh is None and cfg.num_devices == 1:
        return None
    count = parallel.resolve_num_devices(cfg.num_devices)
    if mesh is not None and (mesh.axis_names != (parallel.AXIS,) or mesh.size != count):
        raise ValueError(f"num_devices: {cfg.num_devices} (= {count} devices) does not match the "
                         f"mesh given ({dict(mesh.shape)}; expected a 1-D mesh named {parallel.AXIS!r})")
    check_divisible_by_devices(cfg, count)
    return mesh if mesh is not None else parallel.make_mesh(count)


def completed_mean(total: jax.Array, completed: CompletedEpisodes, otherwise) -> jax.Array:
    """``[]`` mean of ``total`` (a sum over ``completed``'s episodes) per completed episode, or
    ``otherwise`` in an iteration where none completed."""
    return jnp.where(completed.count > 0, total / jnp.maximum(completed.count, 1.0), otherwise)


def constraint_estimate(cfg: RCPOConfig, data: Transition, completed: CompletedEpisodes,
                        last_estimate: jax.Array, par: parallel.DataParallel) -> Tuple[jax.Array, jax.Array]:
    """The iteration's Monte-Carlo J_C estimate that lambda's step reads.

    Args:
      cfg: ``constraint_estimator`` picks "rollout" (every step of the rollout) or the
        completed episodes' mean (kept from the last iteration when none completed).
      data: the iteration's ``Transition`` ``[U, T, B, ...]``.
      completed: the completed episodes' sums over the envs (and the devices), ``[]`` each.
      last_estimate: ``[]`` the previous iteration's estimate.
      par: the data-parallel axis ("rollout" averages over it).

    Returns:
      ``(estimate [], has_estimate bool [])``.
    """
    if cfg.constraint_estimator == "rollout":
        estimate = par.mean(rollout_constraint_estimate(
            data.cost, cfg.resolved_constraint, cfg.episode_length, cfg.discount))
        return estimate, jnp.asarray(True)
    return completed_mean(completed.constraint, completed, last_estimate), completed.count > 0


def multiplier_spreads(rule: MultiplierRule, data: Transition,
                       par: parallel.DataParallel) -> Tuple[jax.Array, jax.Array]:
    """``(reward spread [], cost spread [])`` of the rollout for the "normalized" update (zeros
    for "paper", which does not read them)."""
    if rule.update == "normalized":
        return rollout_spread(data.reward, par), rollout_spread(data.cost, par)
    return jnp.zeros(()), jnp.zeros(())


def previous_multiplier_update(state: TrainState) -> MultiplierUpdate:
    """The multiplier's part of ``state``, as ``multiplier_step`` reads it."""
    return MultiplierUpdate(state.lagrange_multiplier, state.lagrange_integral, state.smoothed_constraint,
                            state.multiplier_scale, state.constraint_gap_scale, state.lambda_opt_state)


def next_state(state: TrainState, sgd_carry: SGDCarry, step: MultiplierUpdate, normalizer,
               carry: RolloutCarry, estimate: jax.Array, completed: CompletedEpisodes,
               rng: jax.Array) -> TrainState:
    """The state after one iteration, before the non-finite guard: new parameters and optimizer
    states, lambda's step, the normaliser, the envs and their running episode sums, the J_C
    estimate and the completed episodes' mean reward (the last one kept if none completed)."""
    episode_reward = completed_mean(completed.reward, completed, state.last_episode_reward)
    return TrainState(
        actor_params=sgd_carry.actor_params,
        critic_params=sgd_carry.critic_params,
        actor_opt_state=sgd_carry.actor_opt_state,
        critic_opt_state=sgd_carry.critic_opt_state,
        lambda_opt_state=step.opt_state,
        lagrange_multiplier=step.multiplier,
        lagrange_integral=step.integral,
        smoothed_constraint=step.smoothed,
        multiplier_scale=step.scale,
        constraint_gap_scale=step.gap_scale,
        normalizer=normalizer,
        env_state=_strongly_typed(carry.env_state),
        episode_stats=carry.episode_stats,
        cost_limit=state.cost_limit,
        learn_lambda=state.learn_lambda,
        last_constraint_estimate=estimate,
        last_episode_reward=episode_reward,
        rng=rng,
        iteration=state.iteration + 1,
    )


def iteration_metrics(cfg: RCPOConfig, state: TrainState, proposed: TrainState, data: Transition,
                      completed: CompletedEpisodes, nonfinite: Dict[str, jax.Array],
                      update_ok: jax.Array, sgd_info: Metrics,
                      par: parallel.DataParallel) -> Metrics:
    """The ``{name: []}`` metrics of iteration k = ``state.iteration``: env steps, the episode
    reward and the J_C estimate vs alpha, lambda, the three learning rates, the guard's flags and
    the losses' diagnostics. Values of the update come from ``proposed`` (before the guard), so
    a dropped update still shows what went wrong."""
    k = state.iteration
    estimate = proposed.last_constraint_estimate
    return {
        "env_steps": (k + 1) * cfg.env_steps_per_iteration,
        "episode_reward": proposed.last_episode_reward,
        "episode_cost": estimate,
        "cost_limit": state.cost_limit,
        "constraint_violation": estimate - state.cost_limit,
        "lagrange_multiplier": proposed.lagrange_multiplier,
        "episodes_completed": completed.count,
        "completed_episode_cost": completed_mean(completed.constraint, completed, jnp.nan),
        "step_reward": par.mean(jnp.mean(data.reward)),
        "step_cost": par.mean(jnp.mean(data.cost)),
        "lambda_lr": as_schedule(cfg.lambda_lr)(k),
        "actor_lr": as_schedule(cfg.actor_lr)(k),
        "critic_lr": as_schedule(cfg.critic_lr)(k),
        "actor_param_norm": optax.tree.norm(proposed.actor_params),
        "nonfinite_env_resets": completed.nonfinite_resets,
        "update_ok": update_ok,
        **{name: flag.astype(jnp.float32) for name, flag in nonfinite.items()},
        **sgd_info,
    }


def make_trainer(cfg: RCPOConfig, env=None, mesh: Optional[Mesh] = None) -> Trainer:
    """Builds ``init``, ``train_step`` and ``train`` for ``cfg``.

    Args:
      cfg: the run configuration.
      env: optional unbatched ``brax.envs.Env`` whose ``step`` writes ``info["cost"]``; if it has a
        ``num_discrete_actions`` attribute the policy is categorical over that many actions.
      mesh: optional 1-D mesh named ``parallel.AXIS`` to run data-parallel on (a mesh of one
        device runs the sharded code on one device); default: see ``trainer_mesh``.

    Returns:
      A ``Trainer``; nothing is compiled yet.

    Raises:
      ValueError naming ``num_devices``, ``num_envs`` or ``batch_size`` if the run does not split
      over the devices (before anything is traced).
    """
    mesh = trainer_mesh(cfg, mesh)
    shards = 1 if mesh is None else mesh.size
    par = parallel.DataParallel(None if mesh is None else parallel.AXIS, shards)
    base_env = build_env(cfg, env)
    num_discrete_actions = getattr(base_env, "num_discrete_actions", None)
    train_env = wrap_for_training(base_env, cfg.episode_length, cfg.action_repeat)
    networks = make_networks(cfg, base_env)
    obs_size = observation_size(base_env)
    alpha = cfg.resolved_cost_limit
    constraint = cfg.resolved_constraint
    actor_optimizer = _adam(cfg, cfg.actor_lr)
    critic_optimizer = _adam(cfg, cfg.critic_lr)
    multiplier_rule = cfg.multiplier_rule
    lambda_optimizer = multiplier_rule.optimizer()
    unroll = make_unroll(train_env, networks, cfg.unroll_length, cfg.discount, constraint,
                         cfg.normalize_observations, par,
                         full_episode_steps=steps_per_episode(cfg.episode_length, cfg.action_repeat))
    # Per device: its envs' transitions, and its share of each minibatch (all of them on one).
    num_transitions = cfg.unrolls_per_iteration * cfg.unroll_length * cfg.num_envs // shards
    minibatch_size = num_transitions // cfg.num_minibatches
    steps_per_iteration = cfg.unrolls_per_iteration * cfg.unroll_length  # per env
    max_truncations = max_truncations_per_env(steps_per_iteration, cfg.episode_length, cfg.action_repeat)

    def dummy_action():
        if num_discrete_actions:
            return jnp.zeros((cfg.num_envs,), jnp.int32)
        return jnp.zeros((cfg.num_envs, base_env.action_size), jnp.float32)

    def init(key: jax.Array, cost_limit=None, lambda_init=None, learn_lambda=None) -> TrainState:
        """A fresh state. ``cost_limit`` (alpha), ``lambda_init`` and ``learn_lambda`` default to
        the config; as arrays they make the state vmappable over limits and over fixed-lambda
        reward-shaping baselines (``learn_lambda=False`` holds lambda at ``lambda_init``)."""
        env_key, actor_key, critic_key, rng = jax.random.split(key, 4)
        env_state = train_env.reset(jax.random.split(env_key, cfg.num_envs))
        if cfg.stagger_episodes:
            # fold_in, not a fifth split: the other streams stay those of an unstaggered run
            env_state = stagger_episodes(env_state, jax.random.fold_in(env_key, 1),
                                         cfg.episode_length, cfg.action_repeat)
        step_dtypes = jax.tree.map(
            lambda t: t.dtype, jax.eval_shape(train_env.step, env_state, dummy_action()))
        env_state = _strongly_typed(env_state, step_dtypes)
        dummy_obs = jnp.zeros((1, obs_size), jnp.float32)
        actor_params = networks.actor.init(actor_key, dummy_obs)
        critic_params = networks.critic.init(critic_key, dummy_obs)
        multiplier = jnp.asarray(cfg.lambda_init if lambda_init is None else lambda_init, jnp.float32)
        learn_lambda = cfg.learn_lambda if learn_lambda is None else learn_lambda
        return TrainState(
            actor_params=actor_params,
            critic_params=critic_params,
            actor_opt_state=actor_optimizer.init(actor_params),
            critic_opt_state=critic_optimizer.init(critic_params),
            lambda_opt_state=lambda_optimizer.init(multiplier),
            lagrange_multiplier=multiplier,
            lagrange_integral=initial_integral(multiplier_rule, multiplier),
            smoothed_constraint=jnp.full((), jnp.nan, jnp.float32),
            multiplier_scale=jnp.full((), jnp.nan, jnp.float32),
            constraint_gap_scale=jnp.zeros((), jnp.float32),
            normalizer=running_statistics.init_state(specs.Array((obs_size,), jnp.float32)),
            env_state=env_state,
            episode_stats=zero_episode_stats(cfg.num_envs),
            cost_limit=jnp.asarray(alpha if cost_limit is None else cost_limit, jnp.float32),
            learn_lambda=jnp.asarray(learn_lambda, bool),
            last_constraint_estimate=jnp.zeros((), jnp.float32),
            last_episode_reward=jnp.full((), jnp.nan, jnp.float32),
            rng=rng,
            iteration=jnp.zeros((), jnp.int32),
        )

    def collect(state: TrainState, key: jax.Array):
        """All unrolls of one iteration -> (carry, Transition ``[U, T, B, ...]``)."""
        zero = lambda: jnp.zeros_like(state.episode_stats.reward)  # noqa: E731  [B] per env
        carry = RolloutCarry(state.env_state, state.episode_stats,
                             CompletedEpisodes(zero(), zero(), zero(), zero()), key)
        return jax.lax.scan(
            lambda c, _: unroll(state.actor_params, state.normalizer, c),
            carry, None, length=cfg.unrolls_per_iteration,
        )

    def advantages_and_targets(critic_params, normalizer, data: Transition, multiplier, multiplier_scale):
        """GAE on the penalized reward for each unroll; ``[U, T, B]`` arrays."""
        value_of = lambda obs: networks.value(
            critic_params, normalize(obs, normalizer, cfg.normalize_observations))
        if cfg.bounded_penalty:
            shaped = bounded_penalized_reward(data.reward, data.cost, multiplier,
                                              lambda_unit(multiplier_rule, multiplier_scale))
        else:
            shaped = penalized_reward(data.reward, data.cost, multiplier)
        rewards = cfg.reward_scaling * shaped
        # The U unrolls are consecutive steps of the same envs: one value pass over the
        # observations, plus the final observations of the (few) truncated steps.
        as_steps = lambda x: x.reshape((steps_per_iteration,) + x.shape[2:])
        values, next_values = successor_values(
            value_of, as_steps(data.obs), as_steps(data.next_obs), as_steps(data.truncation),
            max_truncations)
        as_unrolls = lambda x: x.reshape(data.reward.shape)
        gae = jax.vmap(compute_gae, in_axes=(0, 0, 0, 0, 0, None, None))
        return gae(rewards, as_unrolls(values), as_unrolls(next_values), data.termination,
                   data.truncation, cfg.discount, cfg.gae_lambda)

    def minibatch_update(carry: SGDCarry, minibatch: Minibatch) -> Tuple[SGDCarry, Metrics]:
        """One actor and one critic Adam step on a minibatch: the carry with new parameters, optimizer
        states and key (its ``diagnostic_sums`` as they were), and the losses' ``{name: []}``
        diagnostics."""
        key, entropy_key = jax.random.split(carry.key)
        with jax.named_scope("actor_gradient"):
            (actor_value, actor_info), actor_grads = jax.value_and_grad(actor_loss, has_aux=True)(
                carry.actor_params, networks, minibatch.normalized_obs, minibatch.raw_action,
                minibatch.log_prob, minibatch.advantage, par.device_key(entropy_key),
                cfg.clip_epsilon, cfg.entropy_cost, cfg.normalize_advantage, par)
            # Gradients averaged before the update: the global minibatch's gradient, and the
            # same Adam state on every device.
            actor_grads = par.mean(actor_grads)
        with jax.named_scope("actor_adam"):
            updates, actor_opt_state = actor_optimizer.update(
                actor_grads, carry.actor_opt_state, carry.actor_params)
            actor_params = project_actor_params(
                optax.apply_updates(carry.actor_params, updates), cfg.theta_max)
        with jax.named_scope("critic_gradient"):
            (critic_value, critic_info), critic_grads = jax.value_and_grad(critic_loss, has_aux=True)(
                carry.critic_params, networks, minibatch.normalized_obs, minibatch.value_target)
            critic_grads = par.mean(critic_grads)
        with jax.named_scope("critic_adam"):
            updates, critic_opt_state = critic_optimizer.update(
                critic_grads, carry.critic_opt_state, carry.critic_params)
            critic_params = optax.apply_updates(carry.critic_params, updates)
        info = {**actor_info, **critic_info, "actor_loss": actor_value, "critic_loss": critic_value}
        return carry.replace(actor_params=actor_params, critic_params=critic_params,
                             actor_opt_state=actor_opt_state, critic_opt_state=critic_opt_state,
                             key=key), info

    def sgd_step(carry: SGDCarry, minibatch: Minibatch) -> Tuple[SGDCarry, None]:
        carry_after, info = minibatch_update(carry, minibatch)
        # Summed in the carry, not stacked as scan outputs: one small add per minibatch step
        # instead of one buffer write per diagnostic (a kernel each on a GPU).
        return carry_after.replace(
            diagnostic_sums=jax.tree.map(jnp.add, carry.diagnostic_sums, info)), None

    def zero_diagnostics(carry: SGDCarry, flat_batch: Minibatch) -> Metrics:
        """``{name: 0.}`` for every diagnostic the losses return, found by tracing one minibatch
        update (nothing runs), so a diagnostic added to a loss needs no list kept beside it."""
        one_minibatch = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct((minibatch_size,) + x.shape[1:], x.dtype), flat_batch)
        _, info = jax.eval_shape(minibatch_update, carry, one_minibatch)
        # float32 sums whatever the loss dtype (a bfloat16 critic): hundreds of steps are added
        return jax.tree.map(lambda x: jnp.zeros(x.shape, jnp.float32), info)

    def sgd_epoch(carry: SGDCarry, key: jax.Array, flat_batch: Minibatch) -> Tuple[SGDCarry, None]:
        # Sharded, each device shuffles its own transitions (its own key), so a minibatch is
        # 1/N of it from every device: a stratified sample of the global batch. On one device
        # (or a mesh of one) this is the unsharded shuffle.
        with jax.named_scope("shuffle"):
            permutation = jax.random.permutation(par.device_key(key), num_transitions)
            minibatches = jax.tree.map(
                lambda x: x[permutation].reshape((cfg.num_minibatches, minibatch_size) + x.shape[1:]),
                flat_batch)
        return jax.lax.scan(sgd_step, carry, minibatches)

    def sgd(state: TrainState, normalizer, data: Transition, advantages, targets,
            sgd_key: jax.Array, epoch_key: jax.Array) -> Tuple[SGDCarry, Metrics]:
        """The epochs of actor and critic minibatch steps -> (carry, ``{name: []}`` means of the
        losses' diagnostics over the steps and the devices)."""
        flatten = lambda x: x.reshape((num_transitions,) + x.shape[3:])
        normalized_obs = normalize(data.obs, normalizer, cfg.normalize_observations)
        flat_batch = jax.tree.map(
            flatten, Minibatch(normalized_obs, data.raw_action, data.log_prob, advantages, targets))
        sgd_carry = SGDCarry(
            actor_params=state.actor_params, critic_params=state.critic_params,
            actor_opt_state=state.actor_opt_state, critic_opt_state=state.critic_opt_state,
            key=sgd_key, diagnostic_sums={})
        sgd_carry = sgd_carry.replace(diagnostic_sums=zero_diagnostics(sgd_carry, flat_batch))
        with jax.named_scope("sgd"):
            sgd_carry, _ = jax.lax.scan(
                lambda c, k: sgd_epoch(c, k, flat_batch), sgd_carry,
                jax.random.split(epoch_key, cfg.num_epochs))
        # means over the epochs' minibatch steps (and the devices); a non-finite loss in any
        # step makes its sum non-finite
        return sgd_carry, par.mean(jax.tree.map(
            lambda x: x / cfg.sgd_updates_per_iteration, sgd_carry.diagnostic_sums))

    def train_step(state: TrainState) -> Tuple[TrainState, Metrics]:
        rng, rollout_key, sgd_key, epoch_key = jax.random.split(state.rng, 4)
        with jax.named_scope("rollout"):
            carry, data = collect(state, rollout_key)
        normalizer = state.normalizer
        if cfg.normalize_observations:
            with jax.named_scope("normalizer"):
                normalizer = running_statistics.update(normalizer, data.obs, pmap_axis_name=par.axis_name)
        with jax.named_scope("gae"):
            advantages, targets = advantages_and_targets(
                state.critic_params, normalizer, data, state.lagrange_multiplier,
                state.multiplier_scale)
        sgd_carry, sgd_info = sgd(state, normalizer, data, advantages, targets, sgd_key, epoch_key)
        # lambda from a Monte-Carlo estimate of the original constraint, not from the critic;
        # sharded, from the global batch, so every device takes the same lambda step.
        completed = par.sum(jax.tree.map(jnp.sum, carry.completed))
        estimate, has_estimate = constraint_estimate(cfg, data, completed, state.last_constraint_estimate, par)
        step = multiplier_step(
            multiplier_rule, previous_multiplier_update(state), estimate, state.cost_limit,
            has_estimate & state.learn_lambda, state.iteration,
            *multiplier_spreads(multiplier_rule, data, par))
        proposed = next_state(state, sgd_carry, step, normalizer, carry, estimate, completed, rng)
        new_state, nonfinite, update_ok = guard_update(state, proposed, sgd_info, par)
        return new_state, iteration_metrics(cfg, state, proposed, data, completed, nonfinite,
                                            update_ok, sgd_info, par)

    state_sharding = None
    if mesh is not None:
        init, train_step, state_sharding = _data_parallel(mesh, init, train_step, cfg.num_envs)

    def train(key: jax.Array, cost_limit=None, lambda_init=None, learn_lambda=None) -> Tuple[TrainState, Metrics]:
        state = init(key, cost_limit, lambda_init, learn_lambda)
        return jax.lax.scan(lambda s, _: train_step(s), state, None, length=cfg.num_iterations)

    return Trainer(cfg, train_env, networks, init, train_step, train, mesh, state_sharding,
                   collect if mesh is None else None)


def _data_parallel(mesh: Mesh, init: Callable, local_step: Callable, num_envs: int):
    """``(init, train_step, state_sharding)`` of the data-parallel trainer on ``mesh``.

    ``init`` is the single-device one computed as one global program whose output is placed on
    the mesh (so every env is reset with the key it gets in the unsharded run; in a
    multi-process run each process materialises only its own devices' envs); ``train_step`` is
    ``local_step`` under ``shard_map``, on the per-device view.
    """
    shardings = parallel.state_shardings(mesh, jax.eval_shape(init, jax.random.PRNGKey(0)), num_envs)
    placed_init = jax.jit(init, out_shardings=shardings)

    def sharded_init(key, cost_limit=None, lambda_init=None, learn_lambda=None) -> TrainState:
        return placed_init(key, cost_limit, lambda_init, learn_lambda)

    state_specs = parallel.state_partition_specs()
    train_step = parallel.shard_map(local_step, mesh, in_specs=(state_specs,),
                                    out_specs=(state_specs, jax.sharding.PartitionSpec()))
    return sharded_init, train_step, shardings


def make_train(cfg: RCPOConfig, env=None) -> Callable:
    """Returns the pure ``train(key) -> (TrainState, metrics)`` for ``cfg`` (PureJaxRL style).

    ``jax.jit(train)(key)`` runs the whole training as one compiled program;
    ``jax.vmap(train)(keys)`` trains several seeds at once. Metrics are ``[num_iterations]`` arrays.
    On a multi-core CPU, warns (``RuntimeWarning``) when an MJX env's envs per device reach the
    batch at which jaxlib's LAPACK can deadlock (``rcpo_jax.host.cpu``; the CLI says it in its header).
    """
    trainer = make_trainer(cfg, env)
    warning = trainer_deadlock_warning(
        trainer, remedy="rcpo_jax.host.cpu.limit_cpu_threads(1) before JAX's first computation (one core)")
    if warning:
        warnings.warn(warning + " Seeds vmapped together count together.", RuntimeWarning, stacklevel=2)
    return trainer.train
