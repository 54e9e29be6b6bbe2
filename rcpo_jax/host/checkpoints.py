"""Checkpoints of the training state: a thin adapter over orbax's ``CheckpointManager``.

Checkpoint k is orbax's step folder ``RUN_DIR/checkpoints/<k>`` with the items ``state`` (the
``TrainState``'s arrays; a sweep's stacked ``[M, ...]`` one) and ``meta`` (JSON: ``FORMAT_VERSION``,
config, run options, every leaf's path, shape and dtype). orbax commits a step by renaming its tmp
folder, so a kill mid-save leaves nothing that looks saved. docs/runs.md has the promises.
"""

from __future__ import annotations

import contextlib
import importlib.metadata as md
import json
import logging
import math
import pathlib
import shutil
import sys
import threading
import traceback
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
from brax.training.acme import running_statistics, specs

from rcpo_jax.core import parallel
from rcpo_jax.core.config import RCPOConfig, merge_env_kwargs
from rcpo_jax.core.guard import GUARDED_STATE_FIELDS
from rcpo_jax.envs.resolve import make_policy, make_trainer  # the config's env built by name where none is given
from rcpo_jax.core.types import LearnerState, state_field
from rcpo_jax.host.hooks import Hook, NonFiniteError, RunContext, file_system_error, stop_requested

CHECKPOINT_DIR = "checkpoints"  # the run folder's sub-folder of one folder per saved iteration
FORMAT_VERSION = 6  # of the checkpoint layout this code writes and reads; any other is refused (read_meta)
WRITTEN_BY = {
    1: "< 1.0",
    2: "1.0",
    3: "1.0 + issue 39 to 42",
    4: "main before issue 49.4",
    5: "main with the averaged actor (policy_average_fraction)",
}  # the releases that wrote each older format
STATE_ITEM, META_ITEM = "state", "meta"
_TRASH = "_deleted"  # orbax renames pruned steps here before they are removed
RESUMABLE_FIELDS = ("num_timesteps",)  # a resume may change them: schedules follow the iteration
# Saved only if finite: the fields the per-update guard checks, and the constant cost limit.
_MUST_BE_FINITE = tuple(f for _, fields in GUARDED_STATE_FIELDS for f in fields) + ("multiplier.cost_limit",)
_POLICY_FIELDS = ("normalizer", "actor_params")  # of the learner: all a policy reads


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or does not match this code; the message names it."""


class CheckpointVersionError(CheckpointError):
    """A checkpoint of another ``FORMAT_VERSION``; the message names both versions and the remedy."""


def _error(folder, text: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {folder}{text}")


def checkpoint_dir(run_dir) -> pathlib.Path:
    """``RUN_DIR/checkpoints``."""
    return pathlib.Path(run_dir) / CHECKPOINT_DIR


def _steps(directory: pathlib.Path) -> List[int]:
    import orbax.checkpoint as ocp  # heavy: loaded on first use

    return (
        sorted(m.step for m in ocp.path.step.standard_name_format().find_all(directory)) if directory.is_dir() else []
    )


def list_checkpoints(run_dir) -> List[int]:
    """Sorted iterations of the committed checkpoints of ``run_dir`` (orbax's step index)."""
    return _steps(checkpoint_dir(run_dir))


def iteration_of(state) -> int:
    """The iteration of a ``TrainState``; of a sweep's stacked one, its members' furthest."""
    return int(np.max(parallel.host_value(state.iteration)))


def leaf_specs(tree) -> List[List[Any]]:
    """``[[path, shape, dtype], ...]`` of every leaf (``jax.tree_util.keystr`` paths)."""
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [[jax.tree_util.keystr(p), list(x.shape), str(np.dtype(x.dtype))] for p, x in flat]


def abstract_state(trainer, device: Optional[jax.Device] = None, members: Optional[int] = None):
    """The ``TrainState`` of ``trainer`` (with ``members``: a sweep's, ``[members, ...]``) as placed
    ``ShapeDtypeStruct`` leaves: on ``device`` (default: the first local one) or, for a
    data-parallel trainer, on its mesh."""
    one = lambda dtype, *shape: jax.ShapeDtypeStruct((members, *shape), dtype)  # vmapped init's inputs
    alpha = () if trainer.config.num_constraints == 1 else (trainer.config.num_constraints,)  # one per cost
    vmapped = lambda: (
        jax.vmap(trainer.init),
        one(jnp.uint32, 2),
        one(jnp.float32, *alpha),
        one(jnp.float32),
        one(bool),
    )
    shapes = jax.eval_shape(*((trainer.init, jax.random.PRNGKey(0)) if members is None else vmapped()))
    sharding = None if device is not None else getattr(trainer, "state_sharding", None)
    single = jax.sharding.SingleDeviceSharding(device or jax.local_devices()[0])
    sharding = jax.tree.map(lambda _: single, shapes) if sharding is None else sharding
    return jax.tree.map(lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh), shapes, sharding)


def nonfinite_fields(state) -> List[str]:
    """Paths of the ``TrainState`` fields (of ``_MUST_BE_FINITE``) holding a NaN or inf."""

    def finite(x) -> bool:  # one answer on every process, also for an array spanning other processes
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            everywhere = parallel.replicated(x.sharding.mesh)
            return bool(parallel.host_value(jax.jit(lambda a: jnp.all(jnp.isfinite(a)), out_shardings=everywhere)(x)))
        return not jnp.issubdtype(jnp.result_type(x), jnp.floating) or bool(np.all(np.isfinite(jax.device_get(x))))

    return [name for name in _MUST_BE_FINITE if not all(map(finite, jax.tree.leaves(state_field(state, name))))]


# Zero-size leaves (MJX ``Data`` has some) are saved as None (orbax refuses them) and rebuilt.
_is_empty = lambda leaf: math.prod(leaf.shape) == 0
_without_empty = lambda tree: jax.tree.map(lambda x: None if _is_empty(x) else x, tree)


def _with_empty(abstract, restored):
    leaves, treedef = jax.tree.flatten(abstract)
    stored = iter(jax.tree.leaves(restored))
    # from a callback: works for a sharding spanning other processes' devices too
    empty = lambda a: jax.make_array_from_callback(a.shape, a.sharding, lambda i: np.zeros(a.shape, a.dtype)[i])
    return jax.tree.unflatten(treedef, [empty(a) if _is_empty(a) else next(stored) for a in leaves])


class _WriteErrorLogFilter(logging.Filter):
    """Drops logged tracebacks of a file-system error (the save re-raises it as one line) and,
    once a save failed (``after_failure``), any raised in orbax or tensorstore code."""

    after_failure = False

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        files, seen, e = [record.pathname], set(), error  # where it was logged, and raised along its chain
        while e is not None and id(e) not in seen:
            seen.add(id(e))
            files += [frame.f_code.co_filename for frame, _ in traceback.walk_tb(e.__traceback__)]
            e = e.__cause__ or e.__context__
        io = any({"orbax", "tensorstore"} & set(pathlib.PurePath(f).parts) for f in files)
        return error is None or not (self.after_failure and io) and file_system_error(error) is None


_WRITE_ERROR_LOGS = _WriteErrorLogFilter()


@contextlib.contextmanager
def _quiet_io(write: bool):
    # A failed orbax save or restore leaves tensorstore I/O pending whose results later reach the
    # closed event loop ("Event loop is closed", via sys.unraisablehook or threading.excepthook):
    # silenced, for good after a failure, as are a save's writer threads' logged tracebacks.
    hooks = sys.unraisablehook, threading.excepthook
    closed = lambda exc: isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"
    sys.unraisablehook = lambda args: None if closed(args.exc_value) else hooks[0](args)
    threading.excepthook = lambda args: None if closed(args.exc_value) else hooks[1](args)
    logs = [logging.getLogger(name) for name in ("absl", "asyncio")] if write else []
    for log in logs:
        log.addFilter(_WRITE_ERROR_LOGS)
    try:
        yield
    except BaseException:
        _WRITE_ERROR_LOGS.after_failure = _WRITE_ERROR_LOGS.after_failure or write
        raise  # the pending I/O finishes after this: everything stays quiet
    sys.unraisablehook, threading.excepthook = hooks
    for log in logs:
        log.removeFilter(_WRITE_ERROR_LOGS)


def open_manager(run_dir, keep: int):
    """A synchronous orbax ``CheckpointManager`` on ``RUN_DIR/checkpoints`` keeping the last ``keep``."""
    import orbax.checkpoint as ocp

    if keep < 1:
        raise ValueError(f"keep_checkpoints: must be >= 1, got {keep}")
    # Synchronous: the state's buffers are donated to the next chunk once the hooks return.
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, enable_async_checkpointing=False, cleanup_tmp_directories=True, todelete_subdir=_TRASH
    )
    directory = checkpoint_dir(run_dir).absolute()
    if parallel.is_main_process():
        shutil.rmtree(directory / _TRASH, ignore_errors=True)  # left by a kill during pruning
    parallel.wait_for_all_processes(f"open_manager:{directory}")  # orbax syncs processes on a device collective
    return ocp.CheckpointManager(directory, options=options)


def save_checkpoint(manager, state, cfg: RCPOConfig, run_options: Optional[Mapping] = None, extra=None) -> pathlib.Path:
    """Writes ``state`` (a ``TrainState``) and ``cfg`` as checkpoint ``iteration_of(state)``, with
    ``run_options`` (what ``--resume`` keeps) and ``extra`` in its metadata; returns its folder.
    ``NonFiniteError`` (nothing written) if a learned quantity of ``state`` is NaN or inf."""
    import orbax.checkpoint as ocp

    k, bad = iteration_of(state), nonfinite_fields(state)
    if bad:
        raise NonFiniteError(
            f"non-finite {', '.join(bad)} in the state of update {k}; not checkpointed, the previous "
            "checkpoints are kept"
        )
    versions = {}
    for package in ("jax", "jaxlib", "brax", "mujoco-mjx", "flax", "optax", "orbax-checkpoint"):
        with contextlib.suppress(md.PackageNotFoundError):
            versions[package] = md.version(package)
    meta = {"format": FORMAT_VERSION, "iteration": k, "env_steps": k * cfg.env_steps_per_iteration}
    meta.update(config=cfg.to_dict(), leaves=leaf_specs(state), versions=versions, run_options=dict(run_options or {}))
    items = {
        STATE_ITEM: ocp.args.StandardSave(_without_empty(state)),
        META_ITEM: ocp.args.JsonSave({**meta, **(extra or {})}),
    }
    with _quiet_io(write=True):
        saved = manager.save(k, args=ocp.args.Composite(**items))
    folder = pathlib.Path(manager.directory) / str(k)
    if not saved:
        raise _error(folder, ": orbax skipped the save (one at or after it exists)")
    if parallel.is_main_process():
        shutil.rmtree(folder.parent / _TRASH, ignore_errors=True)  # pruned steps, already renamed away
    return folder


def read_meta(path) -> Dict[str, Any]:
    """The JSON metadata of the checkpoint folder ``path``; ``CheckpointError`` naming it if it is
    missing or unreadable, ``CheckpointVersionError`` (the version found, this one's, what to do)
    if another format version wrote it."""
    meta_file = pathlib.Path(path) / META_ITEM / "metadata"
    try:
        meta = json.loads(meta_file.read_text())
        found = meta.get("format")
    except (OSError, ValueError, AttributeError) as error:
        raise _error(path, f": cannot read its metadata {meta_file}: {error}") from None
    if found != FORMAT_VERSION:
        remedy = f"retrain with this version, or resume and evaluate it with rcpo-jax {WRITTEN_BY.get(found, '< 1.0')}"
        remedy = "use the newer rcpo-jax that wrote it" if isinstance(found, int) and found > FORMAT_VERSION else remedy
        message = f": format version {found!r}, this rcpo-jax reads version {FORMAT_VERSION}; {remedy}"
        raise CheckpointVersionError(f"checkpoint {path}{message}")
    return meta


def _read(path, step: Optional[int], read: Callable[[pathlib.Path, Dict[str, Any], RCPOConfig], Any]):
    # read(folder, meta, cfg) of checkpoint `step` (default: the one `path` names, else the latest) of
    # a run folder, its checkpoints folder or one step's; an error names the checkpoints to fall back on.
    path = pathlib.Path(path)
    if (path / STATE_ITEM).is_dir() or (path / META_ITEM).is_dir():
        if not path.name.isdigit():
            raise CheckpointError(f"{path}: not a committed checkpoint (its folder is named by its iteration)")
        path, step = path.parent, int(path.name) if step is None else step
    elif (path / CHECKPOINT_DIR).is_dir() or not _steps(path):
        path = path / CHECKPOINT_DIR
    steps = _steps(path)
    step = steps[-1] if step is None and steps else step
    if not steps:
        raise CheckpointError(f"no checkpoint in {path}")
    if step not in steps:
        raise _error(path / str(step), f" does not exist; available iterations: {steps}")
    folder, others = path / str(step), [s for s in steps if s != step]
    try:
        meta = read_meta(folder)
        if meta.get("iteration") != step:
            said = meta.get("iteration")
            raise _error(
                folder,
                f": its metadata says iteration {said!r}, not {step} (a renamed or copied folder?); "
                f"name it {said} or move it away",
            )
        try:
            cfg = RCPOConfig.from_dict(meta["config"])
        except (KeyError, TypeError, ValueError) as error:
            raise _error(folder, f": invalid config in its metadata: {error}") from None
        return read(folder, meta, cfg)
    except CheckpointError as error:
        if not others or isinstance(error, CheckpointVersionError):  # the others are of the same version
            raise
        raise CheckpointError(
            f"{error}; earlier checkpoints: {others} (move {folder} away to resume from {others[-1]})"
        )


def _read_state(folder: pathlib.Path, state_args: Callable) -> Any:
    # orbax's restore of the folder's state item with state_args(its item_metadata)
    import orbax.checkpoint as ocp

    handlers = {STATE_ITEM: ocp.PyTreeCheckpointHandler(), META_ITEM: ocp.JsonCheckpointHandler()}
    options = ocp.CheckpointManagerOptions(create=False, lightweight_initialize=True, enable_async_checkpointing=False)
    step = int(folder.name)
    with (
        _quiet_io(write=False),
        ocp.CheckpointManager(folder.parent.absolute(), item_handlers=handlers, options=options) as manager,
    ):
        try:
            args = state_args(manager.item_metadata(step)[STATE_ITEM])
            return manager.restore(step, args=ocp.args.Composite(**{STATE_ITEM: args}))[STATE_ITEM]
        except Exception as error:  # orbax/tensorstore raise many types for damaged files
            first = (str(error).strip().splitlines() or [""])[0][:300]
            raise _error(
                folder, f" is damaged or truncated and cannot be restored ({type(error).__name__}: {first})"
            ) from None


def restore(path, step: Optional[int] = None, env=None, single_device: bool = False) -> Tuple[RCPOConfig, Any]:
    """``(cfg, state)`` of checkpoint ``step`` (default: the latest) of ``path`` (a run folder, its
    checkpoints folder or one checkpoint's folder), bit-identical to the state saved; a sweep's
    gives its stacked ``[M, ...]`` state. ``env``: the unbatched env where the saved config cannot
    build it. ``single_device``: a data-parallel state on the default device, not on a mesh.
    ``CheckpointError`` naming the folder (and the others to fall back on) if there is none, or it
    is truncated, damaged, foreign or of another layout; nothing on disk is modified."""
    import orbax.checkpoint as ocp

    def read(folder, meta, cfg):
        try:
            trainer = make_trainer(cfg.replace(num_devices=1) if single_device else cfg, env)
        except ValueError as error:  # e.g. fewer devices here than the run used
            raise _error(folder, f": cannot place its state here: {error}") from None
        target = abstract_state(trainer, members=len(meta["members"]) if meta.get("members") else None)
        saved, expected = ({(p, tuple(s), d) for p, s, d in x} for x in (meta.get("leaves", []), leaf_specs(target)))
        differ = [f"{p}: saved {d}{list(s)}" for p, s, d in sorted(saved - expected)]
        differ += [f"{p}: expected {d}{list(s)}" for p, s, d in sorted(expected - saved)]
        if differ:
            raise _error(
                folder,
                f" does not match the TrainState of its config: {'; '.join(differ[:6])}"
                + ("; ..." if differ[6:] else ""),
            )
        item = _without_empty(target)
        args = ocp.args.PyTreeRestore(item, restore_args=ocp.checkpoint_utils.construct_restore_args(item))
        state = _with_empty(target, _read_state(folder, lambda _: args))
        if iteration_of(state) != meta["iteration"]:
            raise _error(
                folder, f": its state is at iteration {iteration_of(state)}, its metadata says {meta['iteration']}"
            )
        return cfg, state

    return _read(path, step, read)


def restore_latest(run_dir, env=None) -> Tuple[RCPOConfig, Any]:
    """``(cfg, state)`` of the latest checkpoint of ``run_dir``; see ``restore``."""
    return restore(run_dir, None, env)


def load_policy(
    path, deterministic: Optional[bool] = True, env=None, step: Optional[int] = None
) -> Tuple[RCPOConfig, Callable]:
    """``(cfg, policy)`` of checkpoint ``step`` (default: the latest) of ``path`` (as ``restore``
    takes it) from its actor parameters and normaliser alone, as numpy arrays, without a trainer:
    ``policy(obs [..., obs_size], key=None) -> action [..., action_size]`` (jittable, normaliser
    applied; ``deterministic=False`` samples and needs ``key``; ``None``: as the run's
    evaluations, ``cfg.deterministic_eval``), see ``make_policy``."""
    import orbax.checkpoint as ocp

    def policy_args(metadata):  # the policy's part of the learner, as numpy arrays
        wanted = {"learner": {name: metadata.tree["learner"][name] for name in _POLICY_FIELDS}}
        numpy = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), wanted)
        return ocp.args.PyTreeRestore(wanted, restore_args=numpy, partial_restore=True)

    def read(folder, meta, cfg):
        if meta.get("members"):
            raise _error(folder, f": a sweep's, of {len(meta['members'])} members; load a member's from members/NAME")
        learner = _read_state(folder, policy_args)["learner"]
        try:
            mean = learner["normalizer"]["mean"]
            template = running_statistics.init_state(specs.Array(mean.shape, mean.dtype))
            normalizer = flax.serialization.from_state_dict(template, learner["normalizer"])
        except (KeyError, TypeError, ValueError) as error:
            raise _error(folder, f": no policy in its state ({type(error).__name__}: {error})") from None
        actor = LearnerState(learner["actor_params"], None, None, None, normalizer, None)
        mode = cfg.deterministic_eval if deterministic is None else deterministic
        return cfg, make_policy(cfg, actor, env=env, deterministic=mode)

    return _read(path, step, read)


def resume_config(saved: RCPOConfig, overrides: Mapping[str, Any], iteration: int) -> RCPOConfig:
    """The config a resumed run continues with: ``saved`` (the checkpoint's, at ``iteration``) plus
    the ``overrides`` (e.g. CLI flags; equal values ignored) of ``RESUMABLE_FIELDS`` only;
    ``ValueError`` naming every other field changed (both values) or if it ends before ``iteration``."""
    overrides = dict(overrides)
    if "env_kwargs" in overrides:  # merged over the saved ones, as over a preset's
        overrides["env_kwargs"] = merge_env_kwargs(saved.env_kwargs, overrides["env_kwargs"])

    def given(name, value):  # normalised (tuples, ...); invalid beside the saved values: not the saved value
        with contextlib.suppress(TypeError, ValueError):
            return getattr(saved.replace(**{name: value}), name)
        return value

    # Field by field first: a refused change is reported as such, not as a check it also breaks.
    changed = {n: given(n, v) for n, v in overrides.items() if given(n, v) != getattr(saved, n)}
    refused = [
        f"{n} (checkpoint {getattr(saved, n)!r}, given {v!r})" for n, v in changed.items() if n not in RESUMABLE_FIELDS
    ]
    if refused:
        raise ValueError(
            f"--resume: cannot change {', '.join(refused)}: these fields change the training math, so the resumed "
            f"run would not continue the saved one; only {', '.join(RESUMABLE_FIELDS)} (and run options such as "
            "--log-every) may change. Start a new run instead."
        )
    candidate = RCPOConfig.from_dict({**saved.to_dict(), **{n: overrides[n] for n in changed}})
    if candidate.num_iterations < iteration:
        raise ValueError(
            f"num_timesteps: {candidate.num_timesteps} gives {candidate.num_iterations} iterations, but the "
            f"checkpoint is at iteration {iteration} already"
        )
    return candidate


def check_same_run(run_dir, cfg: RCPOConfig) -> None:
    """Raises ``CheckpointError`` unless every checkpoint of ``run_dir`` and its ``config.json``
    hold ``cfg`` (up to ``RESUMABLE_FIELDS``): another run's files would mix logs and states."""
    run_dir, config = pathlib.Path(run_dir), pathlib.Path(run_dir) / "config.json"
    same = lambda values: {k: v for k, v in RCPOConfig.from_dict(values).to_dict().items() if k not in RESUMABLE_FIELDS}
    mine = same(cfg.to_dict())
    for where in [checkpoint_dir(run_dir) / str(k) for k in list_checkpoints(run_dir)] + [config] * config.exists():
        try:
            theirs = same(json.loads(where.read_text()) if where == config else read_meta(where).get("config", {}))
        except (OSError, TypeError, ValueError) as error:
            raise CheckpointError(
                f"{where}: unreadable or invalid ({error}); it should hold the run's config"
            ) from None
        differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        shown = ", ".join(
            f"{k} ({theirs.get(k)!r} there, {mine.get(k)!r} in the latest checkpoint)" for k in differ[:4]
        )
        if differ:
            raise CheckpointError(
                f"{run_dir}: {where} belongs to another run ({shown}); a resume would mix the two. "
                "Move the other run's files away"
            )


class CheckpointHook(Hook):
    """Saves the state at the first chunk end at or after each multiple of ``every`` iterations (0:
    only at the end), at the end and where a signal stopped the run, keeping the last ``keep``,
    with the ``run_options`` (``every``, ``keep``, ``log_every`` ...) for ``--resume``; a sweep's
    (``members``: their names) with the member names and failures."""

    all_processes = True  # a save of a multi-process state is collective (docs/performance.md)

    def __init__(self, every: int, keep: int = 3, log_every: Optional[int] = None, run_options=None, members=None):
        for name, value, least in (("checkpoint_every", every, 0), ("keep_checkpoints", keep, 1)):
            if value < least:
                raise ValueError(f"{name}: must be >= {least}, got {value}")
        self.every, self.keep, self.members, self.manager, self.last_saved = every, keep, members, None, 0
        self.run_options = {"checkpoint_every": every, "keep_checkpoints": keep}
        self.run_options.update({} if log_every is None else {"log_every": log_every}, **dict(run_options or {}))

    def on_start(self, ctx: RunContext, state) -> None:
        self.manager, self.last_saved = open_manager(ctx.run_dir, self.keep), iteration_of(state)

    def wants_state(self, iteration: int) -> bool:
        """Whether the state after ``iteration`` is saved: a sweep's runner then hands it over."""
        due = self.every and iteration // self.every > self.last_saved // self.every
        return bool(due or (stop_requested() is not None and iteration > self.last_saved))  # stopping: lose nothing

    def on_chunk(self, ctx: RunContext, state, rows, force: bool = False) -> None:
        # a chunk flagged non-finite never gets here (the runner raises first): earlier checkpoints stay
        if state is not None and (force or self.wants_state(iteration_of(state))):
            extra = None if self.members is None else {"members": list(self.members), "failures": list(ctx.failures)}
            save_checkpoint(self.manager, state, ctx.cfg, self.run_options, extra)
            self.last_saved = iteration_of(state)

    def on_end(self, ctx: RunContext, state, summary) -> None:
        self.on_chunk(ctx, state, None, force=iteration_of(state) > self.last_saved)
        self.on_failure(ctx, None)

    def on_failure(self, ctx: RunContext, error: Optional[Exception]) -> None:
        self.manager, manager = None, self.manager
        if manager is not None:
            manager.close()


def save_member_checkpoints(state, members: Sequence[Any], ctxs: Sequence[RunContext], out) -> None:
    """Each sweep member's state (``sweep.Member`` s: ``.index`` on the ``[M, ...]`` axis of
    ``state``, ``.name``; ``ctxs`` theirs) as a checkpoint of its own folder, for ``load_policy``;
    one that cannot be saved is reported to ``out``."""
    for m, ctx in zip(members, ctxs):
        with open_manager(ctx.run_dir, 1) as manager:
            try:
                member = jax.tree.map(lambda x: x[m.index], state)
                if iteration_of(member) not in manager.all_steps():  # else saved before a kill, resumed since
                    save_checkpoint(manager, member, ctx.cfg)
            except Exception as error:  # noqa: BLE001 - e.g. a non-finite member: the others still save
                print(f"checkpoints: {m.name} not saved ({error})", file=out, flush=True)
