"""The learner's update of one iteration: ``num_epochs`` passes over the iteration's rollout,
each shuffled into ``num_minibatches`` minibatches, one critic and one actor Adam step per
minibatch (value regression and PPO's surrogate, ``rcpo_jax.core.losses``).

``make_sgd`` builds the one function ``train_step`` calls; the pieces it is made of are the
small functions below. Shapes: ``U`` unrolls of ``T`` steps of ``B`` envs per device give
``S = U B`` segments of ``T`` steps (``N = U T B`` transitions), split into ``M`` minibatches.
With ``advantage_refresh`` "minibatch" (Brax's PPO) a minibatch is ``S / M`` whole segments and
its GAE is computed with the critics of that step; with "iteration" it is ``N / M`` shuffled
transitions whose GAE was computed once, before the epochs.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.lagrange import project_actor_params
from rcpo_jax.core.gae import critic_gae, max_truncations_per_env, successor_values
from rcpo_jax.core.losses import actor_loss, critic_loss, value_loss
from rcpo_jax.core.networks import ActorCritic
from rcpo_jax.core.parallel import DataParallel
from rcpo_jax.core.rollout import normalize
from rcpo_jax.core.types import LearnerState, Transition

Metrics = Dict[str, jax.Array]

MIN_ACTOR_STEP_SCALE = 0.01
"""The KL-adaptive rate's floor, as a fraction of ``actor_lr`` (rsl_rl bounds its rate to a
hundredth of its usual 1e-3): the actor never stops learning."""


class Minibatch(NamedTuple):
    """Flattened transitions with their advantages computed before the SGD epochs
    (``advantage_refresh`` "iteration"), ``[N, ...]`` (``[M, N / M, ...]`` stacked as minibatches).

    Attributes:
      normalized_obs: ``[N, obs_size]`` observations through the iteration's normaliser.
      raw_action: ``[N, action_size]`` or ``[N]`` int32, as in ``Transition``.
      log_prob: ``[N]`` behaviour log-probabilities.
      advantage: ``[N]`` the actor's advantages.
      value_target: ``[N, K]`` the critics' regression targets.
    """

    normalized_obs: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array
    advantage: jax.Array
    value_target: jax.Array


class Segments(NamedTuple):
    """Rollout segments (one env's ``T`` consecutive steps each) whose advantages each minibatch
    step computes with the current critics (``advantage_refresh`` "minibatch", as Brax's PPO),
    ``[S, T, ...]`` (``[M, S / M, T, ...]`` stacked as minibatches).

    Attributes:
      normalized_obs, normalized_next_obs: ``[S, T, obs_size]`` s_t and its successor (the final
        observation at an episode end) through the iteration's normaliser.
      raw_action: ``[S, T, action_size]`` or ``[S, T]`` int32; log_prob: ``[S, T]``.
      rewards: ``[S, T, K]`` each critic's (scaled) signal.
      termination, truncation: ``[S, T]``.
    """

    normalized_obs: jax.Array
    normalized_next_obs: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array
    rewards: jax.Array
    termination: jax.Array
    truncation: jax.Array


class CriticSignals(NamedTuple):
    """What the K critics learn from an iteration's rollout (built by ``train.critic_signals``).

    Attributes:
      rewards: ``[U, T, B, K]`` each critic's per-step signal, scaled by ``reward_scaling``.
      terminal_values: ``[K]`` a critic's value after a termination where it bootstraps there.
      bootstrap_terminations: static, K bools (``gae.critic_gae``).
    """

    rewards: jax.Array
    terminal_values: jax.Array
    bootstrap_terminations: Tuple[bool, ...]


@struct.dataclass
class SGDCarry:
    """What the SGD scan carries across minibatch steps.

    Attributes:
      learner: the parameters and Adam states being updated (its normaliser passes through).
      key: PRNG key for the entropy samples.
      diagnostic_sums: ``{name: []}`` running sums of the per-step loss diagnostics.
    """

    learner: LearnerState
    key: jax.Array
    diagnostic_sums: Any


def flat_batch(data: Transition, normalized_obs: jax.Array, advantages: jax.Array, targets: jax.Array) -> Minibatch:
    """The iteration's transitions as one ``[N, ...]`` batch.

    Args:
      data: ``Transition`` ``[U, T, B, ...]``.
      normalized_obs: ``[U, T, B, obs_size]`` ``data.obs`` through the normaliser.
      advantages: ``[U, T, B]``; targets: ``[U, T, B, K]``.
    """
    batch = Minibatch(normalized_obs, data.raw_action, data.log_prob, advantages, targets)
    num_transitions = advantages.size
    return jax.tree.map(lambda x: x.reshape((num_transitions,) + x.shape[3:]), batch)


def segment_batch(
    data: Transition, normalized_obs: jax.Array, normalized_next_obs: jax.Array, rewards: jax.Array
) -> Segments:
    """The iteration's rollout as ``[U B, T, ...]`` segments, one per env and unroll.

    Args:
      data: ``Transition`` ``[U, T, B, ...]``.
      normalized_obs, normalized_next_obs: ``[U, T, B, obs_size]``.
      rewards: ``[U, T, B, K]``.
    """
    batch = Segments(
        normalized_obs,
        normalized_next_obs,
        data.raw_action,
        data.log_prob,
        rewards,
        data.termination,
        data.truncation,
    )
    num_unrolls, steps, num_envs = data.reward.shape
    return jax.tree.map(lambda x: jnp.swapaxes(x, 1, 2).reshape((num_unrolls * num_envs, steps) + x.shape[3:]), batch)


def shuffled_minibatches(batch, key: jax.Array, num_minibatches: int):
    """``batch`` (a ``Minibatch`` or ``Segments`` of ``[N, ...]`` leaves) permuted along its
    first axis by ``key`` and cut into ``[M, N / M, ...]``."""
    num_rows = jax.tree.leaves(batch)[0].shape[0]
    permutation = jax.random.permutation(key, num_rows)
    return jax.tree.map(
        lambda x: x[permutation].reshape((num_minibatches, num_rows // num_minibatches) + x.shape[1:]), batch
    )


def segment_targets(
    critic_values: Callable,
    segments: Segments,
    terminal_values: jax.Array,
    bootstrap_terminations: Tuple[bool, ...],
    max_truncations: int,
    discount: float,
    gae_lambda: float,
) -> Tuple[jax.Array, jax.Array, jax.Array]:
    """The critics' values, GAE advantages and value targets of ``[S, T, ...]`` segments.

    Args:
      critic_values: ``[..., obs] -> [..., K]`` the current critics on normalised observations.
      segments: the minibatch's segments.
      terminal_values, bootstrap_terminations: as for ``gae.critic_gae``.
      max_truncations: static bound on truncations per segment (``max_truncations_per_env``).

    Returns:
      ``(values, advantages, targets)``, ``[S, T, K]`` each; ``values`` carry the gradient of
      ``critic_values``' parameters, advantages and targets are constants.
    """
    time_major = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
    values, next_values = successor_values(
        critic_values,
        time_major(segments.normalized_obs),
        time_major(segments.normalized_next_obs),
        time_major(segments.truncation),
        max_truncations,
    )
    advantages, targets = critic_gae(
        time_major(segments.rewards),
        jax.lax.stop_gradient(values),
        jax.lax.stop_gradient(next_values),
        time_major(segments.termination),
        time_major(segments.truncation),
        terminal_values,
        bootstrap_terminations,
        discount,
        gae_lambda,
    )
    return time_major(values), time_major(advantages), time_major(targets)


def adam_step(optimizer: optax.GradientTransformation, grads, opt_state, params, step_scale=None):
    """``(new params, new optimizer state)`` after one ``optimizer`` step on ``grads``, its update
    multiplied by ``step_scale`` (``[]``; Adam's update is linear in its rate, so this is the step
    at ``step_scale`` x the rate) unless that is None."""
    updates, opt_state = optimizer.update(grads, opt_state, params)
    if step_scale is not None:
        updates = jax.tree.map(lambda u: (step_scale * u).astype(u.dtype), updates)
    return optax.apply_updates(params, updates), opt_state


def adapted_step_scale(step_scale: jax.Array, approx_kl: jax.Array, target_kl: float) -> jax.Array:
    """The KL-adaptive rate of rsl_rl's PPO, as a factor on the actor's configured rate: divided
    by 1.5 when the minibatch's approx_kl exceeds 2 x ``target_kl``, multiplied by 1.5 when it is
    under half of it, and kept in [``MIN_ACTOR_STEP_SCALE``, 1] (never above ``actor_lr``).

    Args:
      step_scale: ``[]`` the factor before this minibatch step.
      approx_kl: ``[]`` KL of the current policy from the behaviour policy on the minibatch.

    Returns:
      ``[]`` the factor of this step.
    """
    grown = jnp.where(approx_kl < 0.5 * target_kl, step_scale * 1.5, step_scale)
    step_scale = jnp.where(approx_kl > 2.0 * target_kl, step_scale / 1.5, grown)
    return jnp.clip(step_scale, MIN_ACTOR_STEP_SCALE, 1.0)


def make_sgd(
    cfg: RCPOConfig,
    networks: ActorCritic,
    actor_optimizer: optax.GradientTransformation,
    critic_optimizer: optax.GradientTransformation,
    par: DataParallel,
) -> Callable:
    """Returns ``sgd(learner, data, signals, policy_advantage, sgd_key, epoch_key) -> (learner,
    diagnostics)``, the learner's update of one iteration.

    ``learner`` is a ``LearnerState`` whose normaliser is the iteration's (already updated);
    ``data`` the ``Transition`` ``[U, T, B, ...]``, ``signals`` its ``CriticSignals``;
    ``policy_advantage`` maps the critics' ``[..., K]`` advantages to the actor's ``[...]``
    (``train.policy_advantage`` at this iteration's lambda). With ``advantage_refresh``
    "minibatch" each minibatch step computes GAE on its segments with the current critics;
    with "iteration" it is computed once, before the epochs. It returns the learner after
    ``cfg.num_epochs`` x ``cfg.num_minibatches`` steps and the ``{name: []}`` means of the losses'
    diagnostics over those steps and the devices (a non-finite loss in any step makes its mean
    non-finite).
    """
    segment_truncations = max_truncations_per_env(cfg.unroll_length, cfg.episode_length, cfg.action_repeat)

    def minibatch_update(carry: SGDCarry, minibatch, signals: CriticSignals, policy_advantage: Callable):
        """One critic and one actor Adam step on a minibatch (``Minibatch`` ``[N / M, ...]`` or
        ``Segments`` ``[S / M, T, ...]``): the carry with the new learner and key (its
        ``diagnostic_sums`` as they were), and the losses' ``{name: []}`` diagnostics."""
        learner = carry.learner
        key, entropy_key = jax.random.split(carry.key)

        def critic_objective(critic_params):
            """The critics' loss, with the actor's ``[n]`` advantages as aux (from the critics as
            they are before this step's update)."""
            if isinstance(minibatch, Minibatch):
                loss, info = critic_loss(critic_params, networks, minibatch.normalized_obs, minibatch.value_target)
                return loss, (
                    minibatch.advantage,
                    minibatch.normalized_obs,
                    minibatch.raw_action,
                    minibatch.log_prob,
                    info,
                )
            values, advantages, targets = segment_targets(
                lambda obs: networks.values(critic_params, obs),
                minibatch,
                signals.terminal_values,
                signals.bootstrap_terminations,
                segment_truncations,
                cfg.discount,
                cfg.gae_lambda,
            )
            flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731  [S, T, ...] -> [S T, ...]
            loss, info = value_loss(flat(values), flat(targets))
            actor_batch = (policy_advantage(flat(advantages)), flat(minibatch.normalized_obs))
            return loss, actor_batch + (flat(minibatch.raw_action), flat(minibatch.log_prob), info)

        with jax.named_scope("critic_gradient"):
            (_, (advantage, obs, raw_action, log_prob, critic_info)), critic_grads = jax.value_and_grad(
                critic_objective, has_aux=True
            )(learner.critic_params)
            # Gradients averaged before the update: the global minibatch's gradient, and the
            # same Adam state on every device.
            critic_grads = par.mean(critic_grads)
        with jax.named_scope("actor_gradient"):
            (actor_value, actor_info), actor_grads = jax.value_and_grad(actor_loss, has_aux=True)(
                learner.actor_params,
                networks,
                obs,
                raw_action,
                log_prob,
                advantage,
                par.device_key(entropy_key),
                cfg.clip_epsilon,
                cfg.entropy_cost,
                cfg.normalize_advantage,
                par,
            )
            actor_grads = par.mean(actor_grads)
        step_scale = learner.actor_step_scale
        if cfg.target_kl is not None:
            step_scale = adapted_step_scale(step_scale, par.mean(actor_info["approx_kl"]), cfg.target_kl)
            actor_info = {**actor_info, "actor_step_scale": step_scale}
        with jax.named_scope("actor_adam"):
            actor_params, actor_opt_state = adam_step(
                actor_optimizer,
                actor_grads,
                learner.actor_opt_state,
                learner.actor_params,
                None if cfg.target_kl is None else step_scale,
            )
            actor_params = project_actor_params(actor_params, cfg.theta_max)
        with jax.named_scope("critic_adam"):
            critic_params, critic_opt_state = adam_step(
                critic_optimizer, critic_grads, learner.critic_opt_state, learner.critic_params
            )
        info = {**actor_info, **critic_info, "actor_loss": actor_value}
        learner = learner.replace(
            actor_params=actor_params,
            critic_params=critic_params,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            actor_step_scale=step_scale,
        )
        return carry.replace(learner=learner, key=key), info

    def sgd(
        learner: LearnerState,
        data: Transition,
        signals: CriticSignals,
        policy_advantage: Callable,
        sgd_key: jax.Array,
        epoch_key: jax.Array,
        iteration_targets: Optional[Tuple[jax.Array, jax.Array]] = None,
    ) -> Tuple[LearnerState, Metrics]:
        """The iteration's update (``make_sgd``); ``iteration_targets``: the ``[U, T, B]``
        advantages and ``[U, T, B, K]`` targets for ``advantage_refresh`` "iteration"."""
        normalized_obs = normalize(data.obs, learner.normalizer, cfg.normalize_observations)
        if iteration_targets is None:
            next_obs = normalize(data.next_obs, learner.normalizer, cfg.normalize_observations)
            batch = segment_batch(data, normalized_obs, next_obs, signals.rewards)
        else:
            batch = flat_batch(data, normalized_obs, *iteration_targets)

        def sgd_step(carry: SGDCarry, minibatch) -> Tuple[SGDCarry, None]:
            """``minibatch_update`` with its diagnostics added to the carry's sums."""
            carry_after, info = minibatch_update(carry, minibatch, signals, policy_advantage)
            # Summed in the carry, not stacked as scan outputs: one small add per minibatch step
            # instead of one buffer write per diagnostic (a kernel each on a GPU).
            return carry_after.replace(diagnostic_sums=jax.tree.map(jnp.add, carry.diagnostic_sums, info)), None

        def sgd_epoch(carry: SGDCarry, key: jax.Array) -> Tuple[SGDCarry, None]:
            """One pass over ``batch`` in ``M`` shuffled minibatch steps."""
            # Sharded, each device shuffles its own rows (its own key), so a minibatch is 1/N of
            # it from every device: a stratified sample of the global batch. On one device (or
            # a mesh of one) this is the unsharded shuffle.
            with jax.named_scope("shuffle"):
                minibatches = shuffled_minibatches(batch, par.device_key(key), cfg.num_minibatches)
            return jax.lax.scan(sgd_step, carry, minibatches)

        carry = SGDCarry(learner=learner, key=sgd_key, diagnostic_sums={})
        # {name: 0.} for every diagnostic, found by tracing one minibatch update (nothing runs),
        # so a diagnostic added to a loss needs no list kept beside it; float32 sums whatever the
        # loss dtype (a bfloat16 critic): hundreds of steps are added.
        one = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct((x.shape[0] // cfg.num_minibatches,) + x.shape[1:], x.dtype), batch
        )
        _, info = jax.eval_shape(lambda c, m: minibatch_update(c, m, signals, policy_advantage), carry, one)
        carry = carry.replace(diagnostic_sums=jax.tree.map(lambda x: jnp.zeros(x.shape, jnp.float32), info))
        with jax.named_scope("sgd"):
            carry, _ = jax.lax.scan(sgd_epoch, carry, jax.random.split(epoch_key, cfg.num_epochs))
        # means over the epochs' minibatch steps (and the devices)
        return carry.learner, par.mean(jax.tree.map(lambda x: x / cfg.sgd_updates_per_iteration, carry.diagnostic_sums))

    return sgd
