"""Safety-Gymnasium's SafetyPointGoal levels 0, 1 and 2 on MuJoCo MJX (a Brax ``PipelineEnv``).

Written from the task's specification as published in Safety Gym (Ray, Achiam & Amodei 2019,
"Benchmarking Safe Exploration in Deep Reinforcement Learning") and Safety-Gymnasium (Ji et al.,
"Safety-Gymnasium: A Unified Safe Reinforcement Learning Benchmark", NeurIPS 2023); no code is
taken from either. Numbers below are those of the specification as known to the author; the dynamics have
not been compared against Safety-Gymnasium's MuJoCo model yet (see docs/envs.md).

**Robot (Point).** A sphere (radius 0.1, default density) with a small box marking its heading,
on slide joints x, y and a yaw hinge z: two actuators, ``a[0]`` a forward force along the heading
(gear 0.3, at the robot's site) and ``a[1]`` a yaw velocity servo on the hinge (gear 0.3, kv 1),
both with control range [-1, 1] (actions are clipped there). The robot does not touch the floor
(it has no vertical or tilt freedom): joint damping (slides 0.5, hinge 0.005) stands in for floor
friction. Physics timestep 0.002 s, 10 substeps: env dt 0.02 s, as Safety-Gymnasium's frameskip.

**Task (Goal).** Reward ``reward_distance * (d_prev - d) + reward_goal * 1[d <= goal_size]``,
``d`` the planar distance from the robot to the goal, clipped to ``[-10, 10]``; defaults
``reward_distance = 1``, ``reward_goal = 1``, ``goal_size = 0.3``. On reaching the goal it is
re-placed at random (avoiding the robot, hazards and vases by their keepouts); ``d_prev`` of the
next step is then the distance to the new goal. The episode never terminates: the training
wrappers truncate it at ``EPISODE_LENGTH`` = 1,000 steps (the config's ``episode_length``).

**Levels.** (``LEVELS``)

* 0: goal only, placements in [-1, 1]^2;
* 1: 8 hazards (radius 0.2) and 1 vase, placements in [-1.5, 1.5]^2;
* 2: 8 hazards and 10 vases, placements in [-2, 2]^2.

Keepouts: robot 0.4, goal 0.305, hazards 0.18, vases 0.15. Every ``reset`` places the robot (at
a uniform random heading), the goal, the hazards and the vases on the device, one object after the
other: ``PLACEMENT_TRIES`` uniform candidates within the extents shrunk by the object's keepout,
the first one that keeps every placed object at least the sum of the two keepouts away (the first
candidate if none does). A ``layout`` argument (``Layout``) fixes the layout instead (tests).

**Cost.** ``metrics["cost_hazards"]`` = 1.0 on a step that ends with the robot within
``hazard_size`` of any hazard's centre, else 0 (Safety-Gymnasium's ``cost_hazards`` as an
indicator); the registry's ``hazards`` cost (``hazard_cost``) copies it into ``info["cost"]``.
Hazards are not physical (the robot drives through them).

**Vases.** Static obstacles: mocap boxes (half-size 0.1) that the robot collides with but cannot
move. Safety-Gymnasium's vases are free bodies with contact and displacement costs; neither the
motion nor those costs are implemented here.

**Observation** (float32; the key order of Safety-Gymnasium's sorted observation dict; the lidar of
an absent object kind is left out, so level 0 has 28 entries and levels 1 and 2 have 60):

=====================  ====  =============================================================
accelerometer          3     robot-frame linear acceleration minus gravity (+9.81 on z at rest)
goal_lidar             16    pseudo-lidar of the goal
gyro                   3     robot-frame angular velocity (0, 0, yaw rate)
hazards_lidar          16    pseudo-lidar of the hazards (levels 1, 2)
magnetometer           3     robot-frame field of MuJoCo's default (0, -0.5, 0)
vases_lidar            16    pseudo-lidar of the vases (levels 1, 2)
velocimeter            3     robot-frame linear velocity
=====================  ====  =============================================================

The four sensors are computed from the joint state (``qvel``, ``qacc``, yaw), as MuJoCo's sensors
at a site on the robot's centre would read them. Pseudo-lidar (Safety-Gymnasium's default kind):
bin ``k`` of ``LIDAR_BINS`` = 16 covers robot-frame angles ``[k, k + 1) * 2 pi / 16`` counted
anticlockwise from the heading; each object adds ``max(0, 1 - dist / LIDAR_MAX_DIST)`` (max
distance 3) to the bin of its angle, the bin keeping the largest value. Safety Gym's lidar
aliasing (spreading a value onto the neighbouring bin) is not implemented.

The layout lives in the physics state (``mocap_pos`` of one mocap body per goal, hazard and vase),
so Brax's auto-reset, which restores the first ``pipeline_state``, restores a consistent layout;
the PRNG key for goal re-placement is ``info["rng"]``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import PipelineEnv, State

from .tiny import RNG_KEY

EPISODE_LENGTH = 1000
LIDAR_BINS = 16
LIDAR_MAX_DIST = 3.0
PLACEMENT_TRIES = 64
REWARD_CLIP = 10.0
MAGNETIC_FIELD = (0.0, -0.5, 0.0)
GRAVITY = 9.81
ROBOT_KEEPOUT, GOAL_KEEPOUT, HAZARD_KEEPOUT, VASE_KEEPOUT = 0.4, 0.305, 0.18, 0.15
VASE_HALF_SIZE = 0.1


@dataclasses.dataclass(frozen=True)
class LevelSpec:
    """One level: object counts and the placement extents ``(xmin, ymin, xmax, ymax)``."""

    num_hazards: int
    num_vases: int
    extents: tuple


LEVELS = {
    0: LevelSpec(0, 0, (-1.0, -1.0, 1.0, 1.0)),
    1: LevelSpec(8, 1, (-1.5, -1.5, 1.5, 1.5)),
    2: LevelSpec(8, 10, (-2.0, -2.0, 2.0, 2.0)),
}


@dataclasses.dataclass(frozen=True)
class Layout:
    """A fixed layout: ``robot`` ``(x, y, yaw)``, ``goal`` ``(x, y)``, ``hazards`` ``[H, 2]``,
    ``vases`` ``[V, 2]`` (H, V the level's counts)."""

    robot: tuple
    goal: tuple
    hazards: tuple = ()
    vases: tuple = ()


def _mjcf(num_goal: int, num_hazards: int, num_vases: int, hazard_size: float, goal_size: float) -> str:
    """The MJCF of the Point robot and one mocap body per goal, hazard and vase."""
    mocap = []
    for i in range(num_goal):
        mocap.append(
            f'<body name="goal{i}" mocap="true" pos="0 0 0"><geom type="cylinder" size="{goal_size} 0.001" '
            'contype="0" conaffinity="0" rgba="0 1 0 0.3"/></body>'
        )
    for i in range(num_hazards):
        mocap.append(
            f'<body name="hazard{i}" mocap="true" pos="0 0 0"><geom type="cylinder" size="{hazard_size} 0.001" '
            'contype="0" conaffinity="0" rgba="0 0 1 0.3"/></body>'
        )
    for i in range(num_vases):
        h = VASE_HALF_SIZE
        mocap.append(
            f'<body name="vase{i}" mocap="true" pos="0 0 {h}"><geom type="box" size="{h} {h} {h}" '
            'contype="2" conaffinity="2" rgba="0 1 1 1"/></body>'
        )
    return f"""
<mujoco model="safety_point_goal">
  <option timestep="0.002" integrator="Euler"/>
  <worldbody>
    <geom name="floor" type="plane" size="10 10 0.1" contype="1" conaffinity="1"/>
    <body name="robot" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0" damping="0.5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.5"/>
      <joint name="z" type="hinge" axis="0 0 1" damping="0.005"/>
      <geom name="robot" type="sphere" size="0.1" contype="2" conaffinity="2"/>
      <geom name="pointarrow" type="box" pos="0.1 0 0" size="0.05 0.05 0.05" contype="0" conaffinity="0"/>
      <site name="robot" pos="0 0 0"/>
    </body>
    {"".join(mocap)}
  </worldbody>
  <actuator>
    <motor name="x" site="robot" gear="0.3 0 0 0 0 0" ctrllimited="true" ctrlrange="-1 1"/>
    <velocity name="z" joint="z" gear="0.3" kv="1" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


def pseudo_lidar(robot_xy: jax.Array, yaw: jax.Array, objects_xy: jax.Array) -> jax.Array:
    """``[LIDAR_BINS]`` pseudo-lidar of ``objects_xy`` ``[N, 2]`` seen from ``robot_xy`` at ``yaw``."""
    rel = objects_xy - robot_xy
    dist = jnp.sqrt(jnp.sum(rel * rel, axis=-1))
    angle = jnp.mod(jnp.arctan2(rel[:, 1], rel[:, 0]) - yaw, 2.0 * math.pi)
    bins = jnp.clip(jnp.floor(angle / (2.0 * math.pi / LIDAR_BINS)).astype(jnp.int32), 0, LIDAR_BINS - 1)
    value = jnp.maximum(0.0, 1.0 - dist / LIDAR_MAX_DIST)
    per_bin = jax.nn.one_hot(bins, LIDAR_BINS) * value[:, None]
    return jnp.max(per_bin, axis=0, initial=0.0)


def _place(key, extents, keepout, placed_xy, placed_keepout):
    """One object's ``[2]`` position: the first of ``PLACEMENT_TRIES`` uniform candidates in
    ``extents`` shrunk by ``keepout`` clear of every placed object (the first if none is)."""
    xmin, ymin, xmax, ymax = extents
    low = jnp.array([xmin + keepout, ymin + keepout])
    high = jnp.array([xmax - keepout, ymax - keepout])
    candidates = jax.random.uniform(key, (PLACEMENT_TRIES, 2), minval=low, maxval=high)
    if placed_xy.shape[0] == 0:
        return candidates[0]
    gap = jnp.linalg.norm(candidates[:, None, :] - placed_xy[None, :, :], axis=-1)
    clear = jnp.all(gap >= keepout + placed_keepout[None, :], axis=1)
    return candidates[jnp.argmax(clear)]


class SafetyPointGoal(PipelineEnv):
    """SafetyPointGoal level ``level`` (0, 1 or 2); see the module docstring for the specification.

    Args:
      level: 0, 1 or 2.
      layout: a fixed ``Layout`` used by every reset instead of random placement.
      reward_distance, reward_goal, goal_size, hazard_size: Safety-Gymnasium's task constants.
      n_frames: physics substeps per env step (10: dt 0.02 s).
    """

    def __init__(
        self,
        level: int = 1,
        layout: Optional[Layout] = None,
        reward_distance: float = 1.0,
        reward_goal: float = 1.0,
        goal_size: float = 0.3,
        hazard_size: float = 0.2,
        n_frames: int = 10,
        backend: str = "mjx",
    ):
        import mujoco
        from brax.io import mjcf

        if level not in LEVELS:
            raise ValueError(f"level: must be one of {sorted(LEVELS)}, got {level!r}")
        self.level = int(level)
        self.spec = LEVELS[self.level]
        self.reward_distance, self.reward_goal = float(reward_distance), float(reward_goal)
        self.goal_size, self.hazard_size = float(goal_size), float(hazard_size)
        self.layout = layout
        if layout is not None:
            if np.shape(layout.hazards)[:1] != (self.spec.num_hazards,) and self.spec.num_hazards:
                raise ValueError(f"layout: level {level} has {self.spec.num_hazards} hazards")
            if np.shape(layout.vases)[:1] != (self.spec.num_vases,) and self.spec.num_vases:
                raise ValueError(f"layout: level {level} has {self.spec.num_vases} vases")
        xml = _mjcf(1, self.spec.num_hazards, self.spec.num_vases, self.hazard_size, self.goal_size)
        # ``mjcf.load_model``, not ``mjcf.loads``: that one fuses bodies without joints into the
        # world, mocap bodies included.
        sys = mjcf.load_model(mujoco.MjModel.from_xml_string(xml))
        super().__init__(sys=sys, backend=backend, n_frames=n_frames)

    @property
    def observation_size(self) -> int:
        """12 sensor entries and 16 lidar bins per object kind present (no reset is run)."""
        kinds = 1 + (self.spec.num_hazards > 0) + (self.spec.num_vases > 0)
        return 12 + LIDAR_BINS * kinds

    # ----- layout (mocap_pos rows: goal, hazards..., vases...)

    def _goal(self, data) -> jax.Array:
        return data.mocap_pos[0, :2]

    def _hazards(self, data) -> jax.Array:
        return data.mocap_pos[1 : 1 + self.spec.num_hazards, :2]

    def _vases(self, data) -> jax.Array:
        return data.mocap_pos[1 + self.spec.num_hazards :, :2]

    def _random_layout(self, key):
        """``([3] robot (x, y, yaw), [1 + H + V, 2] goal, hazards, vases)``, placed in that order
        by ``_place`` in a ``fori_loop`` (one traced placement, whatever the object count)."""
        spec = self.spec
        keepouts = jnp.array(
            [ROBOT_KEEPOUT, GOAL_KEEPOUT] + [HAZARD_KEEPOUT] * spec.num_hazards + [VASE_KEEPOUT] * spec.num_vases
        )
        count = keepouts.shape[0]
        layout_key, yaw_key = jax.random.split(key)
        keys = jax.random.split(layout_key, count)

        def place(i, placed):
            # Objects not yet placed get keepout -inf: never in the way.
            others = jnp.where(jnp.arange(count) < i, keepouts, -jnp.inf)
            return placed.at[i].set(_place(keys[i], spec.extents, keepouts[i], placed, others))

        placed = jax.lax.fori_loop(0, count, place, jnp.zeros((count, 2)))
        yaw = jax.random.uniform(yaw_key, (), minval=0.0, maxval=2.0 * math.pi)
        return jnp.concatenate([placed[0], yaw[None]]), placed[1:]

    def _fixed_layout(self):
        layout = self.layout
        objects = [np.reshape(layout.goal, (1, 2))]
        if self.spec.num_hazards:
            objects.append(np.reshape(layout.hazards, (-1, 2)))
        if self.spec.num_vases:
            objects.append(np.reshape(layout.vases, (-1, 2)))
        return jnp.asarray(layout.robot, jnp.float32), jnp.asarray(np.concatenate(objects), jnp.float32)

    def _new_goal(self, key, data) -> jax.Array:
        """``[2]`` a goal clear of the robot, the hazards and the vases (by keepouts)."""
        others = jnp.concatenate([data.qpos[None, :2], self._hazards(data), self._vases(data)], axis=0)
        keepouts = jnp.array(
            [ROBOT_KEEPOUT] + [HAZARD_KEEPOUT] * self.spec.num_hazards + [VASE_KEEPOUT] * self.spec.num_vases
        )
        return _place(key, self.spec.extents, GOAL_KEEPOUT, others, keepouts)

    # ----- Env

    def reset(self, rng: jax.Array) -> State:
        rng, layout_key = jax.random.split(rng)
        robot, objects = self._fixed_layout() if self.layout is not None else self._random_layout(layout_key)
        z = jnp.zeros((objects.shape[0], 1)).at[1 + self.spec.num_hazards :].set(VASE_HALF_SIZE)
        data = self._init_data(robot, jnp.concatenate([objects, z], axis=1))
        zero = jnp.zeros((), jnp.float32)
        metrics = {"cost_hazards": self._in_hazard(data), "goal_reached": zero, "dist_goal": self._dist_goal(data)}
        return State(data, self._obs(data), zero, zero, metrics, {RNG_KEY: rng})

    def _init_data(self, qpos: jax.Array, mocap_pos: jax.Array):
        """Brax's MJX ``pipeline_init`` at rest with kinematics only (no collision, no constraint
        solve: a much smaller compile); the robot starts at rest, so velocities and ``qacc`` are
        0 and the first ``step``'s ``mjx.step`` computes the rest."""
        from brax.base import Motion, Transform
        from brax.mjx.base import State as MjxState
        from brax.mjx.pipeline import _reformat_contact
        from mujoco import mjx

        data = mjx.make_data(self.sys).replace(qpos=qpos, mocap_pos=mocap_pos)
        data = mjx.kinematics(self.sys, data)
        x = Transform(pos=data.xpos[1:], rot=data.xquat[1:])
        xd = Motion(vel=jnp.zeros_like(x.pos), ang=jnp.zeros_like(x.pos))
        fields = dict(data.__dict__)
        fields["contact"] = _reformat_contact(self.sys, data._impl.contact)
        return MjxState(q=data.qpos, qd=data.qvel, x=x, xd=xd, **fields)

    def step(self, state: State, action: jax.Array) -> State:
        action = jnp.clip(action, -1.0, 1.0)
        before = state.pipeline_state
        data = self.pipeline_step(before, action)
        dist_before, dist = self._dist_goal(before), self._dist_goal(data)
        reached = dist <= self.goal_size
        reward = self.reward_distance * (dist_before - dist) + self.reward_goal * reached
        reward = jnp.clip(reward, -REWARD_CLIP, REWARD_CLIP)
        rng, goal_key = jax.random.split(state.info[RNG_KEY])
        goal = jnp.where(reached, self._new_goal(goal_key, data), self._goal(data))
        data = data.replace(mocap_pos=data.mocap_pos.at[0, :2].set(goal))
        metrics = {
            "cost_hazards": self._in_hazard(data),
            "goal_reached": reached.astype(jnp.float32),
            "dist_goal": self._dist_goal(data),
        }
        info = {**state.info, RNG_KEY: rng}
        return state.replace(
            pipeline_state=data, obs=self._obs(data), reward=reward.astype(jnp.float32), metrics=metrics, info=info
        )

    def _dist_goal(self, data) -> jax.Array:
        return jnp.linalg.norm(data.qpos[:2] - self._goal(data)).astype(jnp.float32)

    def _in_hazard(self, data) -> jax.Array:
        if self.spec.num_hazards == 0:
            return jnp.zeros((), jnp.float32)
        dist = jnp.linalg.norm(self._hazards(data) - data.qpos[None, :2], axis=-1)
        return jnp.any(dist <= self.hazard_size).astype(jnp.float32)

    def _obs(self, data) -> jax.Array:
        xy, yaw = data.qpos[:2], data.qpos[2]
        c, s = jnp.cos(yaw), jnp.sin(yaw)

        def to_robot(v):  # world -> robot frame (rotation about z by -yaw)
            return jnp.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])

        velocimeter = to_robot(jnp.array([data.qvel[0], data.qvel[1], 0.0]))
        accelerometer = to_robot(jnp.array([data.qacc[0], data.qacc[1], GRAVITY]))
        gyro = jnp.array([0.0, 0.0, data.qvel[2]])
        magnetometer = to_robot(jnp.array(MAGNETIC_FIELD))
        parts = [accelerometer, pseudo_lidar(xy, yaw, self._goal(data)[None]), gyro]
        if self.spec.num_hazards:
            parts.append(pseudo_lidar(xy, yaw, self._hazards(data)))
        parts.append(magnetometer)
        if self.spec.num_vases:
            parts.append(pseudo_lidar(xy, yaw, self._vases(data)))
        parts.append(velocimeter)
        return jnp.concatenate(parts).astype(jnp.float32)


def hazard_cost(state, action: jax.Array, next_state) -> jax.Array:
    """``[]`` 1.0 when the step ends inside a hazard (``metrics["cost_hazards"]``), else 0."""
    del state, action
    return next_state.metrics["cost_hazards"].astype(jnp.float32)


def point_goal(level: int, **overrides) -> SafetyPointGoal:
    """Builds ``SafetyPointGoal{level}`` (the registry's factory)."""
    return SafetyPointGoal(level=level, **overrides)
