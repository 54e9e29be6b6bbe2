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
from typing import Any, Dict, List, Optional, Sequence, Tuple

from rcpo_jax.host.checkpoints import CHECKPOINT_DIR, CheckpointError, checkpoint_dir, list_checkpoints
from rcpo_jax.host.results import ordered_columns  # the CsvLogger's column order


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


def _spans(iterations: Sequence[int]) -> str:
    """``1-3, 7`` of sorted ``iterations``."""
    spans: List[List[int]] = []
    for k in iterations:
        if spans and k == spans[-1][1] + 1:
            spans[-1][1] = k
        else:
            spans.append([k, k])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in spans)


def _csv_rows(path: pathlib.Path) -> Dict[int, Dict[str, Any]]:
    """``{iteration: row}`` of the complete rows of a ``metrics.csv`` (empty cells ``None``,
    numbers as floats, ``iteration`` an int); ``{}`` if it is missing or has no header."""
    if not path.exists():
        return {}
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if not header or "iteration" not in header:
            return {}
        rows = {}
        for cells in reader:
            if len(cells) != len(header):
                continue
            try:
                row = {name: (None if cell == "" else float(cell)) for name, cell in zip(header, cells)}
            except ValueError:
                continue
            row["iteration"] = int(row["iteration"])
            rows.setdefault(row["iteration"], row)
    return rows


def resume_logs(run_dir, iteration: int) -> Tuple[int, List[str]]:
    """``resume_run_logs`` of a run folder, or of each member of a sweep folder (``sweep.json``),
    whose notes name the member."""
    run_dir = pathlib.Path(run_dir)
    if not (run_dir / "sweep.json").exists():
        return resume_run_logs(run_dir, iteration)
    notes = []
    for member in json.loads((run_dir / "sweep.json").read_text())["members"]:
        notes += [
            f"{member['name']}: {note}" for note in resume_run_logs(run_dir / "members" / member["name"], iteration)[1]
        ]
    return iteration, notes


def resume_run_logs(run_dir, iteration: int) -> Tuple[int, List[str]]:
    """Makes ``metrics.jsonl`` hold exactly one row for each iteration 1 to ``iteration`` (the
    checkpoint a run resumes from), and ``metrics.csv`` too if the run has one, so the resumed
    run appends to a whole log.

    Rows after ``iteration`` are dropped (the resumed run writes them again), and so are lines
    that are not JSON rows (a line torn by a kill mid-write). Rows of iterations up to
    ``iteration`` that are missing or unreadable in one log are rebuilt from the other.

    Returns:
      ``(rows kept, notes)``: a note for each repair, to be said, never done silently.

    Raises:
      CheckpointError naming the iterations that neither log holds (nothing is changed then).
    """
    run_dir = pathlib.Path(run_dir)
    jsonl, table = run_dir / "metrics.jsonl", run_dir / "metrics.csv"
    rows: Dict[int, Dict[str, Any]] = {}
    unreadable = after = 0
    for line in jsonl.read_text().splitlines() if jsonl.exists() else []:
        try:
            row = json.loads(line)
            k = int(row["iteration"])
        except (ValueError, TypeError, KeyError):
            unreadable += 1
            continue
        if k > iteration:
            after += 1
        elif k >= 1:
            rows.setdefault(k, row)
    wanted = range(1, iteration + 1)
    from_csv = _csv_rows(table)
    missing = [k for k in wanted if k not in rows]
    notes = []
    if missing:
        lost = [k for k in missing if k not in from_csv]
        if lost:
            state = "is missing" if not jsonl.exists() else f"lacks iterations {_spans(missing)}"
            raise CheckpointError(
                f"{jsonl} {state} (the checkpoint is at iteration {iteration}) and {table.name} does not "
                f"hold iterations {_spans(lost)} either: the resumed run's log would have a gap. Restore "
                f"the log, or start a new run"
            )
        rows.update({k: from_csv[k] for k in missing})
        notes.append(f"{jsonl.name}: rebuilt iterations {_spans(missing)} from {table.name}")
    if unreadable:
        notes.append(f"{jsonl.name}: dropped {unreadable} unreadable line(s)")
    _atomic_write(jsonl, "".join(json.dumps(rows[k]) + "\n" for k in wanted))
    if table.exists() or from_csv:
        short = [k for k in wanted if k not in from_csv]
        if short:
            header = _csv_header(table) or ordered_columns(rows[1])
            _write_csv_rows(table, header, [rows[k] for k in wanted])
            notes.append(f"{table.name}: rebuilt iterations {_spans(short)} from {jsonl.name}")
        else:
            truncate_csv(table, iteration)
    return iteration, notes


def _csv_header(path: pathlib.Path) -> Optional[List[str]]:
    if not path.exists():
        return None
    with open(path, newline="") as f:
        header = next(csv.reader(f), None)
    return header if header and "iteration" in header else None


def _write_csv_rows(path: pathlib.Path, header: Optional[List[str]], rows: Sequence[Dict[str, Any]]) -> None:
    """``rows`` as ``path`` (atomically) under ``header``; empty cells for ``None``."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        if header:
            writer = csv.DictWriter(f, fieldnames=header, extrasaction="ignore", restval="")
            writer.writeheader()
            writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in rows)
    os.replace(tmp, path)


def _atomic_write(path: pathlib.Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


RUN_FILES = (
    "config.json",
    "metrics.jsonl",
    "metrics.csv",
    "summary.json",
    "eval.json",
    "sweep.json",
    "results.json",
    "results.csv",
    "groups.csv",
    "tensorboard",
    "plots",
    "members",
)
"""What a run or a sweep writes to its folder besides ``checkpoints/``: a new run refuses a
folder holding any of them (``check_fresh_run_dir``)."""


def check_fresh_run_dir(run_dir) -> None:
    """Raises ``CheckpointError`` if ``run_dir`` already holds another run's checkpoints or logs
    (``RUN_FILES``), naming what is there: a new run there would mix with them (``--resume``
    continues a run; else pick another ``--run-dir``)."""
    run_dir = pathlib.Path(run_dir)
    steps = list_checkpoints(run_dir)
    if steps:
        raise CheckpointError(
            f"{checkpoint_dir(run_dir)} already holds checkpoints (iterations "
            f"{steps}); continue that run with --resume {run_dir} or pick "
            "another --run-dir"
        )
    found = [name for name in RUN_FILES if os.path.lexists(run_dir / name)]
    if checkpoint_dir(run_dir).is_dir() and any(checkpoint_dir(run_dir).iterdir()):
        found.append(f"{CHECKPOINT_DIR}/ (no committed checkpoint)")
    if found:
        if run_dir.absolute() not in _HELD:  # a run that started meanwhile: it is in use, the reason
            check_run_dir_free(run_dir)
        raise CheckpointError(
            f"{run_dir} holds another run's files ({', '.join(found)}); a new run there would mix "
            "with them: pick another --run-dir (or move them away)"
        )


RUN_LOCK = "run.lock"
"""File of the run folder that a run, resume or sweep locks while it writes there."""
_HELD = set()  # the folders whose lock this process holds


class RunDirInUse(CheckpointError):
    """Another live process holds the run folder's lock; the message names the folder and it."""


def _lock_holder(run_dir: pathlib.Path) -> str:
    try:
        text = (run_dir / RUN_LOCK).read_text(errors="replace").strip()[:256]
    except OSError:
        text = ""
    return text or "another process"


def _in_use(run_dir: pathlib.Path) -> RunDirInUse:
    return RunDirInUse(
        f"{run_dir} is in use by {_lock_holder(run_dir)} (it holds the lock of the folder, {run_dir / RUN_LOCK}); "
        "wait for it to end or stop it, or pick another --run-dir"
    )


def _open_folder(run_dir: pathlib.Path) -> Optional[int]:
    try:
        return os.open(run_dir, os.O_RDONLY | os.O_DIRECTORY)
    except (FileNotFoundError, NotADirectoryError):
        return None


def check_run_dir_free(run_dir) -> None:
    """Raises ``RunDirInUse`` if a live process holds ``run_dir``'s lock; changes nothing on disk
    (the lock is tried and released at once). A lock file left by a process that died is free."""
    run_dir = pathlib.Path(run_dir)
    fd = _open_folder(run_dir)
    if fd is None:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise _in_use(run_dir) from None
    finally:
        os.close(fd)


class RunDirLock:
    """The exclusive lock of one run folder, held until ``release`` (or the process's end).

    An advisory ``flock`` on the folder itself, so deleting or replacing the file
    ``RUN_DIR/run.lock``, which names the holder (``pid N on HOST``), cannot release it: the
    kernel drops the lock only when its holder exits, however it dies (``kill -9`` included), so
    a lock left behind by a dead process never blocks a later run. It guards processes on one
    machine (and file systems whose ``flock`` spans machines).
    """

    def __init__(self, run_dir):
        self.run_dir = pathlib.Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.run_dir / RUN_LOCK
        fd = _open_folder(self.run_dir)
        if fd is None:
            raise CheckpointError(f"{self.run_dir}: not a folder")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise _in_use(self.run_dir) from None
        self._fd: Optional[int] = fd
        _HELD.add(self.run_dir.absolute())
        try:
            self.path.write_text(f"pid {os.getpid()} on {socket.gethostname()}\n")
        except BaseException:
            self.release()
            raise

    def release(self) -> None:
        """Deletes the lock file and drops the lock (in that order: a process that finds the
        folder free finds no stale holder named in it)."""
        if self._fd is not None:
            _HELD.discard(self.run_dir.absolute())
            try:
                self.path.unlink(missing_ok=True)
            except OSError:
                pass  # a read-only folder by now: the lock itself still goes
            finally:
                os.close(self._fd)  # closing the only descriptor drops the flock
                self._fd = None

    def __enter__(self) -> "RunDirLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()
