"""The host loop: runs the jitted ``train_step`` in chunks and hands each chunk's metrics to
hooks (``rcpo_jax.host.hooks``): one run, or a sweep of runs vmapped over a ``[members]`` axis.
After each iteration of ``cfg.eval_iterations``, where a chunk ends (``chunk_plan``), the state's
deterministic policy is evaluated on fresh episodes (``evals``) and the figures join that row.

``run_training`` is the one loop. ``run_sweep`` builds a sweep's vmapped state and its fan-out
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
import jax.numpy as jnp
import numpy as np

from rcpo_jax.core import parallel
from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.guard import GUARDED_NAMES, NONFINITE_PREFIX, env_nonfinite_failure
from rcpo_jax.core.train import Trainer
from rcpo_jax.envs.resolve import make_trainer  # the config's env built by name where none is given
from rcpo_jax.host.checkpoints import (
    CheckpointError,
    CheckpointHook,
    checkpoint_dir,
    iteration_of,
    read_meta,
    save_member_checkpoints,
)
from rcpo_jax.host.evals import StateEvaluator, final_eval, make_state_evaluator
from rcpo_jax.host.hooks import Hook, NonFiniteError, Row, RunContext, RunInterrupted, stop_requested
from rcpo_jax.host.logs import CsvLogger, JsonlLogger, TensorBoardLogger, make_progress
from rcpo_jax.host.plots import PlotOnEnd, plot_sweep
from rcpo_jax.host.sweep import (
    GROUP_COLUMNS,
    MEMBER_COLUMNS,
    COST_METRIC,
    TAIL_FRACTION,
    SweepLogs,
    read_sweep_spec,
    SweepResult,
    SweepSpec,
    format_table,
    shown_columns,
    sweep_header,
    sweep_status,
    tail_length,
    write_sweep_files,
)


def _to_python(value) -> Any:
    value = float(value)
    return value if math.isfinite(value) else None


def chunk_length(num_iterations: int, log_every: int) -> int:
    """Largest divisor of ``num_iterations`` not above ``log_every``: each jitted call runs this
    many iterations, so one compiled program covers the run and the host syncs only per chunk."""
    log_every = max(1, min(log_every, num_iterations))
    return max(d for d in range(1, log_every + 1) if num_iterations % d == 0)


def _even_split(lengths: Sequence[int], log_every: int) -> List[int]:
    """Each of ``lengths`` cut into as many near-equal chunks as the longest needs to stay within
    ``log_every``: segments that differ by one iteration (evenly spaced evaluations) get chunks
    of two lengths at most."""
    parts = -(-max(lengths) // max(1, log_every))
    plan: List[int] = []
    for length in lengths:
        count = min(parts, length)
        size, longer = divmod(length, count)
        plan += [size + 1] * longer + [size] * (count - longer)
    return plan


def _plan_from(first: int, num_iterations: int, log_every: int, stops: Sequence[int]) -> Tuple[int, ...]:
    """``chunk_plan`` of the iterations after ``first``, measured from there."""
    remaining = num_iterations - first
    ends = sorted({s for s in stops if first < s < num_iterations} | {num_iterations})
    if len(ends) == 1:  # nothing to stop at: one program, as ever
        chunk = chunk_length(remaining, log_every)
        return (chunk,) * (remaining // chunk)
    lengths = [int(length) for length in np.diff([first, *ends])]
    common = chunk_length(math.gcd(*lengths), log_every)
    split = _even_split(lengths, log_every)
    # One program (one compile) unless its chunks are under half the split's average length.
    if remaining // common <= 2 * len(split):
        return (common,) * (remaining // common)
    return tuple(split)


def chunk_plan(num_iterations: int, log_every: int, stops: Sequence[int] = (), start: int = 0) -> Tuple[int, ...]:
    """The lengths of the jitted chunks that run iterations ``start + 1`` to ``num_iterations``:
    none longer than ``log_every``, and each of ``stops`` (the evaluated iterations) the end of
    one, since an evaluation reads the state between chunks.

    Without stops, ``chunk_length``'s one chunk. With them, one length common to every stretch
    between stops unless that makes the chunks much shorter, else each stretch split evenly (two
    lengths, two compiled programs, for evenly spaced stops). A resumed run (``start``)
    continues the uninterrupted run's plan when ``start`` ends one of its chunks (checkpoints are
    saved at chunk ends), so it replays the same compiled programs (docs/runs.md).
    """
    full = _plan_from(0, num_iterations, log_every, stops)
    ends = [int(end) for end in np.cumsum(full)]
    if start == 0:
        return full
    if start in ends:
        return full[ends.index(start) + 1 :]
    return _plan_from(start, num_iterations, log_every, stops)


def rows_of_chunk(metrics: Dict[str, np.ndarray], cfg: RCPOConfig, first_iteration: int, wall_time: float) -> List[Row]:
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
        bad = [name[len(NONFINITE_PREFIX) :] for name in GUARDED_NAMES if row.get(name)]
        if bad:
            return bad, row
    return None


def first_failure(rows: Sequence[Row], cfg: Optional[RCPOConfig] = None) -> Optional[Tuple[str, Row]]:
    """``(what failed, row)`` of the first row that fails the run: the guard's flags fired
    (``first_nonfinite``), or, with ``cfg``, its env returned a non-finite reward or cost or
    diverged in too many steps (``guard.env_nonfinite_failure``); ``None`` if none does."""
    for row in rows:
        found = first_nonfinite([row])
        if found:
            return f"non-finite {', '.join(found[0])} at update {int(row['iteration'])}", row
        if cfg is not None:
            reason = env_nonfinite_failure(row, cfg.env, cfg.env_steps_per_iteration, cfg.max_nonfinite_resets)
            if reason:
                return reason, row
    return None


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
        jitted = jax.jit(
            train_chunk,
            donate_argnums=0,
            in_shardings=(trainer.state_sharding,),
            out_shardings=(trainer.state_sharding, parallel.replicated(trainer.mesh)),
        )
    else:
        jitted = jax.jit(train_chunk, donate_argnums=0)
    compiled = jitted.lower(state).compile()
    return compiled, time.perf_counter() - start


def compile_plan(train_step, state, plan: Sequence[int], trainer: Optional[Trainer] = None):
    """``compile_chunk`` of each length in ``plan``: ``({length: compiled}, compile seconds)``."""
    programs, seconds = {}, 0.0
    for length in dict.fromkeys(plan):
        programs[length], took = compile_chunk(train_step, state, length, trainer)
        seconds += took
    return programs, seconds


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


def _member_rows(
    metrics: Dict[str, np.ndarray],
    cfg: RCPOConfig,
    first_iteration: int,
    wall_time: float,
    members: Optional[Sequence[str]],
) -> List[List[Row]]:
    """``[members][chunk]`` rows of a chunk's metrics (``[chunk]`` each, or ``[chunk, M]`` over a
    member axis); a single run is one member."""
    if members is None:
        return [rows_of_chunk(metrics, cfg, first_iteration, wall_time)]
    return [
        rows_of_chunk({k: v[:, i] for k, v in metrics.items()}, cfg, first_iteration, wall_time)
        for i in range(len(members))
    ]


def record_failures(
    member_rows: Sequence[Sequence[Row]],
    failures: List[Optional[str]],
    members: Optional[Sequence[str]] = None,
    cfg: Optional[RCPOConfig] = None,
) -> None:
    """Records each member's first failing update (``first_failure``; with ``cfg`` the env's
    non-finite rewards and costs count too) in ``failures`` (``None`` while it trains on).

    Raises:
      NonFiniteError once every member has failed (the message names the update, and for a
      sweep the members).
    """
    first = None
    for index, rows in enumerate(member_rows):
        found = first_failure(rows, cfg)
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

    A run's ``final_eval`` is its last evaluation (``evals.final_eval``), and ``feasible`` is
    judged on it: eval J_C <= alpha; without one (``num_evals`` 0) on the training estimate,
    the mean J_C estimate of the last 10% of iterations, which the ``train_`` fields hold either
    way. ``feasible_basis`` states which."""
    timing = {
        "compile_seconds": ctx.compile_seconds,
        "train_seconds": ctx.train_seconds,
        "eval_seconds": ctx.eval_seconds,
        "total_seconds": total_seconds,
    }
    steps = sum(row.get("steps_this_run", 0) for row in last_rows)
    rate = steps / max(ctx.train_seconds, 1e-9)
    if members is not None:
        return {
            "members": len(members),
            **timing,
            "env_steps_per_member": cfg.num_iterations * cfg.env_steps_per_iteration,
            "env_steps_per_second": rate,
            "failed_members": [name for name, failure in zip(members, ctx.failures) if failure],
        }
    alpha = cfg.resolved_cost_limit
    train_cost = tail.mean()
    train_feasible = None if train_cost is None else bool(train_cost <= alpha)
    last_eval = final_eval(last_evals[0], alpha, num_eval_episodes) if last_evals and last_evals[0] else None
    feasible, basis = train_feasible, f"train_feasible_basis (no evaluation): {tail.basis()}"
    if last_eval is not None:
        feasible = last_eval["feasible"]
        basis = (
            f"final_eval: mean J_C of {num_eval_episodes} deterministic episodes after iteration "
            f"{last_eval['iteration']} <= alpha"
        )
    return {
        "final": last_rows[0] if last_rows else {},
        "final_eval": last_eval,
        **timing,
        "env_steps_per_second": rate,
        "cost_limit": alpha,
        "feasible": feasible,
        "feasible_basis": basis,
        "train_final_cost": train_cost,
        "train_feasible": train_feasible,
        "train_feasible_basis": tail.basis(),
    }


@dataclasses.dataclass
class TailCosts:
    """The J_C estimates of a run's last ``TAIL_FRACTION`` of iterations (those from
    ``first`` on, 1-based), gathered chunk by chunk: what ``summary.json`` judges feasibility
    on, rather than the last iteration's single noisy estimate."""

    first: int
    metric: str = COST_METRIC
    values: List[float] = dataclasses.field(default_factory=list)

    @classmethod
    def of_run(cls, num_iterations: int) -> "TailCosts":
        return cls(first=num_iterations - tail_length(num_iterations) + 1)

    def add(self, rows: Sequence[Row]) -> None:
        self.values += [
            row[self.metric] for row in rows if row["iteration"] >= self.first and row.get(self.metric) is not None
        ]

    def mean(self) -> Optional[float]:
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
    """Trains ``cfg`` from ``state`` (default: a fresh ``init(PRNGKey(cfg.seed))``) to the end of
    the run, calling ``hooks`` after each chunk of iterations and writing ``summary.json``.

    After each iteration of ``cfg.eval_iterations`` (a chunk ends there: ``chunk_plan``) the
    state's deployed policy is evaluated on ``cfg.num_eval_envs`` fresh episodes
    (``evals.StateEvaluator``, deterministic), before the next chunk takes the state; the
    ``evals.EVAL_METRICS`` join that iteration's row, which the hooks see.

    With ``cfg.num_devices != 1`` it trains data-parallel (docs/performance.md); in a
    multi-process run every process calls this, and only process 0 runs the hooks that are not
    ``all_processes`` and writes ``summary.json``.

    Args:
      cfg: the run's config.
      run_dir: the run folder; ``None`` writes no file (``summary.json`` neither), for hooks
        that keep what they need in memory (``rcpo_jax.train``).
      hooks: called in order on start, after each chunk, at the end or on a failure.
      log_every: most iterations per jitted chunk (``chunk_plan``).
      state: the ``TrainState`` to start from (a restored one resumes the run); with ``members``
        the vmapped state, leaves ``[M, ...]`` (required then).
      env: the unbatched env, if built already (default: built from ``cfg``); the evaluations
        run on it too.
      trainer: the trainer, if built already (default: ``make_trainer(cfg, env)``).
      members: names of the runs on the leading axis of a vmapped ``state`` (a sweep): each
        chunk runs ``vmap(train_step)``, the next chunk is dispatched before the hooks see this
        one (their ``state`` is ``None`` in ``on_chunk``) unless a hook's ``wants_state(k)`` or
        a stop asks for it, and they get ``[M][chunk]`` rows.
      eval_seeds: each member's seed, whose evaluation keys it takes (default: ``cfg.seed``
        for each).
      evaluator: the evaluations, if built already (default: ``make_state_evaluator``).
      failures: each member's failure so far (``RunContext.failures``), for a resumed sweep.

    Returns:
      The summary dict (see ``_summary``).

    Raises:
      NonFiniteError once every member's update went non-finite (module docstring).
    """
    cfg = with_resolved_devices(cfg)
    main = parallel.is_main_process()
    hooks = _hooks_here(hooks)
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
    # A resumed run continues the uninterrupted run's plan where its start ends a chunk (checkpoints
    # fall on chunk ends), so it replays the same compiled programs: bit-identity cannot hinge on
    # how XLA treats scans of different lengths (docs/runs.md).
    plan = chunk_plan(cfg.num_iterations, log_every, cfg.eval_iterations, first_iteration)
    evaluated = set(cfg.eval_iterations)
    if evaluated and evaluator is None:
        seeds = [cfg.seed] * count if eval_seeds is None else list(eval_seeds)
        if len(seeds) != count:
            raise ValueError(f"eval_seeds: one seed per member ({count}), got {len(seeds)}")
        evaluator = make_state_evaluator(cfg, _eval_env(cfg, env), seeds, members is not None, mesh=trainer.mesh)
    step = trainer.train_step if members is None else jax.vmap(trainer.train_step)

    if stop_requested() is not None:
        raise RunInterrupted(stop_requested(), first_iteration)
    for hook in hooks:
        hook.on_start(ctx, state)
    programs, ctx.compile_seconds = compile_plan(step, state, plan, trainer)
    if evaluated:
        ctx.compile_seconds += evaluator.compile(state)
    timed_start = time.perf_counter()
    overlap = members is not None
    last_rows: List[Row] = []
    last_evals: List[Optional[Row]] = [None] * count
    tail = TailCosts.of_run(cfg.num_iterations)
    try:
        if stop_requested() is not None:  # during the compile
            raise RunInterrupted(stop_requested(), first_iteration)
        pending = None
        done = first_iteration
        for index, length in enumerate(plan):
            state, metrics = programs[length](state) if pending is None else pending
            done += length
            # Dispatched before the next chunk, which takes the state's buffers (donated).
            evaluation = evaluator.dispatch(state, done) if done in evaluated else None
            pending = None
            # The state is handed to the hooks unless the next chunk is dispatched first, which a
            # sweep does (the device runs it while the host logs M members' rows) when no hook
            # reads the state here: none saves a checkpoint, no signal asked to stop.
            handed = not overlap or index + 1 == len(plan) or stop_requested() is not None
            handed = handed or any(getattr(hook, "wants_state", lambda k: False)(done) for hook in hooks)
            if not handed:
                pending = programs[plan[index + 1]](state)
            metrics = jax.tree.map(parallel.host_value, metrics)
            if evaluation is not None:
                waited = time.perf_counter()
                evaluation = evaluator.fetch(evaluation)
                ctx.eval_seconds += time.perf_counter() - waited
            ctx.train_seconds = time.perf_counter() - timed_start - ctx.eval_seconds
            member_rows = _member_rows(metrics, cfg, first_iteration, ctx.train_seconds, members)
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


def _eval_env(cfg: RCPOConfig, env):
    """The unbatched env the evaluations run on: the run's, except under Warp physics, whose
    env is sized for the training batch (its contact buffer), so the evaluator builds its own."""
    return env if cfg.physics_impl == "jax" else None


def default_hooks(
    progress: str = "auto",
    tensorboard: bool = True,
    csv_log: bool = True,
    plots: bool = True,
    stream: Optional[TextIO] = None,
) -> List[Hook]:
    """The results hooks the CLI adds beside ``JsonlLogger``: the progress display (``progress``
    is one of ``logs.PROGRESS_MODES``; first, so the bar is closed before other hooks print at
    the end), CSV, TensorBoard and PNG plots at the end of the run."""
    hooks: List[Hook] = make_progress(progress, stream)
    if csv_log:
        hooks.append(CsvLogger())
    if tensorboard:
        hooks.append(TensorBoardLogger())
    if plots:
        hooks.append(PlotOnEnd(stream=stream))
    return hooks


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
    """Trains every member of ``spec`` at once and writes the sweep folder (``rcpo_jax.host.sweep``'s
    docstring): ``run_training`` over the members' vmapped state, with ``sweep.SweepLogs``
    fanning each chunk's rows out to the members' logs.

    A member whose update goes non-finite keeps its last good state and is marked in the
    ``status`` column; the others go on (the run stops once all have failed).

    Args:
      cfg: the base config (seed: the first seed; cost_limit: the baselines' reference alpha).
      spec: seeds, alphas and fixed lambdas.
      run_dir: the sweep folder.
      log_every: iterations per jitted chunk (rounded down to a divisor of the run).
      progress: one of ``logs.PROGRESS_MODES``.
      tensorboard, plots: write per-member event files; write the PNGs at the end.
      checkpoints: save the sweep's stacked state to ``RUN_DIR/checkpoints`` every
        ``checkpoint_every`` iterations (0: at the end), at the end and where a signal stops
        it, keeping ``keep_checkpoints`` (``checkpoints.CheckpointHook``); and each member's
        final state to ``members/NAME/checkpoints`` (so that ``python -m rcpo_jax.host.evaluate``
        and ``rcpo_jax.host.render`` work on a member folder).
      env: optional custom unbatched env, as for ``make_trainer``.
      stream: where progress and the table are printed (default stdout).
      state: a restored stacked state (``checkpoints.restore`` of ``run_dir``) resumes the sweep
        of ``run_dir``: its members are those of its ``sweep.json`` (``spec`` is ignored), its
        members' logs must end at the checkpoint (``run_folder.resume_logs``), and it ends as
        the uninterrupted sweep would, bit for bit.
    """
    out = sys.stdout if stream is None else stream
    run_dir = pathlib.Path(run_dir)
    failures = None
    if state is None:
        members = spec.members(cfg)
        write_sweep_files(cfg, spec, members, run_dir)
        trainer = make_trainer(cfg, env)
        keys = jnp.stack([jax.random.PRNGKey(m.seed) for m in members])
        limits = jnp.asarray([m.cost_limit for m in members], jnp.float32)
        lambdas = jnp.asarray([m.lambda_init for m in members], jnp.float32)
        learn = jnp.asarray([m.learn_lambda for m in members], bool)
        state = jax.jit(jax.vmap(trainer.init))(keys, limits, lambdas, learn)
    else:  # resumed: the members and their failures as the checkpoint recorded them
        members = read_sweep_spec(run_dir).members(cfg)
        meta = read_meta(checkpoint_dir(run_dir) / str(iteration_of(state)))
        if meta.get("members") != [m.name for m in members]:
            raise CheckpointError(f"{run_dir}: the members of its checkpoint differ from those of its sweep.json")
        failures = meta["failures"]
        trainer = make_trainer(cfg, env)
    progress_hooks = make_progress(progress, stream, status=sweep_status(len(members)), header=sweep_header(members))
    logs = SweepLogs(
        members,
        progress_hooks,
        lambda: [JsonlLogger(), CsvLogger()] + ([TensorBoardLogger()] if tensorboard else []),
        save_checkpoints=(lambda s, ctxs: save_member_checkpoints(s, members, ctxs, out)) if checkpoints else None,
    )
    options = {"tensorboard": tensorboard, "plots": plots}
    names = [m.name for m in members]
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
        f"eval_ columns: the final evaluation, {cfg.num_eval_envs} deterministic episodes per member; "
        if cfg.eval_iterations
        else ""
    )
    print(
        f"sweep done: {len(members)} members x {summary['env_steps_per_member']} env steps in "
        f"{summary['train_seconds']:.1f}s ({summary['env_steps_per_second']:.0f} env steps/s "
        f"in all, compile {summary['compile_seconds']:.1f}s, evaluations {summary['eval_seconds']:.1f}s); "
        f"{evaluated}train_ columns average the last {TAIL_FRACTION:.0%} of iterations",
        file=out,
        flush=True,
    )
    print(format_table(logs.groups, shown_columns(GROUP_COLUMNS, logs.groups)), file=out, flush=True)
    if len(members) <= 32:
        print(format_table(logs.results, shown_columns(MEMBER_COLUMNS, logs.results)), file=out, flush=True)
    if plots:
        try:
            paths = plot_sweep(run_dir)
            print(f"plots: {', '.join(str(p) for p in paths)}", file=out, flush=True)
        except Exception as error:  # noqa: BLE001 - plotting must not fail a finished sweep
            print(f"plots: not written ({type(error).__name__}: {error})", file=out, flush=True)
    print(
        f"results: {run_dir / 'results.csv'} (per member), {run_dir / 'groups.csv'} (per setting)", file=out, flush=True
    )
    return SweepResult(members, logs.state, logs.metrics, logs.results, logs.groups, summary)
