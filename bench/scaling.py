#!/usr/bin/env python
"""Data-parallel scaling of rcpo-jax training: MJX Ant (torque cost) on 1, 2, 4, 8 devices.

Weak scaling: every device keeps the same work (``--envs-per-device`` envs, ``--batch-per-device``
segments per minibatch, the ``ant_torque`` preset's other settings), so N devices train on an
N times larger global batch; ideal scaling is N times the 1-device env steps/s.

Each device count runs in its own worker process (``--worker N``) on the first N devices, so a
failure or an out-of-memory at one size leaves the others, and each reports its own peak memory.
A worker builds ``make_trainer(cfg.replace(num_devices=N))``, compiles a chunk of
``--chunk`` iterations the way the CLI does (``runner.compile_chunk``, state donated), runs one
warm-up call, then ``--iters`` timed calls (``block_until_ready``); steps/s from the median call.
``1`` is the single-device trainer; ``1m`` (in ``--devices``) is the sharded code on a mesh of one
device, whose gap to ``1`` is the cost of the data-parallel machinery itself.

Usage (bench/README.md):
  python -m bench.scaling                          # 1,1m,2,4,8 devices (those present), 4096 envs each
  python -m bench.scaling --devices 1,2,4 --envs-per-device 2048 --iters 10
  python -m bench.scaling --cpu-test               # 4 forced CPU devices, tiny sizes: checks the script

Results: a table on stdout and JSON in $OUT/scaling.json (runs/bench/ if OUT is unset).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any, Dict, List

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CPU_TEST = dict(
    envs_per_device=4,
    batch_per_device=4,
    num_minibatches=2,
    unroll_length=2,
    num_epochs=1,
    iters=2,
    chunk=1,
    devices="1,1m,2,4",
    lambda_lr=1e-4,
    policy_hidden_sizes=(8,),
    value_hidden_sizes=(8,),
)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--devices",
        default="1,1m,2,4,8",
        help="device counts, comma-separated; '1m' = the sharded code on one device; "
        "counts above the devices present are skipped",
    )
    p.add_argument("--envs-per-device", type=int, default=4096)
    p.add_argument(
        "--batch-per-device",
        type=int,
        default=2048,
        help="segments of unroll_length per minibatch and device (preset: 2048)",
    )
    p.add_argument("--num-minibatches", type=int, default=32)
    p.add_argument("--unroll-length", type=int, default=5)
    p.add_argument("--num-epochs", type=int, default=4)
    p.add_argument(
        "--lambda-lr",
        type=float,
        help="default: the preset's (it must stay below actor_lr x num_epochs x num_minibatches)",
    )
    p.add_argument("--iters", type=int, default=5, help="timed calls")
    p.add_argument("--chunk", type=int, default=1, help="iterations per call (lax.scan)")
    p.add_argument("--timeout-s", type=int, default=1800, help="per worker")
    p.add_argument(
        "--cpu-test", action="store_true", help="JAX_PLATFORMS=cpu with 4 forced host devices and tiny sizes"
    )
    p.add_argument("--out", help="JSON path (default $OUT/scaling.json or runs/bench/scaling.json)")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    args.policy_hidden_sizes = args.value_hidden_sizes = None
    if args.cpu_test:  # tiny sizes, except where given explicitly
        for key, value in CPU_TEST.items():
            if getattr(args, key) == p.get_default(key):
                setattr(args, key, value)
    return args


def config_for(args, num_devices: int):
    """The ``ant_torque`` preset at ``num_devices`` times the per-device sizes."""
    from rcpo_jax import RCPOConfig
    from rcpo_jax.core.presets import load_preset

    values = load_preset("ant_torque")
    values.update(
        num_envs=args.envs_per_device * num_devices,
        batch_size=args.batch_per_device * num_devices,
        num_minibatches=args.num_minibatches,
        unroll_length=args.unroll_length,
        num_epochs=args.num_epochs,
        num_devices=num_devices,
    )
    # enough iterations for the warm-up and timed calls (the config checks every iteration's rates)
    steps_per_iteration = (
        values["batch_size"] * values["num_minibatches"] * values["unroll_length"] * values.get("action_repeat", 1)
    )
    values["num_timesteps"] = steps_per_iteration * args.chunk * (args.iters + 2)
    if args.lambda_lr is not None:
        values.update(lambda_lr=args.lambda_lr)
    if args.policy_hidden_sizes:
        values.update(policy_hidden_sizes=args.policy_hidden_sizes, value_hidden_sizes=args.value_hidden_sizes)
    return RCPOConfig.from_dict(values)


def worker(args) -> Dict[str, Any]:
    """One device count: build, compile, warm up, time. Runs in its own process."""
    import jax

    from rcpo_jax.core import parallel
    from rcpo_jax.host.runner import compile_chunk
    from rcpo_jax import make_trainer

    mesh_of_one = args.worker == "1m"
    count = 1 if mesh_of_one else int(args.worker)
    cfg = config_for(args, count)
    start = time.perf_counter()
    trainer = make_trainer(cfg, mesh=parallel.make_mesh(1) if mesh_of_one else None)
    init = trainer.init if trainer.mesh is not None else jax.jit(trainer.init)
    state = jax.block_until_ready(init(jax.random.PRNGKey(0)))
    init_s = time.perf_counter() - start
    compiled, compile_s = compile_chunk(trainer.train_step, state, args.chunk, trainer)
    state, metrics = jax.block_until_ready(compiled(state))  # warm-up
    times = []
    for _ in range(args.iters):
        t0 = time.perf_counter()
        state, metrics = jax.block_until_ready(compiled(state))
        times.append(time.perf_counter() - t0)
    call_s = statistics.median(times)
    steps_per_call = cfg.env_steps_per_iteration * args.chunk
    finite = bool(parallel.host_value(metrics["update_ok"]).all())
    memory = []
    for device in jax.local_devices()[: max(count, 1)]:
        try:
            stats = device.memory_stats() or {}
        except Exception:  # noqa: BLE001 (CPU backends may not implement it)
            stats = {}
        memory.append(stats.get("peak_bytes_in_use"))
    return {
        "devices": args.worker,
        "num_devices": count,
        "sharded": trainer.mesh is not None,
        "num_envs": cfg.num_envs,
        "envs_per_device": cfg.num_envs // count,
        "batch_size": cfg.batch_size,
        "env_steps_per_iteration": cfg.env_steps_per_iteration,
        "init_s": init_s,
        "compile_s": compile_s,
        "call_s": call_s,
        "call_s_all": times,
        "env_steps_per_s": steps_per_call / call_s,
        "updates_finite": finite,
        "peak_bytes_per_device": memory,
        "device_kind": jax.devices()[0].device_kind,
        "platform": jax.devices()[0].platform,
        "jax": jax.__version__,
    }


def run_worker(args, devices: str, env: Dict[str, str]) -> Dict[str, Any]:
    command = [sys.executable, "-m", "bench.scaling", *args.argv, "--worker", devices]
    try:
        done = subprocess.run(command, env=env, cwd=REPO, capture_output=True, text=True, timeout=args.timeout_s)
    except subprocess.TimeoutExpired:
        return {"devices": devices, "error": f"timed out after {args.timeout_s}s"}
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    if done.returncode or not lines:
        return {"devices": devices, "error": (done.stderr or done.stdout)[-3000:]}
    return json.loads(lines[-1][len("RESULT ") :])


def available_devices(env: Dict[str, str]) -> int:
    probe = subprocess.run(
        [sys.executable, "-c", "import jax; print(jax.device_count())"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return int(probe.stdout.strip().splitlines()[-1])


def table(rows: List[Dict[str, Any]]) -> str:
    base = next((r for r in rows if r.get("devices") == "1" and "error" not in r), None)
    lines = [
        f"{'devices':>8} {'envs':>8} {'compile s':>10} {'call s':>8} {'steps/s':>12} {'speedup':>8} {'efficiency':>10}"
    ]
    for r in rows:
        if "error" in r:
            lines.append(f"{r['devices']:>8}  error: {r['error'].strip().splitlines()[-1][:90]}")
            continue
        speedup = r["env_steps_per_s"] / base["env_steps_per_s"] if base else float("nan")
        r["speedup"], r["efficiency"] = speedup, speedup / r["num_devices"]
        lines.append(
            f"{r['devices']:>8} {r['num_envs']:>8} {r['compile_s']:>10.1f} "
            f"{r['call_s']:>8.3f} {r['env_steps_per_s']:>12.0f} {speedup:>8.2f} "
            f"{r['efficiency']:>10.2f}"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    env = dict(os.environ)
    if args.cpu_test:
        env.update(JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=4")
    if args.worker:
        os.environ.update(env)  # before jax is imported
        print("RESULT " + json.dumps(worker(args)), flush=True)
        return 0
    present = available_devices(env)
    wanted = [d.strip() for d in args.devices.split(",") if d.strip()]
    rows, skipped = [], []
    for devices in wanted:
        count = 1 if devices == "1m" else int(devices)
        if count > present:
            skipped.append(devices)
            continue
        print(f"[scaling] {devices} device(s) ...", flush=True)
        rows.append(run_worker(args, devices, env))
    report = table(rows)
    result = {
        "what": "rcpo-jax train_step, MJX Ant torque, weak scaling (fixed per-device work)",
        "settings": {k: v for k, v in vars(args).items() if k not in ("worker", "argv")},
        "devices_present": present,
        "skipped": skipped,
        "rows": rows,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    out = args.out or os.path.join(os.environ.get("OUT") or os.path.join(REPO, "runs", "bench"), "scaling.json")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
        json.dump(result, f, indent=2)
    print(report + (f"\nskipped (not present): {', '.join(skipped)}" if skipped else "") + f"\nwrote {out}", flush=True)
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
