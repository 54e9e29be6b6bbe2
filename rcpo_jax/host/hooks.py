"""What the host loop (``runner.run_training``) hands to the code that watches a run: the
``RunContext`` and the ``Hook`` base class. Loggers, plots and checkpoints subclass ``Hook``
from here, so none of them imports the runner or the trainer."""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import pathlib
import signal
import sys
import threading
from typing import Any, Callable, Dict, List, Optional

from rcpo_jax.core.config import RCPOConfig

Row = Dict[str, Any]
"""One iteration's metrics: Python floats (``None`` for non-finite) plus ``iteration``,
``steps_this_run`` and ``wall_time``; an evaluated iteration's also ``evals.EVAL_METRICS``."""


STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))
"""The signals that stop a command with one line: Ctrl-C, ``kill``, and a closed terminal."""


FILE_SYSTEM_ERRNOS = tuple(
    getattr(errno, name)
    for name in ("ENOSPC", "EDQUOT", "EROFS", "EFBIG", "EACCES", "EPERM", "EIO")
    if hasattr(errno, name)
)
"""The errors a file system gives a run that cannot write (full, read-only, size-limited,
forbidden, failing): ``file_system_error`` makes each one line."""


def file_system_error(error: BaseException) -> Optional[str]:
    """One line for ``error`` if a ``FILE_SYSTEM_ERRNOS`` error caused it (it, or one along its
    chain of causes: orbax and tensorstore wrap them, some only in their message), else
    ``None``: ``cannot write PATH: REASON (ENAME)``."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, OSError) and error.errno in FILE_SYSTEM_ERRNOS:
            name = errno.errorcode.get(error.errno, "")
            path = error.filename if error.filename is not None else "the run folder"
            return f"cannot write {path}: {error.strerror} ({name})"
        text = str(error)
        for code in FILE_SYSTEM_ERRNOS:
            if os.strerror(code) in text:
                return f"{type(error).__name__}: {' '.join(text.split())[:300]} ({errno.errorcode.get(code, '')})"
        error = error.__cause__ or error.__context__
    return None


def run_command(prog: str, body: Callable[[], int], interrupted: str = "") -> int:
    """Runs a short command's ``body`` (``rcpo-eval``, ``rcpo-plot``: no safe point to wait for)
    and returns its exit status, each failure one line on stderr: a ``STOP_SIGNALS`` signal stops it at
    once, "PROG: interrupted by SIGNAME; INTERRUPTED", 128 + the signal; a file-system error
    (``file_system_error``), "PROG: error: LINE", 1. Anything else propagates."""
    previous = {}
    if threading.current_thread() is threading.main_thread():

        def interrupt(signum, frame):
            raise RunInterrupted(signum)

        previous = {signum: signal.signal(signum, interrupt) for signum in STOP_SIGNALS}
    try:
        return body()
    except (RunInterrupted, KeyboardInterrupt) as stop:
        stop = stop if isinstance(stop, RunInterrupted) else RunInterrupted(signal.SIGINT)
        print(f"{prog}: {stop}{'; ' + interrupted if interrupted else ''}", file=sys.stderr)
        return stop.exit_status
    except Exception as error:
        line = file_system_error(error)
        if line is None:
            raise
        print(f"{prog}: error: {line}", file=sys.stderr)
        return 1
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


class NonFiniteError(RuntimeError):
    """Training produced a non-finite value in a guarded part of an update (a loss, parameters,
    an optimizer state, lambda, the normaliser, ...: ``core.guard.GUARDED_NAMES``); the message
    names which."""


class RunInterrupted(Exception):
    """SIGINT, SIGTERM or SIGHUP stopped the run at a safe point (between chunks, nothing half-written);
    ``signum`` is the signal, ``iteration`` the last iteration done (None: before the first)."""

    def __init__(self, signum: int, iteration: Optional[int] = None):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum, self.iteration = signum, iteration

    @property
    def exit_status(self) -> int:  # as a shell reports a process killed by the signal (130, 143)
        return 128 + self.signum


_stop: Dict[str, Optional[int]] = {"signum": None}


def stop_requested() -> Optional[int]:
    """The signal that asked the run to stop (``stop_on_signals``), or ``None``."""
    return _stop["signum"]


@contextlib.contextmanager
def stop_on_signals(signums=STOP_SIGNALS):
    """While active, the first SIGINT, SIGTERM or SIGHUP only asks the run to stop (``stop_requested``):
    the host loop stops at its next safe point, after the chunk's logs and a checkpoint
    (``runner.run_training``, ``CheckpointHook``), rather than wherever the signal lands (a
    save, a log line). A second one raises ``RunInterrupted`` at once. Outside the main thread,
    where Python cannot take signals, it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        if _stop["signum"] is not None:
            raise RunInterrupted(signum)
        _stop["signum"] = signum

    previous = {signum: signal.signal(signum, handler) for signum in signums}
    _stop["signum"] = None
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)
        _stop["signum"] = None


@dataclasses.dataclass
class RunContext:
    """What hooks see: the config, the run folder, the trainer, timing so far and each member's
    failure (``"non-finite NAMES at update K"``, ``None`` while its updates are finite; one entry
    for a single run). ``train_seconds`` counts training since the compile, without the
    evaluations, which ``eval_seconds`` counts."""

    cfg: RCPOConfig
    run_dir: pathlib.Path
    trainer: Any
    compile_seconds: float = 0.0
    train_seconds: float = 0.0
    failures: List[Optional[str]] = dataclasses.field(default_factory=list)
    eval_seconds: float = 0.0

    @property
    def elapsed_seconds(self) -> float:
        """Seconds since the compile ended: training and evaluations."""
        return self.train_seconds + self.eval_seconds


class Hook:
    """Base class of run hooks; every method is optional.

    ``rows`` is the chunk's ``[chunk]`` list of ``Row`` s; in a run over a ``[members]`` axis
    (a sweep) it is the ``[members][chunk]`` list of each member's rows, and ``state`` is
    ``None`` in ``on_chunk`` (already donated to the next chunk).

    In a multi-process run only process 0 calls a hook (so logs and files are written once),
    unless its ``all_processes`` is true (checkpoints: every process saves its own shards).
    """

    all_processes = False

    def on_start(self, ctx: RunContext, state) -> None: ...

    def on_chunk(self, ctx: RunContext, state, rows: List[Row]) -> None: ...

    def on_end(self, ctx: RunContext, state, summary: Dict[str, Any]) -> None: ...

    def on_failure(self, ctx: RunContext, error: Exception) -> None: ...
