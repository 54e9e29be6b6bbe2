#!/usr/bin/env python
"""Throughput benchmark: MJX Ant with the torque cost, on one accelerator.

Measures, for each ``num_envs``:

  1. ``limit``: the raw environment, random actions, Brax's training wrappers, a jitted
     ``lax.scan`` of steps: the ceiling any trainer on this env can reach (env steps/s).
  2. ``ppo``: Brax's own PPO trainer (``brax.training.agents.ppo.train``) at Brax's published Ant
     settings: training env steps/s excluding evaluation, and its compile time. At the training
     size (``--train-envs``, default 4096) it trains longer and then measures the trained policy's
     torque (mean |a| over actuators per step) and episode reward, and those of untrained policies.
  3. ``rcpo``: this repo's trainer (``rcpo_jax.make_trainer``) at the same settings (see
     ``bench_rcpo``); skipped with a note if ``rcpo_jax`` cannot be imported or built.

Each variant runs in its own subprocess (a "worker"), so that the peak device memory
(``memory_stats()["peak_bytes_in_use"]``, which is process-wide) belongs to that variant alone.
Workers import and compile whatever can be compiled ahead of time (``jit(...).lower().compile()``)
concurrently, but run their device work one at a time, in a fixed order, under a turn file that
this orchestrating process hands round; so no timed region shares the device with another
process. (``--serial`` starts each worker only at its turn, for compile times with no concurrent
compiles at all.) Because several processes hold the device at once, GPU memory preallocation is
off (``XLA_PYTHON_CLIENT_PREALLOCATE=false``); JAX's allocator keeps what it has grown to, so
steady-state timings are unaffected.

Compatibility shim: Brax 0.14.2's PPO trainer calls ``jax.device_put_replicated``, which JAX
removed in 0.10. The ``ppo`` worker restores it, in this process only, with a single-process
equivalent (stack copies along a new leading device axis, then ``jax.device_put`` onto the local
devices). Nothing else of Brax is changed.

Usage (see bench/README.md):
  python bench/throughput.py                           # everything, default sizes
  python bench/throughput.py --parts limit,ppo --sizes 1024,4096 --iters 3 --budget-s 330
  python bench/throughput.py --cpu-test                # tiny sizes, to check the script on a CPU

Results: a table on stdout (last), and full JSON in $OUT/throughput.json (or runs/bench/ if OUT
is unset).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import signal
import subprocess
import sys
import time
import traceback
from typing import Any, Callable, Dict, List, Optional

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)  # `envs` and `rcpo_jax` import from the checkout, uninstalled

# Brax's published Ant PPO settings (brax/training/agents/ppo README / learning notebook).
BRAX_ANT = dict(
    num_envs=4096,
    batch_size=2048,
    unroll_length=5,
    num_minibatches=32,
    num_updates_per_batch=4,
    discounting=0.97,
    learning_rate=3e-4,
    entropy_cost=1e-2,
    reward_scaling=10.0,
    normalize_observations=True,
    episode_length=1000,
)

SHIM_NOTE = (
    "jax.device_put_replicated (removed in JAX 0.10, still called by Brax 0.14.2's PPO trainer) "
    "was restored in the PPO worker process only, as a single-process equivalent: stack copies "
    "along a new leading device axis, then jax.device_put onto the local devices"
)


# ---------------------------------------------------------------------------------------------
# small helpers (no jax import at module level: the orchestrator must not touch the device)
# ---------------------------------------------------------------------------------------------

def _now() -> float:
    return time.perf_counter()


def _versions() -> Dict[str, Optional[str]]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("jax", "jaxlib", "jax-cuda12-plugin", "jax-cuda13-plugin", "brax", "mujoco",
                 "mujoco-mjx", "flax", "optax", "numpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def _gpu_info() -> Dict[str, Any]:
    try:
        q = subprocess.run(
            ["nvidia-smi", "--query-gpu=name,memory.total,driver_version,clocks.max.sm",
             "--format=csv,noheader"], capture_output=True, text=True, timeout=30)
        lines = [l.strip() for l in q.stdout.strip().splitlines() if l.strip()]
        return {"nvidia_smi": lines, "name": lines[0].split(",")[0].strip() if lines else None}
    except (OSError, subprocess.SubprocessError) as e:
        return {"nvidia_smi": None, "name": None, "error": repr(e)}


def _device_memory() -> Dict[str, Any]:
    import jax

    dev = jax.local_devices()[0]
    stats = None
    try:
        stats = dev.memory_stats()
    except Exception:  # CPU backends may not implement it
        stats = None
    out = {"device_kind": dev.device_kind, "platform": dev.platform}
    if stats:
        for k in ("peak_bytes_in_use", "bytes_in_use", "bytes_limit"):
            if k in stats:
                out[k] = int(stats[k])
    return out


def _gib(x) -> str:
    return "-" if x is None else f"{x / 2**30:.2f}"


def _strip_weak(tree):
    import jax
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda x: jnp.astype(jnp.asarray(x), jnp.asarray(x).dtype), tree)


def _time_calls(call: Callable, outputs, iters: int):
    """``(outputs, seconds)``: ``iters`` calls ``outputs = call(outputs, i)``, each timed until
    its outputs are ready on the device."""
    import jax

    times = []
    for i in range(iters):
        t0 = _now()
        outputs = jax.block_until_ready(call(outputs, i))
        times.append(_now() - t0)
    return outputs, times


def _median(xs: List[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


class CompileMonitor:
    """Records JAX's compile-phase durations (trace, lower to MLIR, XLA backend compile) as they
    happen, via ``jax.monitoring``, so compile time can be read directly and stray recompiles
    inside timed regions are visible."""

    EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
              "/jax/core/compile/jaxpr_to_mlir_module_duration",
              "/jax/core/compile/backend_compile_duration")

    def __init__(self):
        import jax

        self.records = []  # (end time, event, seconds)
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event, duration, **kwargs):
        if event in self.EVENTS:
            self.records.append((_now(), event, float(duration)))

    def between(self, t0: float, t1: float) -> Dict[str, Any]:
        rs = [r for r in self.records if t0 <= r[0] <= t1]
        backend = [r for r in rs if r[1].endswith("backend_compile_duration")]
        return dict(total_s=sum(r[2] for r in rs), backend_s=sum(r[2] for r in backend),
                    backend_compiles=len(backend), max_backend_s=max([r[2] for r in backend] or [0.0]))


class Turn:
    """Worker side of the device turn: wait until the orchestrator names us, then say when done."""

    def __init__(self, name: str, turn_dir: Optional[str]):
        self.name, self.dir = name, turn_dir
        self.waited_s = 0.0

    def wait(self):
        if not self.dir:
            return
        open(os.path.join(self.dir, self.name + ".ready"), "w").close()
        t0 = _now()
        path = os.path.join(self.dir, "turn")
        while True:
            try:
                with open(path) as f:
                    if f.read().strip() == self.name:
                        break
            except FileNotFoundError:
                pass
            time.sleep(0.05)
        self.waited_s = _now() - t0

    def done(self):
        if self.dir:
            open(os.path.join(self.dir, self.name + ".done"), "w").close()


def _log(name: str, msg: str):
    print(f"[{name}] {msg}", flush=True)


def _env(num_envs: Optional[int] = None, episode_length: int = 1000, physics_impl: str = "jax"):
    """The benchmarked env: MJX Ant with the torque cost, wrapped as Brax's trainers wrap it
    (``physics_impl="warp"``: MJX's Warp implementation, its contact buffer for ``num_envs``)."""
    import envs as rcpo_envs
    from brax.envs.wrappers import training as brax_training

    if physics_impl == "jax":
        base = rcpo_envs.make("ant", cost="torque")  # brax get_environment("ant", backend="mjx")
    else:
        base = rcpo_envs.make("ant", cost="torque", physics_impl=physics_impl, num_worlds=num_envs)
    return base, brax_training.wrap(base, episode_length=episode_length, action_repeat=1)


# ---------------------------------------------------------------------------------------------
# part 1: the limit
# ---------------------------------------------------------------------------------------------

def random_action_scan(env, num_envs: int, steps: int):
    """``run(env_state, key) -> (env_state, key)``: ``steps`` steps of the batched ``env`` in a
    ``lax.scan``, each with uniform random actions ``[num_envs, action_size]`` in [-1, 1]."""
    import jax

    def run(state, key):
        def body(carry, _):
            s, k = carry
            k, ka = jax.random.split(k)
            a = jax.random.uniform(ka, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            return (env.step(s, a), k), None

        (state, key), _ = jax.lax.scan(body, (state, key), None, length=steps)
        return state, key

    return run


def bench_limit(num_envs: int, steps: int, iters: int, turn: Turn, name: str,
                physics_impl: str = "jax") -> Dict[str, Any]:
    """Raw env throughput: random uniform actions in [-1, 1], a jitted scan of ``steps`` steps."""
    import jax
    import jax.numpy as jnp

    mon = CompileMonitor()
    t0 = _now()
    base, env = _env(num_envs, physics_impl=physics_impl)
    act = env.action_size

    scan = random_action_scan(env, num_envs, steps)

    def run(state, key):
        state, key = scan(state, key)
        # small summary so nothing about the cost can be elided
        return state, key, jnp.mean(state.info["cost"]), jnp.mean(state.reward)

    reset = jax.jit(lambda k: env.reset(jax.random.split(k, num_envs)))
    key = jax.random.PRNGKey(0)
    state_shape = jax.eval_shape(reset, key)
    build_s = _now() - t0

    t0 = _now()
    reset_c = reset.lower(key).compile()
    run_c = jax.jit(run, donate_argnums=(0,)).lower(state_shape, key).compile()
    compile_s = _now() - t0
    _log(name, f"compiled in {compile_s:.1f} s; waiting for the device")

    turn.wait()
    t_dev = _now()
    state = reset_c(key)
    jax.block_until_ready(state)
    t0 = _now()
    state, key, c, r = run_c(state, key)  # warm-up
    jax.block_until_ready((state, c))
    warm_s = _now() - t0
    (state, key, c, r), times = _time_calls(lambda out, i: run_c(out[0], out[1]), (state, key, c, r), iters)
    t_end = _now()
    mem = _device_memory()
    turn.done()
    med = _median(times)
    return dict(
        compile_monitor=mon.between(0.0, t_dev), compiles_during_device_phase=mon.between(t_dev, t_end),
        num_envs=num_envs, steps_per_call=steps, iters=iters, build_s=build_s,
        compile_s=compile_s, warmup_call_s=warm_s, call_times_s=times,
        steps_per_s=num_envs * steps / med,
        steps_per_s_best=num_envs * steps / min(times),
        last_mean_cost=float(c), last_mean_reward=float(r),
        obs_size=base.observation_size, action_size=act, memory=mem,
    )


# ---------------------------------------------------------------------------------------------
# part 2: Brax PPO
# ---------------------------------------------------------------------------------------------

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


def bench_ppo(num_envs: int, num_timesteps: int, epochs: int, turn: Turn, name: str,
              eval_envs: int, eval_steps: int, measure_policies: bool,
              overrides: Dict[str, Any]) -> Dict[str, Any]:
    """Brax PPO at Brax's Ant settings; training steps/s between progress callbacks, no evals."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    mon = CompileMonitor()
    shim = install_device_put_replicated_shim()
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train

    cfg = dict(BRAX_ANT)
    cfg.update(overrides)
    cfg["num_envs"] = num_envs
    steps_per_train_step = cfg["batch_size"] * cfg["unroll_length"] * cfg["num_minibatches"]
    num_evals = epochs + 1  # Brax runs num_evals - 1 training epochs; run_evals=False below
    steps_per_epoch = int(math.ceil(num_timesteps / (epochs * steps_per_train_step))) * steps_per_train_step

    t0 = _now()
    base, wrapped = _env(episode_length=cfg["episode_length"])
    environment = _cost_metric_wrapper(base)

    # The policy-statistics rollout is compiled before our device turn (it needs no device work).
    rollout_c = None
    rollout_compile_s = None
    if measure_policies:
        ppo_network = ppo_networks.make_ppo_networks(
            base.observation_size, base.action_size,
            preprocess_observations_fn=running_statistics.normalize)
        make_policy = ppo_networks.make_inference_fn(ppo_network)
        rollout = make_policy_rollout(wrapped, ppo_network, make_policy, eval_envs, eval_steps)
        init_norm_fn = lambda: running_statistics.init_state(
            specs.Array((base.observation_size,), jnp.dtype("float32")))
        init_pol_fn = lambda: ppo_network.policy_network.init(jax.random.PRNGKey(123))
        norm_shape = jax.eval_shape(lambda: _strip_weak(init_norm_fn()))
        pol_shape = jax.eval_shape(lambda: _strip_weak(init_pol_fn()))
        tc = _now()
        rollout_c = jax.jit(rollout).lower(
            norm_shape, pol_shape, jax.random.PRNGKey(0), jnp.int32(0)).compile()
        rollout_compile_s = _now() - tc
    build_s = _now() - t0
    _log(name, f"ready (policy-rollout compile {rollout_compile_s}); waiting for the device")

    turn.wait()
    calls = []  # (perf_counter, step, metrics)

    def progress(step, metrics):
        calls.append((_now(), int(step), {k: float(np.asarray(v)) for k, v in metrics.items()
                                          if np.asarray(v).size == 1}))
        m = calls[-1][2]
        _log(name, f"step {step}: sps {m.get('training/sps', float('nan')):.0f} "
                   f"walltime {m.get('training/walltime', float('nan')):.1f}")

    t_start = _now()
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
    train_total_s = _now() - t_start

    # Brax times each training epoch itself (block_until_ready on its metrics), so the
    # differences of 'training/walltime' are the epochs' device times without host work between.
    walls = [c[2]["training/walltime"] for c in calls]
    epoch_s = [walls[0]] + [walls[i] - walls[i - 1] for i in range(1, len(walls))]
    cb_gaps = [calls[i][0] - calls[i - 1][0] for i in range(1, len(calls))]
    steady = epoch_s[1:]
    res = dict(
        num_envs=num_envs, settings=cfg, shim_installed=shim,
        shim_note=SHIM_NOTE if shim else None,
        num_timesteps_requested=num_timesteps, epochs=len(epoch_s),
        steps_per_epoch=steps_per_epoch, env_steps_trained=calls[-1][1] if calls else None,
        epoch_times_s=epoch_s, callback_gaps_s=cb_gaps, train_total_s=train_total_s,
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
        res["compile_s"] = (calls[0][0] - t_start) - _median(steady)
        res["epoch_compile_s"] = epoch_s[0] - _median(steady)
        res["first_epoch_s"] = epoch_s[0]
    if calls:
        # compile phases JAX reported up to the first progress callback (reset, init, the
        # training epoch), and any after it (there should be no big one: a recompile)
        res["compile_monitor_first_epoch"] = mon.between(t_start, calls[0][0])
        res["compile_monitor_later_epochs"] = mon.between(calls[0][0], calls[-1][0])
    res["memory_after_training"] = _device_memory()

    if rollout_c is not None:
        norm, pol = params[0], params[1]
        stats = {}

        def run(label, n, p, mode, seed):
            n, p = _strip_weak((n, p))
            try:
                out = rollout_c(n, p, jax.random.PRNGKey(seed), jnp.int32(mode))
            except Exception as e:  # avals/sharding differ from the AOT signature: plain jit
                _log(name, f"AOT rollout rejected the params ({type(e).__name__}); re-jitting")
                out = jax.jit(rollout)(n, p, jax.random.PRNGKey(seed), jnp.int32(mode))
            stats[label] = {k: float(v) for k, v in out.items()}

        t0 = _now()
        run("trained_deterministic", norm, pol, 0, 1)
        run("trained_stochastic", norm, pol, 1, 2)
        run("initial_stochastic", _strip_weak(init_norm_fn()), _strip_weak(init_pol_fn()), 1, 3)
        run("random_tanh_gaussian_N01", norm, pol, 2, 4)
        res["policy_stats"] = stats
        res["policy_stats_setup"] = dict(
            eval_envs=eval_envs, eval_steps=eval_steps, rollout_compile_s=rollout_compile_s,
            rollouts_s=_now() - t0,
            note="each env's first episode from reset (until done or eval_steps); torque = "
                 "info['cost'] = mean_i |clip(a_i,-1,1)| pooled over alive steps")
    res["memory"] = _device_memory()
    turn.done()
    return res


# ---------------------------------------------------------------------------------------------
# part 3: rcpo-jax
# ---------------------------------------------------------------------------------------------

def _rcpo_trainer(num_envs: int, overrides: Optional[Dict[str, Any]] = None):
    """``(cfg, trainer, kwargs, dropped)``: rcpo-jax's trainer at Brax's Ant settings (torque cost,
    ``num_envs`` envs, ``overrides`` on top); ``dropped`` lists settings ``RCPOConfig`` lacks.

    Raises ImportError/AttributeError if the API is missing (the caller reports a skip).
    """
    import dataclasses as dc

    import rcpo_jax  # noqa: F401  (ImportError -> skip)

    RCPOConfig = rcpo_jax.RCPOConfig
    wanted = dict(
        env="ant", cost="torque", num_envs=num_envs, batch_size=2048, unroll_length=5,
        num_minibatches=32, num_epochs=4, episode_length=1000, discount=0.97,
        discounting=0.97, actor_lr=3e-4, learning_rate=3e-4, entropy_cost=1e-2,
        reward_scaling=10.0, normalize_observations=True, num_timesteps=10**9, seed=0,
    )
    wanted.update(overrides or {})
    try:
        fields = {f.name for f in dc.fields(RCPOConfig)}
    except TypeError:
        import inspect

        fields = set(inspect.signature(RCPOConfig).parameters)
    kwargs = {k: v for k, v in wanted.items() if k in fields}
    dropped = sorted(set(wanted) - set(kwargs))
    cfg = RCPOConfig(**kwargs)
    return cfg, rcpo_jax.make_trainer(cfg), kwargs, dropped


def bench_rcpo(num_envs: int, iters: int = 5, warmup: int = 1, turn: Optional[Turn] = None,
               name: str = "rcpo", overrides: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """rcpo-jax's trainer at Brax's Ant settings: env steps/s of ``train_step``, compile time.

    Uses ``rcpo_jax.RCPOConfig(env="ant", cost="torque", num_envs=..., batch_size=2048,
    unroll_length=5, num_minibatches=32, num_epochs=4, ...)`` and ``rcpo_jax.make_trainer(cfg)``,
    whose ``.init(key) -> state`` and ``.train_step(state) -> (state, metrics)`` (metrics hold a
    cumulative "env_steps"). ``train_step`` is wrapped in ``jax.jit`` (a no-op if it is jitted
    already) with the state donated. Compile time = first call - median steady call.
    Settings the config does not have are listed under "dropped_settings".

    Raises ImportError/AttributeError if the API is missing (the caller reports a skip).
    """
    import jax

    turn = turn or Turn(name, None)
    mon = CompileMonitor()
    t0 = _now()
    cfg, trainer, kwargs, dropped = _rcpo_trainer(num_envs, overrides)
    step = jax.jit(trainer.train_step, donate_argnums=(0,))
    build_s = _now() - t0
    # init compiled ahead, off the device's turn (as train.py jits it): run eagerly, the MJX
    # reset of thousands of envs op by op took ~66 s of each rcpo turn on an H100.
    t0 = _now()
    init = jax.jit(trainer.init).lower(jax.random.PRNGKey(0)).compile()
    init_compile_s = _now() - t0
    _log(name, f"built, init compiled in {init_compile_s:.1f} s; waiting for the device")

    turn.wait()
    t0 = t_dev = _now()
    state = init(jax.random.PRNGKey(0))
    jax.block_until_ready(state)
    init_s = _now() - t0

    # Donating the state (as Brax does) needs each leaf in its own buffer; a state whose leaves
    # share one (e.g. the same zeros twice) cannot be donated: copy the leaves, else don't donate.
    import jax.numpy as jnp

    # Also commit the leaves to the device: init's eager outputs are uncommitted, jit outputs are
    # committed, and that difference alone makes the second train_step call compile again.
    dev = jax.local_devices()[0]
    state = jax.tree_util.tree_map(lambda x: jax.device_put(jnp.copy(x), dev), state)
    donated = True
    t0 = _now()
    try:
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
    except Exception as e:  # noqa: BLE001
        if "donate" not in str(e):
            raise
        _log(name, f"donating the state failed ({e}); timing without donation")
        donated = False
        step = jax.jit(trainer.train_step)
        state = init(jax.random.PRNGKey(0))
        state = jax.tree_util.tree_map(lambda x: jax.device_put(x, dev), state)
        t0 = _now()
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
    first_s = _now() - t0
    warm = []  # further warm-up calls (seconds, XLA compile seconds JAX reported in them)
    for _ in range(max(warmup, 0)):
        tw = _now()
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
        warm.append((_now() - tw, mon.between(tw, _now())["backend_s"]))
    start_steps = int(metrics["env_steps"])
    t_timed = _now()
    times = []
    for _ in range(iters):
        t1 = _now()
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
        times.append(_now() - t1)
    t_end = _now()
    end_steps = int(metrics["env_steps"])
    steps_per_iter = (end_steps - start_steps) / iters if end_steps > start_steps else None
    cfg_steps = getattr(cfg, "env_steps_per_iteration", None)
    if steps_per_iter is None:
        steps_per_iter = cfg_steps or int(metrics["env_steps"])
    med = _median(times)
    mem = _device_memory()
    turn.done()
    return dict(
        num_envs=num_envs, config=kwargs, dropped_settings=dropped, build_s=build_s,
        state_donated=donated,
        init_compile_s=init_compile_s, init_s=init_s, first_call_s=first_s, compile_s=first_s - med, call_times_s=times,
        median_step_s=med,
        warmup_calls=warm,
        compile_monitor_init_and_first_call=mon.between(t_dev, t_timed),
        compiles_during_timed_calls=mon.between(t_timed, t_end),
        env_steps_per_call=steps_per_iter, config_env_steps_per_iteration=cfg_steps,
        steps_per_s=steps_per_iter * len(times) / sum(times),
        steps_per_s_median_call=steps_per_iter / med,
        final_metrics={k: float(v) for k, v in metrics.items() if getattr(v, "size", 1) == 1},
        memory=mem,
    )


def bench_rollout(num_envs: int, mode: str, iters: int = 5, turn: Optional[Turn] = None,
                  name: str = "rollout", overrides: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """One ``train_step``'s data collection alone, at the trainer's settings: where the
    rollout's time goes.

    ``mode`` "policy": ``trainer.collect``, the unrolls ``train_step`` runs (policy sampling, the
    training wrappers, episode sums; every ``Transition [U, T, B, ...]`` is returned, so none is
    elided). ``mode`` "random": the same number of steps of the trainer's env (Brax's training
    wrappers plus ``RecordFinalObs`` and ``ResetNonfiniteEnvs``) with uniform random actions, as
    the limit steps Brax's wrappers alone. Compiled ahead with the state donated; seconds per
    call are the median of ``iters`` calls after one warm-up call.
    """
    import jax
    import jax.numpy as jnp

    if mode not in ("policy", "random"):
        raise ValueError(f"mode must be 'policy' or 'random', got {mode!r}")
    turn = turn or Turn(name, None)
    mon = CompileMonitor()
    t0 = _now()
    cfg, trainer, kwargs, _ = _rcpo_trainer(num_envs, overrides)
    if trainer.collect is None:
        raise ValueError("trainer.collect is None (a data-parallel trainer): run on one device")
    steps = cfg.unrolls_per_iteration * cfg.unroll_length
    if mode == "policy":
        def run(state, key):
            carry, data = trainer.collect(state, key)
            return state.replace(env_state=carry.env_state, episode_stats=carry.episode_stats), data
    else:
        scan = random_action_scan(trainer.env, num_envs, steps)

        def run(state, key):
            env_state, _ = scan(state.env_state, key)
            return state.replace(env_state=env_state), jnp.mean(env_state.info["cost"])

    key = jax.random.PRNGKey(0)
    init_lowered = jax.jit(trainer.init).lower(key)
    init = init_lowered.compile()
    run_c = jax.jit(run, donate_argnums=(0,)).lower(init_lowered.out_info, key).compile()
    compile_s = _now() - t0
    _log(name, f"compiled in {compile_s:.1f} s; waiting for the device")

    turn.wait()
    t_dev = _now()
    state = init(key)  # compiled: committed leaves, each in its own buffer (donatable)
    state, out = run_c(state, key)  # warm-up
    jax.block_until_ready((state, out))
    (state, out), times = _time_calls(
        lambda prev, i: run_c(prev[0], jax.random.PRNGKey(i + 1)), (state, out), iters)
    t_end = _now()
    mem = _device_memory()
    turn.done()
    med = _median(times)
    env_steps = steps * num_envs
    return dict(
        num_envs=num_envs, mode=mode, config=kwargs, steps_per_call=steps, iters=iters,
        compile_s=compile_s, call_times_s=times, median_call_s=med,
        compile_monitor=mon.between(0.0, t_dev), compiles_during_device_phase=mon.between(t_dev, t_end),
        env_steps_per_call=env_steps, steps_per_s=env_steps / med, memory=mem,
    )


# ---------------------------------------------------------------------------------------------
# worker entry
# ---------------------------------------------------------------------------------------------

def worker_main(spec: Dict[str, Any]) -> int:
    name, kind = spec["name"], spec["kind"]
    turn = Turn(name, spec.get("turn_dir"))
    t0 = _now()
    result: Dict[str, Any] = dict(name=name, kind=kind, spec=spec)
    try:
        if kind == "limit":
            result.update(bench_limit(spec["num_envs"], spec["limit_steps"], spec["iters"], turn, name,
                                      spec.get("physics_impl", "jax")))
        elif kind == "ppo":
            result.update(bench_ppo(
                spec["num_envs"], spec["num_timesteps"], spec["epochs"], turn, name,
                spec["eval_envs"], spec["eval_steps"], spec["measure_policies"],
                spec.get("overrides", {})))
        elif kind == "rcpo":
            try:
                import rcpo_jax

                getattr(rcpo_jax, "make_trainer")
                getattr(rcpo_jax, "RCPOConfig")
            except Exception as e:  # the trainer is not there yet: skip, do not wait for a turn
                result.update(status="skipped",
                              note=f"rcpo-jax part skipped: {type(e).__name__}: {e}")
                _log(name, result["note"])
                turn.done()
                return _write(spec, result, t0)
            result.update(bench_rcpo(spec["num_envs"], spec["iters"], 1, turn, name,
                                     spec.get("overrides", {})))
        elif kind == "rollout":
            result.update(bench_rollout(spec["num_envs"], spec["mode"], spec["iters"], turn, name,
                                        spec.get("overrides", {})))
        else:
            raise ValueError(kind)
        result["status"] = "ok"
    except Exception as e:
        result.update(status="error", error=f"{type(e).__name__}: {e}",
                      traceback=traceback.format_exc()[-4000:])
        _log(name, "ERROR " + result["error"])
        print(result["traceback"], flush=True)
        turn.done()
    return _write(spec, result, t0)


def _write(spec, result, t0) -> int:
    result["worker_wall_s"] = _now() - t0
    tmp = spec["result_path"] + ".tmp"
    with open(tmp, "w") as f:
        json.dump(result, f, indent=1, default=str)
    os.replace(tmp, spec["result_path"])
    return 0


# ---------------------------------------------------------------------------------------------
# orchestrator
# ---------------------------------------------------------------------------------------------

OPTION_VARIANTS = {
    # Each network's Adam state as one array per parameter (the layout before the flat default):
    # more, smaller kernels per SGD step (152 -> 190 fused kernels on XLA:CPU).
    "perarray": (dict(flat_optimizer_state=False), "flat_optimizer_saving_s", True),
    # Mixed precision: the critic (most of the FLOPs: its value passes and 128 SGD steps)
    # computing in bfloat16 with float32 parameters.
    "bf16": (dict(critic_dtype="bfloat16"), "bf16_critic_saving_s", False),
}
"""Name suffix -> (config overrides, ``time_breakdown`` key of the seconds per step the option
saves, whether the overrides *turn off* a default option) for the ``--breakdown`` variants:
the saving is t(default) - t(variant) for an opt-in option, t(variant) - t(default) for one the
variant turns off."""

XLA_VARIANTS = {
    # MJX's recommended flag: Triton for every GEMM.
    "triton": "--xla_gpu_triton_gemm_any=true",
    # Loops inside CUDA graphs: XLA's default command-buffer set (fusions, cuBLAS, cuDNN, custom
    # calls) leaves while loops out, so each iteration of MJX's solver loops and of our scans
    # launches its graphs from the host and reads a data-dependent loop predicate back.
    "cmdbuf": "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL",
}
"""Name suffix -> the XLA flag its ``--SUFFIX-variant`` runs under."""


def _plan(args) -> List[Dict[str, Any]]:
    """Workers in device order: most wanted first, so a budget cut drops the least wanted."""
    sizes = [int(s) for s in args.sizes.split(",") if s]
    parts = [p for p in args.parts.split(",") if p]
    train_envs = args.train_envs
    ppo_over = {}
    if args.ppo_batch_size:
        ppo_over["batch_size"] = args.ppo_batch_size
    if args.ppo_minibatches:
        ppo_over["num_minibatches"] = args.ppo_minibatches
    rcpo_over = {}
    if args.cpu_test:
        rcpo_over["lambda_lr"] = 1e-4  # tiny test sizes: keep eta1 < eta2 for RCPOConfig's check
    if args.ppo_batch_size:
        rcpo_over["batch_size"] = args.ppo_batch_size
    if args.ppo_minibatches:
        rcpo_over["num_minibatches"] = args.ppo_minibatches
    ordered_sizes = sorted(sizes, key=lambda n: (n != train_envs, -n))
    # Where the time goes: the same train_step with one SGD epoch instead of num_epochs, so
    # (t(4 epochs) - t(1 epoch)) / 3 is one epoch of SGD and the rest is rollout + GAE. One epoch
    # is 32 actor updates, so lambda_lr goes below 3e-4 x 32 for the timescale check (its value
    # does not change the time of a step).
    breakdown = []
    if args.breakdown and "rcpo" in parts:
        one_epoch = dict(rcpo_over, num_epochs=1, lambda_lr=min(rcpo_over.get("lambda_lr", 0.02), 0.005))
        breakdown = [dict(kind="rcpo", name=f"rcpo-{train_envs}-epochs1", num_envs=train_envs,
                          iters=args.rcpo_iters, overrides=one_epoch)]
        # The rollout alone, with the policy and with random actions through the same wrappers:
        # splits rollout + GAE into physics, our wrappers, policy + bookkeeping, and GAE + rest.
        breakdown += [dict(kind="rollout", name=f"rollout-{train_envs}-{mode}", num_envs=train_envs,
                           mode=mode, iters=args.rcpo_iters, overrides=rcpo_over)
                      for mode in ("policy", "random")]
    # The same train_step with each speed option (OPTION_VARIANTS) on or off.
    if (args.breakdown or args.option_variants) and "rcpo" in parts:
        breakdown += [dict(kind="rcpo", name=f"rcpo-{train_envs}-{suffix}", num_envs=train_envs,
                           iters=args.rcpo_iters, overrides=dict(rcpo_over, **option))
                      for suffix, (option, _, _) in OPTION_VARIANTS.items()]
    # Size by size (the training size first), each size's limit, Brax PPO and rcpo-jax together,
    # the breakdown right after the training size: a budget cut then still leaves the 4096-env
    # triple that both target ratios need.
    plan = []
    for n in ordered_sizes:
        main = n == train_envs
        if "limit" in parts:
            plan.append(dict(kind="limit", name=f"limit-{n}", num_envs=n,
                             limit_steps=args.limit_steps, iters=args.iters))
        if "ppo" in parts:
            plan.append(dict(
                kind="ppo", name=f"ppo-{n}", num_envs=n,
                num_timesteps=args.ppo_steps if main else args.ppo_short_steps,
                epochs=args.ppo_epochs if main else args.ppo_short_epochs,
                eval_envs=args.eval_envs, eval_steps=args.eval_steps,
                measure_policies=main and not args.no_policy_stats, overrides=ppo_over))
        if "rcpo" in parts:
            plan.append(dict(kind="rcpo", name=f"rcpo-{n}", num_envs=n, iters=args.rcpo_iters,
                             overrides=rcpo_over))
        if main:
            plan += breakdown
    if train_envs not in sizes:
        plan += breakdown
    # XLA-flag variants at the training size, last: each runs rcpo-jax, the limit and a short
    # Brax PPO under the same flags, so a flag that speeds the physics moves all three. rcpo-jax
    # of every flag first (whether a flag helps our step is the open question; the limit and
    # PPO under it give the ratios), so a budget cut drops PPO runs before any rcpo run.
    flagged = []
    for suffix, flag in XLA_VARIANTS.items():
        if not getattr(args, f"{suffix}_variant"):
            continue
        tv = dict(XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " " + flag).strip())
        if "rcpo" in parts:
            flagged.append((0, dict(kind="rcpo", name=f"rcpo-{train_envs}-{suffix}", num_envs=train_envs,
                                    iters=args.rcpo_iters, overrides=rcpo_over, env=tv)))
        if "limit" in parts:
            flagged.append((1, dict(kind="limit", name=f"limit-{train_envs}-{suffix}", num_envs=train_envs,
                                    limit_steps=args.limit_steps, iters=args.iters, env=tv)))
        if "ppo" in parts:
            flagged.append((2, dict(kind="ppo", name=f"ppo-{train_envs}-{suffix}", num_envs=train_envs,
                                    num_timesteps=args.ppo_short_steps, epochs=args.ppo_short_epochs,
                                    eval_envs=args.eval_envs, eval_steps=args.eval_steps,
                                    measure_policies=False, overrides=ppo_over, env=tv)))
    plan += [spec for _, spec in sorted(flagged, key=lambda item: item[0])]
    return _with_physics_impls(plan, args.physics_impls)


def _with_physics_impls(plan: List[Dict[str, Any]], impls: str) -> List[Dict[str, Any]]:
    """``plan`` with, after each plain limit and rcpo worker, the same worker on each other MJX
    physics implementation of ``impls`` (comma list; ``NAME-IMPL``, e.g. ``limit-4096-warp``).
    A list without "jax" drops the JAX workers."""
    impls = [i for i in impls.split(",") if i]
    out = []
    for spec in plan:
        plain = spec["kind"] in ("limit", "rcpo") and spec["name"] == f"{spec['kind']}-{spec['num_envs']}"
        if not plain:
            out.append(spec)
            continue
        for impl in impls:
            if impl == "jax":
                out.append(spec)
            elif spec["kind"] == "limit":
                out.append(dict(spec, name=f"{spec['name']}-{impl}", physics_impl=impl))
            else:
                out.append(dict(spec, name=f"{spec['name']}-{impl}",
                                overrides=dict(spec.get("overrides", {}), physics_impl=impl)))
    return out


def time_breakdown(results: List[Dict[str, Any]], num_envs: int, num_epochs: int = 4) -> Optional[Dict[str, float]]:
    """Seconds per train_step split into env stepping, the rest of the rollout + GAE, and SGD.

    From the median step times of ``rcpo-N`` (``num_epochs`` epochs) and ``rcpo-N-epochs1`` and
    the env limit ``limit-N`` (steps/s): sgd_epoch = (t_full - t_one) / (num_epochs - 1);
    rollout_and_gae = t_one - sgd_epoch; env_physics = env steps per iteration / limit steps/s
    (the raw physics share of the rollout, Brax's wrappers). With the rollout-alone variants
    ``rollout-N-policy`` and ``rollout-N-random`` (median call seconds) also:
    rollout = the policy rollout; our_wrappers = random-action rollout - env_physics (what
    ``RecordFinalObs`` and ``ResetNonfiniteEnvs`` add); policy_and_bookkeeping = policy rollout -
    random-action rollout (sampling, episode sums, stored transitions); gae_and_rest =
    rollout_and_gae - rollout (values, GAE, normaliser update, lambda step, metrics). With
    each ``OPTION_VARIANTS`` variant ``rcpo-N-SUFFIX`` (``perarray``: per-array Adam states, i.e.
    the flat default off; ``bf16``: bfloat16 critic): its option's saving key = t_full - its step
    time (the negative for a variant that turns a default off).
    ``None`` unless both rcpo variants ran.
    """
    by_name = {r["name"]: r for r in results if r.get("status") == "ok"}
    full, one = by_name.get(f"rcpo-{num_envs}"), by_name.get(f"rcpo-{num_envs}-epochs1")
    if not full or not one or num_epochs < 2:
        return None
    t_full, t_one = full["median_step_s"], one["median_step_s"]
    sgd_epoch = (t_full - t_one) / (num_epochs - 1)
    out = dict(step_s=t_full, sgd_s=num_epochs * sgd_epoch, rollout_and_gae_s=t_one - sgd_epoch)
    limit = by_name.get(f"limit-{num_envs}")
    if limit and limit.get("steps_per_s"):
        out["env_physics_s"] = full["env_steps_per_call"] / limit["steps_per_s"]
    policy, random = by_name.get(f"rollout-{num_envs}-policy"), by_name.get(f"rollout-{num_envs}-random")
    if policy:
        out["rollout_s"] = policy["median_call_s"]
        out["gae_and_rest_s"] = out["rollout_and_gae_s"] - policy["median_call_s"]
    if random and "env_physics_s" in out:
        out["our_wrappers_s"] = random["median_call_s"] - out["env_physics_s"]
    if policy and random:
        out["policy_and_bookkeeping_s"] = policy["median_call_s"] - random["median_call_s"]
    for suffix, (_, saving_key, turns_off_default) in OPTION_VARIANTS.items():
        variant = by_name.get(f"rcpo-{num_envs}-{suffix}")
        if variant:
            saving = t_full - variant["median_step_s"]
            out[saving_key] = -saving if turns_off_default else saving
    return out


def _kill(proc: subprocess.Popen):
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except OSError:
            proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except OSError:
                proc.kill()
            proc.wait()


def orchestrate(args) -> int:
    t_begin = _now()
    deadline = t_begin + args.budget_s if args.budget_s else None
    out_dir = os.environ.get("OUT") or os.path.join(REPO, "runs", "bench")
    os.makedirs(out_dir, exist_ok=True)
    work = os.path.join(out_dir, "_work") if not os.environ.get("OUT") else "/tmp/rcpo_bench_work"
    os.makedirs(work, exist_ok=True)
    for f in os.listdir(work):
        os.remove(os.path.join(work, f))

    gpu = _gpu_info()
    header = dict(
        date_utc=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        host=platform.node(), gpu=gpu, versions=_versions(), argv=sys.argv,
        brax_ant_settings=BRAX_ANT, shim_note=SHIM_NOTE,
        xla_flags=os.environ.get("XLA_FLAGS"), mode="serial" if args.serial else "overlapped-compile",
    )
    print(f"GPU: {gpu.get('nvidia_smi')}", flush=True)
    print(f"versions: {header['versions']}", flush=True)
    if "ppo" in args.parts:
        print(f"NOTE: {SHIM_NOTE}", flush=True)

    plan = _plan(args)
    base_env = dict(os.environ)
    base_env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    base_env["PYTHONUNBUFFERED"] = "1"
    base_env["PYTHONPATH"] = REPO + os.pathsep + base_env.get("PYTHONPATH", "")
    if args.cpu_test:
        base_env["JAX_PLATFORMS"] = "cpu"
    procs: Dict[str, subprocess.Popen] = {}

    def start(spec):
        spec["turn_dir"] = work
        spec["result_path"] = os.path.join(work, spec["name"] + ".json")
        env = dict(base_env)
        env.update(spec.get("env", {}))
        procs[spec["name"]] = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "--_worker", json.dumps(spec)],
            env=env, cwd=REPO, start_new_session=True)

    if not args.serial:
        for spec in plan:
            start(spec)
        # No device turn until every worker has finished its ahead-of-time compiles: XLA's
        # autotuner runs kernels on the device while compiling, which would disturb a timing.
        t_wait = _now()
        while True:
            pending = [s["name"] for s in plan if procs[s["name"]].poll() is None
                       and not os.path.exists(os.path.join(work, s["name"] + ".ready"))]
            if not pending or (deadline and _now() > deadline):
                break
            time.sleep(0.1)
        print(f"[orchestrator] all workers ready after {_now() - t_wait:.1f} s", flush=True)

    results = []
    turn_path = os.path.join(work, "turn")
    try:
        for spec in plan:
            name = spec["name"]
            if deadline and _now() > deadline - args.reserve_s:
                results.append(dict(name=name, kind=spec["kind"], status="skipped",
                                    note="budget: not started"))
                if name in procs:
                    _kill(procs[name])
                continue
            if args.serial:
                start(spec)
            with open(turn_path + ".tmp", "w") as f:
                f.write(name)
            os.replace(turn_path + ".tmp", turn_path)
            proc = procs[name]
            done_path = os.path.join(work, name + ".done")
            killed = False
            while not os.path.exists(done_path) and proc.poll() is None:
                if deadline and _now() > deadline:
                    print(f"[orchestrator] budget reached: stopping {name}", flush=True)
                    _kill(proc)
                    killed = True
                    break
                time.sleep(0.1)
            if not killed:
                try:
                    proc.wait(timeout=120 if deadline is None else max(5, deadline - _now()))
                except subprocess.TimeoutExpired:
                    # It signalled done but did not exit (and write its result) in time: stopped
                    # by the budget, like a worker stopped mid-run, not a crash.
                    print(f"[orchestrator] budget reached: stopping {name} after its device work", flush=True)
                    _kill(proc)
                    killed = True
            rp = spec["result_path"]
            if os.path.exists(rp):
                with open(rp) as f:
                    results.append(json.load(f))
            else:
                results.append(dict(name=name, kind=spec["kind"], status="killed" if killed else "crashed",
                                    returncode=proc.returncode))
            _write_results(out_dir, header, results, t_begin)
    finally:
        for p in procs.values():
            _kill(p)
    header["breakdown"] = time_breakdown(results, args.train_envs)
    header["argv_train_envs"] = args.train_envs
    _write_results(out_dir, header, results, t_begin)
    _print_table(header, results)
    return 0


def _write_results(out_dir, header, results, t_begin):
    doc = dict(header, wall_s=_now() - t_begin, results=results)
    path = os.path.join(out_dir, "throughput.json")
    with open(path + ".tmp", "w") as f:
        json.dump(doc, f, indent=1, default=str)
    os.replace(path + ".tmp", path)


def _fmt(x, spec="{:,.0f}"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return spec.format(x)


def _print_table(header, results):
    print("\n" + "=" * 96)
    print(f"card: {header['gpu'].get('name') or '(no nvidia-smi)'}  date: {header['date_utc']}")
    v = header["versions"]
    print(f"jax {v.get('jax')}  jaxlib {v.get('jaxlib')}  brax {v.get('brax')}  mujoco {v.get('mujoco')}"
          f"  mujoco-mjx {v.get('mujoco-mjx')}  mode: {header['mode']}")
    if any(r.get("shim_installed") for r in results):
        print("NOTE: " + header["shim_note"])
    for r in results:
        if r.get("status") != "ok":
            print(f"NOTE: {r['name']}: {r.get('status')} {r.get('note') or r.get('error') or ''}")
    print("compile s: limit = AOT compile of reset+scan; ppo = time to Brax's first progress "
          "callback - one steady epoch; rcpo = first train_step - median step. xla s: XLA "
          "backend compile time JAX reported in that span")
    print(f"{'variant':<22}{'num_envs':>9}{'env steps/s':>14}{'compile s':>11}{'xla s':>13}"
          f"{'peak GiB':>10}  timed")
    for r in results:
        if r.get("status") != "ok":
            continue
        mem = r.get("memory", {})
        if r["kind"] == "limit":
            timed = f"{r['iters']}x{r['steps_per_call']} steps, median"
        elif r["kind"] == "ppo":
            timed = f"{r['epochs'] - 1} epochs x {r['steps_per_epoch']:,}"
        elif r["kind"] == "rollout":
            timed = f"{r['iters']}x{r['steps_per_call']} steps, median ({r['mode']} actions)"
        else:
            timed = f"{len(r['call_times_s'])} train_steps"
        mon = (r.get("compile_monitor") or r.get("compile_monitor_first_epoch")
               or r.get("compile_monitor_init_and_first_call") or {})
        later = (r.get("compiles_during_device_phase") or r.get("compile_monitor_later_epochs")
                 or r.get("compiles_during_timed_calls") or {})
        if later.get("max_backend_s", 0) > 0.5:
            timed += f"  (! recompile {later['max_backend_s']:.1f} s in timed part)"
        print(f"{r['name']:<22}{r['num_envs']:>9}{_fmt(r.get('steps_per_s')):>14}"
              f"{_fmt(r.get('compile_s'), '{:.1f}'):>11}{_fmt(mon.get('backend_s'), '{:.1f}'):>13}"
              f"{_gib(mem.get('peak_bytes_in_use')):>10}  {timed}")
    for r in results:
        if r.get("status") == "ok" and r.get("policy_stats"):
            print(f"\npolicy statistics after {r['name']} trained {r['env_steps_trained']:,} steps "
                  f"({r['policy_stats_setup']['eval_envs']} envs, first episode, "
                  f"<= {r['policy_stats_setup']['eval_steps']} steps):")
            print(f"  {'policy':<28}{'torque mean|a|/step':>20}{'episode reward':>16}{'ep length':>11}")
            for label, s in r["policy_stats"].items():
                print(f"  {label:<28}{s['torque_per_step']:>20.4f}{s['episode_reward']:>16.1f}"
                      f"{s['episode_length']:>11.1f}")
    bd = header.get("breakdown")
    if bd:
        parts = "  ".join(f"{k[:-2]} {v * 1e3:,.1f} ms" for k, v in bd.items())
        print(f"\ntrain_step time split at {header['argv_train_envs']} envs: {parts}")
    print("=" * 96, flush=True)


def build_parser() -> argparse.ArgumentParser:
    """The command line (``main``'s; the tests build plans from it)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--parts", default="limit,ppo,rcpo", help="comma list of limit, ppo, rcpo")
    p.add_argument("--sizes", default="1024,4096,16384", help="comma list of num_envs")
    p.add_argument("--iters", type=int, default=3, help="timed scan calls per limit variant")
    p.add_argument("--limit-steps", type=int, default=1000, help="env steps per limit scan call")
    p.add_argument("--train-envs", type=int, default=4096,
                   help="num_envs of the long PPO run followed by the policy statistics")
    p.add_argument("--ppo-steps", type=int, default=6_500_000, help="env steps of the long PPO run")
    p.add_argument("--ppo-epochs", type=int, default=5, help="training epochs of the long PPO run")
    p.add_argument("--ppo-short-steps", type=int, default=1_310_720,
                   help="env steps of the PPO runs at other sizes")
    p.add_argument("--ppo-short-epochs", type=int, default=2,
                   help="epochs of the short PPO runs (>= 2: the first holds the compile)")
    p.add_argument("--ppo-batch-size", type=int, default=0, help="override (testing only)")
    p.add_argument("--ppo-minibatches", type=int, default=0, help="override (testing only)")
    p.add_argument("--eval-envs", type=int, default=256, help="envs of the policy-statistics rollouts")
    p.add_argument("--eval-steps", type=int, default=1000, help="steps of the policy-statistics rollouts")
    p.add_argument("--no-policy-stats", action="store_true")
    p.add_argument("--rcpo-iters", type=int, default=5, help="timed rcpo train_step calls")
    p.add_argument("--breakdown", action="store_true",
                   help="also rcpo at --train-envs with 1 SGD epoch and its rollout alone (policy and random "
                        "actions): splits a train_step into physics, wrappers, policy, GAE and SGD")
    p.add_argument("--option-variants", action="store_true",
                   help="also rcpo at --train-envs with each OPTION_VARIANTS option (per-array Adam, "
                        "bfloat16 critic; --breakdown includes them)")
    p.add_argument("--triton-variant", action="store_true",
                   help="also run limit, a short PPO and rcpo at --train-envs with "
                        "XLA_FLAGS=--xla_gpu_triton_gemm_any=true (last in order)")
    p.add_argument("--cmdbuf-variant", action="store_true",
                   help="also run limit, a short PPO and rcpo at --train-envs with while loops and "
                        "conditionals in CUDA graphs (XLA_FLAGS=--xla_gpu_enable_command_buffer="
                        "+WHILE,+CONDITIONAL), after the Triton ones")
    p.add_argument("--serial", action="store_true",
                   help="start each worker only at its turn (no concurrent compiles)")
    p.add_argument("--budget-s", type=float, default=0,
                   help="wall-clock budget; later variants are skipped / stopped (0: none)")
    p.add_argument("--reserve-s", type=float, default=20,
                   help="do not start a variant with less than this left of the budget")
    p.add_argument("--physics-impls", default="jax",
                   help="comma list of MJX implementations for the limit and rcpo workers (jax, "
                   "warp); each but jax adds NAME-IMPL workers")
    p.add_argument("--cpu-test", action="store_true",
                   help="tiny CPU smoke test: JAX_PLATFORMS=cpu and tiny sizes unless given")
    p.add_argument("--_worker", help=argparse.SUPPRESS)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args._worker:
        return worker_main(json.loads(args._worker))
    if args.cpu_test:
        d = dict(sizes="8,16", iters=2, limit_steps=20, train_envs=8, ppo_steps=2 * 2 * 80,
                 ppo_epochs=2, ppo_short_steps=2 * 80, ppo_short_epochs=2, ppo_batch_size=8,
                 ppo_minibatches=2, eval_envs=4, eval_steps=30, rcpo_iters=2)
        for k, v in d.items():
            if getattr(args, k) == parser.get_default(k):
                setattr(args, k, v)
    return orchestrate(args)


if __name__ == "__main__":
    sys.exit(main())
