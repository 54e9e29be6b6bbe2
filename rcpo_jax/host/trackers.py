"""Experiment trackers as run hooks (``rcpo-train --track wandb|mlflow``, or
``run_training(hooks=[...])``): ``WandbTracker`` and ``MlflowTracker`` log what
``TensorBoardLogger`` does under its names (``rcpo/episode_reward``, ``eval/episode_reward``, ...
against env steps), the config with the resolved alpha and sizes, and at the end the summary and
the PNGs of ``RUN_DIR/plots``, where the trackers' own environment settings say (each class
names them; ``WANDB_MODE=offline`` needs no account).

Neither package is a dependency (``pip install 'rcpo-jax[wandb]'`` or ``'rcpo-jax[mlflow]'``): a
missing one raises ``TrackerUnavailable`` naming the extra when the tracker is built, before
anything compiles. A tracker that fails mid-run (a lost connection, a full disk) prints one line
and stops tracking; the run, its logs and its checkpoints go on untouched.
"""

from __future__ import annotations

import importlib
import json
import os
import pathlib
import sys
import time
from typing import Optional, TextIO

from rcpo_jax.host.logs import ScalarHook, tracked_config
from rcpo_jax.host.plots import PLOTS_DIR

TRACKERS = ("wandb", "mlflow")
"""``--track`` values."""
DEFAULT_PROJECT = "rcpo-jax"
"""W&B project and MLflow experiment unless ``WANDB_PROJECT`` / ``MLFLOW_EXPERIMENT_NAME`` say."""
SUMMARY_KEYS = tuple(
    "final_eval feasible feasible_basis cost_limit train_final_cost train_feasible env_steps_per_second "
    "train_seconds eval_seconds".split()
)
"""The ``summary.json`` entries a W&B run's summary gets (the final evaluation first)."""


class TrackerUnavailable(ImportError):
    """The tracker's package is not installed; the message names the extra to install."""


class Tracker(ScalarHook):
    """What the two trackers share: TensorBoard's scalars (``logs.ScalarHook``), the plots at
    the end, and the failure policy (module docstring). Subclasses write through ``_start(ctx)``,
    ``_log(values, step)``, ``_files(ctx, paths, summary)`` and ``_finish(ok)``.

    Raises TrackerUnavailable naming the extra to install when ``module`` is missing."""

    name = module = ""

    def __init__(self, stream: Optional[TextIO] = None):
        self.stream, self.active = stream, False
        try:
            self.package = importlib.import_module(self.module)
        except ImportError as error:
            raise TrackerUnavailable(
                f"--track {self.name}: the {self.name} package is not installed ({error}); "
                f"pip install 'rcpo-jax[{self.name}]'"
            ) from None

    def _guarded(self, what: str, call, *args) -> None:
        """``call(*args)``; a failure prints one line and ends tracking (never the run)."""
        if not self.active:
            return
        try:
            call(*args)
        except Exception as error:  # noqa: BLE001 - a tracker must not stop training
            self.active = False
            out = sys.stderr if self.stream is None else self.stream
            detail = " ".join(str(error).split())[:200]
            print(
                f"{self.name}: tracking stopped ({what}: {type(error).__name__}: {detail}); training goes on, "
                "metrics.jsonl and the checkpoints are unaffected",
                file=out,
                flush=True,
            )
            try:
                self._finish(False)
            except Exception:  # noqa: BLE001 - it failed already; the line above says so
                pass

    def on_start(self, ctx, state):
        self.active, self._last = True, (0.0, 0.0)
        self._guarded("start", self._start, ctx)

    def on_chunk(self, ctx, state, rows):
        self._guarded("log", self._log_rows, ctx, rows)

    def _log_rows(self, ctx, rows) -> None:
        for values, step in self.scalars(ctx, rows):
            self._log(values, step)

    def on_end(self, ctx, state, summary):
        plots = sorted((ctx.run_dir / PLOTS_DIR).glob("*.png")) if ctx.run_dir is not None else []
        self._guarded("plots", self._files, ctx, plots, summary)
        self._guarded("finish", self._finish, True)
        self.active = False

    def on_failure(self, ctx, error):
        self._guarded("finish", self._finish, False)
        self.active = False


class WandbTracker(Tracker):
    """Weights & Biases: one W&B run per training process (a ``--resume`` starts another, named
    alike), metrics against ``env_steps`` (their x axis, so rows a resume logs again after its
    checkpoint plot in place), ``wandb.config`` = ``tracked_config``, the plots as images.
    ``project`` defaults to ``WANDB_PROJECT``, else ``DEFAULT_PROJECT``; ``name`` to the run
    folder's; ``init_kwargs`` go to ``wandb.init`` (``entity``, ``tags``, ``mode``, ...), whose
    ``dir`` defaults to the run folder (``RUN_DIR/wandb``) unless ``WANDB_DIR`` is set."""

    name = module = "wandb"

    def __init__(self, project: Optional[str] = None, name: Optional[str] = None, stream=None, **init_kwargs):
        super().__init__(stream)
        self.wandb = self.package
        self.project, self.run_name, self.init_kwargs = project, name, init_kwargs
        self.run = None

    def _start(self, ctx):
        kwargs = dict(self.init_kwargs)
        if ctx.run_dir is not None and "WANDB_DIR" not in os.environ:
            kwargs.setdefault("dir", str(ctx.run_dir))
        self.run = self.wandb.init(
            project=self.project or os.environ.get("WANDB_PROJECT", DEFAULT_PROJECT),
            name=self.run_name or (ctx.run_dir.name if ctx.run_dir is not None else None),
            config=tracked_config(ctx.cfg),
            **kwargs,
        )
        self.run.define_metric("env_steps")
        self.run.define_metric("*", step_metric="env_steps")

    def _log(self, values, step):
        self.run.log({**values, "env_steps": step})

    def _files(self, ctx, paths, summary):
        if paths:
            step = int(summary.get("final", {}).get("env_steps") or 0)
            self.run.log({f"plots/{p.stem}": self.wandb.Image(str(p)) for p in paths} | {"env_steps": step})
        for key in SUMMARY_KEYS:
            if key in summary:
                self.run.summary[key] = summary[key]

    def _finish(self, ok):
        run, self.run = self.run, None
        if run is not None:
            run.finish(exit_code=0 if ok else 1)


class MlflowTracker(Tracker):
    """MLflow: one MLflow run per training process, metrics at step = env steps, the config as
    params (``tracked_config``, JSON values), ``config.json``, ``summary.json`` and the plots as
    artifacts. ``tracking_uri`` defaults to ``MLFLOW_TRACKING_URI``, else ``file:./mlruns``
    (MLflow's file store, which MLflow 3 keeps in maintenance mode: ``MLFLOW_ALLOW_FILE_STORE``
    is set for it); ``experiment`` to ``MLFLOW_EXPERIMENT_NAME``, else ``DEFAULT_PROJECT``;
    ``run_name`` to the run folder's name."""

    name = module = "mlflow"

    def __init__(
        self,
        tracking_uri: Optional[str] = None,
        experiment: Optional[str] = None,
        run_name: Optional[str] = None,
        stream: Optional[TextIO] = None,
    ):
        super().__init__(stream)
        self.mlflow = self.package
        self.tracking_uri, self.experiment, self.run_name = tracking_uri, experiment, run_name
        self.client = self.run_id = None

    def _start(self, ctx):
        uri = self.tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or pathlib.Path("mlruns").resolve().as_uri()
        if uri.startswith("file:") or "://" not in uri:
            os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        # A client of its own, not mlflow's global active run: a notebook's runs do not mix.
        self.client = self.mlflow.MlflowClient(tracking_uri=uri)
        name = self.experiment or os.environ.get("MLFLOW_EXPERIMENT_NAME", DEFAULT_PROJECT)
        found = self.client.get_experiment_by_name(name)
        experiment_id = found.experiment_id if found is not None else self.client.create_experiment(name)
        run_name = self.run_name or (ctx.run_dir.name if ctx.run_dir is not None else None)
        self.run_id = self.client.create_run(experiment_id, run_name=run_name).info.run_id
        params = [
            self.mlflow.entities.Param(k, json.dumps(v) if not isinstance(v, str) else v)
            for k, v in tracked_config(ctx.cfg).items()
        ]
        self.client.log_batch(self.run_id, params=params)
        if ctx.run_dir is not None and (ctx.run_dir / "config.json").exists():
            self.client.log_artifact(self.run_id, str(ctx.run_dir / "config.json"))

    def _log(self, values, step):
        now = int(time.time() * 1000)
        metrics = [self.mlflow.entities.Metric(k, float(v), now, step) for k, v in values.items()]
        self.client.log_batch(self.run_id, metrics=metrics)

    def _files(self, ctx, paths, summary):
        for path in paths:
            self.client.log_artifact(self.run_id, str(path), artifact_path=PLOTS_DIR)
        if ctx.run_dir is not None and (ctx.run_dir / "summary.json").exists():
            self.client.log_artifact(self.run_id, str(ctx.run_dir / "summary.json"))

    def _finish(self, ok):
        run_id, self.run_id = self.run_id, None
        if run_id is not None:
            self.client.set_terminated(run_id, status="FINISHED" if ok else "FAILED")


def make_tracker(name: str, stream: Optional[TextIO] = None) -> Tracker:
    """The tracker hook ``name`` (one of ``TRACKERS``), with its settings from the environment.
    Raises ValueError for an unknown name, TrackerUnavailable when its package is missing."""
    if name not in TRACKERS:
        raise ValueError(f"track: must be one of {TRACKERS}, got {name!r}")
    return {"wandb": WandbTracker, "mlflow": MlflowTracker}[name](stream=stream)
