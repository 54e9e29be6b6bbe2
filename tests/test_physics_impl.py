"""``physics_impl``: MJX's JAX and Warp implementations of the six locomotion tasks.

The Warp tests need the ``[warp]`` extra (warp-lang) and are skipped without it.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import tiny_ant_config, train_iterations
from rcpo_jax import envs
import rcpo_jax
from rcpo_jax.envs import physics
from rcpo_jax.host.cli import build_parser, resolve_config
from rcpo_jax.core.presets import load_preset

TASKS = ("ant", "halfcheetah", "hopper", "walker2d", "humanoid", "swimmer")
SOLVER_STOPS_EARLY = ("ant", "walker2d", "humanoid")
"""Their MJX solver stops at its iteration limit, unconverged (Ant and Humanoid: Brax's 1 Newton
iteration; Walker2d: at some steps its 4), so the solver's starting point, where MuJoCo Warp
differs from MJX-JAX (see ``envs.physics``), shows."""

# Capacity overflows (contacts, constraint rows, ...) that would drop physics; hitting the solver's
# iteration limit (Brax's 1-iteration settings do so by design) is not one.
CAPACITY_FLAGS = 0x1FFF & ~(0x200 | 0x400)  # every OverflowType bit but ITERATIONS, LS_ITERATIONS

needs_warp = pytest.mark.skipif(not physics.warp_available(), reason="needs the [warp] extra")


def test_config_and_cli_take_physics_impl():
    assert rcpo_jax.RCPOConfig().physics_impl == "jax"
    assert rcpo_jax.RCPOConfig(physics_impl="warp").physics_impl == "warp"
    with pytest.raises(ValueError, match="^physics_impl: must be one of"):
        rcpo_jax.RCPOConfig(physics_impl="cuda")
    with pytest.raises(ValueError, match="^physics_impl: must be 'jax' when num_devices"):
        rcpo_jax.RCPOConfig(physics_impl="warp", num_devices=2, num_envs=8, batch_size=8, num_minibatches=2)
    args = build_parser().parse_args(["--env", "ant", "--cost", "torque", "--physics-impl", "warp"])
    cfg, _, _ = resolve_config(args, has_gpu=False)
    cpu_preset = load_preset("ant_torque_cpu")
    assert cfg.physics_impl == "warp" and cfg.num_envs == cpu_preset["num_envs"]  # the CPU preset, on Warp


def test_make_checks_physics_impl():
    with pytest.raises(ValueError, match="^physics_impl: must be one of"):
        envs.make("ant", physics_impl="cuda")
    with pytest.raises(ValueError, match="^physics_impl: 'mars_rover' has no MJX physics"):
        envs.make("mars_rover", physics_impl="warp", num_worlds=4)
    with pytest.raises(ValueError, match="^num_worlds: only for physics_impl='warp'"):
        envs.make("ant", num_worlds=4)
    from rcpo_jax.envs.playground import DM_CONTROL_TASKS, PREFIX

    assert envs.mjx_envs() == TASKS + tuple(PREFIX + task for task in DM_CONTROL_TASKS)


@pytest.mark.parametrize("name", ["ant", "humanoid"])
def test_model_with_options_is_the_model_the_jax_env_steps(name):
    """Brax sets Ant's and Humanoid's solver options on the JAX model only; the MjModel the Warp
    model is built from must carry them: rebuilt on JAX, it gives the env's options exactly."""
    sys = envs.make(name).unwrapped.sys
    model = physics.model_with_options(sys)
    assert sys.mj_model.opt.iterations != model.opt.iterations == 1  # the XML says 4 / 8
    rebuilt = mujoco.mjx.put_model(model, impl="jax").opt
    for field in (
        "solver",
        "iterations",
        "ls_iterations",
        "disableflags",
        "cone",
        "integrator",
        "jacobian",
        "timestep",
        "tolerance",
        "ls_tolerance",
        "impratio",
        "gravity",
    ):
        np.testing.assert_array_equal(
            np.asarray(getattr(rebuilt, field)), np.asarray(getattr(sys.opt, field)), err_msg=field
        )


@needs_warp
def test_warp_env_requires_num_worlds():
    with pytest.raises(ValueError, match="^num_worlds: physics_impl='warp' needs"):
        envs.make("ant", physics_impl="warp")


def _without_warm_start(jax_env, warp_env):
    """Both envs with MuJoCo's warm start disabled (the solver then starts from qacc_smooth in
    both implementations)."""
    flags = int(jax_env.sys.opt.disableflags) | int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
    jax_env.sys = jax_env.sys.tree_replace({"opt.disableflags": flags})
    contacts, rows = physics.capacity(jax_env.sys)
    warp_env.sys = physics.warp_system(jax_env.sys)
    warp_env._warp_data = physics.make_warp_data(warp_env.sys.mj_model, warp_env.num_worlds, contacts, rows)


def _compare(name, warm_start=True, num_envs=2, num_steps=200):
    """JAX rollout of ``num_steps`` env steps from ``num_envs`` resets with uniform random
    actions; then one env step from each of its states with the controls JAX applied there
    (``ctrl``), on Warp and on MuJoCo C (float64, the same model and options).

    Returns ``(reset_gap, warp_gaps, c_gaps, Warp overflow flags)``, a gap being
    ``(max |qpos - JAX's|, max |qvel - JAX's|)`` over all steps and envs."""
    jax_env = envs.make(name).unwrapped
    warp_env = envs.make(name, physics_impl="warp", num_worlds=num_envs).unwrapped
    if not warm_start:
        _without_warm_start(jax_env, warp_env)
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    actions = jax.random.uniform(
        jax.random.PRNGKey(1), (num_steps, num_envs, jax_env.action_size), minval=-1.0, maxval=1.0
    )

    @jax.jit
    def jax_rollout(keys, actions):
        first = jax.vmap(jax_env.reset)(keys)

        def body(state, action):
            state = jax.vmap(jax_env.step)(state, action)
            return state, state.pipeline_state

        return first.pipeline_state, jax.lax.scan(body, first, actions)[1]

    template = warp_env._warp_data

    @jax.jit
    def warp_steps_from(states, controls):
        def body(_, inputs):
            ps, control = inputs

            def as_warp(q, qd, act, warm, time):  # the JAX state, every integrated quantity
                data = template.replace(qpos=q, qvel=qd, act=act, qacc_warmstart=warm, time=time)
                return physics._brax_state(warp_env.sys, data)

            state = jax.vmap(as_warp)(ps.qpos, ps.qvel, ps.act, ps.qacc_warmstart, ps.time)
            nxt = jax.vmap(warp_env.pipeline_step)(state, control)
            return None, (nxt.qpos, nxt.qvel, nxt._impl.overflow)

        return jax.lax.scan(body, None, (states, controls))[1]

    first, states = jax_rollout(keys, actions)
    warp_first = jax.jit(jax.vmap(warp_env.reset))(keys)
    reset_gap = max(
        float(jnp.abs(warp_first.obs - jax.vmap(jax_env.reset)(keys).obs).max()),
        float(jnp.abs(warp_first.pipeline_state.qpos - first.qpos).max()),
    )
    before = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b[:-1]]), first, states)
    # The controls JAX's pipeline applied, not the env's actions: an env may map its actions
    # onto the actuators' ctrlrange first (Brax's Humanoid scales [-1, 1] to its [-0.4, 0.4]),
    # and raw actions would be clipped to that range instead, another problem for Warp and C.
    controls = states.ctrl
    qpos, qvel, overflow = warp_steps_from(before, controls)
    c_qpos, c_qvel = _mujoco_steps_from(
        physics.model_with_options(jax_env.sys), before, np.asarray(controls), jax_env._n_frames
    )
    gaps = lambda q, v: (
        float(np.abs(np.asarray(q) - states.qpos).max()),  # noqa: E731
        float(np.abs(np.asarray(v) - states.qvel).max()),
    )
    flags = int(np.bitwise_or.reduce(np.asarray(overflow).ravel()))
    return reset_gap, gaps(qpos, qvel), gaps(c_qpos, c_qvel), flags


def _mujoco_steps_from(model, states, controls, n_frames):
    """One env step (``n_frames`` ``mj_step``) of MuJoCo C from each state of ``states``
    (``[T, B, ...]``) with ``ctrl = controls[t, b]``: ``(qpos [T, B, nq], qvel [T, B, nv])``."""
    data = mujoco.MjData(model)
    fields = ("qpos", "qvel", "act", "qacc_warmstart", "time")
    host = {f: np.asarray(getattr(states, f), np.float64) for f in fields}
    qpos, qvel = np.zeros(host["qpos"].shape), np.zeros(host["qvel"].shape)
    for t, b in np.ndindex(controls.shape[:2]):
        for f in fields:
            if f == "time":
                data.time = host[f][t, b]
            else:
                getattr(data, f)[:] = host[f][t, b]
        data.ctrl[:] = controls[t, b]
        for _ in range(n_frames):
            mujoco.mj_step(model, data)
        qpos[t, b], qvel[t, b] = data.qpos, data.qvel
    return qpos, qvel


GAP_FACTOR = 10.0


def _assert_same_physics(name, warm_start=True):
    reset_gap, warp_gap, c_gap, flags = _compare(name, warm_start)
    print(
        f"{name} (warm start {'on' if warm_start else 'off'}): reset {reset_gap:.1e}; one env "
        f"step, max |qpos|, |qvel| from JAX's: Warp {warp_gap[0]:.2e}, {warp_gap[1]:.2e}; "
        f"MuJoCo C {c_gap[0]:.2e}, {c_gap[1]:.2e}; overflow flags {flags:#x}"
    )
    assert flags & CAPACITY_FLAGS == 0
    assert reset_gap <= 1e-5  # float32 rounding of the observation (Humanoid's: 1.2e-6)
    assert warp_gap[0] <= GAP_FACTOR * c_gap[0] and warp_gap[1] <= GAP_FACTOR * c_gap[1]


@needs_warp
@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(
            name,
            marks=pytest.mark.xfail(
                strict=True,
                reason="MuJoCo Warp starts the solver from qacc_warmstart, MJX-JAX from the "
                "cheaper of qacc_warmstart and qacc_smooth; with 1 Newton iteration the start decides "
                "the step",
            ),
        )
        if name in SOLVER_STOPS_EARLY
        else name
        for name in TASKS
    ],
)
def test_warp_steps_like_jax(name):
    """Same trajectory: along a 200-step JAX rollout of 2 envs (uniform random actions, the same
    reset), one Warp env step from each JAX state (qpos, qvel, act, warm start, time) with the
    same action lands on JAX's next state, and both resets give the same state and observation.

    Per step, not free-running: random-action trajectories of these tasks are chaotic, and even
    MJX-JAX (float32) and MuJoCo C (float64) part by O(1) in qpos within 100 env steps, so a
    free-running comparison over a few hundred steps measures the chaos, not the physics.

    Tolerance: Warp's largest gap to JAX (qpos and qvel, over all steps and envs) is at most 10x
    MuJoCo C's from the same states (float64, the same model and options): the reference
    implementation's own distance to JAX is JAX's float32 rounding, amplified by the contact
    solve. Two float32 implementations that sum in different orders are expected within a few
    times that; 10x leaves room, and a real mismatch is far beyond it (Ant at Brax's options:
    Warp 0.14 in qpos and 6.6 in qvel per step, from the solver start). No capacity overflow
    (dropped contacts or constraint rows) is allowed. Ant, Walker2d and Humanoid differ
    (expected failure, reason above); ``test_warp_steps_like_jax_without_warm_start`` checks
    that that is the only difference.

    At Brax's options (Ant, Humanoid: 4 line-search iterations) MuJoCo C's own gap is mostly
    not rounding: C counts every cost evaluation of its line search against ``ls_iterations``
    (the start and the first Newton point take two), MJX-JAX and Warp (one bracketing algorithm)
    count bracket updates of three evaluations each, so C stops its line search earlier, at
    another step size. With the line search run to the end both agree to rounding (float64
    MJX-JAX). The criterion is looser for those tasks (docs/performance.md has the figures).
    """
    _assert_same_physics(name)


@needs_warp
@pytest.mark.slow
@pytest.mark.parametrize("name", SOLVER_STOPS_EARLY)
def test_warp_steps_like_jax_without_warm_start(name):
    """Ant, Walker2d and Humanoid with the warm start disabled in both implementations (both
    then start the solver from qacc_smooth): the same physics, to the tolerance of
    ``test_warp_steps_like_jax``."""
    _assert_same_physics(name, warm_start=False)


@needs_warp
@pytest.mark.slow
def test_warp_trains_ant_on_cpu():
    """A tiny RCPO run on Warp Ant: finite metrics, lambda moves, one compile of train_step.
    Slow: on a fresh Warp kernel cache (CI) compiling Warp's kernels alone takes over a minute."""
    _, state, rows, step = train_iterations(tiny_ant_config(physics_impl="warp"))
    for metrics in rows:
        for name in ("constraint_estimate", "lagrange_multiplier", "actor_loss", "critic_loss"):
            assert np.isfinite(metrics[name]), name
    assert 0.0 < float(metrics["constraint_estimate"]) <= 1.0
    assert float(metrics["lagrange_multiplier"]) > 0.0
    assert step._cache_size() == 1
    flags = int(np.bitwise_or.reduce(np.asarray(state.envs.env_state.pipeline_state._impl.overflow)))
    assert flags & CAPACITY_FLAGS == 0
