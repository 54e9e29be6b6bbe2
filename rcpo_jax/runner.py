"""The host loop behind the CLI: runs the jitted ``train_step`` in chunks and hands each chunk's
metrics to hooks (the JSON-lines log here; progress, CSV/TensorBoard, plots and checkpoints in
their own modules)."""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import jax
import numpy as np

from rcpo_jax import parallel
from rcpo_jax.config import RCPOConfig
from rcpo_jax.train import GUARDED_NAMES, Trainer, make_trainer

Row = Dict[str, Any]


class NonFiniteError(RuntimeError):
    """Training produced a non-finite value in a guarded part of an update (a loss, parameters,
    an optimizer state, lambda, the normaliser, ...: ``train.GUARDED_NAMES``); the message
    names which."""


@dataclasses.dataclass
class RunContext:
    """What hooks see: the config, the run folder, the trainer and timing so far."""

    cfg: RCPOConfig
    run_dir: pathlib.Path
    trainer: Trainer
    compile_seconds: float = 0.0
    train_seconds: float = 0.0


class Hook:
    """Base class of run hooks; every method is optional.

    In a multi-process run only process 0 calls a hook (so logs and files are written once),
    unless its ``all_processes`` is true (checkpoints: every process saves its own shards).
    """

    all_processes = False

    def on_start(self, ctx: RunContext, state) -> None:
        pass

    def on_chunk(self, ctx: RunContext, state, rows: List[Row]) -> None:
        pass

    def on_end(self, ctx: RunContext, state, summary: Dict[str, Any]) -> None:
        pass

    def on_failure(self, ctx: RunContext, error: Exception) -> None:
        pass


class JsonlLogger(Hook):
    """Appends every iteration's metrics to ``run_dir/metrics.jsonl``."""

    def __init__(self, filename: str = "metrics.jsonl"):
        self.filename = filename

    def on_chunk(self, ctx, state, rows):
        with open(ctx.run_dir / self.filename, "a") as log:
            for row in rows:
                log.write(json.dumps(row) + "\n")


def _to_python(value) -> Any:
    value = float(value)
    return value if math.isfinite(value) else None


def chunk_length(num_iterations: int, log_every: int) -> int:
    """Largest divisor of ``num_iterations`` not above ``log_every``: each jitted call runs this
    many iterations, so one compiled program covers the run and the host syncs only per chunk."""
    log_every = max(1, min(log_every, num_iterations))
    return max(d for d in range(1, log_every + 1) if num_iterations % d == 0)


def rows_of_chunk(metrics: Dict[str, np.ndarray], cfg: RCPOConfig, first_iteration: int,
                  wall_time: float) -> List[Row]:
    """One row per iteration from a chunk's ``{name: [chunk]}`` metrics: Python floats (``None``
    for non-finite) plus ``iteration`` (1-based), ``steps_this_run`` and ``wall_time``."""
    chunk = next(iter(metrics.values())).shape[0]
    rows = []
    for i in range(chunk):
        row = {k: _to_python(np.asarray(v)[i]) for k, v in metrics.items()}
        row["iteration"] = int(row["env_steps"]) // cfg.env_steps_per_iteration
        row["steps_this_run"] = row["env_steps"] - first_iteration * cfg.env_steps_per_iteration
        row["wall_time"] = wall_time
        rows.append(row)
    return rows


def first_nonfinite(rows: Sequence[Row]) -> Optional[Tuple[List[str], Row]]:
    """``(names, row)`` of the first row whose non-finite flags fired (names without the
    ``nonfinite_`` prefix), or ``None`` if every update was finite."""
    for row in rows:
        bad = [name[len("nonfinite_"):] for name in GUARDED_NAMES if row.get(name)]
        if bad:
            return bad, row
    return None


def _check_finite(rows: List[Row]) -> None:
    found = first_nonfinite(rows)
    if found:
        bad, row = found
        raise NonFiniteError(
            f"non-finite {', '.join(bad)} at update {int(row['iteration'])} "
            f"(env step {int(row['env_steps'])}); training stopped, the state and checkpoints "
            "of the last good update are kept")


def compile_chunk(train_step, state, chunk: int, trainer: Optional[Trainer] = None) -> Tuple[Any, float]:
    """Compiles ``chunk`` iterations of ``train_step`` as one ``lax.scan``, with ``state``'s
    buffers donated; returns ``(compiled, compile seconds)``.

    For a data-parallel ``trainer`` the state keeps its placement from chunk to chunk (env
    state sharded, the rest replicated) and the metrics come back replicated.
    """

    def train_chunk(s):
        return jax.lax.scan(lambda c, _: train_step(c), s, None, length=chunk)

    start = time.perf_counter()
    if trainer is not None and trainer.mesh is not None:
        jitted = jax.jit(train_chunk, donate_argnums=0, in_shardings=(trainer.state_sharding,),
                         out_shardings=(trainer.state_sharding, parallel.replicated(trainer.mesh)))
    else:
        jitted = jax.jit(train_chunk, donate_argnums=0)
    compiled = jitted.lower(state).compile()
    return compiled, time.perf_counter() - start


def with_resolved_devices(cfg: RCPOConfig) -> RCPOConfig:
    """``cfg`` with ``num_devices = 0`` (all devices) replaced by the count it means here, so
    the saved config and checkpoints record the layout the run used."""
    if cfg.num_devices == 0:
        return cfg.replace(num_devices=parallel.resolve_num_devices(0))
    return cfg


def _hooks_here(hooks: Sequence[Hook]) -> List[Hook]:
    """The hooks this process runs: all on process 0, the ``all_processes`` ones elsewhere."""
    main = parallel.is_main_process()
    return [hook for hook in hooks if main or getattr(hook, "all_processes", False)]


def run_training(
    cfg: RCPOConfig,
    run_dir: pathlib.Path,
    hooks: Sequence[Hook] = (),
    log_every: int = 10,
    state=None,
    env=None,
) -> Dict[str, Any]:
    """Trains ``cfg`` from ``state`` (default: a fresh ``init(PRNGKey(cfg.seed))``) to the end of
    the run, calling ``hooks`` after each chunk of iterations. ``env``: the unbatched env, if
    built already (default: built from ``cfg``, see ``train.make_trainer``).

    With ``cfg.num_devices != 1`` it trains data-parallel (docs/multidevice.md); in a
    multi-process run every process calls this, and only process 0 runs the hooks that are not
    ``all_processes`` and writes ``summary.json``.

    Returns:
      The summary dict (final metrics, compile and training seconds, env steps/s).

    Raises:
      NonFiniteError if an update went non-finite (hooks' ``on_failure`` ran first).
    """
    cfg = with_resolved_devices(cfg)
    main = parallel.is_main_process()
    hooks = _hooks_here(hooks)
    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
    trainer = make_trainer(cfg, env)
    ctx = RunContext(cfg, run_dir, trainer)
    start = time.perf_counter()
    if state is None:
        init = trainer.init if trainer.mesh is not None else jax.jit(trainer.init)  # placed already
        state = init(jax.random.PRNGKey(cfg.seed))
    first_iteration = int(parallel.host_value(state.iteration))
    remaining = cfg.num_iterations - first_iteration
    # A resumed run keeps the uninterrupted run's chunk when it fits (checkpoints fall on its
    # boundaries), so it replays the same compiled program: bit-identity cannot hinge on how
    # XLA treats scans of different lengths (docs/checkpoints.md).
    chunk = chunk_length(cfg.num_iterations, log_every)
    if remaining % chunk:
        chunk = chunk_length(max(remaining, 1), log_every)

    for hook in hooks:
        hook.on_start(ctx, state)
    compiled, ctx.compile_seconds = compile_chunk(trainer.train_step, state, chunk, trainer)
    timed_start = time.perf_counter()
    last: Row = {}
    try:
        for _ in range(remaining // chunk):
            state, metrics = compiled(state)
            metrics = jax.tree.map(parallel.host_value, metrics)
            ctx.train_seconds = time.perf_counter() - timed_start
            rows = rows_of_chunk(metrics, cfg, first_iteration, ctx.train_seconds)
            _check_finite(rows)
            last = rows[-1]
            for hook in hooks:
                hook.on_chunk(ctx, state, rows)
    except Exception as error:
        for hook in hooks:
            hook.on_failure(ctx, error)
        raise
    summary = {
        "final": last,
        "compile_seconds": ctx.compile_seconds,
        "train_seconds": ctx.train_seconds,
        "total_seconds": time.perf_counter() - start,
        "env_steps_per_second": last.get("steps_this_run", 0) / max(ctx.train_seconds, 1e-9),
        "feasible": last.get("episode_cost") is not None and last["episode_cost"] <= last["cost_limit"],
    }
    if main:
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    for hook in hooks:
        hook.on_end(ctx, state, summary)
    return summary
