"""Where one ``train_step``'s device time goes, kernel by kernel.

Traces rcpo-jax's ``train_step`` at Brax's Ant settings (bench/throughput.py's rcpo variant:
MJX Ant, torque cost, ``--num-envs`` envs, batch 2048, unroll 5, 32 minibatches, 4 epochs) with
``jax.profiler``, reads the trace back with ``jax.profiler.ProfileData`` and sums the device
kernels by the named scope of the code that emitted them (``rollout/env_step``,
``rollout/policy``, ``gae``, ``sgd/critic_gradient``, ...; the scopes are set in
``rcpo_jax/core/train.py``, ``sgd.py`` and ``rollout.py`` and cost nothing at run time). A kernel is
matched to its scope through the compiled HLO's ``op_name`` metadata of the instruction the
profiler names in its ``hlo_op`` stat.

Also printed: kernels per ``train_step``, their summed time against the step's wall time (the
difference is time the device sat idle between kernels: launch latency, loop-condition copies to
the host), and the 25 costliest kernels.

Usage (a GPU machine): ``python -m bench.profile_step [--num-envs 4096] [--override k=v ...]``;
writes ``$OUT/profile_step.json`` (``runs/profile/`` when ``OUT`` is unset). ``--cpu-test`` runs it
end to end on a CPU with tiny sizes (the kernels are then XLA:CPU's thunks on host threads).
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import re
import statistics
import sys
import tempfile
import time
from typing import Dict, Iterable, List, Optional, Tuple

# Scopes in the order they are matched: the first one found in a kernel's op_name labels it.
SCOPES = (
    "rollout/env_step",
    "rollout/policy",
    "rollout",
    "normalizer",
    "gae",
    "sgd/shuffle",
    "sgd/actor_gradient",
    "sgd/actor_adam",
    "sgd/critic_gradient",
    "sgd/critic_adam",
    "sgd",
)


def op_names(hlo_text: str) -> Dict[str, str]:
    """``{HLO instruction name: op_name metadata}`` for an optimised HLO module's text."""
    names = {}
    for match in re.finditer(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*?op_name=\"([^\"]*)\"", hlo_text, re.M):
        names[match.group(1)] = match.group(2)
    return names


def scope_of(op_name: str) -> str:
    """The first of ``SCOPES`` whose components appear, in order and adjacent, in ``op_name``."""
    parts = op_name.split("/")
    for scope in SCOPES:
        want = scope.split("/")
        # A scope matches even with transform names between its parts (e.g. "sgd/while/body/...")
        position = 0
        for part in parts:
            if position < len(want) and part == want[position]:
                position += 1
        if position == len(want):
            return scope
    return "other"


def _stat(event, key: str) -> Optional[str]:
    for name, value in event.stats:
        if name == key:
            return str(value)
    return None


def device_kernels(profile, cpu: bool) -> List[Tuple[str, str, float]]:
    """``[(kernel name, hlo_op or "", duration ns)]`` of the device's kernels.

    On a GPU these are the events of the device plane's stream lines; on a CPU (``--cpu-test``)
    the events of XLA's host client threads.
    """
    kernels = []
    for plane in profile.planes:
        if cpu:
            if plane.name != "/host:CPU":
                continue
            # (XLA:CPU's executor events enclose the thunks they run; nested whiles also count
            # their bodies twice: CPU totals are a smoke test, not a measurement)
            lines = [line for line in plane.lines if line.name.startswith("tf_XLA")]
        else:
            if not plane.name.startswith("/device:GPU"):
                continue
            lines = [line for line in plane.lines if line.name.startswith("Stream")]
        for line in lines:
            for event in line.events:
                if event.name.startswith("ThunkExecutor"):
                    continue
                kernels.append((event.name, _stat(event, "hlo_op") or "", event.duration_ns))
    return kernels


def summarise(kernels: Iterable[Tuple[str, str, float]], names: Dict[str, str], steps: int) -> Dict[str, object]:
    """Per-scope and per-kernel totals (milliseconds per train_step)."""
    kernels = list(kernels)
    by_scope = collections.defaultdict(lambda: [0.0, 0])
    by_kernel = collections.defaultdict(lambda: [0.0, 0, ""])
    for name, hlo_op, duration in kernels:
        op_name = names.get(hlo_op, names.get(name, ""))
        scope = scope_of(op_name)
        by_scope[scope][0] += duration / 1e6 / steps
        by_scope[scope][1] += 1
        key = hlo_op or name
        by_kernel[key][0] += duration / 1e6 / steps
        by_kernel[key][1] += 1
        by_kernel[key][2] = op_name
    busy = sum(v[0] for v in by_scope.values())
    top = sorted(by_kernel.items(), key=lambda kv: -kv[1][0])[:25]
    return dict(
        kernels_per_step=len(kernels) / steps,
        kernel_ms_per_step=busy,
        by_scope={
            k: dict(ms=v[0], launches=v[1] / steps) for k, v in sorted(by_scope.items(), key=lambda kv: -kv[1][0])
        },
        top_kernels=[dict(kernel=k, ms=v[0], launches=v[1] / steps, op_name=v[2]) for k, v in top],
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-envs", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=2, help="traced train_steps")
    parser.add_argument(
        "--override", action="append", default=[], help="config field=value on top of the bench's settings (JSON value)"
    )
    parser.add_argument("--cpu-test", action="store_true")
    args = parser.parse_args(argv)
    if args.cpu_test:
        os.environ["JAX_PLATFORMS"] = "cpu"
    import jax
    from jax.profiler import ProfileData

    from .harness import strip_weak
    from .throughput import rcpo_trainer

    overrides = {}
    for item in args.override:
        field, _, value = item.partition("=")
        overrides[field] = json.loads(value)
    if args.cpu_test:
        overrides.update(batch_size=8, num_minibatches=2, lambda_lr=1e-4)
        args.num_envs = min(args.num_envs, 16)
    cfg, trainer, _, _ = rcpo_trainer(args.num_envs, overrides)
    step = jax.jit(trainer.train_step, donate_argnums=(0,))
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    state = jax.tree.map(lambda x: jax.device_put(x.copy()), strip_weak(state))
    # The traced calls run this executable, so the profile's hlo_op names are its instructions.
    compiled = step.lower(state).compile()
    names = op_names(compiled.as_text())
    step = compiled
    for _ in range(2):  # warm-up
        state, metrics = step(state)
        jax.block_until_ready(state)
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        state, metrics = step(state)
        jax.block_until_ready(state)
        walls.append(time.perf_counter() - t0)
    trace_dir = tempfile.mkdtemp(prefix="profile_step_")
    with jax.profiler.trace(trace_dir):
        for _ in range(args.steps):
            state, metrics = step(state)
            jax.block_until_ready(state)
    path = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True))[-1]
    profile = ProfileData.from_file(path)
    kernels = device_kernels(profile, args.cpu_test)
    if not kernels:
        print("no device kernels found in the trace; planes and lines seen:")
        for plane in profile.planes:
            print(" ", plane.name, [line.name for line in plane.lines][:8])
        return 1
    summary = summarise(kernels, names, args.steps)
    summary.update(
        device=str(jax.devices()[0].device_kind),
        num_envs=args.num_envs,
        overrides=overrides,
        env_steps_per_step=cfg.env_steps_per_iteration,
        traced_steps=args.steps,
        wall_ms_per_step_untraced_median=1e3 * statistics.median(walls),
        hlo_instructions_with_op_name=len(names),
    )
    wall = summary["wall_ms_per_step_untraced_median"]
    print(
        f"{summary['device']}: {args.num_envs} envs, {summary['env_steps_per_step']:,} env steps "
        f"per train_step, wall {wall:.1f} ms (untraced median of 3), kernels "
        f"{summary['kernel_ms_per_step']:.1f} ms busy in {summary['kernels_per_step']:,.0f} launches "
        f"per step; idle between kernels ~{wall - summary['kernel_ms_per_step']:.1f} ms"
    )
    print(f"{'scope':24s} {'ms/step':>9s} {'launches':>9s}")
    for scope, row in summary["by_scope"].items():
        print(f"{scope:24s} {row['ms']:9.2f} {row['launches']:9.0f}")
    print("costliest kernels (ms/step, launches/step, op_name):")
    for row in summary["top_kernels"]:
        print(f"  {row['ms']:8.2f} {row['launches']:7.0f}  {row['kernel'][:40]:40s} {row['op_name'][-90:]}")
    out = os.environ.get("OUT") or os.path.join("runs", "profile")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "profile_step.json"), "w") as f:
        json.dump(summary, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
