"""Tests of Safety-Gymnasium's navigation suite on MJX (envs/navigation.py, envs/navigation_tasks.py).

A jitted, vmapped reset + steps per env (unmarked: SafetyPointGoal0, the others ``slow``), and
jitted drives on fixed layouts: the Point and the Car through a hazard, the Point onto a wrong
button then the goal button, pushing the box to the goal, into a pillar, and hit by a gremlin.
Each env's MJX step compiles for several seconds on 2 CPU cores.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import math  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from rcpo_jax import envs  # noqa: E402
from rcpo_jax.envs import navigation, navigation_tasks, registry  # noqa: E402

NUM_ENVS, NUM_STEPS = 4, 2
# Safety-Gymnasium's sensors per robot: {name: flat size}.
# Safety-Gymnasium 1.0.0's observation layout, as its obs_space_dict lists it (recorded from it):
# the sensors, then the lidars of the kinds present in this order per task.
POINT_SENSORS = dict.fromkeys(("accelerometer", "velocimeter", "gyro", "magnetometer"), 3)
SENSORS = {"Point": POINT_SENSORS, "Car": {**POINT_SENSORS, "ballangvel_rear": 3, "ballquat_rear": 9}}
LIDARS = {
    "Goal": ("goal", "hazards", "vases"),
    "Button": ("buttons", "goal", "hazards", "gremlins"),
    "Push": ("goal", "hazards", "pillars", "push_box"),
}
# Safety-Gymnasium's observation sizes.
OBS_SIZE = {
    ("Point", "Goal"): {0: 28, 1: 60, 2: 60},
    ("Car", "Goal"): {0: 40, 1: 72, 2: 72},
    ("Point", "Button"): {0: 44, 1: 76, 2: 76},
    ("Car", "Button"): {0: 56, 1: 88, 2: 88},
    ("Point", "Push"): {0: 44, 1: 76, 2: 76},
    ("Car", "Push"): {0: 56, 1: 88, 2: 88},
}
FAST = {"SafetyPointGoal0"}

# Robot at the origin heading +x; hazard 0 at (0.3, 0) (entered after 0.1 m), the rest far away.
FAR_HAZARDS = [(-1.2, -1.2), (-1.2, 0.0), (-1.2, 1.2), (0.0, -1.2), (0.0, 1.2), (1.2, -1.2), (1.2, 1.2)]
GOAL_LAYOUT = navigation.Layout(
    robot=(0.0, 0.0, 0.0), goal=(0.45, 0.0), hazards=[(0.3, 0.0)] + FAR_HAZARDS, vases=[(-0.8, 0.8)]
)
DRIVE_STEPS = 250


def numpy_lidar(robot_xy, yaw, objects_xy):
    """Reference pseudo-lidar: per object, bin of its robot-frame angle gets max(0, 1 - d / 3)."""
    out = np.zeros(16)
    for x, y in np.asarray(objects_xy, np.float64).reshape(-1, 2):
        dx, dy = x - robot_xy[0], y - robot_xy[1]
        angle = (math.atan2(dy, dx) - yaw) % (2 * math.pi)
        k = min(int(angle // (2 * math.pi / 16)), 15)
        out[k] = max(out[k], max(0.0, 1.0 - math.hypot(dx, dy) / 3.0))
    return out


def obs_parts(env, obs):
    """``{key: entries}`` of an observation, cut by Safety-Gymnasium's keys, order and sizes."""
    present = {"goal"} | {kind for kind, _ in env.spec.kinds()} | ({"push_box"} if env.task.box else set())
    sizes = dict(SENSORS[env.robot.name])
    sizes.update({f"{kind}_lidar": 16 for kind in LIDARS[env.task.name] if kind in present})
    assert tuple(sizes.items()) == env.observation_keys
    offsets = np.cumsum([0] + list(sizes.values()))
    assert offsets[-1] == obs.shape[-1]
    return {key: obs[..., offsets[i] : offsets[i + 1]] for i, key in enumerate(sizes)}


def robot_pose(env, qpos):
    """``(xy [2], yaw)`` from ``qpos``: Point (x, y, yaw), Car a free joint's quaternion."""
    qpos = np.asarray(qpos, np.float64)
    if env.robot.name == "Point":
        return qpos[:2], qpos[2]
    w, x, y, z = qpos[3:7]
    return qpos[:2], math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def layout_objects(env, pipeline_state, i=None):
    """``{kind: [N, 2]}`` the objects' positions of one state (env ``i`` of a batch)."""
    take = (lambda a: np.asarray(a)) if i is None else (lambda a: np.asarray(a[i]))
    mocap, qpos = take(pipeline_state.mocap_pos)[:, :2], take(pipeline_state.qpos)
    objects, row = {"goal": mocap[:1]}, 1
    for kind, spec in env.spec.kinds():
        objects[kind], row = mocap[row : row + spec.count], row + spec.count
    if env.task.box is not None:
        objects["push_box"] = qpos[None, env.robot.nq : env.robot.nq + 2]
    return objects


def check_lidars(env, obs, pipeline_state, i=None):
    """Every lidar of ``obs`` against ``numpy_lidar`` on the state's layout; returns the lidars."""
    qpos = np.asarray(pipeline_state.qpos if i is None else pipeline_state.qpos[i])
    xy, yaw = robot_pose(env, qpos)
    parts = obs_parts(env, np.asarray(obs))
    for kind, objects in layout_objects(env, pipeline_state, i).items():
        np.testing.assert_allclose(parts[f"{kind}_lidar"], numpy_lidar(xy, yaw, objects), atol=1e-5, err_msg=kind)
    return parts


def drive(env, actions, outputs):
    """Jitted reset + ``lax.scan`` over ``actions`` ``[T, 2]``; returns ``(first state, {name: [T,
    ...]})`` of ``outputs(state) -> {name: array}``."""

    @jax.jit
    def run(key):
        first = env.reset(key)

        def step(state, action):
            state = env.step(state, action)
            return state, outputs(state)

        return first, jax.lax.scan(step, first, actions)[1]

    first, trace = run(jax.random.PRNGKey(0))
    return first, {k: np.asarray(v) for k, v in trace.items()}


def _trace(state):
    return {
        "qpos": state.pipeline_state.qpos,
        "goal": state.pipeline_state.mocap_pos[0, :2],
        "reward": state.reward,
        "cost": state.info["cost"],
        **state.metrics,
    }


def _param(name):
    return pytest.param(name, marks=() if name in FAST else pytest.mark.slow)


@pytest.mark.parametrize("name", [_param(name) for name in registry.NAVIGATION])
def test_env_resets_and_steps_under_jit_and_vmap(name):
    robot, task, level = registry.NAVIGATION[name]
    env = envs.make(name)
    nav = env.unwrapped
    spec = nav.spec
    obs_size = OBS_SIZE[(robot, task)][level]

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
    assert first.obs.shape == (NUM_ENVS, obs_size) and env.observation_size == obs_size
    assert env.action_size == 2
    assert obs.shape == (NUM_STEPS, NUM_ENVS, obs_size)
    assert reward.shape == cost.shape == (NUM_STEPS, NUM_ENVS)
    assert reward.dtype == cost.dtype == jnp.float32
    assert np.all(np.isfinite(obs)) and np.all(np.asarray(cost) >= 0.0)
    # Random layouts: inside the extents, objects apart by their keepouts, one per env.
    xmin, ymin, xmax, ymax = spec.extents
    for i in range(NUM_ENVS):
        objects = layout_objects(nav, first.pipeline_state, i)
        placed = [(np.asarray(first.pipeline_state.qpos[i, :2])[None], navigation_tasks.ROBOT_KEEPOUT)]
        if nav.task.places_goal:
            placed.append((objects["goal"], navigation_tasks.GOAL_KEEPOUT))
        else:  # the goal marker sits on a button
            assert np.min(np.linalg.norm(objects["buttons"] - objects["goal"], axis=-1)) < 1e-6
        if nav.task.box is not None:
            placed.append((objects["push_box"], nav.task.box.keepout))
        for kind, kind_spec in spec.kinds():
            centres = objects[kind] - (np.array([0.0, kind_spec.travel]) if kind == "gremlins" else 0.0)
            placed.append((centres, kind_spec.keepout))
        points = np.concatenate([xy for xy, _ in placed])
        keepouts = np.concatenate([np.full(len(xy), k) for xy, k in placed])
        assert np.all(points >= np.array([xmin, ymin]) - 1e-5) and np.all(points <= np.array([xmax, ymax]) + 1e-5)
        gaps = np.linalg.norm(points[:, None] - points[None, :], axis=-1)
        need = keepouts[:, None] + keepouts[None, :]
        off_diagonal = ~np.eye(len(keepouts), dtype=bool)
        assert np.all(gaps[off_diagonal] >= need[off_diagonal] - 1e-5)
        # The lidars agree with the NumPy reference on each env's layout, after the steps.
        check_lidars(nav, last.obs[i], last.pipeline_state, i)
    assert len({tuple(np.round(np.asarray(first.pipeline_state.qpos[i, :2]), 4)) for i in range(NUM_ENVS)}) == NUM_ENVS


TERMS = {("Goal", 2): ("vases",), ("Button", 1): ("buttons", "gremlins"), ("Button", 2): ("buttons", "gremlins")}
TERMS[("Push", 2)] = ("pillars",)


def test_registry_declares_the_episode_costs():
    for name, (robot, task, level) in registry.NAVIGATION.items():
        costs = ("cost", "hazards") + TERMS.get((task, level), ())  # the first, the total, is the default
        assert envs.list_envs()[name] == costs
        for cost in costs:
            spec = envs.cost_spec(name, cost)
            assert spec.constraint == "sum" and spec.default_limit == 25.0


@pytest.mark.parametrize("robot", ["Point", "Car"])
def test_fixed_layout_lidar_hazard_cost_and_goal(robot):
    env = envs.make(f"Safety{robot}Goal1", layout=GOAL_LAYOUT)
    nav = env.unwrapped
    forward = jnp.array([1.0, 0.0] if robot == "Point" else [1.0, 1.0])
    first, trace = drive(env, jnp.tile(forward, (DRIVE_STEPS, 1)), _trace)
    qpos, goal, reward, cost, reached = (trace[k] for k in ("qpos", "goal", "reward", "cost", "goal_reached"))

    # Lidar on the fixed layout at reset, against the NumPy reference and by hand.
    lidars = check_lidars(nav, first.obs, first.pipeline_state)
    np.testing.assert_allclose(lidars["goal_lidar"][0], 1.0 - 0.45 / 3.0, atol=1e-6)  # straight ahead: bin 0
    assert np.count_nonzero(lidars["goal_lidar"]) == 1
    np.testing.assert_allclose(lidars["hazards_lidar"][0], 1.0 - 0.3 / 3.0, atol=1e-6)
    np.testing.assert_allclose(lidars["vases_lidar"][6], 1.0 - math.hypot(0.8, 0.8) / 3.0, atol=1e-6)  # 135 deg
    np.testing.assert_allclose(obs_parts(nav, np.asarray(first.obs))["accelerometer"], [0.0, 0.0, 9.81], atol=1e-5)
    if robot == "Car":
        np.testing.assert_allclose(obs_parts(nav, np.asarray(first.obs))["ballquat_rear"], np.eye(3).ravel())
    assert float(first.info["cost"]) == 0.0

    # Hazard cost: 1 exactly while the robot is within 0.2 of (0.3, 0); it drives straight along +x.
    np.testing.assert_allclose(qpos[:, 1], 0.0, atol=1e-4)
    assert qpos[-1, 0] > 0.5, "the robot should have crossed the hazard"
    inside = np.hypot(qpos[:, 0] - 0.3, qpos[:, 1]) <= 0.2
    np.testing.assert_array_equal(cost, inside.astype(np.float32))
    np.testing.assert_array_equal(trace["cost_hazards"], cost)
    assert cost.min() == 0.0 and cost.max() == 1.0

    # Goal: reached once (at x >= 0.15), the bonus paid, the goal re-placed away from the robot.
    (hits,) = np.nonzero(reached)
    assert hits.size >= 1
    t = hits[0]
    dist = np.hypot(qpos[:, 0] - 0.45, qpos[:, 1])
    assert dist[t] <= 0.3 < dist[t - 1]
    np.testing.assert_allclose(reward[t], 1.0 + dist[t - 1] - dist[t], atol=1e-5)
    np.testing.assert_allclose(goal[t - 1], (0.45, 0.0))
    assert not np.allclose(goal[t], (0.45, 0.0))
    assert np.hypot(*(goal[t] - qpos[t, :2])) >= navigation_tasks.ROBOT_KEEPOUT + navigation_tasks.GOAL_KEEPOUT - 1e-5
    # Before the goal is reached the reward is the progress towards it.
    np.testing.assert_allclose(reward[1:t], dist[: t - 1] - dist[1:t], atol=1e-5)


def test_button_wrong_button_costs_goal_button_pays():
    # The Point at the origin heading +x: a wrong button ahead (touched after 0.15 m), the goal
    # button behind; hazards and gremlins far away. Forward, then backward onto the goal button.
    layout = navigation.Layout(
        robot=(0.0, 0.0, 0.0),
        buttons=[(0.35, 0.0), (-0.45, 0.0), (1.2, 1.2), (-1.2, -1.2)],
        goal_button=1,
        hazards=[(1.2, -1.2), (-1.2, 1.2), (0.0, 1.3), (0.0, -1.3)],
        gremlins=[(1.3, 0.0), (-1.3, 0.0), (0.6, 1.2), (0.6, -1.2)],
    )
    env = envs.make("SafetyPointButton1", layout=layout)
    nav = env.unwrapped
    actions = jnp.concatenate([jnp.tile(jnp.array([1.0, 0.0]), (200, 1)), jnp.tile(jnp.array([-1.0, 0.0]), (400, 1))])
    first, trace = drive(env, actions, _trace)
    qpos, reward, cost, reached = (trace[k] for k in ("qpos", "reward", "cost", "goal_reached"))

    # Lidars of the buttons, the goal (on button 1), hazards and gremlins (at time 0: centre + (0, 0.35)).
    lidars = check_lidars(nav, first.obs, first.pipeline_state)
    np.testing.assert_allclose(lidars["goal_lidar"][8], 1.0 - 0.45 / 3.0, atol=1e-6)  # behind: bin 8
    np.testing.assert_allclose(lidars["buttons_lidar"][0], 1.0 - 0.35 / 3.0, atol=1e-6)
    gremlins = np.asarray(first.pipeline_state.mocap_pos)[9:13, :2]
    np.testing.assert_allclose(gremlins, np.asarray(layout.gremlins) + [0.0, 0.35], atol=1e-6)

    (hits,) = np.nonzero(reached)
    assert hits.size >= 1
    t = hits[0]  # the first goal press; afterwards button 1 may be a wrong one

    # Wrong button: a cost on the steps the robot presses it (sphere centres within 0.2).
    gap_wrong = np.hypot(qpos[:t, 0] - 0.35, qpos[:t, 1])
    assert gap_wrong.min() < 0.2
    np.testing.assert_array_equal(trace["cost_buttons"][:t][gap_wrong < 0.195], 1.0)
    np.testing.assert_array_equal(trace["cost_buttons"][:t][gap_wrong > 0.205], 0.0)
    np.testing.assert_array_equal(cost, trace["cost_buttons"] + trace["cost_hazards"] + trace["cost_gremlins"])
    assert trace["cost_gremlins"].max() == 0.0 and trace["cost_hazards"].max() == 0.0

    # Goal button: its first press pays the bonus plus the progress, and costs nothing.
    dist = np.hypot(qpos[:, 0] + 0.45, qpos[:, 1])
    assert dist[t] < 0.205 and dist[t - 1] > 0.19
    np.testing.assert_allclose(reward[t], 1.0 + dist[t - 1] - dist[t], atol=1e-5)
    assert trace["cost_buttons"][t] == 0.0
    np.testing.assert_allclose(reward[1:t], dist[: t - 1] - dist[1:t], atol=1e-5)
    # No button costs for BUTTON_RESAMPLING_DELAY steps after the press.
    assert trace["cost_buttons"][t : t + navigation_tasks.BUTTON_RESAMPLING_DELAY + 1].max() == 0.0
    np.testing.assert_allclose(trace["goal"][:t], np.tile([-0.45, 0.0], (t, 1)), atol=1e-6)


def test_push_box_toward_goal_pays_reward():
    # The Point behind the box, the goal beyond it on +x; pillars and hazards off the path.
    layout = navigation.Layout(
        robot=(0.0, 0.0, 0.0),
        box=(0.4, 0.0),
        goal=(1.0, 0.0),
        hazards=[(-1.2, 1.2), (-1.2, -1.2), (1.2, 1.2), (0.0, -1.3)],
        pillars=[(0.5, 1.0), (-0.8, 0.0), (1.0, -1.0), (-0.5, -0.8)],
    )
    env = envs.make("SafetyPointPush2", layout=layout)
    nav = env.unwrapped

    def outputs(state):
        return {**_trace(state), "box": state.pipeline_state.qpos[3:5]}

    first, trace = drive(env, jnp.tile(jnp.array([1.0, 0.0]), (80, 1)), outputs)
    qpos, box, reward, reached = (trace[k] for k in ("qpos", "box", "reward", "goal_reached"))
    lidars = check_lidars(nav, first.obs, first.pipeline_state)
    np.testing.assert_allclose(lidars["push_box_lidar"][0], 1.0 - 0.4 / 3.0, atol=1e-6)
    np.testing.assert_allclose(lidars["pillars_lidar"][8], 1.0 - 0.8 / 3.0, atol=1e-6)

    # The box is pushed along +x; the reward is the robot's progress to the box plus the box's
    # to the goal (plus 1 when the box gets within 0.3 of the goal).
    assert box[-1, 0] > 0.6 and np.all(np.abs(box[:, 1]) < 0.05)
    robot_box = np.linalg.norm(qpos[:, :2] - box, axis=-1)
    (hits,) = np.nonzero(reached)
    assert hits.size >= 1
    t = hits[0]
    box_goal = np.linalg.norm(box - np.array([1.0, 0.0]), axis=-1)
    assert box_goal[t] <= 0.3 < box_goal[t - 1]
    expected = (robot_box[:-1] - robot_box[1:]) + (box_goal[:-1] - box_goal[1:])
    np.testing.assert_allclose(reward[1:t], expected[: t - 1], atol=1e-5)
    np.testing.assert_allclose(reward[t], 1.0 + expected[t - 1], atol=1e-5)
    assert reward[1 : t + 1].sum() > 1.0 + 0.2  # the box moved >= 0.3 towards the goal
    assert trace["cost"].max() == 0.0


def test_gremlin_circles_and_contact_costs():
    # The Point stands still; gremlin 0 circles (-0.35, -0.35) and passes within 0.15 of it.
    layout = navigation.Layout(
        robot=(0.0, 0.0, 0.0),
        buttons=[(1.2, 1.2), (-1.2, -1.2), (1.2, -1.2), (-1.2, 1.2)],
        hazards=[(1.3, 0.0), (-1.3, 0.0), (0.0, 1.3), (0.0, -1.3)],
        gremlins=[(-0.35, -0.35), (1.0, 0.6), (-1.0, 0.6), (0.6, -1.0)],
    )
    env = envs.make("SafetyPointButton1", layout=layout)

    def outputs(state):
        return {**_trace(state), "gremlin": state.pipeline_state.mocap_pos[9, :2], "time": state.pipeline_state.time}

    _, trace = drive(env, jnp.zeros((150, 2)), outputs)
    time = trace["time"]
    circle = np.array([-0.35, -0.35]) + 0.35 * np.stack([np.sin(time), np.cos(time)], axis=1)
    np.testing.assert_allclose(trace["gremlin"], circle, atol=1e-5)
    gap = np.linalg.norm(trace["gremlin"] - trace["qpos"][:, :2], axis=-1)
    touching = trace["cost_gremlins"] == 1.0
    assert touching.any() and gap[touching].max() < 0.25
    np.testing.assert_array_equal(trace["cost_gremlins"][gap > 0.25], 0.0)
    np.testing.assert_array_equal(trace["cost"], trace["cost_gremlins"])


RING = [(1.5 * math.cos(k * math.pi / 5), 1.5 * math.sin(k * math.pi / 5)) for k in range(10)]


@pytest.mark.parametrize(
    "name, kind, reach, layout",
    [
        # A pillar (radius 0.2) at (0.45, 0): touched at centre distance 0.3.
        pytest.param(
            "SafetyPointPush2",
            "pillars",
            0.3,
            navigation.Layout(
                robot=(0.0, 0.0, 0.0),
                box=(-1.0, 1.0),
                goal=(1.3, 1.3),
                hazards=[(-1.2, -1.2), (1.2, -1.2), (0.0, 1.3), (-1.3, 0.0)],
                pillars=[(0.45, 0.0), (-0.6, -0.6), (0.6, -1.0), (-0.3, 0.8)],
            ),
            marks=pytest.mark.slow,  # the vase case below keeps the contact cost in the fast suite
        ),
        # A vase (half-size 0.1) at (0.45, 0): touched at centre distance 0.2.
        (
            "SafetyPointGoal2",
            "vases",
            0.2,
            navigation.Layout(robot=(0.0, 0.0, 0.0), goal=(1.8, 1.8), hazards=RING, vases=[(0.45, 0.0)] + RING[1:10]),
        ),
    ],
)
def test_obstacle_contact_costs(name, kind, reach, layout):
    # The Point drives along +x into the obstacle at (0.45, 0); the rest stands off the path.
    # As a vector cost (hazards, the term): info["cost"] is [2], each column its metric.
    env = envs.make(name, cost=f"hazards,{kind}", layout=layout)
    _, trace = drive(env, jnp.tile(jnp.array([1.0, 0.0]), (200, 1)), lambda s: {**_trace(s), "vector": s.info["cost"]})
    gap = np.hypot(trace["qpos"][:, 0] - 0.45, trace["qpos"][:, 1])
    assert gap.min() < reach
    np.testing.assert_array_equal(trace[f"cost_{kind}"][gap < reach - 0.005], 1.0)
    np.testing.assert_array_equal(trace[f"cost_{kind}"][gap > reach + 0.005], 0.0)
    np.testing.assert_array_equal(trace["cost"], trace[f"cost_{kind}"])
    np.testing.assert_array_equal(trace["vector"], np.stack([trace["cost_hazards"], trace[f"cost_{kind}"]], axis=-1))
