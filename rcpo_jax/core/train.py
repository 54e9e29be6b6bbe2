"""``make_trainer`` / ``make_train``: the pure-functional RCPO trainer.

One iteration (``train_step``), all on the device:
  rollout (``rollout.make_collect``: lax.scan of env steps) -> normaliser update -> what the
  critics learn (``critic_signals``: r and c for a reward and a cost critic, or the paper's
  penalized reward r - lambda c) -> critic and actor SGD with GAE (``sgd.make_sgd``: lax.scan over
  epochs x minibatches; the actor's advantage ``policy_advantage``) -> J_C estimate -> lambda step
  (``lagrange.multiplier_step``) -> the non-finite guard (``guard.guard_update``).
``train(key)`` is ``init`` followed by a ``lax.scan`` of ``train_step``, so it can be jitted and
vmapped over seeds.

With ``num_devices != 1`` (or an explicit ``mesh``) the same ``train_step`` runs inside
``shard_map``, data-parallel over the mesh (``rcpo_jax.core.parallel``, docs/performance.md).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Dict, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import optax
from brax.training.acme import running_statistics, specs
from jax.sharding import Mesh

from rcpo_jax.core import parallel
from rcpo_jax.core.config import RCPOConfig, check_divisible_by_devices
from rcpo_jax.core.gae import advantages_and_targets, max_truncations_per_env, steps_per_episode
from rcpo_jax.core.guard import guard_update
from rcpo_jax.core.lagrange import (
    init_multiplier,
    mixed_rule,
    lagrangian_advantage,
    multiplier_spreads,
    multiplier_step,
    per_constraint,
    rollout_constraint_estimates,
    penalized_reward,
)
from rcpo_jax.core.networks import ActorCritic, make_actor_critic
from rcpo_jax.core.rollout import (
    CompletedEpisodes,
    RolloutCarry,
    init_envs,
    make_collect,
    make_unroll,
    normalize,
    strongly_typed,
    wrap_for_training,
)
from rcpo_jax.core.schedules import as_schedule, per_update_schedule
from rcpo_jax.core.sgd import CriticSignals, make_sgd
from rcpo_jax.core.types import LearnerState, MultiplierState, TrainState, Transition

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
        collection of one ``train_step`` (``U`` unrolls of ``T`` steps of the ``B`` envs,
        ``rollout.make_collect``) as it runs there, for timing it apart
        (``bench/throughput.py``); ``None`` when data-parallel.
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


def require_env(env):
    """``env``, the unbatched constrained env the caller built: the core builds no env by name
    (``rcpo_jax.envs.build_env(cfg)`` does, and ``rcpo_jax.make_trainer(cfg)`` calls it).

    Raises:
      ValueError naming ``env`` for ``None``.
    """
    if env is None:
        raise ValueError(
            "env: the device core takes a built env; build cfg.env by name with rcpo_jax.envs.build_env(cfg), "
            "or call rcpo_jax.make_trainer(cfg) / rcpo_jax.make_train(cfg), which do"
        )
    return env


def observation_size(env) -> int:
    """Observation length of an unbatched env, found by tracing ``reset`` (Brax's own
    ``observation_size`` runs an eager MJX reset, which is slow on a CPU)."""
    return int(jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1])


def make_networks(cfg: RCPOConfig, env) -> ActorCritic:
    """The actor-critic for ``env`` (categorical if it declares ``num_discrete_actions``)."""
    return make_actor_critic(
        env.action_size,
        getattr(env, "num_discrete_actions", None),
        cfg.policy_hidden_sizes,
        cfg.value_hidden_sizes,
        critic_dtype=jnp.dtype(cfg.critic_dtype),
        num_critics=cfg.num_critics,
    )


def _adam(cfg: RCPOConfig, rate) -> optax.GradientTransformation:
    schedule = per_update_schedule(rate, cfg.sgd_updates_per_iteration)
    adam = optax.adam(schedule)
    if cfg.max_grad_norm is not None:
        adam = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), adam)
    # Flat: the moments of every parameter array in one vector, so each SGD step updates them
    # in a few large kernels rather than a few per array (a launch-bound cost on a GPU).
    return optax.flatten(adam) if cfg.flat_optimizer_state else adam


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
        raise ValueError(
            f"num_devices: {cfg.num_devices} (= {count} devices) does not match the "
            f"mesh given ({dict(mesh.shape)}; expected a 1-D mesh named {parallel.AXIS!r})"
        )
    check_divisible_by_devices(cfg, count)
    return mesh if mesh is not None else parallel.make_mesh(count)


def completed_mean(total: jax.Array, completed: CompletedEpisodes, otherwise) -> jax.Array:
    """``[]`` mean of ``total`` (a sum over ``completed``'s episodes) per completed episode, or
    ``otherwise`` in an iteration where none completed."""
    return jnp.where(completed.count > 0, total / jnp.maximum(completed.count, 1.0), otherwise)


def constraint_estimate(
    cfg: RCPOConfig,
    data: Transition,
    completed: CompletedEpisodes,
    last_estimate: jax.Array,
    par: parallel.DataParallel,
) -> Tuple[jax.Array, jax.Array]:
    """The iteration's Monte-Carlo J_C estimate that lambda's step reads.

    Args:
      cfg: ``constraint_estimator`` picks "rollout" (every step of the rollout) or the
        completed episodes' mean (kept from the last iteration when none completed).
      data: the iteration's ``Transition`` ``[U, T, B, ...]``.
      completed: the completed episodes' sums over the envs (and the devices), ``[]`` each.
      last_estimate: ``[]`` the previous iteration's estimate.
      par: the data-parallel axis ("rollout" averages over it).

    Returns:
      ``(estimate [], has_estimate bool [])``; with K costs the estimate is ``[K]``, each by its
      own constraint kind.
    """
    if cfg.constraint_estimator == "rollout":
        estimate = par.mean(
            rollout_constraint_estimates(data.cost, cfg.constraint_kinds, cfg.episode_length, cfg.discount)
        )
        return estimate, jnp.asarray(True)
    return completed_mean(completed.constraint, completed, last_estimate), completed.count > 0


def init_learner(
    networks: ActorCritic,
    actor_optimizer: optax.GradientTransformation,
    critic_optimizer: optax.GradientTransformation,
    actor_key: jax.Array,
    critic_key: jax.Array,
    obs_size: int,
) -> LearnerState:
    """Fresh networks (initialised from their keys on a ``[1, obs_size]`` observation; the K
    critics stacked, ``[K, ...]`` leaves), their optimizer states and an empty observation
    normaliser."""
    dummy_obs = jnp.zeros((1, obs_size), jnp.float32)
    actor_params = networks.actor.init(actor_key, dummy_obs)
    critic_params = networks.init_critics(critic_key, dummy_obs)
    return LearnerState(
        actor_params=actor_params,
        critic_params=critic_params,
        actor_opt_state=actor_optimizer.init(actor_params),
        critic_opt_state=critic_optimizer.init(critic_params),
        normalizer=running_statistics.init_state(specs.Array((obs_size,), jnp.float32)),
        actor_step_scale=jnp.ones((), jnp.float32),
    )


def make_init(
    cfg: RCPOConfig,
    train_env,
    networks: ActorCritic,
    actor_optimizer: optax.GradientTransformation,
    critic_optimizer: optax.GradientTransformation,
    obs_size: int,
    rule=None,
) -> Callable:
    """Returns ``init(key, cost_limit=None, lambda_init=None, learn_lambda=None, rule_index=None)
    -> TrainState``.

    ``cost_limit`` (alpha), ``lambda_init`` and ``learn_lambda`` default to the config; as
    arrays they make the state vmappable over limits and over fixed-lambda reward-shaping
    baselines (``learn_lambda=False`` holds lambda at ``lambda_init``). ``rule_index`` (default
    0) picks a member's rule of a ``lagrange.MixedRule`` ``rule`` (default: the config's).
    """
    rule = cfg.multiplier_rule if rule is None else rule
    alpha = cfg.resolved_cost_limit  # [] or, for K costs, [K]
    estimate_shape = () if cfg.num_constraints == 1 else (cfg.num_constraints,)

    def init(key: jax.Array, cost_limit=None, lambda_init=None, learn_lambda=None, rule_index=None) -> TrainState:
        env_key, actor_key, critic_key, rng = jax.random.split(key, 4)
        multiplier = init_multiplier(
            rule,
            jnp.asarray(cfg.lambda_init if lambda_init is None else lambda_init, jnp.float32),
            jnp.asarray(alpha if cost_limit is None else cost_limit, jnp.float32),
            jnp.asarray(cfg.learn_lambda if learn_lambda is None else learn_lambda, bool),
            rule_index,
        )
        return TrainState(
            learner=init_learner(
                networks,
                actor_optimizer,
                critic_optimizer,
                actor_key,
                critic_key,
                obs_size,
            ),
            multiplier=multiplier,
            envs=init_envs(
                train_env, env_key, cfg.num_envs, cfg.episode_length, cfg.action_repeat, cfg.stagger_episodes
            ),
            last_constraint_estimate=jnp.zeros(estimate_shape, jnp.float32),
            last_episode_reward=jnp.full((), jnp.nan, jnp.float32),
            rng=rng,
            iteration=jnp.zeros((), jnp.int32),
        )

    return init


def update_normalizer(
    cfg: RCPOConfig, learner: LearnerState, data: Transition, par: parallel.DataParallel
) -> LearnerState:
    """``learner`` with its normaliser updated by the iteration's ``[U, T, B, obs_size]``
    observations (over every device's), or as it is with ``normalize_observations`` off."""
    if not cfg.normalize_observations:
        return learner
    with jax.named_scope("normalizer"):
        return learner.replace(
            normalizer=running_statistics.update(learner.normalizer, data.obs, pmap_axis_name=par.axis_name)
        )


def critic_signals(
    cfg: RCPOConfig,
    data: Transition,
    multiplier: MultiplierState,
    unit: jax.Array,
    par: parallel.DataParallel,
) -> CriticSignals:
    """What the critics learn from the iteration's ``[U, T, B]`` rollout, scaled by
    ``reward_scaling``; the cost critic's in reward units, u c (``unit`` u: ``[]``, lambda's unit
    of this iteration), so that both critics' targets are alike in size and a cost scaled by s
    (kappa by 1 / s) leaves the cost critic's training unchanged.

    critic "penalized" (the paper's Algorithm 1): one critic of r - lambda c at the current
    lambda. critic "separate": a reward critic of r and a cost critic of c;
    under a "mean" constraint the cost critic bootstraps at a termination from the discounted cost
    of continuing at the rollout's mean cost per step (over the global batch), since the average
    cost of an episode that ends early is no smaller: quitting does not lower the cost the actor
    sees. A "sum" or "discounted" constraint is lowered by an early end, and counts it so.
    """
    scale = cfg.reward_scaling
    if cfg.critic == "penalized":
        shaped = penalized_reward(data.reward, data.cost, multiplier.value)  # K costs: r - sum_i lambda_i c_i
        return CriticSignals((scale * shaped)[..., None], jnp.zeros((1,), jnp.float32), (False,))
    # K cost critics ([U, T, B, K]; one cost: K = 1), each of u_i c_i, each bootstrapped by its own kind
    costs = data.cost if cfg.num_constraints > 1 else data.cost[..., None]
    mean_cost = par.mean(jnp.mean(data.cost, axis=tuple(range(data.reward.ndim))))  # [] or [K]
    continuing = jnp.reshape(scale * unit * mean_cost / (1.0 - cfg.discount), (-1,))
    return CriticSignals(
        scale * jnp.concatenate([data.reward[..., None], unit * costs], axis=-1),
        jnp.concatenate([jnp.zeros((1,), jnp.float32), continuing.astype(jnp.float32)]),
        (False,) + tuple(kind == "mean" for kind in cfg.resolved_constraints),
    )


def policy_advantage(cfg: RCPOConfig, multiplier: MultiplierState, unit: jax.Array) -> Callable:
    """Returns ``combine(advantages [..., K]) -> [...]``, the actor's advantage from the critics'
    at this iteration's lambda: the penalized critic's own, or the separate critics'
    ``lagrange.lagrangian_advantage`` (the cost critic's in units of ``unit``, ``[]``)."""
    if cfg.critic == "penalized":
        return lambda advantages: advantages[..., 0]
    # (A_R - sum_i lambda_i A_Ci) / (1 + sum_i lambda_i / u_i), one cost critic or K
    return lambda advantages: lagrangian_advantage(advantages[..., 0], advantages[..., 1:], multiplier.value, unit)


def iteration_targets(
    cfg: RCPOConfig,
    networks: ActorCritic,
    learner: LearnerState,
    data: Transition,
    signals: CriticSignals,
    combine: Callable,
    max_truncations: int,
) -> Tuple[jax.Array, jax.Array]:
    """``(advantages [U, T, B], value_targets [U, T, B, K])`` for ``advantage_refresh``
    "iteration": GAE of every critic once, with the critics of ``learner`` through its
    normaliser, before the SGD epochs."""
    value_of = lambda obs: networks.values(  # noqa: E731
        learner.critic_params, normalize(obs, learner.normalizer, cfg.normalize_observations)
    )
    advantages, targets = advantages_and_targets(
        value_of,
        data,
        signals.rewards,
        signals.terminal_values,
        signals.bootstrap_terminations,
        max_truncations,
        cfg.discount,
        cfg.gae_lambda,
    )
    return combine(advantages), targets


def next_state(
    state: TrainState,
    learner: LearnerState,
    multiplier: MultiplierState,
    carry: RolloutCarry,
    estimate: jax.Array,
    completed: CompletedEpisodes,
    rng: jax.Array,
) -> TrainState:
    """The state after one iteration, before the non-finite guard: the updated learner and
    multiplier, the envs after the rollout, the J_C estimate (``[]``) and the completed
    episodes' mean reward (the last one kept if none completed)."""
    return TrainState(
        learner=learner,
        multiplier=multiplier,
        envs=carry.envs.replace(env_state=strongly_typed(carry.envs.env_state)),
        last_constraint_estimate=estimate,
        last_episode_reward=completed_mean(completed.reward, completed, state.last_episode_reward),
        rng=rng,
        iteration=state.iteration + 1,
    )


PER_CONSTRAINT_METRICS = (
    "constraint_estimate",
    "cost_limit",
    "constraint_violation",
    "lagrange_multiplier",
    "episode_cost",
    "step_cost",
)
"""The metrics that are ``[K]``, one value per constraint, in a run of K > 1 costs."""


def iteration_metrics(
    cfg: RCPOConfig,
    state: TrainState,
    proposed: TrainState,
    data: Transition,
    completed: CompletedEpisodes,
    nonfinite: Dict[str, jax.Array],
    update_ok: jax.Array,
    sgd_info: Metrics,
    par: parallel.DataParallel,
) -> Metrics:
    """The ``{name: []}`` metrics of iteration k = ``state.iteration``: env steps, the episode
    reward and the J_C estimate vs alpha, lambda, the three learning rates, the guard's flags and
    the losses' diagnostics; with K costs the constraint's (``PER_CONSTRAINT_METRICS``) are
    ``[K]``. Values of the update come from ``proposed`` (before the guard), so a dropped update
    still shows what went wrong."""
    k = state.iteration
    estimate = proposed.last_constraint_estimate
    cost_limit = state.multiplier.cost_limit
    return {
        "env_steps": (k + 1) * cfg.env_steps_per_iteration,
        "episode_reward": proposed.last_episode_reward,
        "constraint_estimate": estimate,
        "cost_limit": cost_limit,
        "constraint_violation": estimate - cost_limit,
        "lagrange_multiplier": proposed.multiplier.value,
        "episodes_completed": completed.count,
        "episode_cost": completed_mean(completed.constraint, completed, jnp.nan),
        "step_reward": par.mean(jnp.mean(data.reward)),
        "step_cost": par.mean(jnp.mean(data.cost, axis=tuple(range(data.reward.ndim)))),
        "lambda_lr": as_schedule(cfg.lambda_lr)(k),
        "actor_lr": as_schedule(cfg.actor_lr)(k),
        "critic_lr": as_schedule(cfg.critic_lr)(k),
        "actor_param_norm": optax.tree.norm(proposed.learner.actor_params),
        "nonfinite_env_resets": completed.nonfinite_resets,
        "nonfinite_reward_steps": completed.nonfinite_rewards,
        "nonfinite_cost_steps": completed.nonfinite_costs,
        "update_ok": update_ok,
        **{name: flag.astype(jnp.float32) for name, flag in nonfinite.items()},
        **sgd_info,
    }


def make_trainer(cfg: RCPOConfig, env, mesh: Optional[Mesh] = None, rules: Optional[Sequence[str]] = None) -> Trainer:
    """Builds ``init``, ``train_step`` and ``train`` for ``cfg``.

    Args:
      cfg: the run configuration.
      env: the unbatched ``brax.envs.Env`` whose ``step`` writes ``info["cost"]`` (for a config's
        env by name: ``rcpo_jax.envs.build_env(cfg)``, or ``rcpo_jax.make_trainer(cfg)``); if it
        has a ``num_discrete_actions`` attribute the policy is categorical over that many actions.
      mesh: optional 1-D mesh named ``parallel.AXIS`` to run data-parallel on (a mesh of one
        device runs the sharded code on one device); default: see ``trainer_mesh``.
      rules: the ``lambda_update`` names of a sweep whose members run different rules (each
        member's by the ``rule_index`` its ``init`` gets: ``lagrange.MixedRule``); default: the
        config's one, with no dispatch.

    Returns:
      A ``Trainer``; nothing is compiled yet.

    Raises:
      ValueError naming ``num_devices``, ``num_envs`` or ``batch_size`` if the run does not split
      over the devices (before anything is traced).
    """
    mesh = trainer_mesh(cfg, mesh)
    par = parallel.DataParallel(None if mesh is None else parallel.AXIS, 1 if mesh is None else mesh.size)
    base_env = require_env(env)
    train_env = wrap_for_training(base_env, cfg.episode_length, cfg.action_repeat)
    networks = make_networks(cfg, base_env)
    # one rule, or a sweep's several (``lagrange.MixedRule``, each member's by its rule_index)
    rule = mixed_rule([cfg.replace(lambda_update=name).multiplier_rule for name in rules or (cfg.lambda_update,)])
    # K costs: each constraint its own multiplier, the rule vmapped over them
    rule = per_constraint(rule, cfg.num_constraints)
    actor_optimizer, critic_optimizer = _adam(cfg, cfg.actor_lr), _adam(cfg, cfg.critic_lr)
    init = make_init(cfg, train_env, networks, actor_optimizer, critic_optimizer, observation_size(base_env), rule)
    unroll = make_unroll(
        train_env,
        networks,
        cfg.unroll_length,
        cfg.discount,
        cfg.constraint_kinds,
        cfg.normalize_observations,
        par,
        full_episode_steps=steps_per_episode(cfg.episode_length, cfg.action_repeat),
    )
    collect = make_collect(unroll, cfg.unrolls_per_iteration)
    sgd = make_sgd(cfg, networks, actor_optimizer, critic_optimizer, par)
    max_truncations = max_truncations_per_env(
        cfg.unrolls_per_iteration * cfg.unroll_length, cfg.episode_length, cfg.action_repeat
    )

    def train_step(state: TrainState) -> Tuple[TrainState, Metrics]:
        rng, rollout_key, sgd_key, epoch_key = jax.random.split(state.rng, 4)
        with jax.named_scope("rollout"):
            carry, data = collect(state, rollout_key)
        learner = update_normalizer(cfg, state.learner, data, par)
        spreads = multiplier_spreads(rule, data.reward, data.cost, par)
        # lambda's unit of this iteration: kappa as the multiplier step sets it from these spreads
        unit = rule.unit_of(state.multiplier, *spreads)
        signals = critic_signals(cfg, data, state.multiplier, unit, par)
        combine = policy_advantage(cfg, state.multiplier, unit)
        targets = None
        if cfg.advantage_refresh == "iteration":
            with jax.named_scope("gae"):
                targets = iteration_targets(cfg, networks, learner, data, signals, combine, max_truncations)
        learner, sgd_info = sgd(learner, data, signals, combine, sgd_key, epoch_key, targets)
        # lambda from a Monte-Carlo estimate of the original constraint, not from the critic;
        # sharded, from the global batch, so every device takes the same lambda step.
        completed = par.sum(jax.tree.map(lambda x: jnp.sum(x, axis=0), carry.completed))  # over envs: [] or [K]
        estimate, has_estimate = constraint_estimate(cfg, data, completed, state.last_constraint_estimate, par)
        multiplier = multiplier_step(
            rule,
            state.multiplier,
            estimate,
            has_estimate,
            state.iteration,
            *spreads,
        )
        proposed = next_state(state, learner, multiplier, carry, estimate, completed, rng)
        new_state, nonfinite, update_ok = guard_update(state, proposed, sgd_info, par)
        return new_state, iteration_metrics(cfg, state, proposed, data, completed, nonfinite, update_ok, sgd_info, par)

    state_sharding = None
    if mesh is not None:
        init, train_step, state_sharding = _data_parallel(mesh, init, train_step, cfg.num_envs)

    def train(
        key: jax.Array, cost_limit=None, lambda_init=None, learn_lambda=None, rule_index=None
    ) -> Tuple[TrainState, Metrics]:
        state = init(key, cost_limit, lambda_init, learn_lambda, rule_index)
        return jax.lax.scan(lambda s, _: train_step(s), state, None, length=cfg.num_iterations)

    return Trainer(
        cfg, train_env, networks, init, train_step, train, mesh, state_sharding, collect if mesh is None else None
    )


def _data_parallel(mesh: Mesh, init: Callable, local_step: Callable, num_envs: int):
    """``(init, train_step, state_sharding)`` of the data-parallel trainer on ``mesh``.

    ``init`` is the single-device one computed as one global program whose output is placed on
    the mesh (so every env is reset with the key it gets in the unsharded run; in a
    multi-process run each process materialises only its own devices' envs); ``train_step`` is
    ``local_step`` under ``shard_map``, on the per-device view.
    """
    shardings = parallel.state_shardings(mesh, jax.eval_shape(init, jax.random.PRNGKey(0)), num_envs)
    placed_init = jax.jit(init, out_shardings=shardings)

    def sharded_init(key, cost_limit=None, lambda_init=None, learn_lambda=None, rule_index=None) -> TrainState:
        return placed_init(key, cost_limit, lambda_init, learn_lambda, rule_index)

    state_specs = parallel.state_partition_specs()
    train_step = parallel.shard_map(
        local_step, mesh, in_specs=(state_specs,), out_specs=(state_specs, jax.sharding.PartitionSpec())
    )
    return sharded_init, train_step, shardings


def make_train(cfg: RCPOConfig, env) -> Callable:
    """Returns the pure ``train(key) -> (TrainState, metrics)`` for ``cfg`` and the built ``env``
    (PureJaxRL style; ``rcpo_jax.make_train(cfg)`` builds the config's env by name).

    ``jax.jit(train)(key)`` runs the whole training as one compiled program;
    ``jax.vmap(train)(keys)`` trains several seeds at once. Metrics are ``[num_iterations]`` arrays.
    """
    return make_trainer(cfg, env).train
