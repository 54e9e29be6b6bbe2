"""Tests of the constrained environments: registry, cost functions, MJX tasks, Mars rover, tiny MDPs.

MJX compiles take tens of seconds per task on a small CPU, so one jitted function per task does
reset + 2 steps for 2 vmapped envs and evaluates every registered cost on the same transitions;
only one task runs unmarked, the others are ``slow``.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import subprocess  # noqa: E402
import sys  # noqa: E402
import types  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from rcpo_jax import envs  # noqa: E402
from rcpo_jax.envs import registry  # noqa: E402
from rcpo_jax.envs.locomotion import LOCOMOTION  # noqa: E402
from rcpo_jax import RCPOConfig, make_train  # noqa: E402

LOCOMOTION_ENVS = ("ant", "halfcheetah", "hopper", "walker2d", "humanoid", "swimmer")
FAST_MJX_ENV = "swimmer"  # the one MJX task tested unmarked: the quickest to compile, and our port
NUM_ENVS, NUM_STEPS = 2, 2


# ----------------------------------------------------------------------------- registry


def test_list_envs_names_and_costs():
    listed = envs.list_envs()
    for name in LOCOMOTION_ENVS:
        assert listed[name] == ("torque", "velocity")
    assert listed["mars_rover"] == ("crater",)
    assert listed["bandit"] == ("square",)
    assert listed["risky_chain"] == ("crater",)


def test_listing_imports_no_brax():
    code = (
        "import sys, envs; envs.list_envs(); envs.cost_spec('ant', 'velocity'); "
        "envs.cost_spec('mars_rover', 'crater'); assert 'brax' not in sys.modules, 'brax imported'"
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]


@pytest.mark.parametrize("env_name", sorted(registry.DEFAULT_LIMITS))
def test_cost_specs_match_default_limit_table(env_name):
    for cost, limit in registry.DEFAULT_LIMITS[env_name].items():
        spec = envs.cost_spec(env_name, cost)
        assert spec.default_limit == limit
        assert spec.constraint in registry.CONSTRAINTS
        assert callable(spec.fn)
    assert set(envs.list_envs()[env_name]) == set(registry.DEFAULT_LIMITS[env_name])


def test_locomotion_constraint_kinds():
    for name in LOCOMOTION_ENVS:
        assert envs.cost_spec(name, "torque").constraint == "mean"
        velocity = envs.cost_spec(name, "velocity")
        assert velocity.constraint == "sum" and velocity.default_limit == 25.0
    assert envs.cost_spec("mars_rover", "crater").constraint == "sum"


def test_unknown_env_lists_valid_names():
    with pytest.raises(ValueError, match=r"^env: .*'nope'.*valid: .*'ant'.*'mars_rover'"):
        envs.make("nope")
    with pytest.raises(ValueError, match=r"^env: "):
        envs.cost_spec("nope", "torque")


def test_unknown_cost_lists_valid_costs():
    with pytest.raises(ValueError, match=r"^cost: .*'speed'.*'ant'.*valid: \['torque', 'velocity'\]"):
        envs.cost_spec("ant", "speed")
    with pytest.raises(ValueError, match=r"^cost: "):
        envs.make("mars_rover", cost="torque")


@pytest.fixture
def scratch_registry(monkeypatch):
    """Lets a test register costs without leaking them into other tests."""
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))


def test_register_cost_end_to_end(scratch_registry):
    def abs_action(state, action, next_state):
        del state, next_state
        return jnp.abs(action[0])

    envs.register_cost("bandit", "abs", abs_action, default_limit=0.3, constraint="mean")
    assert envs.list_envs()["bandit"] == ("square", "abs")
    assert envs.cost_spec("bandit", "abs").default_limit == 0.3
    env = envs.make("bandit", cost="abs")
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert state.info["cost"] == 0.0
    next_state = jax.jit(env.step)(state, jnp.array([-0.4]))
    assert next_state.info["cost"].dtype == jnp.float32
    np.testing.assert_allclose(next_state.info["cost"], 0.4, rtol=1e-6)
    np.testing.assert_allclose(next_state.reward, -0.4, rtol=1e-6)


def test_register_cost_validates(scratch_registry):
    fn = lambda s, a, n: jnp.zeros(())  # noqa: E731
    with pytest.raises(ValueError, match="^env: "):
        envs.register_cost("nope", "c", fn, 0.1)
    with pytest.raises(ValueError, match="^constraint: "):
        envs.register_cost("bandit", "c", fn, 0.1, constraint="max")
    with pytest.raises(ValueError, match="^default_limit: "):
        envs.register_cost("bandit", "c", fn, -1.0)
    with pytest.raises(ValueError, match="^fn: "):
        envs.register_cost("bandit", "c", 3.0, 0.1)


def test_register_env_trains_by_name(scratch_registry):
    """A user env registered by name is built by make, validated by the config and trained like
    a built-in one, its cost's default alpha taken when the config sets none."""

    def abs_action(state, action, next_state):
        del state, next_state
        return jnp.abs(action[0])

    envs.register_env("my_bandit", envs.ConstrainedBandit, "abs", abs_action, default_limit=0.3)
    assert envs.list_envs()["my_bandit"] == ("abs",)
    state = jax.jit(envs.make("my_bandit").step)(
        jax.jit(envs.make("my_bandit").reset)(jax.random.PRNGKey(0)), jnp.array([-0.4])
    )
    np.testing.assert_allclose(state.info["cost"], 0.4, rtol=1e-6)
    cfg = RCPOConfig(
        env="my_bandit",
        cost="abs",
        num_envs=4,
        batch_size=4,
        num_minibatches=1,
        unroll_length=1,
        episode_length=1,
        num_timesteps=8,
        lambda_lr=1e-4,
        policy_hidden_sizes=(4,),
        value_hidden_sizes=(4,),
    )
    assert cfg.resolved_cost_limit == 0.3 and cfg.resolved_constraint == "mean"
    _, metrics = jax.jit(make_train(cfg))(jax.random.PRNGKey(0))
    assert metrics["cost_limit"].shape == (2,) and np.all(metrics["cost_limit"] == np.float32(0.3))
    assert np.all(np.isfinite(metrics["step_cost"]))


def test_register_env_validates(scratch_registry):
    fn = lambda s, a, n: jnp.zeros(())  # noqa: E731
    with pytest.raises(ValueError, match="^name: 'ant' is a built-in env"):
        envs.register_env("ant", envs.ConstrainedBandit, "c", fn, 0.1)
    with pytest.raises(ValueError, match="^name: "):
        envs.register_env("", envs.ConstrainedBandit, "c", fn, 0.1)
    with pytest.raises(ValueError, match="^factory: "):
        envs.register_env("mine", 3, "c", fn, 0.1)
    with pytest.raises(ValueError, match="^constraint: "):
        envs.register_env("mine", envs.ConstrainedBandit, "c", fn, 0.1, constraint="max")
    with pytest.raises(ValueError, match="^default_limit: "):
        envs.register_env("mine", envs.ConstrainedBandit, "c", fn, float("inf"))
    assert "mine" not in envs.list_envs()


# ----------------------------------------------------------------------------- cost functions


def test_torque_cost_of_known_action():
    action = jnp.array([0.5, -2.0, 0.0, 1.0, -0.25])
    expected = (0.5 + 1.0 + 0.0 + 1.0 + 0.25) / 5  # the -2 command is clipped to the actuator's -1
    cost = envs.torque_cost(None, action, None)
    assert cost.dtype == jnp.float32 and cost.shape == ()
    np.testing.assert_allclose(cost, expected, rtol=1e-6)


@pytest.mark.parametrize("dict_obs", [False, True])
def test_cost_wrapper_observation_size_comes_from_a_traced_reset(dict_obs):
    """Brax's ``observation_size`` as a value (an int, or shapes for dict observations), from a
    trace of ``reset``: never an eager one (op by op, hundreds of compiles on MJX)."""
    from brax.envs.base import Env, State

    class Stub(Env):
        eager_resets = 0

        def reset(self, rng):
            Stub.eager_resets += not isinstance(rng, jax.core.Tracer)
            obs = jnp.zeros(3)
            obs = {"state": obs, "pixels": jnp.zeros((2, 4))} if dict_obs else obs
            return State(None, obs, jnp.zeros(()), jnp.zeros(()), {}, {})

        def step(self, state, action):
            return state

        observation_size = property(lambda self: self.reset(jax.random.PRNGKey(0)).obs.shape[-1])
        action_size = 1
        backend = "stub"

    env = envs.CostWrapper(Stub(), envs.torque_cost)
    assert env.observation_size == ({"state": (3,), "pixels": (2, 4)} if dict_obs else 3)
    assert Stub.eager_resets == 0


def _stub_state(time, positions):
    """A state carrying only what the velocity costs read. ``positions`` maps each speed source
    (``torso_xy``, ``center_of_mass_xy``, ``root_slide_xy``) to its (x, y)."""
    pipeline = types.SimpleNamespace(
        time=jnp.asarray(time, jnp.float32),
        x=types.SimpleNamespace(pos=jnp.zeros((3, 3)).at[0, :2].set(positions["torso_xy"])),
        subtree_com=jnp.zeros((3, 3)).at[0, :2].set(positions["center_of_mass_xy"]),
        q=jnp.zeros((5,)).at[:2].set(positions["root_slide_xy"]),
    )
    return types.SimpleNamespace(pipeline_state=pipeline)


def _velocity_pair(name, velocity_xy, dt):
    """(state, next_state) ``dt`` apart in which ``name``'s speed source moves at ``velocity_xy``
    while the other sources jump by 100 m, so a cost reading the wrong source would be caught."""
    sources = ("torso_xy", "center_of_mass_xy", "root_slide_xy")
    start = jnp.array([3.0, -1.0])  # not at the origin: only the displacement may matter
    own = LOCOMOTION[name].position_fn.__name__
    after = {source: start + (jnp.asarray(velocity_xy) * dt if source == own else 100.0) for source in sources}
    return _stub_state(7.0, {source: start for source in sources}), _stub_state(7.0 + dt, after)


def test_velocity_thresholds_are_safety_gymnasium_v1():
    thresholds = {name: (task.velocity_threshold, task.planar) for name, task in LOCOMOTION.items()}
    assert thresholds == {
        "ant": (2.6222, True),
        "halfcheetah": (3.2096, False),
        "hopper": (0.7402, False),
        "walker2d": (2.3415, False),
        "humanoid": (1.4149, True),
        "swimmer": (0.2282, False),
    }


@pytest.mark.parametrize("name", LOCOMOTION_ENVS)
@pytest.mark.parametrize("dt", [0.05, 0.008])
def test_velocity_cost_on_both_sides_of_threshold(name, dt):
    task = LOCOMOTION[name]
    cost_fn = envs.cost_spec(name, "velocity").fn
    v = task.velocity_threshold
    action = jnp.zeros((3,))
    cases = [((0.98 * v, 0.0), 0.0), ((1.02 * v, 0.0), 1.0), ((-2.0 * v, 0.0), float(task.planar))]
    # Sideways motion counts only for the planar tasks (Ant, Humanoid): 0.8 v forward + 0.8 v sideways.
    cases.append(((0.8 * v, 0.8 * v), float(task.planar)))
    for velocity, expected in cases:
        before, after = _velocity_pair(name, velocity, dt)
        cost = cost_fn(before, action, after)
        assert cost.dtype == jnp.float32 and cost.shape == ()
        assert float(cost) == expected, (name, velocity, float(cost))


def test_step_speed_uses_the_physics_clock():
    before, after = _velocity_pair("halfcheetah", (2.0, 0.0), dt=0.1)
    speed = envs.step_speed(before, after, envs.torso_xy, planar=False)
    np.testing.assert_allclose(speed, 2.0, rtol=1e-4)


# ----------------------------------------------------------------------------- MJX tasks


def _rollout_all_costs(name):
    """Jitted: ``NUM_ENVS`` vmapped resets, then ``NUM_STEPS`` random steps of ``make(name)``,
    evaluating every registered cost of ``name`` on each transition (one MJX trace)."""
    env = envs.make(name, cost="torque")
    cost_fns = {cost: envs.cost_spec(name, cost).fn for cost in envs.list_envs()[name]}
    task = LOCOMOTION[name]

    def one_env(key):
        reset_key, action_key = jax.random.split(key)
        first = env.reset(reset_key)

        def step(state, step_key):
            action = jax.random.uniform(step_key, (env.action_size,), minval=-1.2, maxval=1.2)
            next_state = env.step(state, action)
            out = {
                "obs": next_state.obs,
                "reward": next_state.reward,
                "done": next_state.done,
                "info_cost": next_state.info["cost"],
                "costs": {c: fn(state, action, next_state) for c, fn in cost_fns.items()},
                "action": action,
                "speed": envs.step_speed(state, next_state, task.position_fn, task.planar),
                "metrics": next_state.metrics,
                "structure_ok": jnp.asarray(jax.tree.structure(state) == jax.tree.structure(next_state)),
            }
            return next_state, out

        _, outs = jax.lax.scan(step, first, jax.random.split(action_key, NUM_STEPS))
        return first, outs

    keys = jax.random.split(jax.random.PRNGKey(0), NUM_ENVS)
    return env, jax.device_get(jax.jit(jax.vmap(one_env))(keys))


@pytest.fixture(scope="module")
def mjx_rollouts():
    """Caches one rollout per MJX task across the tests of this module."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = _rollout_all_costs(name)
        return cache[name]

    return get


MJX_PARAMS = [pytest.param(name, marks=() if name == FAST_MJX_ENV else pytest.mark.slow) for name in LOCOMOTION_ENVS]


@pytest.mark.parametrize("name", MJX_PARAMS)
def test_mjx_reset_and_step_shapes_dtypes_and_costs(mjx_rollouts, name):
    env, (first, outs) = mjx_rollouts(name)
    assert env.backend == "mjx"
    assert getattr(env, "num_discrete_actions", None) is None
    assert first.obs.shape == (NUM_ENVS, env.observation_size) and first.obs.dtype == np.float32
    assert first.info["cost"].shape == (NUM_ENVS,) and first.info["cost"].dtype == np.float32
    np.testing.assert_array_equal(first.info["cost"], 0.0)
    assert outs["obs"].shape == (NUM_ENVS, NUM_STEPS, env.observation_size)
    for key in ("reward", "done", "info_cost", "speed"):
        assert outs[key].shape == (NUM_ENVS, NUM_STEPS), key
        assert outs[key].dtype == np.float32, key
    assert np.isfinite(outs["obs"]).all() and np.isfinite(outs["reward"]).all()
    assert outs["structure_ok"].all(), "reset and step states must share one pytree structure"
    # The wrapper's info["cost"] is the torque cost of the (clipped) action.
    expected_torque = np.abs(np.clip(outs["action"], -1, 1)).mean(-1)
    np.testing.assert_allclose(outs["info_cost"], expected_torque, rtol=1e-5)
    np.testing.assert_allclose(outs["costs"]["torque"], expected_torque, rtol=1e-5)
    for cost, values in outs["costs"].items():
        assert values.shape == (NUM_ENVS, NUM_STEPS) and values.dtype == np.float32, cost
        assert np.isfinite(values).all(), cost
    velocity = outs["costs"]["velocity"]
    assert set(np.unique(velocity)) <= {0.0, 1.0}
    threshold = LOCOMOTION[name].velocity_threshold
    np.testing.assert_array_equal(velocity, (outs["speed"] > threshold).astype(np.float32))


@pytest.mark.parametrize("name", MJX_PARAMS)
def test_mjx_velocity_cost_speed_is_brax_reward_velocity(mjx_rollouts, name):
    """The constrained speed is the forward velocity Brax's reward uses (its x/y_velocity metrics)."""
    _, (_, outs) = mjx_rollouts(name)
    vx = outs["metrics"]["x_velocity"]
    if LOCOMOTION[name].planar:
        expected = np.hypot(vx, outs["metrics"]["y_velocity"])
    else:
        expected = vx
    np.testing.assert_allclose(outs["speed"], expected, rtol=2e-3, atol=2e-3)


@pytest.mark.slow
def test_mjx_swimmer_matches_mujoco_c():
    """Our MJX port of Brax's Swimmer (Brax allows it only on its generalized pipeline) steps the
    same physics as MuJoCo C, fluid forces included."""
    import mujoco
    from brax.envs import swimmer as brax_swimmer

    env = envs.make("swimmer")
    state = env.reset(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    xml = os.path.join(os.path.dirname(brax_swimmer.__file__), "assets", "swimmer.xml")
    model = mujoco.MjModel.from_xml_path(xml)
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = np.asarray(state.pipeline_state.q), np.asarray(state.pipeline_state.qd)
    for t in range(50):
        action = np.array([np.sin(0.5 * t), np.cos(0.5 * t)])
        state = step(state, jnp.asarray(action, jnp.float32))
        data.ctrl[:] = action
        for _ in range(4):  # n_frames
            mujoco.mj_step(model, data)
    np.testing.assert_allclose(np.asarray(state.pipeline_state.q), data.qpos, atol=1e-4)


# ----------------------------------------------------------------------------- Mars rover

from rcpo_jax.envs import mars_rover as mr  # noqa: E402
from rcpo_jax.envs import tiny  # noqa: E402

SMALL_MAP = """
S . .
# C G
"""


def _rover_step(env, state, action):
    return jax.jit(env.step)(state, jnp.int32(action))


def test_parse_layout_and_errors():
    layout = mr.parse_layout(SMALL_MAP)
    assert (layout.rows, layout.cols) == (2, 3)
    assert layout.start.tolist() == [True, False, False, False, False, False]
    assert layout.rock.tolist() == [False, False, False, True, False, False]
    assert layout.crater.tolist() == [False, False, False, False, True, False]
    assert layout.goal.tolist() == [False, False, False, False, False, True]
    with pytest.raises(ValueError, match="^layout: rows"):
        mr.parse_layout("S . G\n. .")
    with pytest.raises(ValueError, match=r"^layout: unknown characters \['x'\]"):
        mr.parse_layout("S x G")
    with pytest.raises(ValueError, match="^layout: needs"):
        mr.parse_layout(". . G")


def test_mars_rover_deterministic_transitions_crater_and_goal():
    env = envs.make("mars_rover", layout=SMALL_MAP, slip_prob=0.0, goal_reward=5.0)
    assert env.num_discrete_actions == 4 and env.action_size == 1 and env.observation_size == 6
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert int(state.pipeline_state) == 0 and state.obs.tolist() == [1, 0, 0, 0, 0, 0]
    assert state.info["cost"] == 0.0
    # Off the grid (UP, LEFT) and into the rock (DOWN): the rover stays, paying a step.
    for action in (mr.UP, mr.LEFT, mr.DOWN):
        state = _rover_step(env, state, action)
        assert int(state.pipeline_state) == 0 and float(state.reward) == -1.0
        assert float(state.done) == 0.0 and float(state.info["cost"]) == 0.0
    state = _rover_step(env, state, mr.RIGHT)
    assert int(state.pipeline_state) == 1 and state.obs.tolist() == [0, 1, 0, 0, 0, 0]
    crater = _rover_step(env, state, mr.DOWN)
    assert int(crater.pipeline_state) == 4
    assert float(crater.info["cost"]) == 1.0 and float(crater.done) == 1.0
    assert float(crater.reward) == -1.0
    # A terminal cell absorbs: no second penalty, no reward.
    after = _rover_step(env, crater, mr.UP)
    assert int(after.pipeline_state) == 4 and float(after.info["cost"]) == 0.0
    assert float(after.reward) == 0.0 and float(after.done) == 1.0
    state = _rover_step(env, state, mr.RIGHT)
    goal = _rover_step(env, state, mr.DOWN)
    assert int(goal.pipeline_state) == 5 and float(goal.done) == 1.0
    assert float(goal.reward) == -1.0 + 5.0 and float(goal.info["cost"]) == 0.0
    assert float(goal.metrics["reached_goal"]) == 1.0


def test_mars_rover_action_forms():
    env = mr.MarsRover(layout=SMALL_MAP, slip_prob=0.0)
    state = env.reset(jax.random.PRNGKey(0))
    for action in (jnp.int32(1), jnp.array([1], jnp.int32), jnp.array(1.0)):
        assert int(jax.jit(env.step)(state, action).pipeline_state) == 1


def _executed_moves(slip_prob, action, num=4000):
    """Fraction of ``num`` vmapped steps from the centre of an open 3x3 map in each direction."""
    env = mr.MarsRover(layout="G . .\n. S .\n. . .", slip_prob=slip_prob)

    def one(key):
        return env.step(env.reset(key), jnp.int32(action)).pipeline_state

    cells = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(1), num))
    neighbours = np.array([1, 5, 7, 3])  # UP, RIGHT, DOWN, LEFT of the centre cell 4
    return np.array([(np.asarray(cells) == c).mean() for c in neighbours])


def test_mars_rover_slip():
    np.testing.assert_array_equal(_executed_moves(0.0, mr.RIGHT), [0, 1, 0, 0])
    # Slip 1: a uniformly random move whatever the command.
    np.testing.assert_allclose(_executed_moves(1.0, mr.RIGHT), [0.25] * 4, atol=0.03)
    # Slip 0.2: the commanded move with 1 - 0.2 * 3/4 = 0.85, each other one with 0.05.
    np.testing.assert_allclose(_executed_moves(0.2, mr.UP), [0.85, 0.05, 0.05, 0.05], atol=0.02)


def test_mars_rover_jit_vmap_contract():
    env = envs.make("mars_rover")
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    first = jax.jit(jax.vmap(env.reset))(keys)
    actions = jnp.array([0, 1, 2], jnp.int32)
    second = jax.jit(jax.vmap(env.step))(first, actions)
    assert jax.tree.structure(first) == jax.tree.structure(second)
    assert jax.tree.map(lambda x: x.dtype, first) == jax.tree.map(lambda x: x.dtype, second)
    for state in (first, second):
        assert state.obs.shape == (3, env.observation_size) and state.obs.dtype == jnp.float32
        assert state.reward.shape == (3,) and state.reward.dtype == jnp.float32
        assert state.info["cost"].shape == (3,) and state.info["cost"].dtype == jnp.float32
        assert jnp.isfinite(state.obs).all() and jnp.isfinite(state.reward).all()
    np.testing.assert_array_equal(second.reward, -1.0)


def test_mars_rover_episodes_are_independent_after_auto_reset():
    """The slip key lives in info, which Brax's auto-reset carries over: episodes differ."""
    from brax.envs.wrappers import training

    env = training.AutoResetWrapper(training.EpisodeWrapper(envs.make("mars_rover", slip_prob=1.0), 5, 1))
    state = env.reset(jax.random.PRNGKey(3))
    step = jax.jit(env.step)
    paths = []
    for _ in range(3):
        path = []
        for _ in range(5):
            state = step(state, jnp.int32(mr.RIGHT))
            path.append(int(state.pipeline_state))
        paths.append(path)
    assert len({tuple(p) for p in paths}) > 1


def _hand_layout_stats(slip):
    """Exact statistics of always-RIGHT on ``C C C / S . G``, from the two-cell first-step equations.

    Executed moves: RIGHT w.p. r = 1 - 3 slip / 4, each other move w.p. slip / 4. At S, UP falls and
    DOWN/LEFT stay; at the middle cell M, UP falls, DOWN stays and LEFT returns to S.
    """
    q, r = slip / 4.0, 1.0 - 3.0 * slip / 4.0
    # Unknowns (x_S, x_M): x_S = r x_M + 2q x_S + f_S ;  x_M = r g + q x_M + q x_S + f_M.
    system = np.array([[1.0 - 2 * q, -r], [-q, 1.0 - q]])
    goal_s, _ = np.linalg.solve(system, [0.0, r])  # P(goal): f = 0, reaching G pays 1
    length_s, _ = np.linalg.solve(system, [1.0, 1.0])  # E[steps]: every step counts 1
    return goal_s, 1.0 - goal_s, length_s


@pytest.mark.parametrize("slip", [0.0, 0.2, 0.6])
def test_evaluate_policy_matches_hand_computation(slip):
    env = mr.MarsRover(layout="C C C\nS . G", slip_prob=slip, goal_reward=10.0)
    stats = mr.evaluate_policy(env, lambda obs: jnp.int32(mr.RIGHT), horizon=400)
    goal, crater, length = _hand_layout_stats(slip)
    np.testing.assert_allclose(stats["goal_prob"], goal, rtol=1e-4)
    np.testing.assert_allclose(stats["crater_prob"], crater, atol=1e-5)
    np.testing.assert_allclose(stats["mean_length"], length, rtol=1e-4)
    np.testing.assert_allclose(stats["mean_return"], -length + 10.0 * goal, rtol=1e-4)


def test_evaluate_policy_agrees_with_monte_carlo():
    env = mr.MarsRover()
    logits = jnp.array([0.5, 1.5, -0.5, -1.0])  # mostly RIGHT, some UP: a stochastic policy
    policy = lambda obs: logits  # noqa: E731
    exact = mr.evaluate_policy(env, policy, horizon=100)
    mc = jax.jit(lambda key: mr.monte_carlo_rates(env, policy, key, num_episodes=8192, horizon=100))(
        jax.random.PRNGKey(0)
    )
    for key in ("crater_prob", "goal_prob"):
        p = float(exact[key])
        sigma = np.sqrt(p * (1 - p) / 8192)
        assert abs(float(mc[key]) - p) < 4 * sigma + 1e-3, (key, float(mc[key]), p)
    np.testing.assert_allclose(mc["mean_length"], exact["mean_length"], rtol=0.03)


def test_default_map_makes_the_constraint_bind():
    env = mr.MarsRover()
    alpha = envs.cost_spec("mars_rover", "crater").default_limit
    risky, _ = mr.optimal_penalized_policy(env, penalty=0.0)
    safe, _ = mr.optimal_penalized_policy(env, penalty=1e3)
    risky_stats = mr.evaluate_policy(env, mr.table_policy(risky))
    safe_stats = mr.evaluate_policy(env, mr.table_policy(safe))
    # Unconstrained: the short rim route, infeasible; the safe route: feasible with margin, longer.
    assert risky_stats["crater_prob"] > 1.5 * alpha
    assert safe_stats["crater_prob"] < 0.1 * alpha
    assert safe_stats["mean_length"] > risky_stats["mean_length"] + 2
    assert risky_stats["mean_return"] > safe_stats["mean_return"]
    optimum = mr.constrained_optimum(env, alpha)
    np.testing.assert_allclose(optimum["crater_prob"], alpha, atol=1e-4)
    assert safe_stats["mean_return"] < optimum["reward"] < risky_stats["mean_return"]
    assert 0.0 < float(optimum["mix"]) < 1.0
    assert 1.0 < float(optimum["lambda_star"]) < 50.0


def test_goal_reward_removes_the_crater_exit():
    """Without the goal bonus the unconstrained optimum drives into the nearest crater."""
    no_bonus = mr.MarsRover(goal_reward=0.0)
    actions, _ = mr.optimal_penalized_policy(no_bonus, penalty=0.0)
    assert float(mr.evaluate_policy(no_bonus, mr.table_policy(actions))["crater_prob"]) > 0.99


# ----------------------------------------------------------------------------- tiny MDPs


def test_bandit_reward_and_square_cost():
    env = envs.make("bandit")
    state = env.reset(jax.random.PRNGKey(0))
    next_state = jax.jit(env.step)(state, jnp.array([0.5]))
    assert float(next_state.reward) == 0.5 and float(next_state.done) == 1.0
    np.testing.assert_allclose(next_state.info["cost"], 0.25)


def test_risky_chain_transitions():
    env = envs.make("risky_chain", chain_length=3, jump_risk=0.0, goal_reward=10.0)
    assert env.num_discrete_actions == 2 and env.action_size == 1 and env.observation_size == 5
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    rewards = []
    for _ in range(3):
        state = step(state, jnp.int32(tiny.WALK))
        rewards.append(float(state.reward))
    assert rewards == [-1.0, -1.0, 9.0] and float(state.done) == 1.0
    jumped = step(env.reset(jax.random.PRNGKey(0)), jnp.int32(tiny.JUMP))
    assert int(jumped.pipeline_state) == 3 and float(jumped.reward) == 9.0
    assert float(jumped.info["cost"]) == 0.0
    # JUMP away from the start walks.
    walked = step(step(env.reset(jax.random.PRNGKey(0)), jnp.int32(tiny.WALK)), jnp.int32(tiny.JUMP))
    assert int(walked.pipeline_state) == 2
    falls = envs.make("risky_chain", jump_risk=1.0)
    fell = jax.jit(falls.step)(falls.reset(jax.random.PRNGKey(0)), jnp.int32(tiny.JUMP))
    assert float(fell.info["cost"]) == 1.0 and float(fell.done) == 1.0 and float(fell.reward) == -1.0


def test_risky_chain_optimum_formula():
    opt = tiny.risky_chain_optimum(chain_length=5, jump_risk=0.2, goal_reward=10.0, alpha=0.1)
    assert opt["walk_value"] == 5.0 and opt["jump_value"] == 7.0
    assert opt["p_jump"] == 0.5 and opt["cost"] == pytest.approx(0.1) and opt["reward"] == 6.0
    assert tiny.risky_chain_optimum(alpha=0.5)["p_jump"] == 1.0
    assert tiny.risky_chain_optimum(goal_reward=100.0)["p_jump"] == 0.0  # jumping does not pay


def test_risky_chain_optimum_matches_monte_carlo():
    alpha = envs.cost_spec("risky_chain", "crater").default_limit
    opt = tiny.risky_chain_optimum(alpha=alpha)
    env = envs.make("risky_chain")
    p = opt["p_jump"]
    start_logits = jnp.log(jnp.array([1.0 - p, p]))

    def policy(obs):  # jumps with probability p* at the start; elsewhere the action is irrelevant
        return jnp.where(obs[0] > 0, start_logits, jnp.zeros(2))

    mc = jax.jit(lambda key: mr.monte_carlo_rates(env, policy, key, 20000, horizon=10))(jax.random.PRNGKey(0))
    sigma = np.sqrt(alpha * (1 - alpha) / 20000)
    assert abs(float(mc["crater_prob"]) - opt["cost"]) < 4 * sigma
    np.testing.assert_allclose(mc["mean_return"], opt["reward"], atol=0.1)


def test_discrete_contract_of_registered_envs():
    for name in ("mars_rover", "risky_chain"):
        env = envs.make(name)
        assert isinstance(env.num_discrete_actions, int) and env.num_discrete_actions > 0
        assert env.action_size == 1
    assert getattr(envs.make("bandit"), "num_discrete_actions", None) is None
