"""The run folder: its lock, the check that a new run starts in a fresh folder, and the
truncation of its logs when a run resumes from a checkpoint.

A run folder holds one run: ``config.json``, the metric logs, ``checkpoints/`` (``checkpoints``),
plots and ``summary.json``. While a run, a resume or a sweep writes there it holds the folder's
lock (``RunDirLock``), which is removed when it ends; docs/runs.md has the promises.
"""

from __future__ import annotations

import csv
import fcntl
import json
import os
import pathlib
import socket
from typing import Optional

from rcpo_jax.host.checkpoints import CheckpointError, checkpoint_dir, list_checkpoints


def truncate_metrics(path, iteration: int) -> int:
    """Drops the rows of the JSON-lines log ``path`` after ``iteration`` (and a torn last line),
    atomically (tmp file + ``os.replace``), so a resumed run appends without duplicates.

    Returns:
      The number of rows kept. A missing file is created empty.
    """
    path = pathlib.Path(path)
    kept = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue  # a line torn by a kill mid-write
            if row.get("iteration") is not None and row["iteration"] <= iteration:
                kept.append(line)
    _atomic_write(path, "".join(line + "\n" for line in kept))
    return len(kept)


def truncate_csv(path, iteration: int) -> int:
    """``truncate_metrics`` for a CSV log with an ``iteration`` column (``metrics.csv``): keeps
    the header and the complete rows up to ``iteration``. Returns the rows kept (0 if missing)."""
    path = pathlib.Path(path)
    if not path.exists():
        return 0
    lines = path.read_text().splitlines()
    if not lines:
        return 0
    header = next(csv.reader([lines[0]]))
    if "iteration" not in header:
        raise CheckpointError(f"{path}: no 'iteration' column; cannot drop rows after {iteration}")
    column = header.index("iteration")
    kept = [lines[0]]
    for line in lines[1:]:
        cells = next(csv.reader([line]), [])
        try:
            complete = len(cells) == len(header) and float(cells[column]) <= iteration
        except ValueError:
            complete = False
        if complete:
            kept.append(line)
    _atomic_write(path, "".join(line + "\n" for line in kept))
    return len(kept) - 1


def _atomic_write(path: pathlib.Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def check_fresh_run_dir(run_dir) -> None:
    """Raises ``CheckpointError`` if ``run_dir`` already holds checkpoints: a new run there would
    mix with them (pass ``--resume`` to continue it instead)."""
    steps = list_checkpoints(run_dir)
    if steps:
        raise CheckpointError(
            f"{checkpoint_dir(run_dir)} already holds checkpoints (iterations "
            f"{steps}); continue that run with --resume {run_dir} or pick "
            "another --run-dir"
        )


RUN_LOCK = "run.lock"
"""File of the run folder that a run, resume or sweep locks while it writes there."""


class RunDirInUse(CheckpointError):
    """Another live process holds the run folder's lock; the message names the folder and it."""


def _lock_holder(fd: int) -> str:
    text = os.pread(fd, 256, 0).decode(errors="replace").strip()
    return text or "another process"


def _in_use(run_dir: pathlib.Path, fd: int) -> RunDirInUse:
    return RunDirInUse(
        f"{run_dir} is in use by {_lock_holder(fd)} (it holds {run_dir / RUN_LOCK}); "
        "wait for it to end or stop it, or pick another --run-dir"
    )


def check_run_dir_free(run_dir) -> None:
    """Raises ``RunDirInUse`` if a live process holds ``run_dir``'s lock; changes nothing on disk
    (the lock is tried and released at once). A lock file left by a process that died is free."""
    run_dir = pathlib.Path(run_dir)
    try:
        fd = os.open(run_dir / RUN_LOCK, os.O_RDONLY)
    except (FileNotFoundError, NotADirectoryError):
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise _in_use(run_dir, fd) from None
    finally:
        os.close(fd)


class RunDirLock:
    """The exclusive lock of one run folder, held until ``release`` (or the process's end).

    An advisory ``flock`` on ``RUN_DIR/run.lock``, which names its holder (``pid N on HOST``):
    the kernel drops the lock when its holder exits, however it dies (``kill -9`` included), so
    a file left behind by a dead process never blocks a later run. ``release`` deletes the file
    while still holding the lock. A process that opened the file just before that deletion
    then holds a lock on a file no longer in the folder, so after locking each process checks
    that the file it locked is the one at the path, and starts again if not. It guards
    processes on one machine (and file systems whose ``flock`` spans machines).
    """

    def __init__(self, run_dir):
        self.run_dir = pathlib.Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.run_dir / RUN_LOCK
        self._fd: Optional[int] = None
        while self._fd is None:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                error = _in_use(self.run_dir, fd)
                os.close(fd)
                raise error from None
            if _is_file_at(fd, self.path):
                self._fd = fd
            else:  # released (and deleted) by its holder between our open and our lock
                os.close(fd)
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)

    def release(self) -> None:
        """Deletes the lock file and drops the lock (in that order: see the class docstring)."""
        if self._fd is not None:
            try:
                if _is_file_at(self._fd, self.path):
                    self.path.unlink()
            finally:
                os.close(self._fd)  # closing the only descriptor drops the flock
                self._fd = None

    def __enter__(self) -> "RunDirLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _is_file_at(fd: int, path: pathlib.Path) -> bool:
    """Whether the open file ``fd`` is the file now at ``path`` (same device and inode)."""
    try:
        on_disk = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(fd)
    return (held.st_dev, held.st_ino) == (on_disk.st_dev, on_disk.st_ino)
