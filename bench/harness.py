"""The benchmark harness: worker subprocesses, the device turn, compile monitoring and timing.

A benchmark run is a *plan*, a list of worker specs (dicts with at least ``name`` and ``kind``),
each run in its own subprocess, so that the peak device memory it reports
(``memory_stats()["peak_bytes_in_use"]``, process-wide) is its own. ``run_workers`` (the
orchestrator side) starts the workers, lets them import and compile ahead of time concurrently,
then hands a turn file round so that each does its device work alone, in plan order, under an
optional wall-clock budget. A worker waits for and releases its turn with ``Turn`` and writes its
result with ``write_worker_result``; ``CompileMonitor`` records JAX's compile phases so compile
time can be read directly and stray recompiles inside timed regions are visible.

No jax import at module level: the orchestrator must not touch the device.
"""

from __future__ import annotations

import json
import os
import platform
import signal
import subprocess
import time
from importlib import metadata
from typing import Any, Callable, Dict, List, Optional


# ---------------------------------------------------------------------------------------------
# timing and machine description
# ---------------------------------------------------------------------------------------------


def now() -> float:
    return time.perf_counter()


def versions() -> Dict[str, Optional[str]]:
    out = {"python": platform.python_version()}
    for name in (
        "jax",
        "jaxlib",
        "jax-cuda12-plugin",
        "jax-cuda13-plugin",
        "brax",
        "mujoco",
        "mujoco-mjx",
        "flax",
        "optax",
        "numpy",
    ):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def gpu_info() -> Dict[str, Any]:
    try:
        q = subprocess.run(
            ["nvidia-smi", "--query-gpu=name,memory.total,driver_version,clocks.max.sm", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        lines = [line.strip() for line in q.stdout.strip().splitlines() if line.strip()]
        return {"nvidia_smi": lines, "name": lines[0].split(",")[0].strip() if lines else None}
    except (OSError, subprocess.SubprocessError) as e:
        return {"nvidia_smi": None, "name": None, "error": repr(e)}


def device_memory() -> Dict[str, Any]:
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


def gib(x) -> str:
    return "-" if x is None else f"{x / 2**30:.2f}"


def strip_weak(tree):
    """``tree`` with every leaf a strongly typed array (the avals an AOT-compiled call expects)."""
    import jax
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda x: jnp.astype(jnp.asarray(x), jnp.asarray(x).dtype), tree)


def time_calls(call: Callable, outputs, iters: int):
    """``(outputs, seconds)``: ``iters`` calls ``outputs = call(outputs, i)``, each timed until
    its outputs are ready on the device."""
    import jax

    times = []
    for i in range(iters):
        t0 = now()
        outputs = jax.block_until_ready(call(outputs, i))
        times.append(now() - t0)
    return outputs, times


def median(xs: List[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


class CompileMonitor:
    """Records JAX's compile-phase durations (trace, lower to MLIR, XLA backend compile) as they
    happen, via ``jax.monitoring``, so compile time can be read directly and stray recompiles
    inside timed regions are visible."""

    EVENTS = (
        "/jax/core/compile/jaxpr_trace_duration",
        "/jax/core/compile/jaxpr_to_mlir_module_duration",
        "/jax/core/compile/backend_compile_duration",
    )

    def __init__(self):
        import jax

        self.records = []  # (end time, event, seconds)
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event, duration, **kwargs):
        if event in self.EVENTS:
            self.records.append((now(), event, float(duration)))

    def between(self, t0: float, t1: float) -> Dict[str, Any]:
        rs = [r for r in self.records if t0 <= r[0] <= t1]
        backend = [r for r in rs if r[1].endswith("backend_compile_duration")]
        return dict(
            total_s=sum(r[2] for r in rs),
            backend_s=sum(r[2] for r in backend),
            backend_compiles=len(backend),
            max_backend_s=max([r[2] for r in backend] or [0.0]),
        )


# ---------------------------------------------------------------------------------------------
# the device turn
# ---------------------------------------------------------------------------------------------


class Turn:
    """Worker side of the device turn: wait until the orchestrator names us, then say when done."""

    def __init__(self, name: str, turn_dir: Optional[str]):
        self.name, self.dir = name, turn_dir
        self.waited_s = 0.0

    def wait(self):
        if not self.dir:
            return
        open(os.path.join(self.dir, self.name + ".ready"), "w").close()
        t0 = now()
        path = os.path.join(self.dir, "turn")
        while True:
            try:
                with open(path) as f:
                    if f.read().strip() == self.name:
                        break
            except FileNotFoundError:
                pass
            time.sleep(0.05)
        self.waited_s = now() - t0

    def done(self):
        if self.dir:
            open(os.path.join(self.dir, self.name + ".done"), "w").close()


# ---------------------------------------------------------------------------------------------
# worker side: turn, log, result
# ---------------------------------------------------------------------------------------------


def log(name: str, msg: str):
    print(f"[{name}] {msg}", flush=True)


def write_json(path: str, doc: Dict[str, Any]):
    """Writes ``doc`` to ``path`` atomically (a temporary file, then a rename)."""
    with open(path + ".tmp", "w") as f:
        json.dump(doc, f, indent=1, default=str)
    os.replace(path + ".tmp", path)


def write_worker_result(spec: Dict[str, Any], result: Dict[str, Any], t0: float) -> int:
    """Writes a worker's ``result`` (with its wall time since ``t0``) to ``spec["result_path"]``,
    where the orchestrator reads it; the worker's exit status."""
    result["worker_wall_s"] = now() - t0
    write_json(spec["result_path"], result)
    return 0


# ---------------------------------------------------------------------------------------------
# orchestrator side
# ---------------------------------------------------------------------------------------------


def clear_dir(path: str):
    """Creates ``path`` if needed and removes the files a previous run left in it."""
    os.makedirs(path, exist_ok=True)
    for f in os.listdir(path):
        os.remove(os.path.join(path, f))


def kill(proc: subprocess.Popen):
    """Stops a worker and its process group: SIGTERM, then SIGKILL after 10 s."""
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


def run_workers(
    plan: List[Dict[str, Any]],
    command: Callable[[Dict[str, Any]], List[str]],
    work: str,
    env: Dict[str, str],
    cwd: str,
    serial: bool = False,
    deadline: Optional[float] = None,
    reserve_s: float = 0.0,
    on_result: Optional[Callable[[List[Dict[str, Any]]], None]] = None,
) -> List[Dict[str, Any]]:
    """Runs ``plan``'s workers, each alone on the device in plan order; their results in order.

    ``command(spec)`` is a worker's argv; each gets ``spec["turn_dir"] = work`` and
    ``spec["result_path"]`` (a JSON file in ``work``) first, ``env`` updated by ``spec["env"]``
    as its environment and a session of its own. Unless ``serial``, all start at once and no turn
    is handed out until each has signalled ready (``Turn.wait``) or exited: XLA's autotuner runs
    kernels on the device while compiling, which would disturb a timing. With ``serial`` each
    starts only at its turn. A worker that would start less than ``reserve_s`` before
    ``deadline`` (a ``now()`` time) is skipped; one still running at the deadline is stopped
    (status "killed"); one that exits without a result is "crashed". ``on_result(results)`` runs
    after each worker that ran.
    """
    procs: Dict[str, subprocess.Popen] = {}

    def start(spec):
        spec["turn_dir"] = work
        spec["result_path"] = os.path.join(work, spec["name"] + ".json")
        worker_env = dict(env)
        worker_env.update(spec.get("env", {}))
        procs[spec["name"]] = subprocess.Popen(command(spec), env=worker_env, cwd=cwd, start_new_session=True)

    if not serial:
        for spec in plan:
            start(spec)
        t_wait = now()
        while True:
            pending = [
                s["name"]
                for s in plan
                if procs[s["name"]].poll() is None and not os.path.exists(os.path.join(work, s["name"] + ".ready"))
            ]
            if not pending or (deadline and now() > deadline):
                break
            time.sleep(0.1)
        print(f"[orchestrator] all workers ready after {now() - t_wait:.1f} s", flush=True)

    results = []
    turn_path = os.path.join(work, "turn")
    try:
        for spec in plan:
            name = spec["name"]
            if deadline and now() > deadline - reserve_s:
                results.append(dict(name=name, kind=spec["kind"], status="skipped", note="budget: not started"))
                if name in procs:
                    kill(procs[name])
                continue
            if serial:
                start(spec)
            with open(turn_path + ".tmp", "w") as f:
                f.write(name)
            os.replace(turn_path + ".tmp", turn_path)
            proc = procs[name]
            done_path = os.path.join(work, name + ".done")
            killed = False
            while not os.path.exists(done_path) and proc.poll() is None:
                if deadline and now() > deadline:
                    print(f"[orchestrator] budget reached: stopping {name}", flush=True)
                    kill(proc)
                    killed = True
                    break
                time.sleep(0.1)
            if not killed:
                try:
                    proc.wait(timeout=120 if deadline is None else max(5, deadline - now()))
                except subprocess.TimeoutExpired:
                    # It signalled done but did not exit (and write its result) in time: stopped
                    # by the budget, like a worker stopped mid-run, not a crash.
                    print(f"[orchestrator] budget reached: stopping {name} after its device work", flush=True)
                    kill(proc)
                    killed = True
            rp = spec["result_path"]
            if os.path.exists(rp):
                with open(rp) as f:
                    results.append(json.load(f))
            else:
                results.append(
                    dict(
                        name=name,
                        kind=spec["kind"],
                        status="killed" if killed else "crashed",
                        returncode=proc.returncode,
                    )
                )
            if on_result:
                on_result(results)
    finally:
        for p in procs.values():
            kill(p)
    return results
