"""Checkpoints of the training state: a thin adapter over orbax's ``CheckpointManager``.

Each checkpoint is orbax's step folder ``RUN_DIR/checkpoints/<k>`` of iteration k with two items:
``state``, every array of the ``TrainState`` (a sweep's: its stacked ``[M, ...]`` state), and
``meta``, JSON with ``FORMAT_VERSION``, the config, the run options and the path, shape and dtype
of every leaf. orbax writes a step under a tmp name and renames it once complete, and its step
index counts committed steps only, so a kill mid-save leaves nothing that looks saved (the next
writer removes the tmp folder; pruned steps are renamed into ``_deleted`` before removal).
``restore`` rebuilds a run's state (``--resume``); ``load_policy`` restores the actor parameters
and the normaliser alone, without a trainer. A data-parallel state goes back onto the run's
mesh; in a multi-process run every process takes part in saves and restores. docs/runs.md has
the promises.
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
# Fields that must be finite to be saved: those the per-update guard checks, and the constant
# cost limit (the others are NaN by design until the first episode or estimate).
_MUST_BE_FINITE = tuple(f for _, fields in GUARDED_STATE_FIELDS for f in fields) + ("multiplier.cost_limit",)
_POLICY_FIELDS = ("normalizer", "actor_params", "average_actor_params")  # of the learner: all a policy reads


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or does not match this code; the message names it."""


class CheckpointVersionError(CheckpointError):
    """A checkpoint of another ``FORMAT_VERSION``; the message names both versions and the remedy."""


def checkpoint_dir(run_dir) -> pathlib.Path:
    """``RUN_DIR/checkpoints``."""
    return pathlib.Path(run_dir) / CHECKPOINT_DIR


def _steps(directory: pathlib.Path) -> List[int]:
    if not directory.is_dir():
        return []
    import orbax.checkpoint as ocp  # heavy: loaded on first use

    return sorted(m.step for m in ocp.path.step.standard_name_format().find_all(directory))


def list_checkpoints(run_dir) -> List[int]:
    """Sorted iterations of the committed checkpoints of ``run_dir`` (orbax's step index)."""
    return _steps(checkpoint_dir(run_dir))


def iteration_of(state) -> int:
    """The iteration of a ``TrainState``; of a sweep's stacked one, its members' furthest."""
    return int(np.max(parallel.host_value(state.iteration)))


def _locate(path) -> Tuple[pathlib.Path, Optional[int]]:
    """``(checkpoints folder, step or None)`` of a run folder, a checkpoints folder or one step's."""
    path = pathlib.Path(path)
    if (path / STATE_ITEM).is_dir() or (path / META_ITEM).is_dir():
        if not path.name.isdigit():
            raise CheckpointError(f"{path}: not a committed checkpoint (its folder is named by its iteration)")
        return path.parent, int(path.name)
    if path.is_dir() and not (path / CHECKPOINT_DIR).is_dir() and _steps(path):
        return path, None
    return checkpoint_dir(path), None


# ----- the pytree as orbax sees it -----


def _is_empty(leaf) -> bool:
    return math.prod(leaf.shape) == 0


def _without_empty(tree):
    """Zero-size leaves (MJX ``Data`` has some) as ``None``: orbax refuses them, and they hold no
    data, so ``_with_empty`` rebuilds them from their shapes."""
    return jax.tree.map(lambda x: None if _is_empty(x) else x, tree)


def _with_empty(abstract, restored):
    leaves, treedef = jax.tree.flatten(abstract)
    stored = iter(jax.tree.leaves(restored))
    # from a callback: works for a sharding spanning other processes' devices too
    empty = lambda a: jax.make_array_from_callback(a.shape, a.sharding, lambda i: np.zeros(a.shape, a.dtype)[i])
    return jax.tree.unflatten(treedef, [empty(a) if _is_empty(a) else next(stored) for a in leaves])


def leaf_specs(tree) -> List[List[Any]]:
    """``[[path, shape, dtype], ...]`` of every leaf (``jax.tree_util.keystr`` paths)."""
    return [
        [jax.tree_util.keystr(path), list(leaf.shape), str(np.dtype(leaf.dtype))]
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]
    ]


def abstract_state(trainer, device: Optional[jax.Device] = None, members: Optional[int] = None):
    """The ``TrainState`` of ``trainer`` (with ``members``: a sweep's, ``[members, ...]``) as
    ``ShapeDtypeStruct`` leaves placed explicitly, so a GPU's checkpoint restores on a CPU: on
    ``device`` (default: the first local one) or, for a data-parallel trainer, on its mesh."""
    if members is None:
        shapes = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    else:  # init vmapped over the members' keys, alphas, lambdas and learn flags
        one = lambda dtype, *shape: jax.ShapeDtypeStruct((members, *shape), dtype)
        shapes = jax.eval_shape(
            jax.vmap(trainer.init), one(jnp.uint32, 2), one(jnp.float32), one(jnp.float32), one(bool)
        )
    if device is None and getattr(trainer, "state_sharding", None) is not None:
        return jax.tree.map(
            lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh), shapes, trainer.state_sharding
        )
    sharding = jax.sharding.SingleDeviceSharding(device or jax.local_devices()[0])
    return jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sharding), shapes)


def nonfinite_fields(state) -> List[str]:
    """Paths of the ``TrainState`` fields (of ``_MUST_BE_FINITE``) holding a NaN or inf."""

    def finite(x) -> bool:  # one answer on every process, also for an array spanning other processes
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            everywhere = parallel.replicated(x.sharding.mesh)
            return bool(parallel.host_value(jax.jit(lambda a: jnp.all(jnp.isfinite(a)), out_shardings=everywhere)(x)))
        return bool(np.all(np.isfinite(jax.device_get(x))))

    floats = lambda name: (
        x for x in jax.tree.leaves(state_field(state, name)) if jnp.issubdtype(jnp.result_type(x), jnp.floating)
    )
    return [name for name in _MUST_BE_FINITE if not all(finite(x) for x in floats(name))]


# ----- orbax's stray output -----


class _WriteErrorLogFilter(logging.Filter):
    """Drops the tracebacks orbax's writer threads log for a write that failed for a file-system
    reason: the save re-raises it and the run reports it in one line. Once a save failed
    (``after_failure``) also any traceback raised in orbax or tensorstore code, which their
    threads log while the run ends; every other record still reaches the process's handlers."""

    after_failure = False

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        if error is None:
            return True
        files, seen = [record.pathname], set()  # where it was logged, and raised along its chain
        while error is not None and id(error) not in seen:
            seen.add(id(error))
            files += [frame.f_code.co_filename for frame, _ in traceback.walk_tb(error.__traceback__)]
            error = error.__cause__ or error.__context__
        io = any({"orbax", "tensorstore"} & set(pathlib.PurePath(f).parts) for f in files)
        return not (self.after_failure and io) and file_system_error(record.exc_info[1]) is None


_WRITE_ERROR_LOGS = _WriteErrorLogFilter()


@contextlib.contextmanager
def _quiet_io(write: bool):
    """Around an orbax save or restore. One that fails leaves tensorstore I/O pending, whose
    results later reach orbax's closed event loop ("RuntimeError: Event loop is closed", through
    ``sys.unraisablehook`` or ``threading.excepthook``) beside the run's one-line error: those are
    silenced, for good after a failure, as are the writer threads' logged tracebacks of a save."""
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


# ----- writing -----


def open_manager(run_dir, keep: int):
    """A synchronous orbax ``CheckpointManager`` on ``RUN_DIR/checkpoints`` keeping the last
    ``keep`` checkpoints; it removes tmp folders left by killed saves."""
    import orbax.checkpoint as ocp  # heavy: loaded on first use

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


def save_checkpoint(
    manager, state, cfg: RCPOConfig, run_options: Optional[Mapping[str, Any]] = None, extra: Optional[Mapping] = None
) -> pathlib.Path:
    """Atomically writes ``state`` (a ``TrainState``) and ``cfg`` as checkpoint ``iteration_of(state)``;
    ``run_options`` (what ``--resume`` keeps) and ``extra`` go into its metadata.

    Raises:
      NonFiniteError if a learned quantity of ``state`` is NaN or inf (nothing is written).
    """
    import orbax.checkpoint as ocp

    iteration = iteration_of(state)
    bad = nonfinite_fields(state)
    if bad:
        raise NonFiniteError(
            f"non-finite {', '.join(bad)} in the state of update {iteration}; not checkpointed, the previous "
            "checkpoints are kept"
        )
    versions = {}
    for package in ("jax", "jaxlib", "brax", "mujoco-mjx", "flax", "optax", "orbax-checkpoint"):
        with contextlib.suppress(md.PackageNotFoundError):
            versions[package] = md.version(package)
    meta = {
        "format": FORMAT_VERSION,
        "iteration": iteration,
        "env_steps": iteration * cfg.env_steps_per_iteration,
        "config": cfg.to_dict(),
        "leaves": leaf_specs(state),
        "versions": versions,
        "run_options": dict(run_options or {}),
        **dict(extra or {}),
    }
    items = {STATE_ITEM: ocp.args.StandardSave(_without_empty(state)), META_ITEM: ocp.args.JsonSave(meta)}
    with _quiet_io(write=True):
        saved = manager.save(iteration, args=ocp.args.Composite(**items))
        if saved:
            manager.wait_until_finished()
    directory = pathlib.Path(manager.directory)
    if not saved:
        raise CheckpointError(
            f"checkpoint {directory / str(iteration)}: orbax skipped the save (one at or after it exists)"
        )
    if parallel.is_main_process():
        shutil.rmtree(directory / _TRASH, ignore_errors=True)  # pruned steps, already renamed away
    return directory / str(iteration)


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
        found = meta.get("format")
    except (OSError, ValueError, AttributeError) as error:
        raise CheckpointError(f"checkpoint {path}: cannot read its metadata {meta_file}: {error}") from None
    if found != FORMAT_VERSION:
        remedy = f"retrain with this version, or resume and evaluate it with rcpo-jax {WRITTEN_BY.get(found, '< 1.0')}"
        if isinstance(found, int) and found > FORMAT_VERSION:
            remedy = "use the newer rcpo-jax that wrote it"
        raise CheckpointVersionError(
            f"checkpoint {path}: format version {found!r}, this rcpo-jax reads version {FORMAT_VERSION}; {remedy}"
        )
    return meta


def _resolve(path, step: Optional[int]) -> Tuple[pathlib.Path, List[int]]:
    """``(folder, the other steps)`` of checkpoint ``step`` (default: the one ``path`` names, else
    the latest) of ``path``: a run folder, its checkpoints folder or one checkpoint's folder."""
    directory, named = _locate(path)
    steps = _steps(directory)
    if not steps:
        raise CheckpointError(f"no checkpoint in {directory}")
    step = steps[-1] if step is None and named is None else named if step is None else step
    if step not in steps:
        raise CheckpointError(f"checkpoint {directory / str(step)} does not exist; available iterations: {steps}")
    return directory / str(step), [s for s in steps if s != step]


def _falling_back(path, step: Optional[int], read: Callable[[pathlib.Path, Dict[str, Any], RCPOConfig], Any]):
    """``read(folder, metadata, config)`` of the checkpoint ``_resolve`` finds, its error naming
    the earlier checkpoints to fall back on."""
    folder, others = _resolve(path, step)
    try:
        meta = read_meta(folder)
        if meta.get("iteration") != int(folder.name):
            raise CheckpointError(
                f"checkpoint {folder}: its metadata says iteration {meta.get('iteration')!r}, not {folder.name} "
                f"(a renamed or copied folder?); name it {meta.get('iteration')} or move it away"
            )
        try:
            cfg = RCPOConfig.from_dict(meta["config"])
        except (KeyError, TypeError, ValueError) as error:
            raise CheckpointError(f"checkpoint {folder}: invalid config in its metadata: {error}") from None
        return read(folder, meta, cfg)
    except CheckpointVersionError:
        raise  # the run's other checkpoints are of the same version
    except CheckpointError as error:
        if not others:
            raise
        raise CheckpointError(
            f"{error}; earlier checkpoints: {others} (move {folder} away to resume from {others[-1]})"
        ) from None


def _read_state(folder: pathlib.Path, state_args: Callable) -> Any:
    """orbax's restore of ``folder``'s state item as ``state_args`` (or ``state_args(its metadata)``)
    say; ``CheckpointError`` if its files are damaged."""
    import orbax.checkpoint as ocp

    handlers = {STATE_ITEM: ocp.PyTreeCheckpointHandler(), META_ITEM: ocp.JsonCheckpointHandler()}
    options = ocp.CheckpointManagerOptions(create=False, lightweight_initialize=True, enable_async_checkpointing=False)
    with _quiet_io(write=False):
        manager = ocp.CheckpointManager(folder.parent.absolute(), item_handlers=handlers, options=options)
        try:
            args = (
                state_args(manager.item_metadata(int(folder.name))[STATE_ITEM]) if callable(state_args) else state_args
            )
            return manager.restore(int(folder.name), args=ocp.args.Composite(**{STATE_ITEM: args}))[STATE_ITEM]
        except Exception as error:  # orbax/tensorstore raise many types for damaged files
            raise CheckpointError(
                f"checkpoint {folder} is damaged or truncated and cannot be restored "
                f"({type(error).__name__}: {(str(error).strip().splitlines() or [''])[0][:300]})"
            ) from None
        finally:
            manager.close()


def restore(path, step: Optional[int] = None, env=None, single_device: bool = False) -> Tuple[RCPOConfig, Any]:
    """``(cfg, state)`` of checkpoint ``step`` (default: the latest) of ``path`` (a run folder,
    its checkpoints folder or one checkpoint's folder), bit-identical to the state saved.

    ``env``: the unbatched env if it is not buildable from the saved config (custom envs).
    ``single_device``: place a data-parallel run's state on the default device (to evaluate it
    on a smaller machine), rather than on a mesh like its own (to resume it). A sweep's
    checkpoint gives its stacked ``[M, ...]`` state.

    Raises:
      CheckpointError naming the folder if there is no checkpoint, or it is truncated, damaged,
      foreign or of another layout (with the other checkpoints to fall back on). Nothing on disk
      is modified.
    """
    return _falling_back(
        path, step, lambda folder, meta, cfg: (cfg, _restore_state(folder, meta, cfg, env, single_device))
    )


def _restore_state(folder: pathlib.Path, meta: Dict[str, Any], cfg: RCPOConfig, env, single_device: bool):
    import orbax.checkpoint as ocp

    try:
        trainer = make_trainer(cfg.replace(num_devices=1) if single_device else cfg, env)
    except ValueError as error:  # e.g. fewer devices here than the run used
        raise CheckpointError(f"checkpoint {folder}: cannot place its state here: {error}") from None
    target = abstract_state(trainer, members=len(meta["members"]) if meta.get("members") else None)
    saved, expected = (
        {p: (tuple(s), d) for p, s, d in leaves} for leaves in (meta.get("leaves", []), leaf_specs(target))
    )
    problems = [f"{p}: missing from the checkpoint" for p in expected if p not in saved]
    problems += [f"{p}: in the checkpoint but not in this code's TrainState" for p in saved if p not in expected]
    problems += [
        f"{p}: saved {saved[p][1]}{list(saved[p][0])}, expected {e[1]}{list(e[0])}"
        for p, e in expected.items()
        if p in saved and saved[p] != e
    ]
    if problems:
        shown = "; ".join(problems[:5]) + (f"; ... ({len(problems)} in all)" if len(problems) > 5 else "")
        raise CheckpointError(f"checkpoint {folder} does not match the TrainState of its config: {shown}")
    item = _without_empty(target)
    args = ocp.args.PyTreeRestore(item, restore_args=ocp.checkpoint_utils.construct_restore_args(item))
    state = _with_empty(target, _read_state(folder, args))
    if iteration_of(state) != meta["iteration"]:
        raise CheckpointError(
            f"checkpoint {folder}: its state is at iteration {iteration_of(state)}, its metadata says "
            f"{meta['iteration']}"
        )
    return state


def restore_latest(run_dir, env=None) -> Tuple[RCPOConfig, Any]:
    """``(cfg, state)`` of the latest checkpoint of ``run_dir``; see ``restore``."""
    return restore(run_dir, None, env)


def load_policy(path, deterministic: bool = True, env=None, step: Optional[int] = None) -> Tuple[RCPOConfig, Callable]:
    """The trained policy of checkpoint ``step`` (default: the latest) of ``path`` (as ``restore``
    takes it), from its actor parameters and observation normaliser alone: no trainer is built
    and nothing is placed on a device, so any run's checkpoint loads on any machine.

    Returns:
      ``(cfg, policy)`` with ``policy(obs [..., obs_size], key=None) -> action`` (jittable,
      normaliser applied; ``deterministic=False`` samples and needs ``key``), see ``make_policy``.
    """
    import orbax.checkpoint as ocp

    def read(folder, meta, cfg):
        if meta.get("members"):
            raise CheckpointError(
                f"checkpoint {folder}: a sweep's, of {len(meta['members'])} members; "
                "load a member's policy from its folder members/NAME"
            )

        def partial(metadata):  # the policy's part of the learner, as numpy arrays
            wanted = {"learner": {name: metadata.tree["learner"][name] for name in _POLICY_FIELDS}}
            numpy = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), wanted)
            return ocp.args.PyTreeRestore(wanted, restore_args=numpy, partial_restore=True)

        try:
            learner = _read_state(folder, partial)["learner"]
            mean = learner["normalizer"]["mean"]
            template = running_statistics.init_state(specs.Array(mean.shape, mean.dtype))
            normalizer = flax.serialization.from_state_dict(template, learner["normalizer"])
        except (KeyError, TypeError, ValueError) as error:
            raise CheckpointError(
                f"checkpoint {folder}: no policy in its state ({type(error).__name__}: {error})"
            ) from None
        policy_only = LearnerState(
            learner["actor_params"], None, None, None, normalizer, None, learner["average_actor_params"]
        )
        return cfg, make_policy(cfg, policy_only, env=env, deterministic=deterministic)

    return _falling_back(path, step, read)


# ----- resuming -----


def resume_config(saved: RCPOConfig, overrides: Mapping[str, Any], iteration: int) -> RCPOConfig:
    """The config a resumed run continues with: ``saved`` (the checkpoint's, at ``iteration``)
    plus the ``overrides`` (e.g. CLI flags; equal values ignored) of ``RESUMABLE_FIELDS`` only.

    Raises:
      ValueError naming every field that would change the math (with saved and given values),
      or if the new ``num_timesteps`` ends the run before ``iteration``.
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
            f"--resume: cannot change {details}: these fields change the training math, so the resumed run "
            f"would not continue the saved one; only {', '.join(RESUMABLE_FIELDS)} (and run options such as "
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
    hold ``cfg`` (up to ``RESUMABLE_FIELDS``): checkpoints copied from another run, or a folder
    of two runs, would mix their logs and states."""
    run_dir = pathlib.Path(run_dir)
    same = lambda values: {k: v for k, v in values.items() if k not in RESUMABLE_FIELDS}
    mine = same(cfg.to_dict())
    sources = [(checkpoint_dir(run_dir) / str(step), None) for step in list_checkpoints(run_dir)]
    sources += [(run_dir / "config.json", run_dir / "config.json")] if (run_dir / "config.json").exists() else []
    for where, config_file in sources:
        try:
            values = read_meta(where).get("config", {}) if config_file is None else json.loads(config_file.read_text())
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
    ``keep``, ``log_every`` (if given) and the other ``run_options``, for ``--resume``; a sweep's
    (``members``: their names) its stacked state, the member names and their failures.

    A chunk whose metrics flag a non-finite update never reaches ``on_chunk`` (the runner raises
    first), so a failing run saves nothing more and its earlier checkpoints stay as they were.
    """

    all_processes = True  # a save of a multi-process state is collective (docs/performance.md)

    def __init__(self, every: int, keep: int = 3, log_every: Optional[int] = None, run_options=None, members=None):
        if every < 0:
            raise ValueError(f"checkpoint_every: must be >= 0, got {every}")
        if keep < 1:
            raise ValueError(f"keep_checkpoints: must be >= 1, got {keep}")
        self.every, self.keep, self.members = every, keep, members
        self.run_options = {"checkpoint_every": every, "keep_checkpoints": keep}
        self.run_options.update({} if log_every is None else {"log_every": log_every}, **dict(run_options or {}))
        self.manager, self.last_saved, self.saved = None, 0, []

    def on_start(self, ctx: RunContext, state) -> None:
        self.manager = open_manager(ctx.run_dir, self.keep)
        self.last_saved = iteration_of(state)

    def wants_state(self, iteration: int) -> bool:
        """Whether the state after ``iteration`` is saved: a sweep's runner then hands it over."""
        due = self.every and iteration // self.every > self.last_saved // self.every
        return bool(due or (stop_requested() is not None and iteration > self.last_saved))  # stopping: lose nothing

    def _save(self, ctx: RunContext, state) -> None:
        extra = None if self.members is None else {"members": list(self.members), "failures": list(ctx.failures)}
        save_checkpoint(self.manager, state, ctx.cfg, self.run_options, extra)
        self.last_saved = iteration_of(state)
        self.saved.append(self.last_saved)

    def on_chunk(self, ctx: RunContext, state, rows) -> None:
        if state is not None and self.wants_state(iteration_of(state)):
            self._save(ctx, state)

    def on_end(self, ctx: RunContext, state, summary) -> None:
        if iteration_of(state) > self.last_saved:
            self._save(ctx, state)
        self.on_failure(ctx, None)

    def on_failure(self, ctx: RunContext, error: Optional[Exception]) -> None:
        if self.manager is not None:
            self.manager, manager = None, self.manager
            manager.close()


def save_member_checkpoints(state, members: Sequence[Any], ctxs: Sequence[RunContext], out) -> None:
    """Each sweep member's state as a checkpoint of its own folder (``sweep.Member`` s: ``.index``
    on the vmapped axis of ``state`` and ``.name``; ``ctxs`` their contexts, in the same order),
    for ``load_policy`` of a member folder; one that cannot be saved is reported to ``out``."""
    for m, ctx in zip(members, ctxs):
        manager = open_manager(ctx.run_dir, 1)
        try:
            member = jax.tree.map(lambda x: x[m.index], state)
            if iteration_of(member) not in manager.all_steps():  # else saved before a kill, resumed since
                save_checkpoint(manager, member, ctx.cfg)
        except Exception as error:  # noqa: BLE001 - e.g. a non-finite member: the others still save
            print(f"checkpoints: {m.name} not saved ({error})", file=out, flush=True)
        finally:
            manager.close()
