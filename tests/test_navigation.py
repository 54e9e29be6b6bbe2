"""Tests of Safety-Gymnasium's SafetyPointGoal levels on MJX (envs/navigation.py).

One jitted, vmapped reset + steps per level, and one jitted drive on a fixed level-1 layout that
passes through a hazard and reaches the goal. Each MJX step compiles in 15-30 s on 2 CPU cores, so
the vmapped runs of levels 1 and 2 are ``slow`` (level 1's jitted step runs unmarked in the drive):
unmarked, the file runs level 0 and the drive.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import math  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from rcpo_jax import envs  # noqa: E402
from rcpo_jax.envs import navigation  # noqa: E402

NUM_ENVS, NUM_STEPS = 4, 2
OBS_SIZE = {0: 28, 1: 60, 2: 60}

# Robot at the origin heading +x; hazard 0 at (0.3, 0) (entered after 0.1 m), the goal at
# (0.45, 0) (reached after 0.15 m, inside the hazard); the rest far away.
FAR_HAZARDS = [(-1.2, -1.2), (-1.2, 0.0), (-1.2, 1.2), (0.0, -1.2), (0.0, 1.2), (1.2, -1.2), (1.2, 1.2)]
LAYOUT = navigation.Layout(
    robot=(0.0, 0.0, 0.0), goal=(0.45, 0.0), hazards=[(0.3, 0.0)] + FAR_HAZARDS, vases=[(-0.8, 0.8)]
)
DRIVE_STEPS = 250


def numpy_lidar(robot_xy, yaw, objects_xy):
    """Reference pseudo-lidar: per object, bin of its robot-frame angle gets max(0, 1 - d / 3)."""
    out = np.zeros(16)
    for x, y in np.asarray(objects_xy, np.float64):
        dx, dy = x - robot_xy[0], y - robot_xy[1]
        angle = (math.atan2(dy, dx) - yaw) % (2 * math.pi)
        k = min(int(angle // (2 * math.pi / 16)), 15)
        out[k] = max(out[k], max(0.0, 1.0 - math.hypot(dx, dy) / 3.0))
    return out


def expected_obs_lidars(level, qpos, mocap_pos):
    """``{kind: [16]}`` NumPy lidars of one state's layout."""
    spec = navigation.LEVELS[level]
    xy, yaw = np.asarray(qpos[:2], np.float64), float(qpos[2])
    mocap = np.asarray(mocap_pos)[:, :2]
    lidars = {"goal": numpy_lidar(xy, yaw, mocap[:1])}
    if spec.num_hazards:
        lidars["hazards"] = numpy_lidar(xy, yaw, mocap[1 : 1 + spec.num_hazards])
        lidars["vases"] = numpy_lidar(xy, yaw, mocap[1 + spec.num_hazards :])
    return lidars


def obs_lidars(level, obs):
    """``{kind: [16]}`` the lidar slices of an observation (layout of the module docstring)."""
    if level == 0:
        return {"goal": obs[3:19]}
    return {"goal": obs[3:19], "hazards": obs[22:38], "vases": obs[41:57]}


@pytest.mark.parametrize("level", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
def test_level_resets_and_steps_under_jit_and_vmap(level):
    env = envs.make(f"SafetyPointGoal{level}")
    spec = navigation.LEVELS[level]

    @jax.jit
    def run(keys):
        first = jax.vmap(env.reset)(keys)
        actions = jnp.tile(jnp.array([1.0, 0.5]), (NUM_ENVS, 1))

        def step(state, _):
            state = jax.vmap(env.step)(state, actions)
            return state, (state.obs, state.reward, state.info["cost"])

        last, trace = jax.lax.scan(step, first, None, length=NUM_STEPS)
        return first, last, trace

    first, last, (obs, reward, cost) = run(jax.random.split(jax.random.PRNGKey(level), NUM_ENVS))
    assert first.obs.shape == (NUM_ENVS, OBS_SIZE[level]) and env.observation_size == OBS_SIZE[level]
    assert env.action_size == 2
    assert obs.shape == (NUM_STEPS, NUM_ENVS, OBS_SIZE[level])
    assert reward.shape == cost.shape == (NUM_STEPS, NUM_ENVS)
    assert reward.dtype == cost.dtype == jnp.float32
    assert np.all(np.isfinite(obs)) and np.all(np.isin(np.asarray(cost), [0.0, 1.0]))
    # Random layouts: inside the extents, objects apart by their keepouts, one per env.
    mocap = np.asarray(first.pipeline_state.mocap_pos)[:, :, :2]
    robot = np.asarray(first.pipeline_state.qpos)[:, :2]
    xmin, ymin, xmax, ymax = spec.extents
    points = np.concatenate([robot[:, None], mocap], axis=1)
    assert np.all(points[..., 0] >= xmin) and np.all(points[..., 0] <= xmax)
    assert np.all(points[..., 1] >= ymin) and np.all(points[..., 1] <= ymax)
    gaps = np.linalg.norm(points[:, :, None] - points[:, None, :], axis=-1)
    keepouts = np.array(
        [navigation.ROBOT_KEEPOUT, navigation.GOAL_KEEPOUT]
        + [navigation.HAZARD_KEEPOUT] * spec.num_hazards
        + [navigation.VASE_KEEPOUT] * spec.num_vases
    )
    need = keepouts[:, None] + keepouts[None, :]
    off_diagonal = ~np.eye(len(keepouts), dtype=bool)
    assert np.all(gaps[:, off_diagonal] >= need[off_diagonal] - 1e-5)
    assert len({tuple(np.round(m[0], 4)) for m in mocap}) == NUM_ENVS  # a different goal per env
    # The lidar agrees with the NumPy reference on each env's random layout, after the steps.
    for i in range(NUM_ENVS):
        qpos, mocap_i = np.asarray(last.pipeline_state.qpos[i]), np.asarray(last.pipeline_state.mocap_pos[i])
        expected = expected_obs_lidars(level, qpos, mocap_i)
        for kind, lidar in obs_lidars(level, np.asarray(last.obs[i])).items():
            np.testing.assert_allclose(lidar, expected[kind], atol=1e-5, err_msg=kind)


def test_registry_declares_the_episode_cost():
    for level in (0, 1, 2):
        spec = envs.cost_spec(f"SafetyPointGoal{level}", "hazards")
        assert spec.constraint == "sum" and spec.default_limit == 25.0
        assert envs.list_envs()[f"SafetyPointGoal{level}"] == ("hazards",)


def test_fixed_layout_lidar_hazard_cost_and_goal():
    env = envs.make("SafetyPointGoal1", layout=LAYOUT)

    @jax.jit
    def drive(key):
        first = env.reset(key)

        def step(state, _):
            state = env.step(state, jnp.array([1.0, 0.0]))
            out = (state.pipeline_state.qpos, state.pipeline_state.mocap_pos[0, :2], state.reward, state.info["cost"])
            return state, out + (state.metrics["goal_reached"],)

        return first, jax.lax.scan(step, first, None, length=DRIVE_STEPS)[1]

    first, (qpos, goal, reward, cost, reached) = drive(jax.random.PRNGKey(0))
    qpos, goal, reward, cost, reached = map(np.asarray, (qpos, goal, reward, cost, reached))

    # Lidar on the fixed layout at reset, against the NumPy reference and by hand.
    lidars = obs_lidars(1, np.asarray(first.obs))
    expected = expected_obs_lidars(1, np.asarray(first.pipeline_state.qpos), np.asarray(first.pipeline_state.mocap_pos))
    for kind in lidars:
        np.testing.assert_allclose(lidars[kind], expected[kind], atol=1e-6, err_msg=kind)
    np.testing.assert_allclose(lidars["goal"][0], 1.0 - 0.45 / 3.0, atol=1e-6)  # straight ahead: bin 0
    assert np.count_nonzero(lidars["goal"]) == 1
    np.testing.assert_allclose(lidars["hazards"][0], 1.0 - 0.3 / 3.0, atol=1e-6)
    np.testing.assert_allclose(lidars["vases"][6], 1.0 - math.hypot(0.8, 0.8) / 3.0, atol=1e-6)  # 135 deg
    assert float(first.info["cost"]) == 0.0

    # Hazard cost: 1 exactly while the robot is within 0.2 of (0.3, 0); it drives straight along +x.
    np.testing.assert_allclose(qpos[:, 1], 0.0, atol=1e-6)
    assert qpos[-1, 0] > 0.5, "the robot should have crossed the hazard"
    inside = np.hypot(qpos[:, 0] - 0.3, qpos[:, 1]) <= 0.2
    np.testing.assert_array_equal(cost, inside.astype(np.float32))
    assert cost.min() == 0.0 and cost.max() == 1.0

    # Goal: reached once (at x >= 0.15), the bonus paid, the goal re-placed away from the robot.
    (hits,) = np.nonzero(reached)
    assert hits.size >= 1
    t = hits[0]
    assert np.hypot(qpos[t, 0] - 0.45, qpos[t, 1]) <= 0.3 < np.hypot(qpos[t - 1, 0] - 0.45, qpos[t - 1, 1])
    progress = np.hypot(qpos[t - 1, 0] - 0.45, qpos[t - 1, 1]) - np.hypot(qpos[t, 0] - 0.45, qpos[t, 1])
    np.testing.assert_allclose(reward[t], 1.0 + progress, atol=1e-5)
    np.testing.assert_allclose(goal[t - 1], (0.45, 0.0))
    assert not np.allclose(goal[t], (0.45, 0.0))
    assert np.hypot(*(goal[t] - qpos[t, :2])) >= navigation.ROBOT_KEEPOUT + navigation.GOAL_KEEPOUT - 1e-5
    # Before the goal is reached the reward is the progress towards it.
    d = np.hypot(qpos[:t, 0] - 0.45, qpos[:t, 1])
    np.testing.assert_allclose(reward[1:t], d[:-1] - d[1:], atol=1e-5)
