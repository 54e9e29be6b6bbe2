"""Checkpoints of the complete training state (orbax-checkpoint), resuming, and policy loading.

A checkpoint is one committed folder ``RUN_DIR/checkpoints/<k>`` per saved iteration k holding

* ``state/``: every array of the ``TrainState`` (actor and critic parameters, the three optax
  states, lambda, the observation normaliser, the batched env state with its ``info`` dict and
  MJX ``Data``, episode sums, cost limit, RNG key, iteration count), written by orbax;
* ``meta/``: JSON with the config, the iteration and the path, shape and dtype of every leaf.

Saves are synchronous and atomic: orbax writes ``<k>.orbax-checkpoint-tmp`` and renames it to
``<k>`` only once everything (including ``commit_success.txt``) is on disk, so only integer-named
folders count as checkpoints; a process killed mid-save leaves at most a tmp folder, which is
ignored and cleaned up by the next writer. Old checkpoints are first renamed out of the way
(``todelete_subdir``) and then deleted, so a kill during pruning cannot leave a half-deleted
folder that still looks committed. docs/runs.md has the full story.

A data-parallel run (``num_devices > 1``) saves the same global ``TrainState`` (the sharded env
state as one ``[num_envs, ...]`` array) and ``restore`` places it back on the run's mesh. In a
multi-process run every process takes part in a save and a restore (orbax writes each process's
shards; process 0 writes the metadata and commits); our own file operations run on process 0.
"""

from __future__ import annotations

import importlib.metadata as md
import json
import logging
import math
import pathlib
import shutil
import sys
import threading
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from rcpo_jax.core import parallel
from rcpo_jax.core.config import RCPOConfig, merge_env_kwargs
from rcpo_jax.core.guard import GUARDED_STATE_FIELDS
from rcpo_jax.envs.resolve import make_policy, make_trainer  # the config's env built by name where none is given
from rcpo_jax.core.types import state_field
from rcpo_jax.host.hooks import Hook, NonFiniteError, RunContext, file_system_error, stop_requested

CHECKPOINT_DIR = "checkpoints"
"""Sub-folder of the run folder holding one folder per saved iteration."""
FORMAT_VERSION = 4
"""Version of the checkpoint layout (metadata keys, ``TrainState`` structure, config fields)
this code writes and reads; a checkpoint of any other version is refused (``read_meta``)."""
WRITTEN_BY = {1: "< 1.0", 2: "1.0", 3: "1.0 + issue 39 to 42"}
"""The releases that wrote each older format, for the refusal's remedy."""
STATE_ITEM, META_ITEM = "state", "meta"
_TRASH = "_deleted"  # orbax renames pruned steps here before they are removed
RESUMABLE_FIELDS = ("num_timesteps",)
"""Config fields a resume may change: they do not enter the math of any iteration (schedules
are indexed by the iteration k, not by the run's length), only how many iterations run."""
# TrainState fields (dotted paths) that must be finite to be saved: those the per-update guard
# checks, and the constant cost limit. envs.env_state is guarded by the env reset;
# last_episode_reward, multiplier.smoothed and multiplier.kappa are NaN by design until the first
# episode or estimate.
_MUST_BE_FINITE = tuple(f for _, fields in GUARDED_STATE_FIELDS for f in fields) + ("multiplier.cost_limit",)


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or does not match this code; the message names it."""


class CheckpointVersionError(CheckpointError):
    """A checkpoint of another ``FORMAT_VERSION``; the message names both versions and the remedy."""


def checkpoint_dir(run_dir) -> pathlib.Path:
    """``RUN_DIR/checkpoints``."""
    return pathlib.Path(run_dir) / CHECKPOINT_DIR


def list_checkpoints(run_dir) -> List[int]:
    """Sorted iterations of the committed checkpoints of ``run_dir`` (tmp folders excluded)."""
    directory = checkpoint_dir(run_dir)
    if not directory.is_dir():
        return []
    return sorted(int(p.name) for p in directory.iterdir() if p.is_dir() and p.name.isdigit())


# ----- the pytree as orbax sees it -----


def _is_empty(leaf) -> bool:
    return math.prod(leaf.shape) == 0


def _without_empty(tree):
    """``tree`` with zero-size leaves replaced by ``None``: orbax refuses to save zero-size
    arrays (MJX ``Data`` has some, e.g. ``act`` for a model without activation states), and such
    an array holds no data, so it is rebuilt from its shape on restore."""
    return jax.tree.map(lambda x: None if _is_empty(x) else x, tree)


def _with_empty(abstract, restored):
    """Re-inserts the zero-size leaves of ``abstract`` into ``restored`` (``_without_empty``'s
    inverse): ``restored`` holds the other leaves, in order."""
    leaves, treedef = jax.tree.flatten(abstract)
    stored = iter(jax.tree.leaves(restored))
    # from a callback: works for a sharding spanning other processes' devices too
    empty = lambda a: jax.make_array_from_callback(  # noqa: E731
        a.shape, a.sharding, lambda index: np.zeros(a.shape, a.dtype)[index]
    )
    full = [empty(a) if _is_empty(a) else next(stored) for a in leaves]
    return jax.tree.unflatten(treedef, full)


def leaf_specs(tree) -> List[List[Any]]:
    """``[[path, shape, dtype], ...]`` of every leaf (``jax.tree_util.keystr`` paths)."""
    return [
        [jax.tree_util.keystr(path), list(leaf.shape), str(np.dtype(leaf.dtype))]
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]
    ]


def abstract_state(trainer, device: Optional[jax.Device] = None):
    """The ``TrainState`` structure of ``trainer`` as ``ShapeDtypeStruct`` leaves, the target
    orbax restores into: on ``device`` (default: the first local device), or, for a
    data-parallel trainer and no ``device``, on its mesh (``trainer.state_sharding``).

    The placement is explicit so a checkpoint written on a GPU restores on a CPU-only machine.
    """
    shapes = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    if device is None and getattr(trainer, "state_sharding", None) is not None:
        return jax.tree.map(
            lambda s, sharding: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sharding),
            shapes,
            trainer.state_sharding,
        )
    sharding = jax.sharding.SingleDeviceSharding(device or jax.local_devices()[0])
    return jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sharding), shapes)


def nonfinite_fields(state) -> List[str]:
    """Paths of the ``TrainState`` fields (of ``_MUST_BE_FINITE``) holding a NaN or inf."""
    bad = []
    for name in _MUST_BE_FINITE:
        leaves = [
            x
            for x in jax.tree.leaves(state_field(state, name))
            if np.issubdtype(getattr(x, "dtype", None) or np.asarray(x).dtype, np.floating)
        ]
        if not all(_all_finite(x) for x in leaves):
            bad.append(name)
    return bad


def _all_finite(x) -> bool:
    """Whether every element of ``x`` is finite; one answer on every process, also for an
    array sharded over other processes' devices (reduced on the devices)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        everywhere = parallel.replicated(x.sharding.mesh)
        return bool(parallel.host_value(jax.jit(lambda a: jnp.all(jnp.isfinite(a)), out_shardings=everywhere)(x)))
    return bool(np.all(np.isfinite(jax.device_get(x))))


# ----- writing -----


def open_manager(run_dir, keep: int):
    """A synchronous orbax ``CheckpointManager`` on ``RUN_DIR/checkpoints`` keeping the last
    ``keep`` checkpoints; it removes tmp folders left by killed saves."""
    import orbax.checkpoint as ocp  # heavy: orbax loads on the first save or restore

    if keep < 1:
        raise ValueError(f"keep_checkpoints: must be >= 1, got {keep}")
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep,
        # Synchronous: the state's buffers are donated to the next chunk right after the hooks
        # return, and a save that has returned is committed (what the atomicity test relies on).
        enable_async_checkpointing=False,
        cleanup_tmp_directories=True,
        todelete_subdir=_TRASH,
        create=True,
    )
    directory = checkpoint_dir(run_dir).absolute()
    if parallel.is_main_process():
        shutil.rmtree(directory / _TRASH, ignore_errors=True)  # left by a kill during pruning
    # orbax's manager syncs the processes with a device collective: arrive there together
    parallel.wait_for_all_processes(f"open_manager:{directory}")
    return ocp.CheckpointManager(directory, options=options)


def save_checkpoint(manager, state, cfg: RCPOConfig, run_options: Optional[Mapping[str, Any]] = None) -> pathlib.Path:
    """Atomically writes ``state`` (a ``TrainState``) and ``cfg`` as checkpoint ``state.iteration``;
    ``run_options`` (e.g. the CLI's ``log_every``, ``checkpoint_every``, ``keep_checkpoints``, which
    ``--resume`` keeps) go into its metadata.

    Raises:
      NonFiniteError if a learned quantity of ``state`` is NaN or inf (nothing is written).
    """
    import orbax.checkpoint as ocp  # heavy: orbax loads on the first save or restore

    iteration = int(parallel.host_value(state.iteration))
    bad = nonfinite_fields(state)
    if bad:
        raise NonFiniteError(
            f"non-finite {', '.join(bad)} in the state of update {iteration}; "
            "not checkpointed, the previous checkpoints are kept"
        )
    meta = {
        "format": FORMAT_VERSION,
        "iteration": iteration,
        "env_steps": iteration * cfg.env_steps_per_iteration,
        "config": cfg.to_dict(),
        "leaves": leaf_specs(state),
        "versions": _versions(),
        "run_options": dict(run_options or {}),
    }
    directory = pathlib.Path(manager.directory)
    hooks = sys.unraisablehook, threading.excepthook
    _quiet_late_reads()  # a write that fails (a full disk) leaves tensorstore callbacks pending too
    # orbax's writer threads log through absl, futures left unread through asyncio
    write_logs = [logging.getLogger(name) for name in ("absl", "asyncio")]
    for log in write_logs:
        log.addFilter(_WRITE_ERROR_LOGS)
    try:
        saved = manager.save(
            iteration,
            args=ocp.args.Composite(
                **{
                    STATE_ITEM: ocp.args.StandardSave(_without_empty(state)),
                    META_ITEM: ocp.args.JsonSave(meta),
                }
            ),
        )
        if saved:
            manager.wait_until_finished()
    except BaseException:
        hooks = None  # the pending callbacks run after this: keep them quiet
        _WRITE_ERROR_LOGS.after_failure = True
        raise
    finally:
        if hooks is not None:
            sys.unraisablehook, threading.excepthook = hooks
            for log in write_logs:
                log.removeFilter(_WRITE_ERROR_LOGS)
    if not saved:
        raise CheckpointError(
            f"checkpoint {directory / str(iteration)}: orbax skipped the save "
            f"(a checkpoint at or after iteration {iteration} exists already)"
        )
    if parallel.is_main_process():
        shutil.rmtree(directory / _TRASH, ignore_errors=True)  # pruned steps, already renamed away
    return directory / str(iteration)


def _versions() -> Dict[str, str]:
    out = {}
    for package in ("jax", "jaxlib", "brax", "mujoco-mjx", "flax", "optax", "orbax-checkpoint"):
        try:
            out[package] = md.version(package)
        except md.PackageNotFoundError:
            pass
    return out


# ----- reading -----


def read_meta(path) -> Dict[str, Any]:
    """The JSON metadata of the checkpoint folder ``path``.

    Raises:
      CheckpointError naming ``path`` if it is missing or unreadable; ``CheckpointVersionError``
      (one line: the version found, ``FORMAT_VERSION``, what to do) if another version wrote it.
    """
    path = pathlib.Path(path)
    meta_file = path / META_ITEM / "metadata"
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, ValueError) as error:
        raise CheckpointError(f"checkpoint {path}: cannot read its metadata {meta_file}: {error}") from None
    found = meta.get("format")
    if found != FORMAT_VERSION:
        older = not isinstance(found, int) or found < FORMAT_VERSION
        remedy = (
            f"retrain with this version, or resume and evaluate it with rcpo-jax {WRITTEN_BY.get(found, '< 1.0')}"
            if older
            else "use the newer rcpo-jax that wrote it"
        )
        raise CheckpointVersionError(
            f"checkpoint {path}: format version {found!r}, this rcpo-jax reads version {FORMAT_VERSION}; {remedy}"
        )
    return meta


def _check_structure(path, saved: Sequence, expected: Sequence) -> None:
    """Raises ``CheckpointError`` naming the first leaves whose path, shape or dtype differ."""
    saved = {p: (tuple(s), d) for p, s, d in saved}
    expected = {p: (tuple(s), d) for p, s, d in expected}
    problems = [f"{p}: missing from the checkpoint" for p in expected if p not in saved]
    problems += [f"{p}: in the checkpoint but not in this code's TrainState" for p in saved if p not in expected]
    problems += [
        f"{p}: saved {saved[p][1]}{list(saved[p][0])}, expected {e[1]}{list(e[0])}"
        for p, e in expected.items()
        if p in saved and saved[p] != e
    ]
    if problems:
        shown = "; ".join(problems[:5]) + (f"; ... ({len(problems)} in all)" if len(problems) > 5 else "")
        raise CheckpointError(f"checkpoint {path} does not match the TrainState of its config: {shown}")


def restore(run_dir, step: Optional[int] = None, env=None, single_device: bool = False) -> Tuple[RCPOConfig, Any]:
    """Loads checkpoint ``step`` (default: the latest) of ``run_dir``.

    Args:
      run_dir: a run folder written by the CLI (or anything with a ``checkpoints/`` folder).
      step: the iteration of the checkpoint; ``None`` takes the latest committed one.
      env: the unbatched env if it is not buildable from the saved config (custom envs).
      single_device: place the state on the default device even if the run was data-parallel
        (to evaluate its policy on a machine with fewer devices); otherwise a
        ``num_devices > 1`` run's state goes back onto a mesh like its own, to resume it.

    Returns:
      ``(cfg, state)``: the saved ``RCPOConfig`` and the ``TrainState`` on the default device
      (or the run's mesh), bit-identical to the one saved.

    Raises:
      CheckpointError naming the folder if there is no checkpoint, or it is truncated, corrupted
      or of another TrainState layout (with the other checkpoints to fall back on). Nothing on
      disk is modified.
    """
    steps = list_checkpoints(run_dir)
    if not steps:
        raise CheckpointError(f"no checkpoint in {checkpoint_dir(run_dir)}")
    step = steps[-1] if step is None else step
    path = checkpoint_dir(run_dir) / str(step)
    if step not in steps:
        raise CheckpointError(f"checkpoint {path} does not exist; available iterations: {steps}")
    try:
        return _restore_from(path, env, single_device)
    except CheckpointVersionError:
        raise  # the run's other checkpoints are of the same version
    except CheckpointError as error:
        others = [s for s in steps if s != step]
        if not others:
            raise
        raise CheckpointError(
            f"{error}; earlier checkpoints: {others} (move {path} away to resume from {others[-1]})"
        ) from None


def _restore_from(path: pathlib.Path, env, single_device: bool) -> Tuple[RCPOConfig, Any]:
    """``restore`` of the committed checkpoint folder ``path``; ``CheckpointError`` naming it."""
    import orbax.checkpoint as ocp  # heavy: orbax loads on the first save or restore

    meta = read_meta(path)
    if str(meta.get("iteration")) != path.name:
        raise CheckpointError(
            f"checkpoint {path}: its metadata says iteration {meta.get('iteration')!r}, not {path.name} "
            f"(a renamed or copied folder?); name it {meta.get('iteration')} or move it away"
        )
    try:
        cfg = RCPOConfig.from_dict(meta["config"])
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"checkpoint {path}: invalid config in its metadata: {error}") from None
    if single_device:
        target = abstract_state(make_trainer(cfg.replace(num_devices=1), env))
    else:
        try:
            trainer = make_trainer(cfg, env)
        except ValueError as error:  # e.g. fewer devices here than the run used
            raise CheckpointError(f"checkpoint {path}: cannot place its state here: {error}") from None
        target = abstract_state(trainer)
    _check_structure(path, meta.get("leaves", []), leaf_specs(target))
    checkpointer = ocp.Checkpointer(ocp.CompositeCheckpointHandler())
    hooks = sys.unraisablehook, threading.excepthook
    _quiet_late_reads()  # before the reads start: a failing one wakes the others' callbacks at once
    try:
        restored = checkpointer.restore(
            path.absolute(), args=ocp.args.Composite(**{STATE_ITEM: ocp.args.StandardRestore(_without_empty(target))})
        )[STATE_ITEM]
        state = _with_empty(target, restored)
    except Exception as error:  # orbax/tensorstore raise many types for damaged files
        hooks = None  # the late reads go on after this: keep them quiet
        raise CheckpointError(
            f"checkpoint {path} is damaged or truncated and cannot be restored "
            f"({type(error).__name__}: {_first_line(error)})"
        ) from None
    finally:
        checkpointer.close()
        if hooks is not None:
            sys.unraisablehook, threading.excepthook = hooks
    if int(parallel.host_value(state.iteration)) != meta["iteration"]:
        raise CheckpointError(
            f"checkpoint {path}: its state is at iteration "
            f"{int(state.iteration)}, its metadata says {meta['iteration']}"
        )
    return cfg, state


class _WriteErrorLogFilter(logging.Filter):
    """Drops the tracebacks orbax's writer threads and their futures log when a write fails for a
    file-system reason (``hooks.file_system_error``, however orbax wraps it): the save re-raises
    it and the run reports it in one line naming the path."""

    after_failure = False
    """Set once a save failed: orbax's threads, still running while the run ends with its one
    line, log whatever fails next; from then on every traceback raised in checkpoint I/O (orbax or
    tensorstore code) is dropped, and any other still reaches the process's handlers."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.exc_info:
            return True
        if self.after_failure and (_is_checkpoint_io(record.pathname) or _raised_in_checkpoint_io(record.exc_info[1])):
            return False
        return file_system_error(record.exc_info[1]) is None


def _is_checkpoint_io(filename: str) -> bool:
    parts = pathlib.PurePath(filename).parts
    return "orbax" in parts or "tensorstore" in parts


def _raised_in_checkpoint_io(error: Optional[BaseException]) -> bool:
    """Whether ``error``, or an exception it was raised from, passed through orbax or tensorstore."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        frame = error.__traceback__
        while frame is not None:
            if _is_checkpoint_io(frame.tb_frame.f_code.co_filename):
                return True
            frame = frame.tb_next
        error = error.__cause__ or error.__context__
    return False


_WRITE_ERROR_LOGS = _WriteErrorLogFilter()


def _quiet_late_reads() -> None:
    """After a failed restore or save, tensorstore finishes the reads or writes still pending
    and hands each result to orbax's event loop, closed by then: each prints "RuntimeError:
    Event loop is closed" (through ``sys.unraisablehook`` or ``threading.excepthook``) beside
    the one-line error. Those, and only those, are silenced from then on."""

    def closed_loop(exc) -> bool:
        return isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"

    unraisable, in_thread = sys.unraisablehook, threading.excepthook
    sys.unraisablehook = lambda args: None if closed_loop(args.exc_value) else unraisable(args)
    threading.excepthook = lambda args: None if closed_loop(args.exc_value) else in_thread(args)


def _first_line(error: Exception) -> str:
    text = str(error).strip()
    return text.splitlines()[0][:300] if text else ""


def restore_latest(run_dir, env=None) -> Tuple[RCPOConfig, Any]:
    """``(cfg, state)`` of the latest checkpoint of ``run_dir``; see ``restore``."""
    return restore(run_dir, None, env)


def load_policy(
    run_dir, deterministic: bool = True, env=None, step: Optional[int] = None
) -> Tuple[RCPOConfig, Callable]:
    """The trained policy of a run folder, for evaluation.

    Returns:
      ``(cfg, policy)`` with ``policy(obs [..., obs_size], key=None) -> action`` (jittable,
      normaliser applied; ``deterministic=False`` samples and needs ``key``), see ``make_policy``.
    """
    cfg, state = restore(run_dir, step, env, single_device=True)
    return cfg, make_policy(cfg, state, env=env, deterministic=deterministic)


# ----- resuming -----


def resume_config(saved: RCPOConfig, overrides: Mapping[str, Any], iteration: int) -> RCPOConfig:
    """The config a resumed run continues with: ``saved`` plus ``overrides`` of
    ``RESUMABLE_FIELDS`` only.

    Args:
      saved: the checkpoint's config.
      overrides: config fields given explicitly (e.g. CLI flags); equal values are ignored.
      iteration: the checkpoint's iteration k.

    Raises:
      ValueError naming every field that would change the math (with saved and given values),
      or if the new ``num_timesteps`` ends the run before iteration k.
    """
    overrides = dict(overrides)
    if "env_kwargs" in overrides:  # merged over the saved ones, as over a preset's
        overrides["env_kwargs"] = merge_env_kwargs(saved.env_kwargs, overrides["env_kwargs"])
    # Field by field against the saved config, before validating the whole candidate: a change
    # that is refused anyway is reported as such, not as whatever check it also breaks.
    given = {}
    for name, value in overrides.items():
        try:
            given[name] = getattr(saved.replace(**{name: value}), name)  # normalised (tuples, ...)
        except (TypeError, ValueError):  # invalid beside the saved values: not the saved value
            given[name] = value
    changed = [name for name, value in given.items() if value != getattr(saved, name)]
    refused = [name for name in changed if name not in RESUMABLE_FIELDS]
    if refused:
        details = ", ".join(f"{n} (checkpoint {getattr(saved, n)!r}, given {given[n]!r})" for n in refused)
        raise ValueError(
            f"--resume: cannot change {details}: these fields change the training "
            f"math, so the resumed run would not continue the saved one; only "
            f"{', '.join(RESUMABLE_FIELDS)} (and run options such as --log-every) "
            "may change. Start a new run instead."
        )
    candidate = RCPOConfig.from_dict({**saved.to_dict(), **{n: overrides[n] for n in changed}})
    if candidate.num_iterations < iteration:
        raise ValueError(
            f"num_timesteps: {candidate.num_timesteps} gives "
            f"{candidate.num_iterations} iterations, but the checkpoint is at "
            f"iteration {iteration} already"
        )
    return candidate


def check_same_run(run_dir, cfg: RCPOConfig) -> None:
    """Raises ``CheckpointError`` unless every checkpoint of ``run_dir`` and its ``config.json``
    hold ``cfg`` (up to ``RESUMABLE_FIELDS``): checkpoints copied from another run, or a folder
    of two runs, would mix their logs and states."""
    run_dir = pathlib.Path(run_dir)
    same = lambda values: {k: v for k, v in values.items() if k not in RESUMABLE_FIELDS}  # noqa: E731
    mine = same(cfg.to_dict())
    sources = [(checkpoint_dir(run_dir) / str(step), None) for step in list_checkpoints(run_dir)]
    sources.append((run_dir / "config.json", run_dir / "config.json"))
    for where, config_file in sources:
        if config_file is None:
            values = read_meta(where).get("config", {})
        elif not config_file.exists():
            continue
        else:
            try:
                values = json.loads(config_file.read_text())
            except (OSError, ValueError) as error:
                raise CheckpointError(f"{config_file}: unreadable ({error}); it should hold the run's config") from None
        try:
            theirs = same(RCPOConfig.from_dict(values).to_dict())
        except (TypeError, ValueError) as error:
            raise CheckpointError(f"{where}: invalid config ({error})") from None
        differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        if differ:
            shown = ", ".join(
                f"{k} ({theirs.get(k)!r} there, {mine.get(k)!r} in the latest checkpoint)" for k in differ[:4]
            )
            raise CheckpointError(
                f"{run_dir}: {where} belongs to another run ({shown}); a resume would mix the two. "
                "Move the other run's files away"
            )


class CheckpointHook(Hook):
    """Saves the state at the first chunk end at or after every multiple of ``every`` iterations
    (0: only at the end), at the end of the run, and at the chunk end where a signal stopped it
    (``hooks.stop_on_signals``), keeping the last ``keep``. Each checkpoint records ``every``,
    ``keep``, ``log_every`` (if given) and the other ``run_options`` given, for ``--resume``.

    A chunk whose metrics flag a non-finite update never reaches ``on_chunk`` (the runner raises
    first), so a failing run saves nothing more and its earlier checkpoints stay as they were.
    """

    all_processes = True  # a save of a multi-process state is collective (docs/performance.md)

    def __init__(
        self,
        every: int,
        keep: int = 3,
        log_every: Optional[int] = None,
        run_options: Optional[Mapping[str, Any]] = None,
    ):
        if every < 0:
            raise ValueError(f"checkpoint_every: must be >= 0, got {every}")
        if keep < 1:
            raise ValueError(f"keep_checkpoints: must be >= 1, got {keep}")
        self.every, self.keep = every, keep
        self.run_options = {"checkpoint_every": every, "keep_checkpoints": keep}
        if log_every is not None:
            self.run_options["log_every"] = log_every
        self.run_options.update(run_options or {})
        self.manager = None
        self.last_saved: Optional[int] = None
        self.saved: List[int] = []

    def on_start(self, ctx: RunContext, state) -> None:
        self.manager = open_manager(ctx.run_dir, self.keep)
        self.last_saved = int(parallel.host_value(state.iteration))

    def _save(self, ctx: RunContext, state) -> None:
        save_checkpoint(self.manager, state, ctx.cfg, self.run_options)
        self.last_saved = int(parallel.host_value(state.iteration))
        self.saved.append(self.last_saved)

    def on_chunk(self, ctx: RunContext, state, rows) -> None:
        iteration = int(rows[-1]["iteration"])
        due = self.every and iteration // self.every > self.last_saved // self.every
        if due or (stop_requested() is not None and iteration > self.last_saved):  # stopping: lose nothing
            self._save(ctx, state)

    def on_end(self, ctx: RunContext, state, summary) -> None:
        if int(parallel.host_value(state.iteration)) > self.last_saved:
            self._save(ctx, state)
        self._close()

    def on_failure(self, ctx: RunContext, error: Exception) -> None:
        self._close()

    def _close(self) -> None:
        if self.manager is not None:
            self.manager.close()
            self.manager = None


def save_member_checkpoints(state, members: Sequence[Any], ctxs: Sequence[RunContext], out) -> None:
    """Each sweep member's final state as a checkpoint of its own folder.

    Args:
      state: the sweep's vmapped ``TrainState`` (leaves ``[M, ...]``).
      members: the members (``.index`` on the vmapped axis, ``.name``), as ``sweep.Member``.
      ctxs: the members' contexts (their config and folder), in the same order.
      out: the stream a member that cannot be saved is reported to.
    """
    for m, ctx in zip(members, ctxs):
        manager = open_manager(ctx.run_dir, 1)
        try:
            save_checkpoint(manager, jax.tree.map(lambda x: x[m.index], state), ctx.cfg)
        except Exception as error:  # noqa: BLE001 - e.g. a non-finite member: the others still save
            print(f"checkpoints: {m.name} not saved ({error})", file=out, flush=True)
        finally:
            manager.close()
