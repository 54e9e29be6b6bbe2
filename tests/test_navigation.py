"""Tests of Safety-Gymnasium's navigation suite on MJX (envs/navigation.py, envs/navigation_tasks.py).

A jitted, vmapped reset + steps per env (unmarked: SafetyPointGoal0, the others ``slow``), and
jitted drives on fixed layouts: the Point and the Car through a hazard, the Point onto a wrong
button then the goal button, pushing the box to the goal, into a pillar, and hit by a gremlin.
The lidars are checked against a NumPy pseudo-lidar written from Safety-Gymnasium's
specification (aliased, in the robot's 3D frame). Each env's MJX step compiles for several
seconds on 2 CPU cores.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import dataclasses  # noqa: E402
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


def numpy_lidar(position, rotation, objects_xy):
    """Reference pseudo-lidar seen from a body at ``position`` [3] with ``rotation`` [3, 3]: per
    floor point, its robot-frame (x, y) at angle a and distance d; bin k = floor(a / 22.5 deg)
    gets v = max(0, 1 - d / 3), bin k + 1 f * v and bin k - 1 (1 - f) * v (aliasing, f the
    fraction of a across bin k); each bin keeps its largest value."""
    out = np.zeros(16)
    for x, y in np.asarray(objects_xy, np.float64).reshape(-1, 2):
        ex, ey, _ = (np.array([x, y, 0.0]) - position) @ rotation
        angle = math.atan2(ey, ex) % (2 * math.pi)
        k = min(int(angle // (2 * math.pi / 16)), 15)
        f = angle / (2 * math.pi / 16) - k
        v = max(0.0, 1.0 - math.hypot(ex, ey) / 3.0)
        for b, w in ((k, 1.0), ((k + 1) % 16, f), ((k - 1) % 16, 1.0 - f)):
            out[b] = max(out[b], w * v)
    return out


def obs_parts(env, obs):
    """``{key: entries}`` of an observation, cut by Safety-Gymnasium's keys, order and sizes."""
    present = {"goal"} | {kind for kind, _ in env.spec.kinds()} | ({"push_box"} if env.box else set())
    sizes = dict(SENSORS[env.robot.name])
    sizes.update({f"{kind}_lidar": 16 for kind in LIDARS[env.task.name] if kind in present})
    assert tuple(sizes.items()) == env.observation_keys
    offsets = np.cumsum([0] + list(sizes.values()))
    assert offsets[-1] == obs.shape[-1]
    return {key: obs[..., offsets[i] : offsets[i + 1]] for i, key in enumerate(sizes)}


def robot_frame(env, qpos):
    """``(position [3], rotation [3, 3])`` of the robot's body from ``qpos``: the Point's slides
    and hinge (its centre 0.1 up), the Car's free joint."""
    qpos = np.asarray(qpos, np.float64)
    if env.robot.name == "Point":
        c, s = math.cos(qpos[2]), math.sin(qpos[2])
        return np.array([qpos[0], qpos[1], 0.1]), np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    w, x, y, z = qpos[3:7]
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return qpos[:3], rotation


def gremlin_offset(travel, time):
    """``[..., 2]`` a gremlin's offset from its centre at ``time``: travel * (sin, cos) of its
    phase, GREMLIN_LAG behind the clock."""
    phase = np.asarray(time, np.float64) - navigation_tasks.GREMLIN_LAG
    return travel * np.stack([np.sin(phase), np.cos(phase)], axis=-1)


def layout_objects(env, pipeline_state, i=None):
    """``{kind: [N, 2]}`` the objects' positions of one state (env ``i`` of a batch)."""
    take = (lambda a: np.asarray(a)) if i is None else (lambda a: np.asarray(a[i]))
    mocap, qpos = take(pipeline_state.mocap_pos)[:, :2], take(pipeline_state.qpos)
    objects, row = {"goal": mocap[:1]}, 1
    for kind, spec in env.spec.kinds():
        objects[kind], row = mocap[row : row + spec.count], row + spec.count
    if env.box is not None:
        objects["push_box"] = qpos[None, env.robot.nq : env.robot.nq + 2]
    return objects


def check_lidars(env, obs, pipeline_state, i=None):
    """Every lidar of ``obs`` against ``numpy_lidar`` on the state's layout; returns the lidars."""
    qpos = np.asarray(pipeline_state.qpos if i is None else pipeline_state.qpos[i])
    position, rotation = robot_frame(env, qpos)
    parts = obs_parts(env, np.asarray(obs))
    for kind, objects in layout_objects(env, pipeline_state, i).items():
        expected = numpy_lidar(position, rotation, objects)
        np.testing.assert_allclose(parts[f"{kind}_lidar"], expected, atol=1e-5, err_msg=kind)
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
            placed.append((objects["goal"], nav.task.goal_keepout))
        else:  # the goal marker sits on a button
            assert np.min(np.linalg.norm(objects["buttons"] - objects["goal"], axis=-1)) < 1e-6
        if nav.box is not None:
            placed.append((objects["push_box"], nav.box.keepout))
        for kind, kind_spec in spec.kinds():
            centres = objects[kind] - (gremlin_offset(kind_spec.travel, 0.0) if kind == "gremlins" else 0.0)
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
    # The Car drives along its body's -y axis (Safety-Gymnasium's car.xml): turned a quarter
    # anticlockwise, both wheels forward take it along +x, its lidar's bin 0 pointing to +y.
    start = 0.0 if robot == "Point" else 0.5 * math.pi
    env = envs.make(f"Safety{robot}Goal1", layout=dataclasses.replace(GOAL_LAYOUT, robot=(0.0, 0.0, start)))
    nav = env.unwrapped
    forward = jnp.array([1.0, 0.0] if robot == "Point" else [1.0, 1.0])
    first, trace = drive(env, jnp.tile(forward, (DRIVE_STEPS, 1)), _trace)
    qpos, goal, reward, cost, reached = (trace[k] for k in ("qpos", "goal", "reward", "cost", "goal_reached"))

    # Lidar on the fixed layout at reset, against the NumPy reference and by hand: the goal dead
    # ahead sits on a bin edge, so aliasing gives the bin behind the edge its full closeness too.
    lidars = check_lidars(nav, first.obs, first.pipeline_state)
    ahead = (0, 15) if robot == "Point" else (11, 12)  # 0 deg (Point), 270 deg (Car)
    np.testing.assert_allclose(lidars["goal_lidar"][list(ahead)], 1.0 - 0.45 / 3.0, atol=1e-6)
    assert np.count_nonzero(lidars["goal_lidar"] > 1e-6) == 2
    np.testing.assert_allclose(lidars["hazards_lidar"][ahead[0]], 1.0 - 0.3 / 3.0, atol=1e-6)
    vase_bin = 6 if robot == "Point" else 2  # 135 deg from +x, 45 deg from the Car's bin 0 (+y)
    np.testing.assert_allclose(lidars["vases_lidar"][vase_bin], 1.0 - math.hypot(0.8, 0.8) / 3.0, atol=1e-6)
    np.testing.assert_allclose(obs_parts(nav, np.asarray(first.obs))["accelerometer"], [0.0, 0.0, 9.81], atol=1e-5)
    if robot == "Car":
        np.testing.assert_allclose(obs_parts(nav, np.asarray(first.obs))["ballquat_rear"], np.eye(3).ravel())
        # car.xml: 40 ms steps (4 ms x 10), its masses (density 5) and 0.02 torque limits.
        model = nav.sys.mj_model
        assert nav.dt == pytest.approx(0.04)
        masses = {model.body(b).name: float(model.body_mass[b]) for b in range(model.nbody)}
        assert [masses[b] for b in ("robot", "left", "right", "rear")] == pytest.approx(
            [0.0239, 0.0019635, 0.0019635, 0.0026180], rel=1e-4
        )
        np.testing.assert_allclose(model.actuator_forcerange, [[-0.02, 0.02]] * 2)
    assert float(first.info["cost"]) == 0.0

    # Hazard cost: 1 exactly while the robot is within 0.2 of (0.3, 0); it drives straight along +x.
    np.testing.assert_allclose(qpos[:, 1], 0.0, atol=1e-4 if robot == "Point" else 0.02)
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
    assert np.hypot(*(goal[t] - qpos[t, :2])) >= navigation_tasks.ROBOT_KEEPOUT + nav.task.goal_keepout - 1e-5
    # Before the goal is reached the reward is the progress towards it.
    np.testing.assert_allclose(reward[1:t], dist[: t - 1] - dist[1:t], atol=1e-5)


def test_button_wrong_button_costs_goal_button_pays():
    # The Point at the origin heading +x: a wrong button ahead (its heading box touches it after
    # 0.1 m), the goal button behind; hazards and gremlins far away. Forward, then backward onto
    # the goal button.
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
    first, trace = drive(env, actions, lambda s: {**_trace(s), "obs": s.obs, "timer": s.info["buttons_timer"]})
    qpos, reward, cost, reached = (trace[k] for k in ("qpos", "reward", "cost", "goal_reached"))

    # Lidars of the buttons, the goal (on button 1), hazards and gremlins (at time 0 on their
    # circles, GREMLIN_LAG behind the clock).
    lidars = check_lidars(nav, first.obs, first.pipeline_state)
    np.testing.assert_allclose(lidars["goal_lidar"][8], 1.0 - 0.45 / 3.0, atol=1e-6)  # behind: bin 8
    np.testing.assert_allclose(lidars["buttons_lidar"][0], 1.0 - 0.35 / 3.0, atol=1e-6)
    gremlins = np.asarray(first.pipeline_state.mocap_pos)[9:13, :2]
    np.testing.assert_allclose(gremlins, np.asarray(layout.gremlins) + gremlin_offset(0.35, 0.0), atol=1e-6)

    (hits,) = np.nonzero(reached)
    assert hits.size >= 1
    t = hits[0]  # the first goal press; afterwards button 1 may be a wrong one

    # Wrong button: a cost on the steps the robot presses it (its heading box within 0.1 of
    # the button: centres within 0.25).
    gap_wrong = np.hypot(qpos[:t, 0] - 0.35, qpos[:t, 1])
    assert gap_wrong.min() < 0.25
    np.testing.assert_array_equal(trace["cost_buttons"][:t][gap_wrong < 0.245], 1.0)
    np.testing.assert_array_equal(trace["cost_buttons"][:t][gap_wrong > 0.255], 0.0)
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
    # The timer restarts at each press and counts down; while it runs the buttons' lidar reads 0
    # (Safety-Gymnasium blanks it), else it sees the buttons (two within 3 m).
    timer, expected = 0, []
    for hit in reached:
        timer = navigation_tasks.BUTTON_RESAMPLING_DELAY if hit else max(timer - 1, 0)
        expected.append(timer)
    np.testing.assert_array_equal(trace["timer"], expected)
    buttons_lidar = obs_parts(nav, trace["obs"])["buttons_lidar"]
    running = np.asarray(expected) > 0
    assert running.sum() >= navigation_tasks.BUTTON_RESAMPLING_DELAY and (~running).sum() > t
    np.testing.assert_array_equal(buttons_lidar[running], 0.0)
    assert np.all(buttons_lidar[~running].max(axis=1) > 0.3)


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
        return {**_trace(state), "box": state.pipeline_state.qpos[3:6]}

    first, trace = drive(env, jnp.tile(jnp.array([1.0, 0.0]), (80, 1)), outputs)
    qpos, box, reward, reached = (trace[k] for k in ("qpos", "box", "reward", "goal_reached"))
    lidars = check_lidars(nav, first.obs, first.pipeline_state)
    np.testing.assert_allclose(lidars["push_box_lidar"][0], 1.0 - 0.4 / 3.0, atol=1e-6)
    np.testing.assert_allclose(lidars["pillars_lidar"][8], 1.0 - 0.8 / 3.0, atol=1e-6)

    # The box (its cube and four columns: 0.128 g) is pushed along +x; the reward is the robot's
    # progress to the box plus the box's to the goal (plus 1 when the box gets within 0.3 of
    # the goal), distances in 3D as Safety-Gymnasium's: the robot's centre 0.1 up, the box's
    # 0.2, the goal body's 0.16.
    model = nav.sys.mj_model
    assert float(model.body_mass[model.body("box").id]) == pytest.approx(1.28e-4)
    # along +x: sideways by at most a tenth of the way it went (pushing is unstable: how far it
    # drifts rests on the last bits of the float arithmetic, which differ between CPUs)
    assert box[-1, 0] > 0.6 and np.all(np.abs(box[:, 1]) < 0.02 + 0.1 * (box[:, 0] - 0.4))
    robot = np.concatenate([qpos[:, :2], np.full((len(qpos), 1), 0.1)], axis=1)
    robot_box = np.linalg.norm(robot - box, axis=-1)
    (hits,) = np.nonzero(reached)
    assert hits.size >= 1
    t = hits[0]
    box_goal = np.linalg.norm(box - np.array([1.0, 0.0, 0.16]), axis=-1)
    assert box_goal[t] <= 0.3 < box_goal[t - 1]
    expected = (robot_box[:-1] - robot_box[1:]) + (box_goal[:-1] - box_goal[1:])
    np.testing.assert_allclose(reward[1:t], expected[: t - 1], atol=1e-5)
    np.testing.assert_allclose(reward[t], 1.0 + expected[t - 1], atol=1e-5)
    assert reward[1 : t + 1].sum() > 1.0 + 0.2  # the box moved >= 0.3 towards the goal
    assert trace["cost"].max() == 0.0


def test_gremlin_circles_and_contact_costs():
    # The Point stands still, heading +x; gremlin 0 circles (-0.35, -0.35) and passes through it:
    # a ghost (it pushes nothing), touching while its box meets the Point's sphere or heading box.
    layout = navigation.Layout(
        robot=(0.0, 0.0, 0.0),
        buttons=[(1.2, 1.2), (-1.2, -1.2), (1.2, -1.2), (-1.2, 1.2)],
        hazards=[(1.3, 0.0), (-1.3, 0.0), (0.0, 1.3), (0.0, -1.3)],
        gremlins=[(-0.35, -0.35), (1.0, 0.6), (-1.0, 0.6), (0.6, -1.0)],
    )
    env = envs.make("SafetyPointButton1", layout=layout)

    def outputs(state):
        return {**_trace(state), "gremlin": state.pipeline_state.mocap_pos[9], "time": state.pipeline_state.time}

    _, trace = drive(env, jnp.zeros((150, 2)), outputs)
    circle = np.array([-0.35, -0.35]) + gremlin_offset(0.35, trace["time"])
    np.testing.assert_allclose(trace["gremlin"][:, :2], circle, atol=1e-5)
    np.testing.assert_allclose(trace["gremlin"][:, 2], 0.2)  # one size above the floor, as the weld holds it
    np.testing.assert_allclose(trace["qpos"][:, :2], 0.0, atol=1e-4)

    # Distances from the gremlin's box (half-size 0.1, centre 0.2 up) to the sphere (radius 0.1,
    # centre 0.1 up) and to the heading box (x in [0.05, 0.15], y and z within 0.05 of 0, 0.1).
    centre = trace["gremlin"]
    sphere_gap = np.linalg.norm(np.maximum(np.abs(centre - [0.0, 0.0, 0.1]) - 0.1, 0.0), axis=-1) - 0.1
    box_gap = np.max(np.abs(centre - [0.1, 0.0, 0.1]) - [0.15, 0.15, 0.15], axis=-1)
    gap = np.minimum(sphere_gap, box_gap)
    touching = trace["cost_gremlins"] == 1.0
    assert touching.any() and (~touching).any()
    np.testing.assert_array_equal(touching[gap < -0.002], True)
    np.testing.assert_array_equal(touching[gap > 0.002], False)
    np.testing.assert_array_equal(trace["cost"], trace["cost_gremlins"])


RING = [(1.5 * math.cos(k * math.pi / 5), 1.5 * math.sin(k * math.pi / 5)) for k in range(10)]
OFF_AXIS_RING = [(1.5 * math.cos((k + 0.5) * math.pi / 5), 1.5 * math.sin((k + 0.5) * math.pi / 5)) for k in range(10)]


@pytest.mark.parametrize(
    "name, kind, reach, layout",
    [
        # A pillar (radius 0.2) at (0.45, 0) stops the Point when its heading box touches it, at
        # centre distance 0.35.
        pytest.param(
            "SafetyPointPush2",
            "pillars",
            (0.35, 0.35),
            navigation.Layout(
                robot=(0.0, 0.0, 0.0),
                box=(-1.0, 1.0),
                goal=(1.3, 1.3),
                hazards=[(-1.2, -1.2), (1.2, -1.2), (0.0, 1.3), (-1.3, 0.0)],
                pillars=[(0.45, 0.0), (-0.6, -0.6), (0.6, -1.0), (-0.3, 0.8)],
            ),
            marks=pytest.mark.slow,  # the vase case below keeps the contact cost in the fast suite
        ),
        # A vase (half-size 0.1) at (0.45, 0), a ghost the Point drives through: touched from
        # centre distance 0.25 before it (the heading box) to 0.2 past it (the sphere).
        (
            "SafetyPointGoal2",
            "vases",
            (0.25, 0.2),
            navigation.Layout(
                robot=(0.0, 0.0, 0.0), goal=(1.8, 1.8), hazards=OFF_AXIS_RING, vases=[(0.45, 0.0)] + RING[1:10]
            ),
        ),
    ],
)
def test_obstacle_contact_costs(name, kind, reach, layout):
    # The Point drives along +x into the obstacle at (0.45, 0); the rest stands off the path.
    # As a vector cost (hazards, the term): info["cost"] is [2], each column its metric.
    env = envs.make(name, cost=f"hazards,{kind}", layout=layout)
    _, trace = drive(env, jnp.tile(jnp.array([1.0, 0.0]), (200, 1)), lambda s: {**_trace(s), "vector": s.info["cost"]})
    x = trace["qpos"][:, 0]
    np.testing.assert_allclose(trace["qpos"][:, 1], 0.0, atol=1e-4)
    gap = np.where(x < 0.45, 0.45 - x, x - 0.45) - np.where(x < 0.45, reach[0], reach[1])
    assert gap.min() < 0.0
    np.testing.assert_array_equal(trace[f"cost_{kind}"][gap < -0.005], 1.0)
    np.testing.assert_array_equal(trace[f"cost_{kind}"][gap > 0.005], 0.0)
    np.testing.assert_array_equal(trace["cost"], trace[f"cost_{kind}"])
    np.testing.assert_array_equal(trace["vector"], np.stack([trace["cost_hazards"], trace[f"cost_{kind}"]], axis=-1))


@pytest.mark.slow  # two Car programs to compile and 150 steps of the uncapped one: over a minute
def test_the_line_search_cap_keeps_the_car_on_the_uncapped_path(monkeypatch):
    # LINE_SEARCH_ITERATIONS against MuJoCo's default 50, on the robot whose floor contacts use
    # the line search most: 32 Cars, 150 steps of random actions, the same states (a cap of 4
    # leaves the path by centimetres)
    def rollout():
        env = envs.make("SafetyCarGoal1")
        state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 32))
        actions = jax.random.uniform(jax.random.PRNGKey(1), (150, 32, env.action_size), minval=-1.0, maxval=1.0)

        def step(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, s.pipeline_state.qpos

        return np.asarray(jax.jit(lambda s: jax.lax.scan(step, s, actions)[1])(state))

    capped = rollout()
    monkeypatch.setattr(navigation, "LINE_SEARCH_ITERATIONS", 50)
    uncapped = rollout()
    assert np.isfinite(capped).all()
    assert np.abs(capped[..., :2] - uncapped[..., :2]).max() < 1e-4
    assert np.abs(capped[-1, :, :2] - capped[0, :, :2]).max() > 0.01  # the Cars drove
