#!/usr/bin/env python
"""Throughput benchmark: an MJX locomotion task with the torque cost, on one accelerator.

The task is ``--env`` (default ant; the allowed values are ``brax_ppo.bench_tasks()``: each
task with a ``configs/TASK_torque.json`` preset for its own env), and every part runs at that
preset's PPO settings on the same env instance and cost. Measures, for each ``num_envs``:

  1. ``limit``: the raw environment, random actions, Brax's training wrappers, a jitted
     ``lax.scan`` of steps: the ceiling any trainer on this env can reach (env steps/s).
  2. ``ppo``: Brax's own PPO trainer (``brax.training.agents.ppo.train``) at the task preset's
     PPO settings: training env steps/s excluding evaluation, and its compile time. At the training
     size (``--train-envs``, default 4096) it trains longer and then measures the trained policy's
     torque (mean |a| over actuators per step) and episode reward, and those of untrained policies.
  3. ``rcpo``: this repo's trainer (``rcpo_jax.make_trainer``) at the same settings (see
     ``bench_rcpo``); skipped with a note if ``rcpo_jax`` cannot be imported or built.

Each variant runs in its own subprocess (a "worker", bench/harness.py), so that the peak device memory
(``memory_stats()["peak_bytes_in_use"]``, which is process-wide) belongs to that variant alone.
Workers import and compile whatever can be compiled ahead of time (``jit(...).lower().compile()``)
concurrently, but run their device work one at a time, in a fixed order, under a turn file that
this orchestrating process hands round; so no timed region shares the device with another
process. (``--serial`` starts each worker only at its turn, for compile times with no concurrent
compiles at all.) Because several processes hold the device at once, GPU memory preallocation is
off (``XLA_PYTHON_CLIENT_PREALLOCATE=false``); JAX's allocator keeps what it has grown to, so
steady-state timings are unaffected.

The Brax side (the benchmarked env, Brax's PPO and the ``jax.device_put_replicated`` shim it
needs) is bench/brax_ppo.py; the order of the workers and the time breakdown, bench/variants.py.
This file holds the command line, the limit and rcpo-jax benchmarks, the worker entry and the
table.

Usage (see bench/README.md):
  python -m bench.throughput                           # everything, default sizes, Ant
  python -m bench.throughput --env halfcheetah --budget-s 540
  python -m bench.throughput --parts limit,ppo --sizes 1024,4096 --iters 3 --budget-s 330
  python -m bench.throughput --cpu-test                # tiny sizes, to check the script on a CPU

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
import sys
import traceback
from typing import Any, Dict, List, Optional

from . import variants
from .brax_ppo import DEFAULT_TASK, SHIM_NOTE, bench_ppo, bench_tasks, brax_settings, task_config_values, task_env
from .harness import (
    CompileMonitor,
    Turn,
    clear_dir,
    device_memory,
    gib,
    gpu_info,
    log,
    median,
    now,
    run_workers,
    time_calls,
    versions,
    write_json,
    write_worker_result,
)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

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


def bench_limit(
    num_envs: int,
    steps: int,
    iters: int,
    turn: Turn,
    name: str,
    physics_impl: str = "jax",
    task: str = DEFAULT_TASK,
) -> Dict[str, Any]:
    """Raw env throughput of ``task_env(task)``: random uniform actions in [-1, 1], a jitted
    scan of ``steps`` steps."""
    import jax
    import jax.numpy as jnp

    mon = CompileMonitor()
    t0 = now()
    base, env = task_env(task, num_envs, physics_impl=physics_impl)
    act = env.action_size

    scan = random_action_scan(env, num_envs, steps)

    def run(state, key):
        state, key = scan(state, key)
        # small summary so nothing about the cost can be elided
        return state, key, jnp.mean(state.info["cost"]), jnp.mean(state.reward)

    reset = jax.jit(lambda k: env.reset(jax.random.split(k, num_envs)))
    key = jax.random.PRNGKey(0)
    state_shape = jax.eval_shape(reset, key)
    build_s = now() - t0

    t0 = now()
    reset_c = reset.lower(key).compile()
    run_c = jax.jit(run, donate_argnums=(0,)).lower(state_shape, key).compile()
    compile_s = now() - t0
    log(name, f"compiled in {compile_s:.1f} s; waiting for the device")

    turn.wait()
    t_dev = now()
    state = reset_c(key)
    jax.block_until_ready(state)
    t0 = now()
    state, key, c, r = run_c(state, key)  # warm-up
    jax.block_until_ready((state, c))
    warm_s = now() - t0
    (state, key, c, r), times = time_calls(lambda out, i: run_c(out[0], out[1]), (state, key, c, r), iters)
    t_end = now()
    mem = device_memory()
    turn.done()
    med = median(times)
    return dict(
        compile_monitor=mon.between(0.0, t_dev),
        compiles_during_device_phase=mon.between(t_dev, t_end),
        num_envs=num_envs,
        steps_per_call=steps,
        iters=iters,
        build_s=build_s,
        compile_s=compile_s,
        warmup_call_s=warm_s,
        call_times_s=times,
        steps_per_s=num_envs * steps / med,
        steps_per_s_best=num_envs * steps / min(times),
        last_mean_cost=float(c),
        last_mean_reward=float(r),
        obs_size=base.observation_size,
        action_size=act,
        memory=mem,
    )


# ---------------------------------------------------------------------------------------------
# part 2: rcpo-jax (Brax PPO, the other part, is bench/brax_ppo.py)
# ---------------------------------------------------------------------------------------------


def rcpo_config(num_envs: int, overrides: Optional[Dict[str, Any]] = None, task: str = DEFAULT_TASK):
    """``(cfg, kwargs, dropped)``: the ``RCPOConfig`` at ``task``'s preset PPO settings
    (``task_config_values``: its env and cost, ``num_envs`` envs, ``overrides`` on top) and the
    keywords it was built from; ``dropped`` lists settings ``RCPOConfig`` lacks. Builds no env.

    Raises ImportError/AttributeError if the API is missing (the caller reports a skip).
    """
    import dataclasses as dc

    import rcpo_jax  # noqa: F401  (ImportError -> skip)

    RCPOConfig = rcpo_jax.RCPOConfig
    wanted = dict(task_config_values(task, num_envs), **(overrides or {}))
    try:
        fields = {f.name for f in dc.fields(RCPOConfig)}
    except TypeError:
        import inspect

        fields = set(inspect.signature(RCPOConfig).parameters)
    kwargs = {k: v for k, v in wanted.items() if k in fields}
    dropped = sorted(set(wanted) - set(kwargs))
    return RCPOConfig(**kwargs), kwargs, dropped


def rcpo_trainer(num_envs: int, overrides: Optional[Dict[str, Any]] = None, task: str = DEFAULT_TASK):
    """``(cfg, trainer, kwargs, dropped)``: ``rcpo_config``'s config and rcpo-jax's trainer for it.

    Raises ImportError/AttributeError if the API is missing (the caller reports a skip).
    """
    import rcpo_jax

    cfg, kwargs, dropped = rcpo_config(num_envs, overrides, task)
    return cfg, rcpo_jax.make_trainer(cfg), kwargs, dropped


def bench_rcpo(
    num_envs: int,
    iters: int = 5,
    warmup: int = 1,
    turn: Optional[Turn] = None,
    name: str = "rcpo",
    overrides: Optional[Dict[str, Any]] = None,
    task: str = DEFAULT_TASK,
) -> Dict[str, Any]:
    """rcpo-jax's trainer at ``task``'s preset PPO settings: env steps/s of ``train_step``,
    compile time.

    Uses ``rcpo_config``'s ``rcpo_jax.RCPOConfig(env=task, cost=..., num_envs=..., batch_size=...,
    unroll_length=..., num_minibatches=..., num_epochs=..., ...)`` and ``rcpo_jax.make_trainer(cfg)``,
    whose ``.init(key) -> state`` and ``.train_step(state) -> (state, metrics)`` (metrics hold a
    cumulative "env_steps"). ``train_step`` is wrapped in ``jax.jit`` (a no-op if it is jitted
    already) with the state donated. Compile time = first call - median steady call.
    Settings the config does not have are listed under "dropped_settings".

    Raises ImportError/AttributeError if the API is missing (the caller reports a skip).
    """
    import jax

    turn = turn or Turn(name, None)
    mon = CompileMonitor()
    t0 = now()
    cfg, trainer, kwargs, dropped = rcpo_trainer(num_envs, overrides, task)
    step = jax.jit(trainer.train_step, donate_argnums=(0,))
    build_s = now() - t0
    # init compiled ahead, off the device's turn (as train.py jits it): run eagerly, the MJX
    # reset of thousands of envs op by op took ~66 s of each rcpo turn on an H100.
    t0 = now()
    init = jax.jit(trainer.init).lower(jax.random.PRNGKey(0)).compile()
    init_compile_s = now() - t0
    log(name, f"built, init compiled in {init_compile_s:.1f} s; waiting for the device")

    turn.wait()
    t0 = t_dev = now()
    state = init(jax.random.PRNGKey(0))
    jax.block_until_ready(state)
    init_s = now() - t0

    # Donating the state (as Brax does) needs each leaf in its own buffer; a state whose leaves
    # share one (e.g. the same zeros twice) cannot be donated: copy the leaves, else don't donate.
    import jax.numpy as jnp

    # Also commit the leaves to the device: init's eager outputs are uncommitted, jit outputs are
    # committed, and that difference alone makes the second train_step call compile again.
    dev = jax.local_devices()[0]
    state = jax.tree_util.tree_map(lambda x: jax.device_put(jnp.copy(x), dev), state)
    donated = True
    t0 = now()
    try:
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
    except Exception as e:  # noqa: BLE001
        if "donate" not in str(e):
            raise
        log(name, f"donating the state failed ({e}); timing without donation")
        donated = False
        step = jax.jit(trainer.train_step)
        state = init(jax.random.PRNGKey(0))
        state = jax.tree_util.tree_map(lambda x: jax.device_put(x, dev), state)
        t0 = now()
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
    first_s = now() - t0
    warm = []  # further warm-up calls (seconds, XLA compile seconds JAX reported in them)
    for _ in range(max(warmup, 0)):
        tw = now()
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
        warm.append((now() - tw, mon.between(tw, now())["backend_s"]))
    start_steps = int(metrics["env_steps"])
    t_timed = now()
    times = []
    for _ in range(iters):
        t1 = now()
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
        times.append(now() - t1)
    t_end = now()
    end_steps = int(metrics["env_steps"])
    steps_per_iter = (end_steps - start_steps) / iters if end_steps > start_steps else None
    cfg_steps = getattr(cfg, "env_steps_per_iteration", None)
    if steps_per_iter is None:
        steps_per_iter = cfg_steps or int(metrics["env_steps"])
    med = median(times)
    mem = device_memory()
    turn.done()
    return dict(
        num_envs=num_envs,
        config=kwargs,
        dropped_settings=dropped,
        build_s=build_s,
        state_donated=donated,
        init_compile_s=init_compile_s,
        init_s=init_s,
        first_call_s=first_s,
        compile_s=first_s - med,
        call_times_s=times,
        median_step_s=med,
        warmup_calls=warm,
        compile_monitor_init_and_first_call=mon.between(t_dev, t_timed),
        compiles_during_timed_calls=mon.between(t_timed, t_end),
        env_steps_per_call=steps_per_iter,
        config_env_steps_per_iteration=cfg_steps,
        steps_per_s=steps_per_iter * len(times) / sum(times),
        steps_per_s_median_call=steps_per_iter / med,
        final_metrics={k: float(v) for k, v in metrics.items() if getattr(v, "size", 1) == 1},
        memory=mem,
    )


def bench_rollout(
    num_envs: int,
    mode: str,
    iters: int = 5,
    turn: Optional[Turn] = None,
    name: str = "rollout",
    overrides: Optional[Dict[str, Any]] = None,
    task: str = DEFAULT_TASK,
) -> Dict[str, Any]:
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
    t0 = now()
    cfg, trainer, kwargs, _ = rcpo_trainer(num_envs, overrides, task)
    if trainer.collect is None:
        raise ValueError("trainer.collect is None (a data-parallel trainer): run on one device")
    steps = cfg.unrolls_per_iteration * cfg.unroll_length
    if mode == "policy":

        def run(state, key):
            carry, data = trainer.collect(state, key)
            return state.replace(envs=carry.envs), data
    else:
        scan = random_action_scan(trainer.env, num_envs, steps)

        def run(state, key):
            env_state, _ = scan(state.envs.env_state, key)
            return state.replace(envs=state.envs.replace(env_state=env_state)), jnp.mean(env_state.info["cost"])

    key = jax.random.PRNGKey(0)
    init_lowered = jax.jit(trainer.init).lower(key)
    init = init_lowered.compile()
    run_c = jax.jit(run, donate_argnums=(0,)).lower(init_lowered.out_info, key).compile()
    compile_s = now() - t0
    log(name, f"compiled in {compile_s:.1f} s; waiting for the device")

    turn.wait()
    t_dev = now()
    state = init(key)  # compiled: committed leaves, each in its own buffer (donatable)
    state, out = run_c(state, key)  # warm-up
    jax.block_until_ready((state, out))
    (state, out), times = time_calls(lambda prev, i: run_c(prev[0], jax.random.PRNGKey(i + 1)), (state, out), iters)
    t_end = now()
    mem = device_memory()
    turn.done()
    med = median(times)
    env_steps = steps * num_envs
    return dict(
        num_envs=num_envs,
        mode=mode,
        config=kwargs,
        steps_per_call=steps,
        iters=iters,
        compile_s=compile_s,
        call_times_s=times,
        median_call_s=med,
        compile_monitor=mon.between(0.0, t_dev),
        compiles_during_device_phase=mon.between(t_dev, t_end),
        env_steps_per_call=env_steps,
        steps_per_s=env_steps / med,
        memory=mem,
    )


# ---------------------------------------------------------------------------------------------
# worker entry
# ---------------------------------------------------------------------------------------------


def worker_main(spec: Dict[str, Any]) -> int:
    name, kind = spec["name"], spec["kind"]
    task = spec.get("task", DEFAULT_TASK)
    turn = Turn(name, spec.get("turn_dir"))
    t0 = now()
    result: Dict[str, Any] = dict(name=name, kind=kind, spec=spec)
    try:
        if kind == "limit":
            result.update(
                bench_limit(
                    spec["num_envs"],
                    spec["limit_steps"],
                    spec["iters"],
                    turn,
                    name,
                    spec.get("physics_impl", "jax"),
                    task,
                )
            )
        elif kind == "ppo":
            result.update(
                bench_ppo(
                    spec["num_envs"],
                    spec["num_timesteps"],
                    spec["epochs"],
                    turn,
                    name,
                    spec["eval_envs"],
                    spec["eval_steps"],
                    spec["measure_policies"],
                    spec.get("overrides", {}),
                    task,
                )
            )
        elif kind == "rcpo":
            try:
                import rcpo_jax

                getattr(rcpo_jax, "make_trainer")
                getattr(rcpo_jax, "RCPOConfig")
            except Exception as e:  # the trainer is not there yet: skip, do not wait for a turn
                result.update(status="skipped", note=f"rcpo-jax part skipped: {type(e).__name__}: {e}")
                log(name, result["note"])
                turn.done()
                return write_worker_result(spec, result, t0)
            result.update(bench_rcpo(spec["num_envs"], spec["iters"], 1, turn, name, spec.get("overrides", {}), task))
        elif kind == "rollout":
            result.update(
                bench_rollout(
                    spec["num_envs"], spec["mode"], spec["iters"], turn, name, spec.get("overrides", {}), task
                )
            )
        else:
            raise ValueError(kind)
        result["status"] = "ok"
    except Exception as e:
        result.update(status="error", error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc()[-4000:])
        log(name, "ERROR " + result["error"])
        print(result["traceback"], flush=True)
        turn.done()
    return write_worker_result(spec, result, t0)


# ---------------------------------------------------------------------------------------------
# orchestrator
# ---------------------------------------------------------------------------------------------


def orchestrate(args) -> int:
    t_begin = now()
    deadline = t_begin + args.budget_s if args.budget_s else None
    out_dir = os.environ.get("OUT") or os.path.join(REPO, "runs", "bench")
    os.makedirs(out_dir, exist_ok=True)
    work = os.path.join(out_dir, "_work") if not os.environ.get("OUT") else "/tmp/rcpo_bench_work"
    clear_dir(work)

    gpu = gpu_info()
    header = dict(
        date_utc=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        host=platform.node(),
        gpu=gpu,
        versions=versions(),
        argv=sys.argv,
        env=args.env,
        **{f"brax_{args.env}_settings": brax_settings(args.env)},  # per task: Ant's keeps its key
        shim_note=SHIM_NOTE,
        xla_flags=os.environ.get("XLA_FLAGS"),
        mode="serial" if args.serial else "overlapped-compile",
    )
    print(f"GPU: {gpu.get('nvidia_smi')}", flush=True)
    print(f"versions: {header['versions']}", flush=True)
    if "ppo" in args.parts:
        print(f"NOTE: {SHIM_NOTE}", flush=True)

    plan = worker_plan(args)
    base_env = dict(os.environ)
    base_env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    base_env["PYTHONUNBUFFERED"] = "1"
    base_env["PYTHONPATH"] = REPO + os.pathsep + base_env.get("PYTHONPATH", "")
    if args.cpu_test:
        base_env["JAX_PLATFORMS"] = "cpu"

    def worker_command(spec):
        return [sys.executable, "-m", "bench.throughput", "--_worker", json.dumps(spec)]

    results = run_workers(
        plan,
        worker_command,
        work,
        base_env,
        REPO,
        serial=args.serial,
        deadline=deadline,
        reserve_s=args.reserve_s,
        on_result=lambda results: _write_results(out_dir, header, results, t_begin),
    )
    header["breakdown"] = variants.time_breakdown(results, args.train_envs)
    header["argv_train_envs"] = args.train_envs
    _write_results(out_dir, header, results, t_begin)
    _print_table(header, results)
    return 0


def worker_plan(args) -> List[Dict[str, Any]]:
    """``variants.plan(args)``'s worker specs, each with ``task``: the ``--env`` it runs."""
    return [dict(spec, task=args.env) for spec in variants.plan(args)]


def _write_results(out_dir, header, results, t_begin):
    write_json(os.path.join(out_dir, "throughput.json"), dict(header, wall_s=now() - t_begin, results=results))


def _fmt(x, spec="{:,.0f}"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return spec.format(x)


def _print_table(header, results):
    print("\n" + "=" * 96)
    print(f"card: {header['gpu'].get('name') or '(no nvidia-smi)'}  date: {header['date_utc']}")
    print(f"env: {header['env']} (configs/{header['env']}_torque.json's PPO settings, torque cost)")
    v = header["versions"]
    print(
        f"jax {v.get('jax')}  jaxlib {v.get('jaxlib')}  brax {v.get('brax')}  mujoco {v.get('mujoco')}"
        f"  mujoco-mjx {v.get('mujoco-mjx')}  mode: {header['mode']}"
    )
    if any(r.get("shim_installed") for r in results):
        print("NOTE: " + header["shim_note"])
    for r in results:
        if r.get("status") != "ok":
            print(f"NOTE: {r['name']}: {r.get('status')} {r.get('note') or r.get('error') or ''}")
    print(
        "compile s: limit = AOT compile of reset+scan; ppo = time to Brax's first progress "
        "callback - one steady epoch; rcpo = first train_step - median step. xla s: XLA "
        "backend compile time JAX reported in that span"
    )
    print(f"{'variant':<22}{'num_envs':>9}{'env steps/s':>14}{'compile s':>11}{'xla s':>13}{'peak GiB':>10}  timed")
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
        mon = (
            r.get("compile_monitor")
            or r.get("compile_monitor_first_epoch")
            or r.get("compile_monitor_init_and_first_call")
            or {}
        )
        later = (
            r.get("compiles_during_device_phase")
            or r.get("compile_monitor_later_epochs")
            or r.get("compiles_during_timed_calls")
            or {}
        )
        if later.get("max_backend_s", 0) > 0.5:
            timed += f"  (! recompile {later['max_backend_s']:.1f} s in timed part)"
        print(
            f"{r['name']:<22}{r['num_envs']:>9}{_fmt(r.get('steps_per_s')):>14}"
            f"{_fmt(r.get('compile_s'), '{:.1f}'):>11}{_fmt(mon.get('backend_s'), '{:.1f}'):>13}"
            f"{gib(mem.get('peak_bytes_in_use')):>10}  {timed}"
        )
    for r in results:
        if r.get("status") == "ok" and r.get("policy_stats"):
            print(
                f"\npolicy statistics after {r['name']} trained {r['env_steps_trained']:,} steps "
                f"({r['policy_stats_setup']['eval_envs']} envs, first episode, "
                f"<= {r['policy_stats_setup']['eval_steps']} steps):"
            )
            print(f"  {'policy':<28}{'torque mean|a|/step':>20}{'episode reward':>16}{'ep length':>11}")
            for label, s in r["policy_stats"].items():
                print(
                    f"  {label:<28}{s['torque_per_step']:>20.4f}{s['episode_reward']:>16.1f}"
                    f"{s['episode_length']:>11.1f}"
                )
    bd = header.get("breakdown")
    if bd:
        parts = "  ".join(f"{k[:-2]} {v * 1e3:,.1f} ms" for k, v in bd.items())
        print(f"\ntrain_step time split at {header['argv_train_envs']} envs: {parts}")
    print("=" * 96, flush=True)


def build_parser() -> argparse.ArgumentParser:
    """The command line (``main``'s; the tests build plans from it)."""
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument(
        "--env",
        default=DEFAULT_TASK,
        choices=bench_tasks(),
        help="the task: every part runs at its configs/ENV_torque.json preset's PPO settings",
    )
    p.add_argument("--parts", default="limit,ppo,rcpo", help="comma list of limit, ppo, rcpo")
    p.add_argument("--sizes", default="1024,4096,16384", help="comma list of num_envs")
    p.add_argument("--iters", type=int, default=3, help="timed scan calls per limit variant")
    p.add_argument("--limit-steps", type=int, default=1000, help="env steps per limit scan call")
    p.add_argument(
        "--train-envs", type=int, default=4096, help="num_envs of the long PPO run followed by the policy statistics"
    )
    p.add_argument("--ppo-steps", type=int, default=6_500_000, help="env steps of the long PPO run")
    p.add_argument("--ppo-epochs", type=int, default=5, help="training epochs of the long PPO run")
    p.add_argument("--ppo-short-steps", type=int, default=1_310_720, help="env steps of the PPO runs at other sizes")
    p.add_argument(
        "--ppo-short-epochs",
        type=int,
        default=2,
        help="epochs of the short PPO runs (>= 2: the first holds the compile)",
    )
    p.add_argument("--ppo-batch-size", type=int, default=0, help="override (testing only)")
    p.add_argument("--ppo-minibatches", type=int, default=0, help="override (testing only)")
    p.add_argument("--eval-envs", type=int, default=256, help="envs of the policy-statistics rollouts")
    p.add_argument("--eval-steps", type=int, default=1000, help="steps of the policy-statistics rollouts")
    p.add_argument("--no-policy-stats", action="store_true")
    p.add_argument("--rcpo-iters", type=int, default=5, help="timed rcpo train_step calls")
    p.add_argument(
        "--breakdown",
        action="store_true",
        help="also rcpo at --train-envs with 1 SGD epoch and its rollout alone (policy and random "
        "actions): splits a train_step into physics, wrappers, policy, GAE and SGD",
    )
    p.add_argument(
        "--option-variants",
        action="store_true",
        help="also rcpo at --train-envs with each OPTION_VARIANTS option (per-array Adam, "
        "bfloat16 critic; --breakdown includes them)",
    )
    p.add_argument(
        "--triton-variant",
        action="store_true",
        help="also run limit, a short PPO and rcpo at --train-envs with "
        "XLA_FLAGS=--xla_gpu_triton_gemm_any=true (last in order)",
    )
    p.add_argument(
        "--cmdbuf-variant",
        action="store_true",
        help="also run limit, a short PPO and rcpo at --train-envs with while loops and "
        "conditionals in CUDA graphs (XLA_FLAGS=--xla_gpu_enable_command_buffer="
        "+WHILE,+CONDITIONAL), after the Triton ones",
    )
    p.add_argument("--serial", action="store_true", help="start each worker only at its turn (no concurrent compiles)")
    p.add_argument(
        "--budget-s", type=float, default=0, help="wall-clock budget; later variants are skipped / stopped (0: none)"
    )
    p.add_argument(
        "--reserve-s", type=float, default=20, help="do not start a variant with less than this left of the budget"
    )
    p.add_argument(
        "--physics-impls",
        default="jax",
        help="comma list of MJX implementations for the limit and rcpo workers (jax, "
        "warp); each but jax adds NAME-IMPL workers",
    )
    p.add_argument(
        "--cpu-test", action="store_true", help="tiny CPU smoke test: JAX_PLATFORMS=cpu and tiny sizes unless given"
    )
    p.add_argument("--_worker", help=argparse.SUPPRESS)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args._worker:
        return worker_main(json.loads(args._worker))
    if args.cpu_test:
        d = dict(
            sizes="8,16",
            iters=2,
            limit_steps=20,
            train_envs=8,
            ppo_steps=2 * 2 * 80,
            ppo_epochs=2,
            ppo_short_steps=2 * 80,
            ppo_short_epochs=2,
            ppo_batch_size=8,
            ppo_minibatches=2,
            eval_envs=4,
            eval_steps=30,
            rcpo_iters=2,
        )
        for k, v in d.items():
            if getattr(args, k) == parser.get_default(k):
                setattr(args, k, v)
    return orchestrate(args)


if __name__ == "__main__":
    sys.exit(main())
