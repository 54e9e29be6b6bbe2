"""The per-update non-finite guard: which parts of an update must be finite, their flags, and
the update dropped (the state kept at the last good one) when any flag fires.

``GUARDED_NAMES`` is the one list of the guard's metric names: the host loop stops on them
(``host.runner``), checkpoints refuse a state they would flag (``host.checkpoint``) and the logs
group them (``host.logs``).
"""

from __future__ import annotations

from typing import Any, Dict, Mapping, Optional, Tuple

import jax
import jax.numpy as jnp

from rcpo_jax.core.parallel import DataParallel
from rcpo_jax.core.types import TrainState, state_field

NONFINITE_PREFIX = "nonfinite_"
GUARDED_STATE_FIELDS: Tuple[Tuple[str, Tuple[str, ...]], ...] = (
    ("actor_params", ("learner.actor_params",)),
    ("critic_params", ("learner.critic_params",)),
    ("actor_opt_state", ("learner.actor_opt_state",)),
    ("critic_opt_state", ("learner.critic_opt_state",)),
    ("lambda_opt_state", ("multiplier.opt_state", "multiplier.adam_state")),
    ("lambda", ("multiplier.value", "multiplier.integral", "multiplier.gap_scale")),
    ("normalizer", ("learner.normalizer",)),
    ("episode_stats", ("envs.episode_stats",)),
    ("constraint_estimate", ("last_constraint_estimate",)),
)
"""``(part, TrainState field paths)`` the per-update guard checks after every update (dotted
paths, ``types.state_field``): everything a checkpoint must hold finite
(``checkpoints.nonfinite_fields``) except the constant ``multiplier.cost_limit``."""
GUARDED_LOSSES = ("actor_loss", "critic_loss")
GUARDED_NAMES: Tuple[str, ...] = tuple(
    f"{NONFINITE_PREFIX}{part}" for part in GUARDED_LOSSES + tuple(p for p, _ in GUARDED_STATE_FIELDS)
)
"""The metric names of the guard's flags (``nonfinite_flags``), in the order they are reported."""
ENV_NONFINITE_METRICS = ("nonfinite_env_resets", "nonfinite_reward_steps", "nonfinite_cost_steps")
"""Per-iteration counts of env steps reset as non-finite (``rollout.ResetNonfiniteEnvs``): all of
them, and those whose reward, and whose cost, was the non-finite part (physics finite)."""


def env_nonfinite_failure(row: Mapping[str, Any], env: str, steps: int, max_resets: float) -> Optional[str]:
    """Why the iteration of the metrics ``row`` fails the run for what its env returned, or ``None``.

    A non-finite (NaN, inf or float32-overflowing) reward or cost from an env with finite
    physics is an error of the env at any count: the reset hides it from the losses, so the run
    would otherwise report J_C of the episodes that stayed finite (or none) as its result. Resets
    for non-finite physics (a diverged simulation) are tolerated up to ``max_resets`` x ``steps``
    (the iteration's env steps; ``RCPOConfig.max_nonfinite_resets``).
    """
    resets, rewards, costs = (int(row.get(name) or 0) for name in ENV_NONFINITE_METRICS)
    where = f"of the {steps} env steps of update {int(row['iteration'])}"
    bad = [f"{field} in {count}" for field, count in (("reward", rewards), ("cost", costs)) if count]
    if bad:
        return f"env {env!r} returned a non-finite (NaN, inf or float32-overflowing) {' and '.join(bad)} {where}"
    if resets > max_resets * steps:  # no reward or cost: every reset is a diverged simulation
        return (
            f"env {env!r}: {resets} {where} were reset for non-finite physics or observations, more "
            f"than max_nonfinite_resets={max_resets:g} of them"
        )
    return None


def _any_nonfinite(tree) -> jax.Array:
    """``bool []``: whether any floating-point leaf of ``tree`` holds a NaN or inf."""
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]
    if not leaves:
        return jnp.zeros((), bool)
    return ~jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def nonfinite_flags(losses: Dict[str, jax.Array], state: TrainState) -> Dict[str, jax.Array]:
    """The per-update non-finite guard.

    Args:
      losses: the update's ``actor_loss`` and ``critic_loss`` (``[]`` each, means over its SGD
        steps, so one non-finite step makes them non-finite); other entries are ignored.
      state: the ``TrainState`` the update produced (one device's view when data-parallel).

    Returns:
      ``{name: bool []}`` for every name of ``GUARDED_NAMES``: true where that loss, or any
      floating-point leaf of the state fields of ``GUARDED_STATE_FIELDS`` (parameters, each
      optimizer state, lambda and its integral, the normaliser, the running episode sums, the
      J_C estimate), is NaN or inf.
    """
    flags = {f"{NONFINITE_PREFIX}{name}": ~jnp.isfinite(losses[name]) for name in GUARDED_LOSSES}
    for part, fields in GUARDED_STATE_FIELDS:
        flags[f"{NONFINITE_PREFIX}{part}"] = _any_nonfinite([state_field(state, f) for f in fields])
    return flags


def guard_update(
    state: TrainState, proposed: TrainState, losses: Dict[str, jax.Array], par: DataParallel = DataParallel()
) -> Tuple[TrainState, Dict[str, jax.Array], jax.Array]:
    """Keeps ``proposed`` (the state an update produced) only if every guarded part is finite.

    Non-finite values are caught on the device: the state stays at the last good one (the host
    loop stops on the flags) rather than carrying NaNs forward. Flags are combined over the
    devices, so every device keeps or drops the update alike.

    Args:
      state: the state before the update.
      proposed: the state after it.
      losses: the update's ``actor_loss`` and ``critic_loss`` (``[]`` each).
      par: the data-parallel axis the flags are combined over.

    Returns:
      ``(next state, {name: bool []} for every name of GUARDED_NAMES, update_ok bool [])``.
    """
    nonfinite = nonfinite_flags(losses, proposed)
    combined = par.sum(jnp.stack(list(nonfinite.values())).astype(jnp.int32)) > 0
    nonfinite = dict(zip(nonfinite, combined))
    update_ok = ~jnp.any(combined)
    kept = jax.tree.map(lambda new, old: jnp.where(update_ok, new, old), proposed, state)
    return kept, nonfinite, update_ok
