"""The learner's update of one iteration: ``num_epochs`` passes over the iteration's transitions,
each shuffled into ``num_minibatches`` minibatches, one actor and one critic Adam step per
minibatch (PPO's surrogate and value regression, ``rcpo_jax.core.losses``).

``make_sgd`` builds the one function ``train_step`` calls; the pieces it is made of are the
small functions below. Shapes: ``U`` unrolls of ``T`` steps of ``B`` envs per device give
``N = U T B`` transitions, split into ``M`` minibatches of ``N / M``.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, NamedTuple, Tuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.lagrange import project_actor_params
from rcpo_jax.core.losses import actor_loss, critic_loss
from rcpo_jax.core.networks import ActorCritic
from rcpo_jax.core.parallel import DataParallel
from rcpo_jax.core.rollout import normalize
from rcpo_jax.core.types import LearnerState, Transition

Metrics = Dict[str, jax.Array]

MIN_ACTOR_STEP_SCALE = 0.01
"""The KL-adaptive rate's floor, as a fraction of ``actor_lr`` (rsl_rl bounds its rate to a
hundredth of its usual 1e-3): the actor never stops learning."""


class Minibatch(NamedTuple):
    """Flattened transitions for the SGD steps, ``[N, ...]`` (``[M, N / M, ...]`` stacked as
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
      advantages, targets: ``[U, T, B]``.
    """
    batch = Minibatch(normalized_obs, data.raw_action, data.log_prob, advantages, targets)
    num_transitions = advantages.size
    return jax.tree.map(lambda x: x.reshape((num_transitions,) + x.shape[3:]), batch)


def shuffled_minibatches(batch: Minibatch, key: jax.Array, num_minibatches: int) -> Minibatch:
    """``batch`` (``[N, ...]``) permuted by ``key`` and cut into ``[M, N / M, ...]``."""
    num_transitions = batch.advantage.shape[0]
    permutation = jax.random.permutation(key, num_transitions)
    return jax.tree.map(
        lambda x: x[permutation].reshape((num_minibatches, num_transitions // num_minibatches) + x.shape[1:]), batch
    )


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
    """Returns ``sgd(learner, data, advantages, targets, sgd_key, epoch_key) -> (learner,
    diagnostics)``, the learner's update of one iteration.

    ``learner`` is a ``LearnerState`` whose normaliser is the iteration's (already updated);
    ``data`` the ``Transition`` ``[U, T, B, ...]``, ``advantages`` and ``targets`` ``[U, T, B]``.
    It returns the learner after ``cfg.num_epochs`` x ``cfg.num_minibatches`` steps and the
    ``{name: []}`` means of the losses' diagnostics over those steps and the devices (a
    non-finite loss in any step makes its mean non-finite).
    """

    def minibatch_update(carry: SGDCarry, minibatch: Minibatch) -> Tuple[SGDCarry, Metrics]:
        """One actor and one critic Adam step on a ``[N / M, ...]`` minibatch: the carry with
        the new learner and key (its ``diagnostic_sums`` as they were), and the losses'
        ``{name: []}`` diagnostics."""
        learner = carry.learner
        key, entropy_key = jax.random.split(carry.key)
        with jax.named_scope("actor_gradient"):
            (actor_value, actor_info), actor_grads = jax.value_and_grad(actor_loss, has_aux=True)(
                learner.actor_params,
                networks,
                minibatch.normalized_obs,
                minibatch.raw_action,
                minibatch.log_prob,
                minibatch.advantage,
                par.device_key(entropy_key),
                cfg.clip_epsilon,
                cfg.entropy_cost,
                cfg.normalize_advantage,
                par,
            )
            # Gradients averaged before the update: the global minibatch's gradient, and the
            # same Adam state on every device.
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
        with jax.named_scope("critic_gradient"):
            (critic_value, critic_info), critic_grads = jax.value_and_grad(critic_loss, has_aux=True)(
                learner.critic_params, networks, minibatch.normalized_obs, minibatch.value_target
            )
            critic_grads = par.mean(critic_grads)
        with jax.named_scope("critic_adam"):
            critic_params, critic_opt_state = adam_step(
                critic_optimizer, critic_grads, learner.critic_opt_state, learner.critic_params
            )
        info = {**actor_info, **critic_info, "actor_loss": actor_value, "critic_loss": critic_value}
        learner = learner.replace(
            actor_params=actor_params,
            critic_params=critic_params,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            actor_step_scale=step_scale,
        )
        return carry.replace(learner=learner, key=key), info

    def sgd_step(carry: SGDCarry, minibatch: Minibatch) -> Tuple[SGDCarry, None]:
        """``minibatch_update`` with its diagnostics added to the carry's sums."""
        carry_after, info = minibatch_update(carry, minibatch)
        # Summed in the carry, not stacked as scan outputs: one small add per minibatch step
        # instead of one buffer write per diagnostic (a kernel each on a GPU).
        return carry_after.replace(diagnostic_sums=jax.tree.map(jnp.add, carry.diagnostic_sums, info)), None

    def zero_diagnostics(carry: SGDCarry, batch: Minibatch) -> Metrics:
        """``{name: 0.}`` for every diagnostic the losses return, found by tracing one minibatch
        update (nothing runs), so a diagnostic added to a loss needs no list kept beside it."""
        minibatch_size = batch.advantage.shape[0] // cfg.num_minibatches
        one_minibatch = jax.tree.map(lambda x: jax.ShapeDtypeStruct((minibatch_size,) + x.shape[1:], x.dtype), batch)
        _, info = jax.eval_shape(minibatch_update, carry, one_minibatch)
        # float32 sums whatever the loss dtype (a bfloat16 critic): hundreds of steps are added
        return jax.tree.map(lambda x: jnp.zeros(x.shape, jnp.float32), info)

    def sgd_epoch(carry: SGDCarry, key: jax.Array, batch: Minibatch) -> Tuple[SGDCarry, None]:
        """One pass over ``batch`` (``[N, ...]``) in ``M`` shuffled minibatch steps."""
        # Sharded, each device shuffles its own transitions (its own key), so a minibatch is
        # 1/N of it from every device: a stratified sample of the global batch. On one device
        # (or a mesh of one) this is the unsharded shuffle.
        with jax.named_scope("shuffle"):
            minibatches = shuffled_minibatches(batch, par.device_key(key), cfg.num_minibatches)
        return jax.lax.scan(sgd_step, carry, minibatches)

    def sgd(
        learner: LearnerState,
        data: Transition,
        advantages: jax.Array,
        targets: jax.Array,
        sgd_key: jax.Array,
        epoch_key: jax.Array,
    ) -> Tuple[LearnerState, Metrics]:
        normalized_obs = normalize(data.obs, learner.normalizer, cfg.normalize_observations)
        batch = flat_batch(data, normalized_obs, advantages, targets)
        carry = SGDCarry(learner=learner, key=sgd_key, diagnostic_sums={})
        carry = carry.replace(diagnostic_sums=zero_diagnostics(carry, batch))
        with jax.named_scope("sgd"):
            carry, _ = jax.lax.scan(
                lambda c, k: sgd_epoch(c, k, batch), carry, jax.random.split(epoch_key, cfg.num_epochs)
            )
        # means over the epochs' minibatch steps (and the devices)
        return carry.learner, par.mean(jax.tree.map(lambda x: x / cfg.sgd_updates_per_iteration, carry.diagnostic_sums))

    return sgd
