"""Metric sinks and progress display, hooks of ``runner.run_training``: ``Progress`` (a tqdm bar
with ETA on a terminal, plain lines with ETA otherwise: CI, nohup, a redirected stdout),
``CsvLogger`` (``metrics.csv``) and ``JsonlLogger`` (``metrics.jsonl``), one row per RCPO
iteration, and ``TensorBoardLogger`` (tensorboardX event files under ``tensorboard/``). Only the
rows of evaluated iterations hold the ``eval/`` values. ``rcpo_jax.host.results`` reads these
files back; ``runner.default_hooks`` is the set the CLI installs.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import sys
import time
from types import MappingProxyType
from typing import Any, Callable, Dict, List, Mapping, Optional, TextIO, Tuple

import jax
import numpy as np
from tqdm.auto import tqdm

from rcpo_jax.core.lagrange import describe_reach
from rcpo_jax.core.guard import ENV_NONFINITE_METRICS, GUARDED_NAMES
from rcpo_jax.host.cpu import trainer_deadlock_warning
from rcpo_jax.core.train import PER_CONSTRAINT_METRICS
from rcpo_jax.host.evals import (
    EVAL_J_C,
    EVAL_LENGTH,
    EVAL_PREFIX,
    EVAL_RETURN,
    constraint_values,
    eval_metric_names,
    is_evaluated,
)
from rcpo_jax.host.hooks import Hook, Row, RunContext
from rcpo_jax.host.results import ordered_columns
from rcpo_jax.host.sweep import alpha_text

PROGRESS_MODES = ("auto", "bar", "lines", "none")


_GROUPED = {
    "rcpo": "episode_reward constraint_estimate cost_limit constraint_violation lagrange_multiplier "
    "episodes_completed episode_cost step_reward step_cost".split(),
    "lr": "lambda_lr actor_lr critic_lr".split(),
    "loss": "entropy approx_kl clip_fraction actor_loss critic_loss".split(),
    "health": ["actor_param_norm", "update_ok", *ENV_NONFINITE_METRICS, *GUARDED_NAMES],
    "time": "wall_time steps_this_run env_steps_per_second".split(),
}
TAG_GROUPS: Mapping[str, str] = MappingProxyType({name: g for g, names in _GROUPED.items() for name in names})
"""TensorBoard (and tracker) tag group of each metric; anything unlisted goes to ``other/``."""
NOT_SCALARS = ("env_steps", "iteration")  # the x axis (global step) and its integer twin


# ----------------------------------------------------------------------------- formatting
def format_value(value: Optional[float]) -> str:
    """``8.4g`` of a metric, ``n/a`` for ``None`` (non-finite or not yet available)."""
    return "     n/a" if value is None else f"{value:8.4g}"


def format_duration(seconds: Optional[float]) -> str:
    """``seconds`` as ``H:MM:SS`` (``?`` when unknown)."""
    if seconds is None or not math.isfinite(seconds):
        return "?"
    seconds = int(round(max(seconds, 0.0)))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def run_header(ctx: RunContext, start_iteration: int) -> str:
    """The line printed before compiling: env, sizes, alpha and the constraint, devices."""
    cfg = ctx.cfg
    resumed = f", resuming at iteration {start_iteration}" if start_iteration else ""
    mesh = getattr(ctx.trainer, "mesh", None)
    if mesh is None:
        devices = f"devices={jax.devices()}"
    else:
        processes = jax.process_count()
        devices = (
            f"data-parallel on {mesh.size} {mesh.devices.flat[0].platform} devices"
            f"{f' of {processes} processes' if processes > 1 else ''} "
            f"({cfg.num_envs // mesh.size} envs each)"
        )
    # Said up front: a budget whose lambda cannot reach the penalty a task needs cannot end
    # feasible (the commonest surprise with the three-timescale ordering).
    reach = (
        f"{describe_reach(cfg.multiplier_rule, cfg.num_iterations)} in this run"
        if cfg.learn_lambda
        else f"lambda fixed at {cfg.lambda_init:g}"
    )
    warning = trainer_deadlock_warning(ctx.trainer)
    return (
        f"RCPO on {cfg.env}/{cfg.cost}: {cfg.num_iterations} iterations x "
        f"{cfg.env_steps_per_iteration} env steps, {cfg.num_envs} envs, "
        f"alpha={alpha_text(cfg.resolved_cost_limit, label=True)} ({cfg.resolved_constraint}), "
        f"{reach}, "
        f"{devices}{resumed}; compiling ..."
    ) + (f"\n{warning}" if warning else "")


def run_status(ctx: RunContext, row: Row) -> str:
    """One run's status: env steps, env steps/s, the latest evaluation's return, J_C vs alpha and
    episode length once there is one, the training episodes' reward and J_C estimate, lambda."""
    rate = row["steps_this_run"] / max(ctx.train_seconds, 1e-9)
    head = f"steps {int(row['env_steps']):>10d} | {rate:9.0f} steps/s | "
    if ctx.cfg.num_constraints > 1:
        return head + _constraints_status(ctx, row)
    alpha = f"(alpha {row['cost_limit']:g})"
    train = f"train reward {format_value(row['episode_reward'])} | train J_C {format_value(row['constraint_estimate'])}"
    if is_evaluated(row):
        shown = (
            f"eval return {format_value(row[EVAL_RETURN])} | eval J_C {format_value(row[EVAL_J_C])} {alpha} | "
            f"eval length {format_value(row[EVAL_LENGTH])} | {train}"
        )
    else:
        shown = f"{train} {alpha}"
    return f"{head}{shown} | lambda {format_value(row['lagrange_multiplier'])}"


def _constraints_status(ctx: RunContext, row: Row) -> str:
    """``run_status`` after its counters for a run of K > 1 costs: each constraint's J_C (eval's
    once evaluated, else the training estimate) against its alpha, feasible or not, its lambda."""
    costs, evaluated = ctx.cfg.costs, is_evaluated(row)
    j_c = constraint_values(row, EVAL_J_C if evaluated else "constraint_estimate", costs)
    parts = []
    for cost, value, alpha, lam in zip(
        costs, j_c, constraint_values(row, "cost_limit", costs), constraint_values(row, "lagrange_multiplier", costs)
    ):
        verdict = "" if value is None or alpha is None else (" ok" if value <= alpha else " OVER")
        parts.append(f"{cost}: J_C {format_value(value)} / {alpha:g}{verdict}, lambda {format_value(lam)}")
    shown = f"eval return {format_value(row[EVAL_RETURN])}" if evaluated else "train"
    return f"{shown} | train reward {format_value(row['episode_reward'])} | " + " | ".join(parts)


def resolve_progress_mode(mode: str, stream: Optional[TextIO] = None) -> str:
    """``auto`` -> ``bar`` when ``stream`` (default stdout) is a terminal, ``lines`` otherwise;
    other modes pass through. Raises ValueError naming the allowed modes."""
    if mode not in PROGRESS_MODES:
        raise ValueError(f"progress: must be one of {PROGRESS_MODES}, got {mode!r}")
    if mode == "auto":
        isatty = getattr(sys.stdout if stream is None else stream, "isatty", None)
        return "bar" if isatty and isatty() else "lines"
    return mode


# ----------------------------------------------------------------------------- progress
class Progress(Hook):
    """Training progress with an ETA that excludes compilation, on ``stream`` (default stdout,
    so the bar and the run's prints interleave): ``mode`` ``"bar"`` (tqdm), ``"lines"`` (one
    plain line per chunk, for logs) or ``"auto"`` (bar on a terminal, else lines); ``status(ctx,
    last_row)`` the text after the counter, ``header(ctx, start_iteration)`` printed on start."""

    def __init__(
        self,
        mode: str = "auto",
        stream: Optional[TextIO] = None,
        status: Callable[[RunContext, Row], str] = run_status,
        header: Callable[[RunContext, int], str] = run_header,
    ):
        self.stream, self.mode = stream, resolve_progress_mode(mode, stream)
        if self.mode == "none":
            raise ValueError("progress: use make_progress('none') for no progress display")
        self.status, self.header = status, header
        self.bar, self.start_iteration, self.total = None, 0, 0
        self.latest_eval: Row = {}

    def _out(self) -> TextIO:
        return sys.stdout if self.stream is None else self.stream

    def on_start(self, ctx, state):
        # A sweep's state has one iteration count per member, all equal.
        self.start_iteration = int(np.max(jax.device_get(state.iteration)))
        self.total = ctx.cfg.num_iterations
        self.latest_eval = {}
        print(self.header(ctx, self.start_iteration), file=self._out(), flush=True)
        if self.mode == "bar":
            # A pseudo-terminal may report a 0 x 0 size (``script``, ``docker -t``): tqdm would
            # then draw nothing, so give it a fixed size instead of following the terminal.
            size = shutil.get_terminal_size(fallback=(0, 0))
            sized = size.columns > 0 and size.lines > 0
            # smoothing=0: the rate is the run's average, right for a steady jitted loop.
            self.bar = tqdm(
                total=self.total,
                initial=self.start_iteration,
                unit="it",
                desc="RCPO",
                file=self._out(),
                dynamic_ncols=sized,
                ncols=None if sized else 160,
                nrows=None if sized else 24,
                smoothing=0.0,
                mininterval=0.0,
            )

    def on_chunk(self, ctx, state, rows):
        for row in rows:
            if any(name.startswith(EVAL_PREFIX) for name in row):
                self.latest_eval = {name: value for name, value in row.items() if name.startswith(EVAL_PREFIX)}
        last = {**rows[-1], **self.latest_eval}  # the latest evaluation stays shown until the next
        done = int(last["iteration"])
        if self.bar is not None:
            if self.bar.n == self.start_iteration:
                # Time the bar from the end of compilation, so the ETA leaves the compile out.
                self.bar.start_t = time.time() - ctx.elapsed_seconds
            self.bar.set_postfix_str(self.status(ctx, last), refresh=False)
            self.bar.update(done - self.bar.n)
            return
        done_now = done - self.start_iteration
        left = self.total - done
        eta = ctx.elapsed_seconds / done_now * left if done_now > 0 else None
        print(
            f"[{done:>{len(str(self.total))}d}/{self.total} {100.0 * done / self.total:5.1f}%] "
            f"{self.status(ctx, last)} | elapsed {format_duration(ctx.elapsed_seconds)} "
            f"ETA {format_duration(eta)}",
            file=self._out(),
            flush=True,
        )

    def on_end(self, ctx, state, summary):
        bar, self.bar = self.bar, None
        if bar is not None:
            bar.close()

    def on_failure(self, ctx, error):
        self.on_end(ctx, None, {})


def make_progress(mode: str = "auto", stream: Optional[TextIO] = None, **kwargs) -> List[Hook]:
    """``[Progress(mode)]``, or ``[]`` for ``mode="none"`` (quiet)."""
    resolve_progress_mode(mode, stream)  # validates
    return [] if mode == "none" else [Progress(mode, stream, **kwargs)]


# ----------------------------------------------------------------------------- JSON lines, CSV
class JsonlLogger(Hook):
    """Appends every iteration's metrics to ``run_dir/metrics.jsonl``."""

    def __init__(self, filename: str = "metrics.jsonl"):
        self.filename = filename

    def on_chunk(self, ctx, state, rows):
        with open(ctx.run_dir / self.filename, "a") as log:
            for row in rows:
                log.write(json.dumps(row) + "\n")


class CsvLogger(Hook):
    """Writes every iteration's metrics to ``run_dir/filename`` (header from the first row, with
    the ``eval/`` columns when the run evaluates; empty cells: ``None`` values, and the ``eval/``
    cells of iterations not evaluated). A fresh run (state at iteration 0) starts the file anew;
    a resumed one appends under the existing header, so a run folder keeps one table."""

    def __init__(self, filename: str = "metrics.csv"):
        self.filename = filename
        self.columns: Optional[List[str]] = None

    def on_start(self, ctx, state):
        path = ctx.run_dir / self.filename
        fresh = int(np.max(jax.device_get(state.iteration))) == 0
        self.columns = None
        if fresh and path.exists():
            path.unlink()
        elif path.exists() and path.stat().st_size > 0:
            with open(path, newline="") as f:
                self.columns = next(csv.reader(f), None)

    def on_chunk(self, ctx, state, rows):
        path = ctx.run_dir / self.filename
        new_file = self.columns is None
        if new_file:
            # Evaluated rows carry more columns than the others: the header has them from the start.
            evals = eval_metric_names(ctx.cfg.costs) if ctx.cfg.eval_iterations else ()
            self.columns = ordered_columns([*rows[0], *evals])
        with open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore", restval="")
            if new_file:
                writer.writeheader()
            writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in rows)


# ----------------------------------------------------------------------------- TensorBoard
def tensorboard_tag(name: str) -> str:
    """``group/name`` TensorBoard tag of metric ``name`` (see ``TAG_GROUPS``); a name with its
    group already (``eval/episode_reward``, Brax's tag) is its own tag."""
    if "/" in name:
        return name
    # a constraint's column of a run of K costs (constraint_estimate_torque): its metric's group
    base = next((m for m in PER_CONSTRAINT_METRICS if name.startswith(m + "_")), name)
    return f"{TAG_GROUPS.get(name, TAG_GROUPS.get(base, 'other'))}/{name}"


def tracked_config(cfg, alpha: str = "resolved_cost_limit") -> Dict[str, Any]:
    """The config as TensorBoard and the trackers record it: every field (JSON values) plus
    alpha (under the name ``alpha``), the constraint and the derived sizes the run used."""
    values = cfg.to_dict()
    values[alpha] = cfg.resolved_cost_limit
    for name in ("resolved_constraint", "num_iterations", "env_steps_per_iteration", "sgd_updates_per_iteration"):
        values[name] = getattr(cfg, name)
    return values


class ScalarHook(Hook):
    """What TensorBoard and the trackers log: each row's ``{tag: value}`` at its env step and,
    after them, the chunk's own env steps/s (compile excluded: ``train_seconds`` starts after it)."""

    _last: Tuple[float, float] = (0.0, 0.0)  # train seconds, steps_this_run at the last chunk's end

    def scalars(self, ctx: RunContext, rows: List[Row]) -> List[Tuple[Dict[str, float], int]]:
        def tagged(row: Row) -> Dict[str, float]:
            return {tensorboard_tag(k): v for k, v in row.items() if v is not None and k not in NOT_SCALARS}

        out = [(tagged(row), int(row["env_steps"])) for row in rows]
        last, (wall, steps) = rows[-1], self._last
        if ctx.train_seconds > wall:
            rate = (last["steps_this_run"] - steps) / (ctx.train_seconds - wall)
            out.append(({tensorboard_tag("env_steps_per_second"): rate}, int(last["env_steps"])))
        self._last = (ctx.train_seconds, last["steps_this_run"])
        return out


class EventWriter:
    """A TensorBoard event file in ``logdir``, written in the calling thread: a failed write
    (a full disk, a file-size limit) raises there and stops the run. tensorboardX's
    ``SummaryWriter`` writes from a thread of its own, which dies on such an error and leaves
    the next ``add_scalar`` blocked for ever on its full queue."""

    def __init__(self, logdir):
        from tensorboardX.event_file_writer import EventsWriter  # optional dependency: tensorboardX
        from tensorboardX.record_writer import directory_check

        directory_check(str(logdir))
        self._events = EventsWriter(os.path.join(str(logdir), "events"))
        self.flush, self.close = self._events.flush, self._events.close

    def _write(self, summary, step: int) -> None:
        from tensorboardX.proto import event_pb2

        self._events.write_event(event_pb2.Event(summary=summary, wall_time=time.time(), step=int(step)))

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        from tensorboardX.summary import scalar

        self._write(scalar(tag, value), step)

    def add_text(self, tag: str, text: str, step: int) -> None:
        from tensorboardX.summary import text as text_summary

        self._write(text_summary(tag, text), step)


class TensorBoardLogger(ScalarHook):
    """TensorBoard event files in ``run_dir/tensorboard``: every metric of every iteration
    against env steps (``TAG_GROUPS``), env steps/s per chunk, the config (text ``config``, and
    ``config.json`` beside) and the summary. View with ``tensorboard --logdir RUN_DIR`` (or a
    sweep's ``RUN_DIR/members``)."""

    def __init__(self, subdir: str = "tensorboard"):
        self.subdir, self.writer = subdir, None

    def on_start(self, ctx, state):
        self.writer, self._last = EventWriter(ctx.run_dir / self.subdir), (0.0, 0.0)
        table = [
            f"| {k} | `{json.dumps(v)}` |" for k, v in tracked_config(ctx.cfg, "resolved_cost_limit (alpha)").items()
        ]
        self.writer.add_text("config", "\n".join(["| field | value |", "|---|---|", *table]), 0)
        config_path = ctx.run_dir / "config.json"
        if not config_path.exists():
            config_path.write_text(ctx.cfg.to_json() + "\n")

    def on_chunk(self, ctx, state, rows):
        for values, step in self.scalars(ctx, rows):
            for tag, value in values.items():
                self.writer.add_scalar(tag, value, step)
        self.writer.flush()

    def on_end(self, ctx, state, summary):
        text = "```\n" + json.dumps(summary, indent=2) + "\n```"
        self.writer.add_text("summary", text, int(summary.get("final", {}).get("env_steps") or 0))
        self.on_failure(ctx, None)

    def on_failure(self, ctx, error):
        writer, self.writer = self.writer, None
        if writer is not None and error is not None and not isinstance(error, OSError):  # a failed write fails again
            writer.add_text("failure", f"{type(error).__name__}: {error}", 0)
        if writer is not None:
            writer.close()
