"""Readers of run folders, what a run or a sweep wrote back as arrays (no JAX, no plotting): a
run's metrics as ``{name: [num_iterations]}`` arrays (``read_jsonl``, ``load_metrics``),
TensorBoard event files without TensorBoard installed (``read_tensorboard_scalars``), a sweep
folder, or several of the same settings over other seeds pooled, as members and their metrics
(``load_sweep``, ``load_pooled_sweep``; a single run's folder reads as a sweep of one member).
"""

from __future__ import annotations

import csv
import gzip
import json
import pathlib
import struct
from typing import Any, Dict, Iterable, List, Sequence, Tuple

import numpy as np

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.host.hooks import Row
from rcpo_jax.host.sweep import MEMBERS_DIR, SweepSpec

LEADING_COLUMNS = tuple(
    "iteration env_steps wall_time steps_this_run eval/episode_reward eval/J_C eval/episode_length episode_reward "
    "constraint_estimate cost_limit constraint_violation lagrange_multiplier lambda_lr actor_lr critic_lr".split()
)
"""Leading CSV columns, in this order; every other metric follows alphabetically."""


def ordered_columns(names: Iterable[str]) -> List[str]:
    """``LEADING_COLUMNS`` present in ``names`` first, then the rest sorted."""
    names = set(names)
    return [c for c in LEADING_COLUMNS if c in names] + sorted(names - set(LEADING_COLUMNS))


def read_jsonl(path: pathlib.Path) -> List[Row]:
    """The rows of a ``metrics.jsonl`` file, or of a gzipped one (``.gz``: how ``results/``
    archives them); ``None`` stays ``None``. A torn last line (no newline: being written) is
    left out; any other line that is not a JSON object raises ``MetricsUnreadable``."""
    path = pathlib.Path(path)
    with gzip.open(path, "rt") if path.suffix == ".gz" else open(path) as f:
        lines = [(number, line) for number, line in enumerate(f, 1) if line.strip()]
    rows = []
    for index, (number, line) in enumerate(lines):
        try:
            row = json.loads(line)
            if not isinstance(row, dict):
                raise ValueError(f"a JSON {type(row).__name__}, not an object")
        except ValueError as error:
            if index == len(lines) - 1 and not line.endswith("\n"):
                break  # the last line of a run writing it now (or killed mid-write): not a row yet
            raise MetricsUnreadable(f"{path}: line {number} is not a metrics row ({error})") from None
        rows.append(row)
    return rows


class MetricsUnreadable(ValueError):
    """A line of a metrics log is not a JSON row (garbled, or not such a log); the message names
    the file and the line."""


def rows_to_arrays(rows: Sequence[Row]) -> Dict[str, np.ndarray]:
    """Rows -> ``{metric: [num_rows] float64}``; ``None`` and missing values become NaN."""
    names = ordered_columns({k for row in rows for k in row})
    return {
        name: np.array([np.nan if row.get(name) is None else float(row[name]) for row in rows], np.float64)
        for name in names
    }


class NoMetricsYet(ValueError):
    """A run folder's metrics log exists but holds no rows; the message names it."""


def load_metrics(run_dir: pathlib.Path) -> Dict[str, np.ndarray]:
    """A run's metrics as ``{name: [num_iterations]}`` arrays from ``metrics.jsonl`` (or an
    archived ``metrics.jsonl.gz``, or ``metrics.csv``); NaN where a value was not available.

    Raises:
      FileNotFoundError naming the run folder when it has none of these files; ``NoMetricsYet``
      naming the log when they hold no rows yet (before the run's first chunk of updates ended).
    """
    run_dir = pathlib.Path(run_dir)
    jsonl, table, archived = (run_dir / name for name in ("metrics.jsonl", "metrics.csv", "metrics.jsonl.gz"))
    rows = read_jsonl(jsonl) if jsonl.exists() else []
    if not rows and archived.exists():
        return rows_to_arrays(read_jsonl(archived))
    if not rows and table.exists():
        with open(table, newline="") as f:
            rows = [{k: (None if v == "" else float(v)) for k, v in row.items()} for row in csv.DictReader(f)]
    if rows:
        return rows_to_arrays(rows)
    if jsonl.exists() or table.exists():
        raise NoMetricsYet(
            f"{jsonl if jsonl.exists() else table} has no rows yet (the run has not "
            "finished its first chunk of updates)"
        )
    raise FileNotFoundError(f"{run_dir}: no metrics.jsonl, metrics.jsonl.gz or metrics.csv (not a run folder?)")


def _tfrecords(path: pathlib.Path):
    """The records of one TFRecord file (TensorBoard's event-file format; CRCs not checked)."""
    with open(path, "rb") as f:
        while True:
            header = f.read(12)  # uint64 length, uint32 masked CRC of the length
            if len(header) < 12:
                return
            (length,) = struct.unpack("<Q", header[:8])
            data = f.read(length)
            f.read(4)  # masked CRC of the data
            if len(data) < length:
                return
            yield data


def read_tensorboard_scalars(logdir: pathlib.Path) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    """Scalars of every event file under ``logdir``: ``{tag: (steps [N], values [N])}`` in
    step order; text summaries are returned under ``"text/<tag>"`` with ``values`` the strings."""
    from tensorboardX.proto import event_pb2  # optional dependency: tensorboardX

    scalars: Dict[str, List[Tuple[int, Any]]] = {}
    for path in sorted(pathlib.Path(logdir).rglob("events.out.tfevents.*")):
        for record in _tfrecords(path):
            event = event_pb2.Event.FromString(record)
            for value in event.summary.value:
                if value.HasField("simple_value"):
                    scalars.setdefault(value.tag, []).append((event.step, value.simple_value))
                elif value.metadata.plugin_data.plugin_name == "text":
                    text = b"".join(value.tensor.string_val).decode()
                    scalars.setdefault("text/" + value.tag.split("/")[0], []).append((event.step, text))
    out = {}
    for tag, pairs in scalars.items():
        steps, values = zip(*sorted(pairs, key=lambda p: p[0]))
        out[tag] = (np.array(steps, np.int64), np.array(values, object if tag.startswith("text/") else np.float64))
    return out


def load_sweep(sweep_dir: pathlib.Path):
    """``(members, results, member_metrics)`` of a sweep folder: ``sweep.json``'s member list,
    ``results.json``'s rows (``[]`` without one: a sweep stopped early) and each member's
    ``{name: [N]}`` metrics (members that logged nothing yet left out), so what was logged can be
    read. A single run's folder (``config.json``, no ``sweep.json``) reads as a sweep of one
    member, named as a one-seed sweep of its config would name it: so runs, which can be resumed
    (``--resume`` takes no sweep), pool with sweeps and with each other."""
    sweep_dir = pathlib.Path(sweep_dir)
    if not (sweep_dir / "sweep.json").exists() and (sweep_dir / "config.json").exists():
        return _load_single_run(sweep_dir)
    info = json.loads((sweep_dir / "sweep.json").read_text())
    results = json.loads((sweep_dir / "results.json").read_text()) if (sweep_dir / "results.json").exists() else []
    metrics = {}
    for member in info["members"]:
        try:
            metrics[member["name"]] = load_metrics(sweep_dir / MEMBERS_DIR / member["name"])
        except (FileNotFoundError, NoMetricsYet):  # no rows logged (yet)
            continue
    return info["members"], results, metrics


def _load_single_run(run_dir: pathlib.Path):
    """``load_sweep`` of a single run's folder: its one member, no results rows; ValueError
    naming ``config.json`` if this version's ``RCPOConfig`` refuses it."""
    config_file = run_dir / "config.json"
    try:
        cfg = RCPOConfig.from_dict(json.loads(config_file.read_text()))
    except (TypeError, ValueError) as error:
        raise ValueError(f"{config_file}: not a config this rcpo-jax reads ({error})") from None
    member = SweepSpec().members(cfg)[0].to_dict()
    try:
        metrics = {member["name"]: load_metrics(run_dir)}
    except FileNotFoundError:  # no rows logged (yet)
        metrics = {}
    return [member], [], metrics


# Config fields that may differ between sweeps pooled by ``load_pooled_sweep``: the first seed.
POOLABLE_FIELDS = frozenset({"seed"})


def sweep_folders(sweep_dirs) -> List[pathlib.Path]:
    """The folders of a pooled-sweep argument: a folder, a list of folders, or ``"DIR+DIR..."``."""
    parts = sweep_dirs if isinstance(sweep_dirs, (list, tuple)) else str(sweep_dirs).split("+")
    return [pathlib.Path(f) for f in parts]


def load_pooled_sweep(
    sweep_dirs,
) -> Tuple[Dict[str, object], List[Dict[str, object]], Dict[str, Dict[str, np.ndarray]]]:
    """``(config, members, member_metrics)`` of one or more sweep folders (``sweep_folders``) of
    the same settings over other seeds (``train.py --seed 3 --seeds 3`` beside ``--seed 0
    --seeds 3``), pooled as one sweep: ``load_sweep``'s members and metrics, and the first
    ``config.json`` among the folders (``{}`` if none has one).

    The folders' configs must agree except in ``POOLABLE_FIELDS`` (a folder without
    ``config.json`` is not compared), and no (group, seed) may appear twice (a seed rerun is not
    another sample), else ValueError naming the folder; member names, which hold the group and
    the seed, stay as the sweeps wrote them."""
    members, metrics, config = [], {}, None
    for folder in sweep_folders(sweep_dirs):
        folder_members, _, folder_metrics = load_sweep(folder)
        config_file = folder / "config.json"
        if not config_file.exists():
            pass  # nothing to compare (a hand-made folder, or one archived without it)
        elif config is None:
            config, config_folder = json.loads(config_file.read_text()), folder
        else:
            folder_config = json.loads(config_file.read_text())
            differing = sorted(
                k
                for k in set(config) | set(folder_config)
                if k not in POOLABLE_FIELDS and config.get(k) != folder_config.get(k)
            )
            if differing:
                raise ValueError(f"{folder}: cannot pool with {config_folder}: config differs in {differing}")
        seen = {(m["group"], m["seed"]) for m in members}
        for member in folder_members:
            if (member["group"], member["seed"]) in seen:
                raise ValueError(f"{folder}: {member['group']} seed {member['seed']} is already in an earlier folder")
            members.append(member)
            if member["name"] in folder_metrics:
                metrics[member["name"]] = folder_metrics[member["name"]]
    return config or {}, members, metrics


def is_sweep(run_dir: pathlib.Path) -> bool:
    """Whether ``run_dir`` was written by ``rcpo_jax.host.sweep`` (it has ``sweep.json``)."""
    return (pathlib.Path(run_dir) / "sweep.json").exists()
