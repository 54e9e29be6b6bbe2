"""The Brax side of the throughput benchmark: the benchmarked env and Brax's own PPO trainer.

Each task (``--env``, ``bench_tasks``) runs at its shipped torque preset, ``configs/TASK_torque.json``,
the one source of its PPO settings: ``brax_settings`` reads them under Brax's PPO keywords,
``task_config_values`` as ``RCPOConfig`` keywords. ``task_env`` is the task's MJX env with the
torque cost wrapped as Brax's trainers wrap it (the env every benchmark steps). ``bench_ppo``
times ``brax.training.agents.ppo.train`` at those settings and, after the long run at the
training size, measures the torque and episode reward of the trained policy and of untrained
ones (``make_policy_rollout``).

Compatibility shim: Brax 0.14.2's PPO trainer calls ``jax.device_put_replicated``, which JAX
removed in 0.10. ``install_device_put_replicated_shim`` restores it, in the PPO worker's process
only, with a single-process equivalent (stack copies along a new leading device axis, then
``jax.device_put`` onto the local devices). Nothing else of Brax is changed.

jax, Brax and the envs are imported inside the functions, in the worker: the orchestrator imports
this module and must not load them (the presets are plain JSON, read without them).
"""

from __future__ import annotations

import math
from typing import Any, Dict, Optional, Tuple

from .harness import CompileMonitor, Turn, device_memory, log, median, now, strip_weak

DEFAULT_TASK = "ant"

# Brax's PPO keyword -> the preset's (RCPOConfig's) field, in the order the results list them.
BRAX_PPO_FIELDS = (
    ("num_envs", "num_envs"),
    ("batch_size", "batch_size"),
    ("unroll_length", "unroll_length"),
    ("num_minibatches", "num_minibatches"),
    ("num_updates_per_batch", "num_epochs"),
    ("discounting", "discount"),
    ("learning_rate", "actor_lr"),
    ("entropy_cost", "entropy_cost"),
    ("reward_scaling", "reward_scaling"),
    ("normalize_observations", "normalize_observations"),
    ("episode_length", "episode_length"),
)


def _torque_preset(task: str) -> Dict[str, Any]:
    """The field values of ``configs/TASK_torque.json``."""
    from rcpo_jax.core.presets import load_preset  # plain JSON: no jax, Brax or env import

    return load_preset(f"{task}_torque")


def bench_tasks() -> Tuple[str, ...]:
    """The tasks the benchmark runs: each ``TASK`` whose ``configs/TASK_torque.json`` trains the
    env ``TASK`` itself (the MJX locomotion tasks; Playground's preset names a ``playground:``
    env, which Brax's PPO does not step as it is)."""
    from rcpo_jax.core.presets import list_presets

    names = [name[: -len("_torque")] for name in list_presets() if name.endswith("_torque")]
    return tuple(task for task in names if _torque_preset(task).get("env") == task)


def check_task(task: str) -> None:
    """Raises ``ValueError`` naming the allowed tasks unless ``task`` is one of ``bench_tasks()``."""
    tasks = bench_tasks()
    if task not in tasks:
        raise ValueError(f"--env: must be one of {list(tasks)}, got {task!r}")


def brax_settings(task: str) -> Dict[str, Any]:
    """The task preset's PPO settings under Brax's PPO keywords (``BRAX_PPO_FIELDS``)."""
    check_task(task)
    preset = _torque_preset(task)
    return {brax: preset[field] for brax, field in BRAX_PPO_FIELDS}


SHIM_NOTE = (
    "jax.device_put_replicated (removed in JAX 0.10, still called by Brax 0.14.2's PPO trainer) "
    "was restored in the PPO worker process only, as a single-process equivalent: stack copies "
    "along a new leading device axis, then jax.device_put onto the local devices"
)


def task_config_values(task: str, num_envs: int) -> Dict[str, Any]:
    """``brax_settings(task)`` as ``RCPOConfig`` keywords (the task's env and preset cost,
    ``num_envs`` envs), Brax's ``discounting`` and ``learning_rate`` kept beside the config's
    ``discount`` and ``actor_lr``: the caller keeps the keywords the config has and reports the
    others. Only the PPO settings, those Brax's PPO runs at too: the preset's RCPO fields
    (lambda's rate, the cost limit) do not change a step's work."""
    settings = brax_settings(task)  # checks the task before its preset is read
    cost = _torque_preset(task)["cost"]
    values = dict(settings, env=task, cost=cost, num_envs=num_envs, num_timesteps=10**9, seed=0)
    values.update(
        num_epochs=values.pop("num_updates_per_batch"), discount=values["discounting"], actor_lr=values["learning_rate"]
    )
    return values


def task_env(
    task: str,
    num_envs: Optional[int] = None,
    episode_length: Optional[int] = None,
    physics_impl: str = "jax",
    wrap=None,
):
    """``(base, wrapped)``: the benchmarked env, the task's MJX env with its preset's cost,
    wrapped as Brax's trainers wrap it, episodes of ``episode_length`` steps (``None``: the
    preset's). ``wrap``: another ``wrap(env, episode_length, action_repeat)``, e.g. rcpo-jax's
    ``wrap_for_training``; ``physics_impl="warp"``: MJX's Warp implementation, its contact
    buffer for ``num_envs``."""
    from rcpo_jax import envs as rcpo_envs
    from brax.envs.wrappers import training as brax_training

    check_task(task)
    preset = _torque_preset(task)
    if episode_length is None:
        episode_length = preset["episode_length"]
    if physics_impl == "jax":
        base = rcpo_envs.make(task, cost=preset["cost"])  # brax get_environment(task, backend="mjx")
    else:
        base = rcpo_envs.make(task, cost=preset["cost"], physics_impl=physics_impl, num_worlds=num_envs)
    return base, (wrap or brax_training.wrap)(base, episode_length=episode_length, action_repeat=1)


def install_device_put_replicated_shim() -> bool:
    """Restores ``jax.device_put_replicated`` (removed in JAX 0.10) for Brax 0.14.2's PPO.

    Single-process equivalent: each leaf is stacked ``len(devices)`` times along a new leading
    axis and put on the devices, one slice each, with a ``NamedSharding`` over a 1-D mesh named
    like Brax's pmap axis (what that pmap returns, so no epoch compiles twice). Returns True if
    the shim was installed, False if JAX still has the function.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    if hasattr(jax, "device_put_replicated"):
        return False
    try:
        from brax.training.agents.ppo import train as ppo_train

        axis = ppo_train._PMAP_AXIS_NAME
    except (ImportError, AttributeError):
        axis = "i"

    def device_put_replicated(x, devices):
        devices = list(devices)
        n = len(devices)
        # The sharding jax.pmap(..., axis_name=axis) gives its outputs under JAX >= 0.10: with
        # any other (e.g. SingleDeviceSharding) the second training epoch would compile again,
        # because its input (the first epoch's output) is sharded differently from the first's.
        mesh = jax.sharding.Mesh(np.array(devices), (axis,))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(axis))

        def put(leaf):
            leaf = jnp.asarray(leaf)
            return jax.device_put(jnp.stack([leaf] * n), sharding)

        return jax.tree_util.tree_map(put, x)

    jax.device_put_replicated = device_put_replicated
    return True


def _cost_metric_wrapper(env):
    """Copies ``info["cost"]`` into ``metrics["cost"]`` (Brax trainers log env metrics)."""
    from brax.envs.base import Wrapper

    class _W(Wrapper):
        def reset(self, rng):
            s = self.env.reset(rng)
            s.metrics["cost"] = s.info["cost"]
            return s

        def step(self, state, action):
            s = self.env.step(state, action)
            s.metrics["cost"] = s.info["cost"]
            return s

    return _W(env)


def make_policy_rollout(env, ppo_network, make_policy, num_envs: int, steps: int):
    """``rollout(normalizer, policy_params, key, mode) -> stats`` over one episode per env.

    mode 0: the policy's deterministic action (tanh of the Gaussian mean, Brax's mode);
    mode 1: a sample of the policy (tanh-Gaussian);
    mode 2: tanh(N(0, I)), a random tanh-Gaussian policy that ignores the observation.
    Stats are over each env's first episode (steps until its first done, at most ``steps``):
    per-step torque mean_i |a_i| (= info["cost"]), episode reward, episode length.
    """
    import jax
    import jax.numpy as jnp

    def rollout(normalizer, policy_params, key, mode):
        key, kr = jax.random.split(key)
        state = env.reset(jax.random.split(kr, num_envs))
        det_policy = make_policy((normalizer, policy_params), deterministic=True)
        sto_policy = make_policy((normalizer, policy_params), deterministic=False)
        zeros = jnp.zeros((num_envs,), jnp.float32)

        def body(carry, _):
            s, k, alive, ret, cost, length, absa = carry
            k, k1, k2 = jax.random.split(k, 3)
            a_det, _ = det_policy(s.obs, k1)
            a_sto, _ = sto_policy(s.obs, k1)
            a_rnd = jnp.tanh(jax.random.normal(k2, a_det.shape))
            a = jnp.where(mode == 0, a_det, jnp.where(mode == 1, a_sto, a_rnd))
            s = env.step(s, a)
            ret = ret + alive * s.reward
            cost = cost + alive * s.info["cost"]
            absa = absa + alive * jnp.mean(jnp.abs(a), axis=-1)
            length = length + alive
            alive = alive * (1.0 - s.done)
            return (s, k, alive, ret, cost, length, absa), None

        init = (state, key, zeros + 1.0, zeros, zeros, zeros, zeros)
        (s, _, alive, ret, cost, length, absa), _ = jax.lax.scan(body, init, None, length=steps)
        total_len = jnp.sum(length)
        return dict(
            torque_per_step=jnp.sum(cost) / total_len,  # pooled over all alive steps
            torque_per_step_mean_over_envs=jnp.mean(cost / jnp.maximum(length, 1.0)),
            abs_action_per_step=jnp.sum(absa) / total_len,
            episode_reward=jnp.mean(ret),
            episode_reward_std=jnp.std(ret),
            episode_length=jnp.mean(length),
            fraction_ended_before_limit=jnp.mean((length < steps).astype(jnp.float32)),
        )

    return rollout


def bench_ppo(
    num_envs: int,
    num_timesteps: int,
    epochs: int,
    turn: Turn,
    name: str,
    eval_envs: int,
    eval_steps: int,
    measure_policies: bool,
    overrides: Dict[str, Any],
    task: str = DEFAULT_TASK,
) -> Dict[str, Any]:
    """Brax PPO at ``task``'s preset settings (``brax_settings``, ``overrides`` on top) on
    ``task_env``: training steps/s between progress callbacks, no evals."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    mon = CompileMonitor()
    shim = install_device_put_replicated_shim()
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train

    cfg = brax_settings(task)
    cfg.update(overrides)
    cfg["num_envs"] = num_envs
    steps_per_train_step = cfg["batch_size"] * cfg["unroll_length"] * cfg["num_minibatches"]
    num_evals = epochs + 1  # Brax runs num_evals - 1 training epochs; run_evals=False below
    steps_per_epoch = int(math.ceil(num_timesteps / (epochs * steps_per_train_step))) * steps_per_train_step

    t0 = now()
    base, wrapped = task_env(task, episode_length=cfg["episode_length"])
    environment = _cost_metric_wrapper(base)

    # The policy-statistics rollout is compiled before our device turn (it needs no device work).
    rollout_c = None
    rollout_compile_s = None
    if measure_policies:
        ppo_network = ppo_networks.make_ppo_networks(
            base.observation_size, base.action_size, preprocess_observations_fn=running_statistics.normalize
        )
        make_policy = ppo_networks.make_inference_fn(ppo_network)
        rollout = make_policy_rollout(wrapped, ppo_network, make_policy, eval_envs, eval_steps)
        init_norm_fn = lambda: running_statistics.init_state(
            specs.Array((base.observation_size,), jnp.dtype("float32"))
        )
        init_pol_fn = lambda: ppo_network.policy_network.init(jax.random.PRNGKey(123))
        norm_shape = jax.eval_shape(lambda: strip_weak(init_norm_fn()))
        pol_shape = jax.eval_shape(lambda: strip_weak(init_pol_fn()))
        tc = now()
        rollout_c = jax.jit(rollout).lower(norm_shape, pol_shape, jax.random.PRNGKey(0), jnp.int32(0)).compile()
        rollout_compile_s = now() - tc
    build_s = now() - t0
    log(name, f"ready (policy-rollout compile {rollout_compile_s}); waiting for the device")

    turn.wait()
    calls = []  # (perf_counter, step, metrics)

    def progress(step, metrics):
        calls.append(
            (now(), int(step), {k: float(np.asarray(v)) for k, v in metrics.items() if np.asarray(v).size == 1})
        )
        m = calls[-1][2]
        log(
            name,
            f"step {step}: sps {m.get('training/sps', float('nan')):.0f} "
            f"walltime {m.get('training/walltime', float('nan')):.1f}",
        )

    t_start = now()
    make_policy_trained, params, _ = ppo_train.train(
        environment=environment,
        num_timesteps=num_timesteps,
        num_evals=num_evals,
        run_evals=False,
        progress_fn=progress,
        num_envs=cfg["num_envs"],
        batch_size=cfg["batch_size"],
        unroll_length=cfg["unroll_length"],
        num_minibatches=cfg["num_minibatches"],
        num_updates_per_batch=cfg["num_updates_per_batch"],
        discounting=cfg["discounting"],
        learning_rate=cfg["learning_rate"],
        entropy_cost=cfg["entropy_cost"],
        reward_scaling=cfg["reward_scaling"],
        normalize_observations=cfg["normalize_observations"],
        episode_length=cfg["episode_length"],
        seed=0,
    )
    jax.block_until_ready(params)
    train_total_s = now() - t_start

    # Brax times each training epoch itself (block_until_ready on its metrics), so the
    # differences of 'training/walltime' are the epochs' device times without host work between.
    walls = [c[2]["training/walltime"] for c in calls]
    epoch_s = [walls[0]] + [walls[i] - walls[i - 1] for i in range(1, len(walls))]
    cb_gaps = [calls[i][0] - calls[i - 1][0] for i in range(1, len(calls))]
    steady = epoch_s[1:]
    res = dict(
        num_envs=num_envs,
        settings=cfg,
        shim_installed=shim,
        shim_note=SHIM_NOTE if shim else None,
        num_timesteps_requested=num_timesteps,
        epochs=len(epoch_s),
        steps_per_epoch=steps_per_epoch,
        env_steps_trained=calls[-1][1] if calls else None,
        epoch_times_s=epoch_s,
        callback_gaps_s=cb_gaps,
        train_total_s=train_total_s,
        time_to_first_callback_s=(calls[0][0] - t_start) if calls else None,
        build_s=build_s,
    )
    if steady:
        res["steps_per_s"] = steps_per_epoch * len(steady) / sum(steady)
        res["steps_per_s_by_epoch"] = [steps_per_epoch / s for s in steady]
        res["steps_per_s_callback_gaps"] = steps_per_epoch * len(cb_gaps) / sum(cb_gaps)
        # Everything before steady training (env setup, reset and init compiles, the epoch's
        # compile) = time to the first progress callback minus one steady epoch; the first
        # epoch alone = its compile + one epoch of work.
        res["compile_s"] = (calls[0][0] - t_start) - median(steady)
        res["epoch_compile_s"] = epoch_s[0] - median(steady)
        res["first_epoch_s"] = epoch_s[0]
    if calls:
        # compile phases JAX reported up to the first progress callback (reset, init, the
        # training epoch), and any after it (there should be no big one: a recompile)
        res["compile_monitor_first_epoch"] = mon.between(t_start, calls[0][0])
        res["compile_monitor_later_epochs"] = mon.between(calls[0][0], calls[-1][0])
    res["memory_after_training"] = device_memory()

    if rollout_c is not None:
        norm, pol = params[0], params[1]
        stats = {}

        def run(label, n, p, mode, seed):
            n, p = strip_weak((n, p))
            try:
                out = rollout_c(n, p, jax.random.PRNGKey(seed), jnp.int32(mode))
            except Exception as e:  # avals/sharding differ from the AOT signature: plain jit
                log(name, f"AOT rollout rejected the params ({type(e).__name__}); re-jitting")
                out = jax.jit(rollout)(n, p, jax.random.PRNGKey(seed), jnp.int32(mode))
            stats[label] = {k: float(v) for k, v in out.items()}

        t0 = now()
        run("trained_deterministic", norm, pol, 0, 1)
        run("trained_stochastic", norm, pol, 1, 2)
        run("initial_stochastic", strip_weak(init_norm_fn()), strip_weak(init_pol_fn()), 1, 3)
        run("random_tanh_gaussian_N01", norm, pol, 2, 4)
        res["policy_stats"] = stats
        res["policy_stats_setup"] = dict(
            eval_envs=eval_envs,
            eval_steps=eval_steps,
            rollout_compile_s=rollout_compile_s,
            rollouts_s=now() - t0,
            note="each env's first episode from reset (until done or eval_steps); torque = "
            "info['cost'] = mean_i |clip(a_i,-1,1)| pooled over alive steps",
        )
    res["memory"] = device_memory()
    turn.done()
    return res
