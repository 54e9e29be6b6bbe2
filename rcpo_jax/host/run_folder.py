"""The run folder: its lock, the check that a new run starts in a fresh folder, and the
truncation of its logs when a run resumes from a checkpoint.

A run folder holds one run: ``config.json``, the metric logs, ``checkpoints/``, plots and
``summary.json``. While a run, a resume or a sweep writes there it holds the folder's lock
(``RunDirLock``); docs/runs.md has the promises.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import io
import json
import os
import pathlib
import socket
from typing import Any, Dict, List, Optional, Sequence, Tuple

from rcpo_jax.host.checkpoints import CHECKPOINT_DIR, CheckpointError, checkpoint_dir, list_checkpoints
from rcpo_jax.host.results import ordered_columns  # the CsvLogger's column order


def _atomic_write(path: pathlib.Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _jsonl_rows(path: pathlib.Path) -> Tuple[Dict[int, Tuple[str, Dict[str, Any]]], int]:
    # ({iteration: (line, row)} of the first row of each iteration, lines that are no row)
    rows, unreadable = {}, 0
    for line in path.read_text().splitlines() if path.exists() else []:
        try:
            row = json.loads(line)
            rows.setdefault(int(row["iteration"]), (line, row))
        except (ValueError, TypeError, KeyError):
            unreadable += 1  # e.g. a line torn by a kill mid-write
    return rows, unreadable


def _csv_table(path: pathlib.Path) -> Tuple[Optional[List[str]], Dict[int, str], Dict[int, Dict[str, Any]]]:
    # (header, {iteration: line}, {iteration: row}) of the complete rows of a CSV log; the rows of
    # numbers only (empty cells None, iteration an int): the others cannot be rebuilt as JSON rows
    lines = path.read_text().splitlines() if path.exists() else []
    header = next(csv.reader(lines[:1]), None)
    if not header or "iteration" not in header:
        return None, {}, {}
    column, kept, rows = header.index("iteration"), {}, {}
    for line in lines[1:]:
        cells = next(csv.reader([line]), [])
        with contextlib.suppress(ValueError):
            if len(cells) == len(header):
                k = int(float(cells[column]))
                kept.setdefault(k, line)
                row = {n: None if c == "" else float(c) for n, c in zip(header, cells)}
                rows.setdefault(k, {**row, "iteration": k})
    return header, kept, rows


def truncate_metrics(path, iteration: int) -> int:
    """Drops the rows of the JSON-lines log ``path`` after ``iteration`` (and torn lines),
    atomically, so a resumed run appends without duplicates; returns the rows kept (a missing
    file is created empty)."""
    path = pathlib.Path(path)
    kept = [line for k, (line, _) in sorted(_jsonl_rows(path)[0].items()) if k <= iteration]
    _atomic_write(path, "".join(line + "\n" for line in kept))
    return len(kept)


def truncate_csv(path, iteration: int) -> int:
    """``truncate_metrics`` for a CSV log with an ``iteration`` column (``metrics.csv``): keeps the
    header and the complete rows up to ``iteration``; returns the rows kept (0 if missing)."""
    path = pathlib.Path(path)
    if not path.exists() or not path.read_text().strip():
        return 0
    header, lines, _ = _csv_table(path)
    if header is None:
        raise CheckpointError(f"{path}: no 'iteration' column; cannot drop rows after {iteration}")
    kept = [line for k, line in sorted(lines.items()) if k <= iteration]
    _atomic_write(path, path.read_text().splitlines()[0] + "\n" + "".join(line + "\n" for line in kept))
    return len(kept)


def _spans(iterations: Sequence[int]) -> str:
    """``1-3, 7`` of sorted ``iterations``."""
    spans: List[List[int]] = []
    for k in iterations:
        if spans and k == spans[-1][1] + 1:
            spans[-1][1] = k
        else:
            spans.append([k, k])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in spans)


def resume_logs(run_dir, iteration: int) -> Tuple[int, List[str]]:
    """Makes ``metrics.jsonl`` (and ``metrics.csv`` if the run has one) of a run folder, or of each
    member of a sweep folder (``sweep.json``), hold exactly one row for each iteration 1 to
    ``iteration`` (the checkpoint resumed from): later rows and lines that are no row (torn by a
    kill) are dropped, rows missing in one log rebuilt from the other. Returns ``(iteration,
    notes)``, a note for each repair (naming the member), to be said; ``CheckpointError`` naming
    the iterations that neither log holds (nothing is changed then)."""
    run_dir = pathlib.Path(run_dir)
    if (run_dir / "sweep.json").exists():
        members = [m["name"] for m in json.loads((run_dir / "sweep.json").read_text())["members"]]
        notes = [(m, resume_logs(run_dir / "members" / m, iteration)[1]) for m in members]
        return iteration, [f"{m}: {note}" for m, said in notes for note in said]
    jsonl, table = run_dir / "metrics.jsonl", run_dir / "metrics.csv"
    (rows, unreadable), (header, _, from_csv) = _jsonl_rows(jsonl), _csv_table(table)
    wanted, notes = range(1, iteration + 1), []
    missing = [k for k in wanted if k not in rows]
    lost = [k for k in missing if k not in from_csv]
    if lost:
        state = "is missing" if not jsonl.exists() else f"lacks iterations {_spans(missing)}"
        raise CheckpointError(
            f"{jsonl} {state} (the checkpoint is at iteration {iteration}) and {table.name} does not hold "
            f"iterations {_spans(lost)} either: the resumed run's log would have a gap. Restore the log, or start "
            "a new run"
        )
    if missing:
        notes.append(f"{jsonl.name}: rebuilt iterations {_spans(missing)} from {table.name}")
    if unreadable:
        notes.append(f"{jsonl.name}: dropped {unreadable} unreadable line(s)")
    full = {k: rows[k][1] if k in rows else from_csv[k] for k in wanted}
    _atomic_write(jsonl, "".join(json.dumps(full[k]) + "\n" for k in wanted))
    short = [k for k in wanted if k not in from_csv]
    if table.exists() and not short:
        truncate_csv(table, iteration)
    elif table.exists() or from_csv:
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=header or ordered_columns(full[1]), extrasaction="ignore", restval="")
        writer.writeheader()
        writer.writerows({k: "" if v is None else v for k, v in full[i].items()} for i in wanted)
        _atomic_write(table, out.getvalue())
        notes.append(f"{table.name}: rebuilt iterations {_spans(short)} from {jsonl.name}")
    return iteration, notes


RUN_FILES = (
    *("config.json", "metrics.jsonl", "metrics.csv", "summary.json", "eval.json", "sweep.json"),
    *("results.json", "results.csv", "groups.csv", "tensorboard", "plots", "members"),
)
"""What a run or a sweep writes to its folder besides ``checkpoints/``: a new run refuses a
folder holding any of them (``check_fresh_run_dir``)."""
RUN_LOCK = "run.lock"
"""File of the run folder that a run, resume or sweep locks while it writes there."""
_HELD = set()  # the folders whose lock this process holds


class RunDirInUse(CheckpointError):
    """Another live process holds the run folder's lock; the message names the folder and it."""


def check_fresh_run_dir(run_dir) -> None:
    """Raises ``CheckpointError`` if ``run_dir`` already holds another run's checkpoints or logs
    (``RUN_FILES``), naming what is there (``--resume`` continues a run; else another ``--run-dir``)."""
    run_dir = pathlib.Path(run_dir)
    steps = list_checkpoints(run_dir)
    if steps:
        raise CheckpointError(
            f"{checkpoint_dir(run_dir)} already holds checkpoints (iterations {steps}); continue that run with "
            f"--resume {run_dir} or pick another --run-dir"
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


def _lock(run_dir: pathlib.Path) -> Optional[int]:
    # a descriptor of the folder holding its flock (None: no such folder); RunDirInUse if another holds it
    try:
        fd = os.open(run_dir, os.O_RDONLY | os.O_DIRECTORY)
    except (FileNotFoundError, NotADirectoryError):
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return fd
    except BlockingIOError:
        os.close(fd)
    try:
        holder = (run_dir / RUN_LOCK).read_text(errors="replace").strip()[:256]
    except OSError:
        holder = ""
    raise RunDirInUse(
        f"{run_dir} is in use by {holder or 'another process'} (it holds the lock of the folder, "
        f"{run_dir / RUN_LOCK}); wait for it to end or stop it, or pick another --run-dir"
    )


def check_run_dir_free(run_dir) -> None:
    """Raises ``RunDirInUse`` if a live process holds ``run_dir``'s lock; changes nothing on disk
    (the lock is tried and released at once). A lock file left by a process that died is free."""
    fd = _lock(pathlib.Path(run_dir))
    if fd is not None:
        os.close(fd)


class RunDirLock:
    """The exclusive lock of one run folder, held until ``release`` (or the process's end).

    An advisory ``flock`` on the folder itself, so deleting or replacing ``RUN_DIR/run.lock`` (it
    names the holder, ``pid N on HOST``) cannot release it; the kernel drops it when its holder
    exits, ``kill -9`` included. It guards processes on one machine (and file systems whose
    ``flock`` spans machines).
    """

    def __init__(self, run_dir):
        self.run_dir = pathlib.Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path, self._fd = self.run_dir / RUN_LOCK, _lock(self.run_dir)
        if self._fd is None:
            raise CheckpointError(f"{self.run_dir}: not a folder")
        _HELD.add(self.run_dir.absolute())
        try:
            self.path.write_text(f"pid {os.getpid()} on {socket.gethostname()}\n")
        except BaseException:
            self.release()
            raise

    def release(self) -> None:
        """Deletes the lock file, then drops the lock: a process that finds the folder free finds
        no stale holder named in it."""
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
