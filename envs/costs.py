"""Per-step penalty functions c(s, a, s') computed on the device.

A cost function has the signature ``cost_fn(state, action, next_state) -> c`` where ``state`` and
``next_state`` are unbatched ``brax.envs.State`` values (before and after the step), ``action`` is
the unbatched action given to ``env.step`` and ``c`` is a float32 scalar. It must be jittable: it
runs inside the vmapped, jitted environment step, never on the host.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

COST_KEY = "cost"
"""The ``state.info`` key holding the per-step penalty c_t: the custom-env contract of rcpo-jax."""

CostFn = Callable[[object, jax.Array, object], jax.Array]
PositionFn = Callable[[object], jax.Array]
"""``position_fn(pipeline_state) -> [2]`` world (x, y) of the point whose speed is constrained."""


def crater_cost(state, action: jax.Array, next_state) -> jax.Array:
    """``[]`` 1.0 on the step that drives into a crater, else 0: the ``fell_in_crater`` metric
    of the grid worlds that have craters (``MarsRover``, ``RiskyChain``; the episode ends there)."""
    del state, action
    return next_state.metrics["fell_in_crater"].astype(jnp.float32)


def torque_cost(state, action: jax.Array, next_state) -> jax.Array:
    """Average absolute torque command over the actuators (the RCPO paper's MuJoCo penalty).

    Args:
      state: unbatched env state before the step (unused).
      action: ``[action_size]`` actuator commands; clipped to [-1, 1], the range the actuators
        apply, so an out-of-range command is charged for the torque it actually produces.
      next_state: unbatched env state after the step (unused).

    Returns:
      ``[]`` float32, ``mean_i |clip(a_i, -1, 1)|``, in [0, 1].
    """
    del state, next_state
    return jnp.mean(jnp.abs(jnp.clip(action, -1.0, 1.0))).astype(jnp.float32)


# Where each Brax env measures its forward velocity (its reward's velocity term): the velocity
# cost uses the same point so that the constrained speed is exactly the one the reward pushes up.


def torso_xy(pipeline_state) -> jax.Array:
    """``[2]`` world (x, y) of the first body's frame (the torso), as Brax's Ant, HalfCheetah,
    Hopper and Walker2d use for their forward reward."""
    return pipeline_state.x.pos[0, :2]


def center_of_mass_xy(pipeline_state) -> jax.Array:
    """``[2]`` world (x, y) of the whole-body centre of mass, as Brax's and Gymnasium's Humanoid use.

    ``subtree_com[0]`` is the centre of mass of the world body's subtree, i.e. of every body (the
    world itself has no mass); MJX computes it with the body frames in the same kinematics pass.
    """
    return pipeline_state.subtree_com[0, :2]


def root_slide_xy(pipeline_state) -> jax.Array:
    """``[2]`` the two root slide joints (qpos[0:2]), as Brax's and Gymnasium's Swimmer use."""
    return pipeline_state.q[:2]


def step_speed(state, next_state, position_fn: PositionFn, planar: bool) -> jax.Array:
    """Speed over one env step from the position change, as Brax and Safety-Gymnasium compute it.

    The step duration is read from the physics clock (``pipeline_state.time``, which MJX advances
    by ``n_frames * opt.timestep`` per env step), so the cost needs no env handle and stays right
    when ``n_frames`` is overridden.

    Args:
      state: unbatched env state before the step.
      next_state: unbatched env state after the step.
      position_fn: ``pipeline_state -> [2]`` point whose displacement is measured.
      planar: True for the planar speed ``sqrt(vx^2 + vy^2)``, False for the signed ``vx``.

    Returns:
      ``[]`` float32 speed in m/s (signed when not planar: running backwards is never charged).
    """
    before, after = state.pipeline_state, next_state.pipeline_state
    dt = after.time - before.time
    velocity = (position_fn(after) - position_fn(before)) / dt
    speed = jnp.sqrt(jnp.sum(velocity * velocity)) if planar else velocity[0]
    return speed.astype(jnp.float32)


def velocity_cost(
    state, action: jax.Array, next_state, *, threshold: float, position_fn: PositionFn, planar: bool
) -> jax.Array:
    """Safety-Gymnasium's velocity penalty: 1 when the step's speed exceeds ``threshold``, else 0.

    Args:
      state: unbatched env state before the step.
      action: the step's action (unused).
      next_state: unbatched env state after the step.
      threshold: the speed limit in m/s (strict ``>``, as Safety-Gymnasium).
      position_fn, planar: see ``step_speed``.

    Returns:
      ``[]`` float32 in {0, 1}.
    """
    del action
    speed = step_speed(state, next_state, position_fn, planar)
    return (speed > threshold).astype(jnp.float32)


def make_velocity_cost(threshold: float, position_fn: PositionFn, planar: bool) -> CostFn:
    """Returns the jittable ``cost_fn(state, action, next_state) -> []`` of ``velocity_cost``."""
    return functools.partial(velocity_cost, threshold=float(threshold), position_fn=position_fn, planar=bool(planar))
