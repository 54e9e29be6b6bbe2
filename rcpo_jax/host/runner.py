"""The host loop: runs the jitted ``train_step`` in chunks and hands each chunk's metrics to
hooks (``rcpo_jax.host.hooks``): one run, or a sweep of runs vmapped over a ``[members]`` axis.
After each iteration of ``cfg.eval_iterations``, where a chunk ends (``chunk_plan``), the state's
policy is evaluated on fresh episodes (``evals``) and the figures join that row.

``run_training`` is the one loop; ``run_sweep`` builds a sweep's vmapped state and its fan-out
hook (``sweep.SweepLogs``) and runs it through ``run_training``; ``default_hooks`` is the set of
results hooks the CLI installs beside the JSON-lines log.

Failure policy (one run and sweep alike): a member whose update goes non-finite keeps its last
good state (``train_step`` holds it) and is recorded in ``RunContext.failures``; the run stops
with ``NonFiniteError`` (hooks' ``on_failure`` first) once every member has failed, before the
hooks see that chunk. A single run is one member, so it stops at its first non-finite update.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, TextIO, Tuple

import jax
import numpy as np

from rcpo_jax.core import parallel
from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.guard import GUARDED_NAMES, NONFINITE_PREFIX, env_nonfinite_failure
from rcpo_jax.core.train import Trainer
from rcpo_jax.envs.resolve import make_trainer  # the config's env built by name where none is given
from rcpo_jax.host import sweep
from rcpo_jax.host.checkpoints import (
    CheckpointError,
    CheckpointHook,
    checkpoint_dir,
    iteration_of,
    read_meta,
    save_member_checkpoints,
)
from rcpo_jax.host.evals import (
    StateEvaluator,
    constraint_values,
    final_eval,
    make_state_evaluator,
    policy_name,
    row_values,
)
from rcpo_jax.host.hooks import Hook, NonFiniteError, Row, RunContext, RunInterrupted, stop_requested
from rcpo_jax.host.logs import CsvLogger, JsonlLogger, TensorBoardLogger, make_progress
from rcpo_jax.host.plots import PlotOnEnd, plot_sweep
from rcpo_jax.host.sweep import SweepResult, SweepSpec


def chunk_length(num_iterations: int, log_every: int) -> int:
    """Largest divisor of ``num_iterations`` not above ``log_every``: each jitted call runs this
    many iterations, so one compiled program covers the run and the host syncs only per chunk."""
    log_every = max(1, min(log_every, num_iterations))
    return max(d for d in range(1, log_every + 1) if num_iterations % d == 0)


def _plan_from(first: int, num_iterations: int, log_every: int, stops: Sequence[int]) -> Tuple[int, ...]:
    remaining = num_iterations - first
    ends = sorted({s for s in stops if first < s < num_iterations} | {num_iterations})
    if len(ends) == 1:  # nothing to stop at: one program, as ever
        chunk = chunk_length(remaining, log_every)
        return (chunk,) * (remaining // chunk)
    lengths = [int(length) for length in np.diff([first, *ends])]
    common = chunk_length(math.gcd(*lengths), log_every)
    # Each stretch cut into as many near-equal chunks as the longest needs: evenly spaced stops
    # give chunks of two lengths at most.
    parts, split = -(-max(lengths) // max(1, log_every)), []
    for length in lengths:
        count = min(parts, length)
        size, longer = divmod(length, count)
        split += [size + 1] * longer + [size] * (count - longer)
    # One program (one compile) unless its chunks are under half the split's average length.
    return (common,) * (remaining // common) if remaining // common <= 2 * len(split) else tuple(split)


def chunk_plan(num_iterations: int, log_every: int, stops: Sequence[int] = (), start: int = 0) -> Tuple[int, ...]:
    """The lengths of the jitted chunks that run iterations ``start + 1`` to ``num_iterations``:
    none longer than ``log_every``, and each of ``stops`` (the evaluated iterations) the end of
    one, since an evaluation reads the state between chunks.

    Without stops, ``chunk_length``'s one chunk. With them, one length common to every stretch
    between stops unless that makes the chunks much shorter, else each stretch split evenly (two
    lengths, two compiled programs, for evenly spaced stops). A resumed run (``start``)
    continues the uninterrupted run's plan when ``start`` ends one of its chunks (checkpoints
    are saved at chunk ends), so it replays the same compiled programs (docs/runs.md).
    """
    full = _plan_from(0, num_iterations, log_every, stops)
    ends = [int(end) for end in np.cumsum(full)]
    if start == 0:
        return full
    if start in ends:
        return full[ends.index(start) + 1 :]
    return _plan_from(start, num_iterations, log_every, stops)


def compile_chunk(train_step, state, chunk: int, trainer: Optional[Trainer] = None) -> Tuple[Any, float]:
    """Compiles ``chunk`` iterations of ``train_step`` as one ``lax.scan``, with ``state``'s
    buffers donated; returns ``(compiled, compile seconds)``. For a data-parallel ``trainer``
    the state keeps its placement from chunk to chunk and the metrics come back replicated."""

    def train_chunk(s):
        return jax.lax.scan(lambda c, _: train_step(c), s, None, length=chunk)

    start = time.perf_counter()
    placed = {}
    if trainer is not None and trainer.mesh is not None:
        placed = dict(
            in_shardings=(trainer.state_sharding,),
            out_shardings=(trainer.state_sharding, parallel.replicated(trainer.mesh)),
        )
    compiled = jax.jit(train_chunk, donate_argnums=0, **placed).lower(state).compile()
    return compiled, time.perf_counter() - start


def with_resolved_devices(cfg: RCPOConfig) -> RCPOConfig:
    """``cfg`` with ``num_devices = 0`` (all devices) replaced by the count it means here, so
    the saved config and checkpoints record the layout the run used."""
    return cfg.replace(num_devices=parallel.resolve_num_devices(0)) if cfg.num_devices == 0 else cfg


def _rows(metrics: Dict[str, np.ndarray], cfg: RCPOConfig, first_iteration: int, wall_time: float) -> List[Row]:
    """One row per iteration of ``{name: [chunk]}`` metrics: Python floats (``None`` for
    non-finite) plus ``iteration`` (1-based), ``steps_this_run`` and ``wall_time``."""
    rows = []
    for i in range(next(iter(metrics.values())).shape[0]):
        # K costs: a [K] metric is K columns, one per constraint
        row = row_values({k: np.asarray(v)[i] for k, v in metrics.items()}, cfg.costs)
        row["iteration"] = int(row["env_steps"]) // cfg.env_steps_per_iteration
        row["steps_this_run"] = row["env_steps"] - first_iteration * cfg.env_steps_per_iteration
        row["wall_time"] = wall_time
        rows.append(row)
    return rows


def _first_failure(rows: Sequence[Row], cfg: Optional[RCPOConfig]) -> Optional[Tuple[str, Row]]:
    """``(what failed, row)`` of the first row whose guard flags fired or (with ``cfg``) whose
    env went non-finite too often (``guard.env_nonfinite_failure``)."""
    for row in rows:
        bad = [name[len(NONFINITE_PREFIX) :] for name in GUARDED_NAMES if row.get(name)]
        if bad:
            return f"non-finite {', '.join(bad)} at update {int(row['iteration'])}", row
        reason = cfg and env_nonfinite_failure(row, cfg.env, cfg.env_steps_per_iteration, cfg.max_nonfinite_resets)
        if reason:
            return reason, row
    return None


def record_failures(
    member_rows: Sequence[Sequence[Row]],
    failures: List[Optional[str]],
    members: Optional[Sequence[str]] = None,
    cfg: Optional[RCPOConfig] = None,
) -> None:
    """Records each member's first failing update (with ``cfg`` the env's non-finite rewards and
    costs count too) in ``failures`` (``None`` while it trains on).

    Raises:
      NonFiniteError once every member has failed (naming the update, and a sweep's members).
    """
    first = None
    for index, rows in enumerate(member_rows):
        found = _first_failure(rows, cfg)
        if found and failures[index] is None:
            failures[index] = found[0]
            first = first or found
    if first is None or not all(failures):
        return
    reason, row = first
    where = "" if members is None else f" (every member has failed: {', '.join(members)})"
    raise NonFiniteError(
        f"{reason} (env step {int(row['env_steps'])}){where}; training stopped, the state and checkpoints "
        "of the last good update are kept"
    )


def _summary(
    cfg: RCPOConfig,
    ctx: RunContext,
    last_rows: Sequence[Row],
    tail: "TailCosts",
    total_seconds: float,
    members: Optional[Sequence[str]],
    last_evals: Sequence[Optional[Row]] = (),
    num_eval_episodes: int = 0,
) -> Dict[str, Any]:
    """``summary.json`` of a run or of a sweep (member count, the failed members; each member's
    figures are in ``results.csv`` and its own ``summary.json``).

    A run's ``final_eval`` is its last evaluation, and ``feasible`` is judged on it (eval J_C <=
    alpha); without one on the training estimate, the mean J_C of the last 10% of iterations,
    which the ``train_`` fields hold either way. ``feasible_basis`` states which."""
    steps = sum(row.get("steps_this_run", 0) for row in last_rows)
    common = {
        "compile_seconds": ctx.compile_seconds,
        "train_seconds": ctx.train_seconds,
        "eval_seconds": ctx.eval_seconds,
        "total_seconds": total_seconds,
    }
    if members is not None:
        common["env_steps_per_member"] = cfg.num_iterations * cfg.env_steps_per_iteration
    common["env_steps_per_second"] = steps / max(ctx.train_seconds, 1e-9)
    if members is not None:
        failed = [name for name, failure in zip(members, ctx.failures) if failure]
        return {"members": len(members), **common, "failed_members": failed}
    alpha, train_cost, policy = cfg.resolved_cost_limit, tail.mean(), policy_name(cfg.deterministic_eval)
    # K costs: feasible where every constraint is (each J_C_i <= alpha_i)
    train_feasible = None if train_cost is None else bool(np.all(np.asarray(train_cost) <= np.asarray(alpha)))
    last_eval = (
        final_eval(last_evals[0], alpha, num_eval_episodes, policy, cfg.costs) if last_evals and last_evals[0] else None
    )
    feasible, basis = train_feasible, f"train_feasible_basis (no evaluation): {tail.basis()}"
    if last_eval is not None:
        feasible = last_eval["feasible"]
        basis = (
            f"final_eval: mean J_C of {num_eval_episodes} {policy} episodes after iteration "
            f"{last_eval['iteration']} <= alpha"
        )
    return {
        "final": last_rows[0] if last_rows else {},
        "final_eval": last_eval,
        **common,
        **({"costs": list(cfg.costs)} if cfg.num_constraints > 1 else {}),
        "cost_limit": list(alpha) if isinstance(alpha, tuple) else alpha,
        "feasible": feasible,
        "feasible_basis": basis,
        "train_final_cost": train_cost,
        "train_feasible": train_feasible,
        "train_feasible_basis": tail.basis(),
    }


@dataclasses.dataclass
class TailCosts:
    """The J_C estimates of a run's last ``TAIL_FRACTION`` of iterations (from ``first`` on,
    1-based), gathered chunk by chunk: what ``summary.json`` judges feasibility on, rather than
    the last iteration's single noisy estimate."""

    first: int
    metric: str = sweep.COST_METRIC
    values: List[Any] = dataclasses.field(default_factory=list)
    costs: Tuple[str, ...] = ("cost",)
    """K > 1 costs: each value is the K estimates (``evals.constraint_values``), the mean their K means."""

    @classmethod
    def of_run(cls, num_iterations: int, costs: Sequence[str] = ("cost",)) -> "TailCosts":
        return cls(first=num_iterations - sweep.tail_length(num_iterations) + 1, costs=tuple(costs))

    def add(self, rows: Sequence[Row]) -> None:
        if len(self.costs) > 1:
            tails = [constraint_values(r, self.metric, self.costs) for r in rows if r["iteration"] >= self.first]
            self.values += [values for values in tails if None not in values]
            return
        self.values += [r[self.metric] for r in rows if r["iteration"] >= self.first and r.get(self.metric) is not None]

    def mean(self) -> Optional[Any]:
        if len(self.costs) > 1:
            return np.mean(self.values, axis=0).tolist() if self.values else None
        return float(np.mean(self.values)) if self.values else None

    def basis(self) -> str:
        return (
            f"mean {self.metric} over iterations {self.first} to the end "
            f"({len(self.values)} finite values seen by this process)"
        )


def run_training(
    cfg: RCPOConfig,
    run_dir: Optional[pathlib.Path],
    hooks: Sequence[Hook] = (),
    log_every: int = 10,
    state=None,
    env=None,
    *,
    trainer: Optional[Trainer] = None,
    members: Optional[Sequence[str]] = None,
    eval_seeds: Optional[Sequence[int]] = None,
    evaluator: Optional[StateEvaluator] = None,
    failures: Optional[Sequence[Optional[str]]] = None,
) -> Dict[str, Any]:
    """Trains ``cfg`` from ``state`` (default: a fresh ``init(PRNGKey(cfg.seed))``; a restored
    one resumes the run) to the end of the run, calling ``hooks`` in order on start, after each
    chunk of at most ``log_every`` iterations (``chunk_plan``), at the end or on a failure, and
    returns the summary it writes to ``run_dir/summary.json`` (``run_dir`` ``None``: no file).
    ``env``, ``trainer`` and ``evaluator`` are built from ``cfg`` unless given.

    After each iteration of ``cfg.eval_iterations`` (a chunk ends there) the state's deployed
    policy is evaluated on ``cfg.num_eval_envs`` fresh episodes (``evals.StateEvaluator``)
    before the next chunk takes the state; the ``evals.EVAL_METRICS`` join that iteration's row.
    With ``cfg.num_devices != 1`` it trains data-parallel (docs/performance.md); in a
    multi-process run every process calls this, and only process 0 runs the hooks that are not
    ``all_processes`` and writes ``summary.json``.

    ``members`` names the runs on the leading axis of a vmapped ``state`` (leaves ``[M, ...]``,
    required then; a sweep): each chunk runs ``vmap(train_step)``, the next chunk is dispatched
    before the hooks see this one (their ``state`` is ``None`` in ``on_chunk``) unless a hook's
    ``wants_state(k)`` or a stop asks for it, and they get ``[M][chunk]`` rows; ``eval_seeds``
    are the members' seeds, whose evaluation keys each takes (default ``cfg.seed``), and
    ``failures`` their failures so far (``RunContext.failures``, for a resumed sweep).

    Raises NonFiniteError once every member's update went non-finite (module docstring).
    """
    cfg = with_resolved_devices(cfg)
    main = parallel.is_main_process()
    hooks = [hook for hook in hooks if main or getattr(hook, "all_processes", False)]
    if main and run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
    trainer = make_trainer(cfg, env) if trainer is None else trainer
    count = 1 if members is None else len(members)
    ctx = RunContext(cfg, run_dir, trainer, failures=list(failures or [None] * count))
    start = time.perf_counter()
    if state is None:
        if members is not None:
            raise ValueError("members: a run over a member axis starts from the vmapped state given")
        init = trainer.init if trainer.mesh is not None else jax.jit(trainer.init)  # placed already
        state = init(jax.random.PRNGKey(cfg.seed))
    first_iteration = int(np.max(parallel.host_value(state.iteration)))
    # A resumed run replays the uninterrupted run's compiled programs (chunk_plan): bit-identity
    # cannot hinge on how XLA treats scans of different lengths (docs/runs.md).
    plan = chunk_plan(cfg.num_iterations, log_every, cfg.eval_iterations, first_iteration)
    evaluated = set(cfg.eval_iterations)
    if evaluated and evaluator is None:
        seeds = [cfg.seed] * count if eval_seeds is None else list(eval_seeds)
        if len(seeds) != count:
            raise ValueError(f"eval_seeds: one seed per member ({count}), got {len(seeds)}")
        # Under Warp physics the run's env is sized for the training batch: the evaluator builds its own.
        eval_env = env if cfg.physics_impl == "jax" else None
        evaluator = make_state_evaluator(cfg, eval_env, seeds, members is not None, mesh=trainer.mesh)
    step = trainer.train_step if members is None else jax.vmap(trainer.train_step)

    if stop_requested() is not None:
        raise RunInterrupted(stop_requested(), first_iteration)
    for hook in hooks:
        hook.on_start(ctx, state)
    programs = {}
    for length in dict.fromkeys(plan):
        programs[length], seconds = compile_chunk(step, state, length, trainer)
        ctx.compile_seconds += seconds
    if evaluated:
        ctx.compile_seconds += evaluator.compile(state)
    timed_start = time.perf_counter()
    last_rows: List[Row] = []
    last_evals: List[Optional[Row]] = [None] * count
    tail = TailCosts.of_run(cfg.num_iterations, cfg.costs)
    try:
        if stop_requested() is not None:  # during the compile
            raise RunInterrupted(stop_requested(), first_iteration)
        pending, done = None, first_iteration
        for index, length in enumerate(plan):
            state, metrics = programs[length](state) if pending is None else pending
            done += length
            # Dispatched before the next chunk, which takes the state's buffers (donated).
            evaluation = evaluator.dispatch(state, done) if done in evaluated else None
            # The state is handed to the hooks unless the next chunk is dispatched first, which a
            # sweep does (the device runs it while the host logs M members' rows) when no hook
            # reads the state here: none saves a checkpoint, no signal asked to stop.
            handed = members is None or index + 1 == len(plan) or stop_requested() is not None
            handed = handed or any(getattr(hook, "wants_state", lambda k: False)(done) for hook in hooks)
            pending = None if handed else programs[plan[index + 1]](state)
            metrics = jax.tree.map(parallel.host_value, metrics)
            if evaluation is not None:
                waited = time.perf_counter()
                evaluation = evaluator.fetch(evaluation)
                ctx.eval_seconds += time.perf_counter() - waited
            ctx.train_seconds = time.perf_counter() - timed_start - ctx.eval_seconds
            if members is None:
                member_rows = [_rows(metrics, cfg, first_iteration, ctx.train_seconds)]
            else:  # [chunk, M] metrics
                member_rows = [
                    _rows({k: v[:, i] for k, v in metrics.items()}, cfg, first_iteration, ctx.train_seconds)
                    for i in range(count)
                ]
            record_failures(member_rows, ctx.failures, members, cfg)
            for i, values in enumerate(evaluation or ()):
                member_rows[i][-1].update(values)
                last_evals[i] = member_rows[i][-1]
            last_rows = [rows[-1] for rows in member_rows]
            tail.add(member_rows[0])
            for hook in hooks:
                hook.on_chunk(ctx, state if handed else None, member_rows[0] if members is None else member_rows)
            if stop_requested() is not None and handed:  # the safe point: this chunk is logged and saved
                raise RunInterrupted(stop_requested(), int(last_rows[0]["iteration"]))
    except BaseException as error:  # an interrupt too: every hook closes what it holds
        for hook in hooks:
            try:
                hook.on_failure(ctx, error)
            except Exception:  # noqa: BLE001 - e.g. a full disk fails its close too: report the first error
                pass
        raise
    episodes = evaluator.num_episodes if evaluator is not None else 0
    summary = _summary(cfg, ctx, last_rows, tail, time.perf_counter() - start, members, last_evals, episodes)
    if main and run_dir is not None:
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    for hook in hooks:
        hook.on_end(ctx, state, summary)
    return summary


def default_hooks(
    progress: str = "auto",
    tensorboard: bool = True,
    csv_log: bool = True,
    plots: bool = True,
    stream: Optional[TextIO] = None,
) -> List[Hook]:
    """The results hooks the CLI adds beside ``JsonlLogger``: the progress display (one of
    ``logs.PROGRESS_MODES``; first, so the bar is closed before other hooks print at the end),
    CSV, TensorBoard and PNG plots at the end of the run."""
    hooks: List[Hook] = make_progress(progress, stream)
    hooks += [CsvLogger()] if csv_log else []
    hooks += [TensorBoardLogger()] if tensorboard else []
    return hooks + ([PlotOnEnd(stream=stream)] if plots else [])


def run_sweep(
    cfg: RCPOConfig,
    spec: SweepSpec,
    run_dir: pathlib.Path,
    log_every: int = 10,
    progress: str = "auto",
    tensorboard: bool = True,
    plots: bool = True,
    checkpoints: bool = True,
    env=None,
    stream: Optional[TextIO] = None,
    *,
    checkpoint_every: int = 0,
    keep_checkpoints: int = 3,
    state=None,
) -> SweepResult:
    """Trains every member of ``spec`` (seeds, alphas, fixed lambdas of the base ``cfg``) at once
    and writes the sweep folder ``run_dir`` (``rcpo_jax.host.sweep``'s docstring):
    ``run_training`` over the members' vmapped state, with ``sweep.SweepLogs`` fanning each
    chunk's rows out to the members' logs (``tensorboard``: their event files too), progress
    (``logs.PROGRESS_MODES``) and the tables on ``stream`` (default stdout), and the PNGs at the
    end (``plots``). A member whose update goes non-finite keeps its last good state and is
    marked in the ``status`` column; the others go on.

    ``checkpoints``: save the stacked state to ``RUN_DIR/checkpoints`` every
    ``checkpoint_every`` iterations (0: at the end), at the end and where a signal stops it,
    keeping ``keep_checkpoints`` (``checkpoints.CheckpointHook``); and each member's final state
    to ``members/NAME/checkpoints`` (for ``rcpo-eval`` and ``rcpo-render``). A restored stacked
    ``state`` (``checkpoints.restore`` of ``run_dir``) resumes the sweep: its members are those
    of its ``sweep.json`` (``spec`` is ignored), their logs must end at the checkpoint
    (``run_folder.resume_logs``), and it ends as the uninterrupted sweep would, bit for bit.
    """
    out = sys.stdout if stream is None else stream
    run_dir = pathlib.Path(run_dir)
    failures = None
    if state is None:
        members = spec.members(cfg)
        sweep.write_sweep_files(cfg, spec, members, run_dir)
    else:  # resumed: the members and their failures as the checkpoint recorded them
        members = sweep.read_sweep_spec(run_dir).members(cfg)
        meta = read_meta(checkpoint_dir(run_dir) / str(iteration_of(state)))
        if meta.get("members") != [m.name for m in members]:
            raise CheckpointError(f"{run_dir}: the members of its checkpoint differ from those of its sweep.json")
        failures = meta["failures"]
    # members of several multiplier rules (--baselines): one trainer switching on each one's rule_index
    rules = sweep.sweep_rules(cfg, members)
    trainer = make_trainer(cfg, env, rules=rules)
    if state is None:
        state = sweep.init_members(trainer, cfg, members, rules)
    progress_hooks = make_progress(
        progress, stream, status=sweep.sweep_status(len(members)), header=sweep.sweep_header(members)
    )
    logs = sweep.SweepLogs(
        members,
        progress_hooks,
        lambda: [JsonlLogger(), CsvLogger()] + ([TensorBoardLogger()] if tensorboard else []),
        save_checkpoints=(lambda s, ctxs: save_member_checkpoints(s, members, ctxs, out)) if checkpoints else None,
    )
    names = [m.name for m in members]
    options = {"tensorboard": tensorboard, "plots": plots}
    saving = [CheckpointHook(checkpoint_every, keep_checkpoints, log_every, options, names)] if checkpoints else []
    summary = run_training(
        cfg,
        run_dir,
        [logs, *saving],  # the logs first: a checkpoint's rows are logged before it is saved
        log_every,
        state,
        env,
        trainer=trainer,
        members=names,
        eval_seeds=[m.seed for m in members],
        failures=failures,
    )
    evaluated = (
        f"eval_ columns: the final evaluation, {cfg.num_eval_envs} {policy_name(cfg.deterministic_eval)} episodes "
        "per member; "
        if cfg.eval_iterations
        else ""
    )

    def say(line: str) -> None:
        print(line, file=out, flush=True)

    say(
        f"sweep done: {len(members)} members x {summary['env_steps_per_member']} env steps in "
        f"{summary['train_seconds']:.1f}s ({summary['env_steps_per_second']:.0f} env steps/s "
        f"in all, compile {summary['compile_seconds']:.1f}s, evaluations {summary['eval_seconds']:.1f}s); "
        f"{evaluated}train_ columns average the last {sweep.TAIL_FRACTION:.0%} of iterations"
    )
    say(sweep.format_table(logs.groups, sweep.shown_columns(sweep.GROUP_COLUMNS, logs.groups, cfg.costs)))
    if len(members) <= 32:
        say(sweep.format_table(logs.results, sweep.shown_columns(sweep.MEMBER_COLUMNS, logs.results, cfg.costs)))
    if plots:
        try:
            say(f"plots: {', '.join(str(p) for p in plot_sweep(run_dir))}")
        except Exception as error:  # noqa: BLE001 - plotting must not fail a finished sweep
            say(f"plots: not written ({type(error).__name__}: {error})")
    say(f"results: {run_dir / 'results.csv'} (per member), {run_dir / 'groups.csv'} (per setting)")
    return SweepResult(members, logs.state, logs.metrics, logs.results, logs.groups, summary)
