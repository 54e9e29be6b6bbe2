"""MuJoCo Playground tasks: the ``playground:TASK`` names, their costs on the device, training by
name, from an instance and from the command line, and the one-line errors (a bad task name, robot
models not downloaded, an unadapted env).

MJX compiles dominate: CartpoleBalance and PendulumSwingup train (the quickest to compile),
CheetahRun is only reset and stepped.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import json  # noqa: E402
import pathlib  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

pytest.importorskip("mujoco_playground")

from mujoco_playground._src import dm_control_suite, mjx_env  # noqa: E402

from rcpo_jax import RCPOConfig, envs, make_train  # noqa: E402
from rcpo_jax.envs import playground, registry  # noqa: E402
from rcpo_jax.envs.costs import center_of_mass_xy, step_speed  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[1]
MENAGERIE_TASK = "Go1JoystickFlatTerrain"  # a locomotion task: its robot comes from the Menagerie
# 3 iterations of 4 envs x 5 steps, 10-step episodes: two of them end in each env.
TINY = dict(
    num_envs=4,
    batch_size=4,
    num_minibatches=1,
    unroll_length=5,
    num_epochs=1,
    episode_length=10,
    num_timesteps=60,
    policy_hidden_sizes=(8,),
    value_hidden_sizes=(8,),
    actor_lr=1e-3,
    critic_lr=3e-3,
    lambda_lr=5e-4,
    stagger_episodes=False,
)


def test_listing_has_every_dm_control_task_with_its_costs_and_limits():
    assert sorted(playground.DM_CONTROL_TASKS) == sorted(dm_control_suite.ALL_ENVS)
    listed = envs.list_envs()
    for task in dm_control_suite.ALL_ENVS:
        name = "playground:" + task
        costs = ("torque", "velocity") if task in playground.SPEEDS else ("torque",)
        assert listed[name] == costs
        assert registry.DEFAULT_LIMITS[name] == {cost: {"torque": 0.25, "velocity": 25.0}[cost] for cost in costs}
        assert envs.cost_spec(name, "torque").constraint == "mean"
        assert name in envs.mjx_envs()
    assert envs.cost_spec("playground:CheetahRun", "velocity").constraint == "sum"
    assert envs.cost_spec("playground:CheetahRun", "velocity").default_limit == 25.0


def test_velocity_thresholds_are_half_the_rewards_target_speeds():
    from mujoco_playground._src.dm_control_suite import cheetah, hopper, humanoid, walker

    targets = {
        "CheetahRun": cheetah._RUN_SPEED,
        "HopperHop": hopper._HOP_SPEED,
        "WalkerWalk": walker.WALK_SPEED,
        "WalkerRun": walker.RUN_SPEED,
        "HumanoidWalk": humanoid.WALK_SPEED,
        "HumanoidRun": humanoid.RUN_SPEED,
    }
    assert {task: spec.target_speed for task, spec in playground.SPEEDS.items()} == targets
    assert [task for task, spec in playground.SPEEDS.items() if spec.planar] == ["HumanoidWalk", "HumanoidRun"]
    for task, spec in playground.SPEEDS.items():
        assert spec.threshold == targets[task] / 2
        assert f"> {targets[task] / 2} m/s" in envs.cost_spec("playground:" + task, "velocity").description
        # The cost measures the whole-body COM; the reward reads the torso subtree's: the same
        # point where the torso is the world's only child body.
        model = dm_control_suite.load(task, config_overrides={"impl": "jax"}).mj_model
        roots = [model.body(i).name for i in range(1, model.nbody) if model.body_parentid[i] == 0]
        assert roots == ["torso"], (task, roots)


def _rollout(env, steps, action):
    """Jitted reset + ``steps`` steps of 2 vmapped envs, the transitions stacked ``[steps, 2]``."""

    def run(keys):
        state = jax.vmap(env.reset)(keys)

        def step(state, _):
            next_state = jax.vmap(env.step)(state, jnp.broadcast_to(action, (2, env.action_size)))
            return next_state, (state, next_state)

        return jax.lax.scan(step, state, None, length=steps)[1]

    return jax.jit(run)(jax.random.split(jax.random.PRNGKey(0), 2))


@pytest.mark.slow
def test_cheetah_run_torque_and_velocity_costs_on_the_device():
    env = envs.make("playground:CheetahRun", cost="velocity")
    assert (env.observation_size, env.action_size, env.episode_length, env.action_repeat) == (17, 6, 1000, 1)
    action = jnp.array([1.5, -0.3, 0.7, -1.0, 0.2, 0.9])
    before, after = _rollout(env, 4, action)
    assert isinstance(after.info["cost"], jax.Array) and after.info["cost"].dtype == jnp.float32
    assert np.all(np.isfinite(after.reward)) and np.any(after.reward != 0)
    speed = jax.vmap(jax.vmap(lambda s, n: step_speed(s, n, center_of_mass_xy, False)))(before, after)
    np.testing.assert_array_equal(after.info["cost"], (speed > 5.0).astype(np.float32))
    # the speed the cost reads is the reward's (its torso_subtreelinvel sensor), to a step's change
    model = env.mj_model
    sensor = jax.vmap(jax.vmap(lambda d: mjx_env.get_sensor_data(model, d, "torso_subtreelinvel")[0]))(
        after.pipeline_state
    )
    np.testing.assert_allclose(speed, sensor, atol=0.05)
    torque = envs.cost_spec("playground:CheetahRun", "torque").fn(None, action, None)
    np.testing.assert_allclose(torque, np.mean(np.abs(np.clip(action, -1, 1))), rtol=1e-6)


@pytest.mark.slow
def test_cartpole_balance_writes_reward_and_torque_cost():
    env = envs.make("playground:CartpoleBalance", cost="torque")
    _, after = _rollout(env, 2, jnp.array([-0.5]))
    assert after.info["cost"].dtype == jnp.float32
    np.testing.assert_allclose(after.info["cost"], 0.5, rtol=1e-6)
    assert np.all((after.reward > 0) & (after.reward <= 1))


def _assert_trained(metrics, cfg):
    assert metrics["env_steps"].shape == (cfg.num_iterations,) and cfg.num_iterations == 3
    for name in ("step_reward", "step_cost", "constraint_estimate", "lagrange_multiplier", "actor_loss"):
        assert np.all(np.isfinite(metrics[name])), name
    assert np.all((metrics["step_cost"] > 0) & (metrics["step_cost"] <= 1))


@pytest.mark.slow  # the command-line test trains this task by name too
def test_trains_a_task_by_name():
    cfg = RCPOConfig(env="playground:CartpoleBalance", cost="torque", **TINY)
    _, metrics = jax.jit(make_train(cfg))(jax.random.PRNGKey(0))
    _assert_trained(metrics, cfg)
    assert np.all(metrics["cost_limit"] == np.float32(0.25))


@pytest.mark.slow
def test_trains_a_playground_instance_through_from_playground():
    instance = dm_control_suite.load("PendulumSwingup", config_overrides={"impl": "jax", "episode_length": 10})
    cfg = RCPOConfig(env="custom", cost="torque", cost_limit=0.3, constraint="mean", **TINY)
    _, metrics = jax.jit(make_train(cfg, env=envs.from_playground(instance, cost="torque")))(jax.random.PRNGKey(1))
    _assert_trained(metrics, cfg)


def test_an_unadapted_or_mismatched_instance_is_refused_naming_the_fix():
    instance = dm_control_suite.load("PendulumSwingup", config_overrides={"impl": "jax"})
    cfg = RCPOConfig(env="custom", cost="torque", cost_limit=0.3, constraint="mean", **TINY)
    with pytest.raises(ValueError, match=r"^env: SwingUp is a MuJoCo Playground env.*envs\.from_playground\("):
        make_train(cfg, env=instance)
    with pytest.raises(ValueError, match=r"^episode_length: the config's 10 differs .* \(1000\)"):
        make_train(cfg, env=envs.from_playground(instance))
    with pytest.raises(ValueError, match=r"^velocity_threshold: "):
        envs.from_playground(instance, cost="velocity")
    with pytest.raises(ValueError, match=r"^cost: 'speed'"):
        envs.from_playground(instance, cost="speed")
    with pytest.raises(ValueError, match=r"^env: must be a MuJoCo Playground MjxEnv"):
        envs.from_playground(envs.make("bandit"))


def test_a_bad_task_name_names_the_field_and_the_tasks():
    pattern = r"^env: unknown Playground task 'playground:CheetahWalk'; valid: \[.*'playground:CheetahRun'"
    with pytest.raises(ValueError, match=pattern):
        RCPOConfig(env="playground:CheetahWalk", cost="torque")
    with pytest.raises(ValueError, match=pattern):
        envs.make("playground:CheetahWalk")
    with pytest.raises(ValueError, match=r"^cost: .*valid: \['torque'\]"):
        envs.make("playground:CartpoleBalance", cost="velocity")


def test_a_task_whose_robot_models_are_not_downloaded_fails_in_one_line(monkeypatch, tmp_path):
    monkeypatch.setattr(mjx_env, "MENAGERIE_PATH", tmp_path / "mujoco_menagerie")

    def no_download(*args, **kwargs):
        raise AssertionError("Playground's git download was started")

    monkeypatch.setattr(mjx_env, "ensure_menagerie_exists", no_download)
    monkeypatch.setattr(mjx_env, "_clone_with_progress", no_download)
    for make in (
        lambda: envs.make("playground:" + MENAGERIE_TASK),
        lambda: RCPOConfig(env="playground:" + MENAGERIE_TASK),
    ):
        with pytest.raises(playground.ModelsNotDownloaded) as error:
            make()
        message = str(error.value)
        assert "\n" not in message
        assert message.startswith(f"env: Playground task '{MENAGERIE_TASK}' needs the MuJoCo Menagerie robot models")
        assert str(tmp_path / "mujoco_menagerie") in message and "ensure_menagerie_exists()" in message


def _train_cli(*args, timeout=300):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO)}
    command = [sys.executable, str(REPO / "train.py"), *args]
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout, cwd=REPO)


@pytest.mark.skipif(mjx_env.MENAGERIE_PATH.exists(), reason="the Menagerie is downloaded here")
def test_the_cli_refuses_a_menagerie_task_in_one_line_without_a_traceback(tmp_path):
    result = _train_cli("--env", "playground:" + MENAGERIE_TASK, "--cost", "torque", "--run-dir", str(tmp_path / "r"))
    assert result.returncode == 2, result.stderr[-2000:]
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "needs the MuJoCo Menagerie robot models" in lines[0], result.stderr[-2000:]
    assert "Traceback" not in result.stderr and "Cloning" not in result.stderr + result.stdout
    assert not (tmp_path / "r").exists()


@pytest.mark.slow  # Playground's wrapper, costs and refusals stay in the fast suite
def test_the_cli_trains_a_playground_task_with_a_cost(tmp_path):
    sizes = [f"--{k.replace('_', '-')}" for k in TINY]
    values = [",".join(map(str, v)) if isinstance(v, tuple) else str(v) for v in TINY.values()]
    flags = [item for pair in zip(sizes, values) for item in pair]
    flags = [f.replace("--stagger-episodes", "--no-stagger-episodes") for f in flags if f != "False"]
    run_dir = tmp_path / "run"
    result = _train_cli(
        "--env", "playground:CartpoleBalance", "--cost", "torque", *flags, "--run-dir", str(run_dir), "--no-plots"
    )
    assert result.returncode == 0, result.stderr[-3000:]
    config = json.loads((run_dir / "config.json").read_text())
    assert config["env"] == "playground:CartpoleBalance" and config["cost"] == "torque"
    assert config["discount"] == 0.995  # from the playground_torque preset, sized by the flags
    final = json.loads((run_dir / "summary.json").read_text())["final"]
    assert np.isfinite(final["step_reward"]) and 0 < final["step_cost"] <= 1, final
