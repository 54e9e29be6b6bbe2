"""--track wandb|mlflow, offline only: W&B's offline mode (read back with ``wandb leet``) and
MLflow's local file store (read back with its client); a missing package is one line before
any compile; a tracker failing mid-run leaves the run and its checkpoints whole."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from rcpo_jax.host import checkpoints, cli, trackers
import tiny_bandit

REPO = pathlib.Path(__file__).resolve().parents[1]
ITERATIONS = 4


def _flags(run_dir, *extra):
    return [
        *tiny_bandit.BANDIT,
        "--num-timesteps",
        str(ITERATIONS * tiny_bandit.STEPS_PER_ITERATION),
        "--log-every",
        "2",
        "--quiet",
        "--no-tensorboard",
        "--run-dir",
        str(run_dir),
        *extra,
    ]


def _rows(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture
def offline(tmp_path, monkeypatch):
    """Trackers that cannot reach a network: W&B offline under tmp_path, MLflow's file store there."""
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path / "wandb_dir"))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", (tmp_path / "mlruns").as_uri())
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    (tmp_path / "wandb_dir").mkdir()
    return tmp_path


def test_wandb_offline_run_holds_the_metrics_config_and_plots(offline):
    pytest.importorskip("wandb")
    run_dir = offline / "run"
    assert cli.main(_flags(run_dir, "--track", "wandb")) == 0

    def leet(*args):
        done = subprocess.run(
            [sys.executable, "-m", "wandb", "leet", *args, str(offline / "wandb_dir" / "wandb")],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    summary = leet("summary")
    assert summary["state"] == "finished"
    assert summary["config"]["num_envs"] == 8 and summary["config"]["resolved_cost_limit"] == 0.25
    assert {"plots/training", "plots/constraint", "plots/lambda"} <= set(summary["summary"])
    assert summary["summary"]["feasible"] == json.loads((run_dir / "summary.json").read_text())["feasible"]
    history = leet("history", "--keys", "rcpo/lagrange_multiplier,env_steps")["rows"]
    logged = {int(r["env_steps"]): r["rcpo/lagrange_multiplier"] for r in history if "rcpo/lagrange_multiplier" in r}
    expected = {int(r["env_steps"]): r["lagrange_multiplier"] for r in _rows(run_dir)}
    assert logged == pytest.approx(expected) and len(logged) == ITERATIONS


def test_mlflow_file_store_holds_the_metrics_config_and_plots(offline):
    mlflow = pytest.importorskip("mlflow")
    run_dir = offline / "run"
    assert cli.main(_flags(run_dir, "--track", "mlflow")) == 0
    client = mlflow.MlflowClient(tracking_uri=(offline / "mlruns").as_uri())
    experiment = client.get_experiment_by_name(trackers.DEFAULT_PROJECT)
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.status == "FINISHED" and run.info.run_name == "run"
    assert run.data.params["num_envs"] == "8" and run.data.params["env"] == "bandit"
    pairs = (("lagrange_multiplier", "rcpo/lagrange_multiplier"), ("approx_kl", "loss/approx_kl"))
    for name, tag in pairs + (("eval/J_C", "eval/J_C"),):  # evaluated after every one of its 4 iterations
        logged = {m.step: m.value for m in client.get_metric_history(run.info.run_id, tag)}
        assert logged == pytest.approx({int(r["env_steps"]): r[name] for r in _rows(run_dir)})
    plots = {f.path for f in client.list_artifacts(run.info.run_id, "plots")}
    assert {"plots/training.png", "plots/constraint.png"} <= plots
    assert {"config.json", "summary.json"} <= {f.path for f in client.list_artifacts(run.info.run_id)}
    # --resume keeps --track (a run option); a resumed process logs to a new MLflow run
    meta = checkpoints.read_meta(checkpoints.checkpoint_dir(run_dir) / str(ITERATIONS))
    assert meta["run_options"]["track"] == ["mlflow"]


def test_a_missing_tracker_package_is_one_line_before_any_compile(tmp_path):
    """Fails if --track wandb without wandb gives a traceback, compiles, or writes a run folder."""
    fake = tmp_path / "fake"
    fake.mkdir()
    (fake / "wandb.py").write_text("raise ImportError(\"No module named 'wandb'\")\n")
    run_dir = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(fake), str(REPO)])}
    done = subprocess.run(
        [sys.executable, "-m", "rcpo_jax.host.cli", *_flags(run_dir, "--track", "wandb")],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "pip install 'rcpo-jax[wandb]'" in lines[0], done.stderr
    assert "compiling" not in done.stdout and not run_dir.exists()


def test_a_tracker_failing_mid_run_stops_tracking_not_the_run(offline, monkeypatch, capsys):
    """Fails if a tracker's error stops training, loses a metrics row or a checkpoint."""
    pytest.importorskip("mlflow")
    calls = {"n": 0}
    log = trackers.MlflowTracker._log

    def failing(self, values, step):
        calls["n"] += 1
        if step > 2 * tiny_bandit.STEPS_PER_ITERATION:
            raise ConnectionError("tracking server went away")
        return log(self, values, step)

    monkeypatch.setattr(trackers.MlflowTracker, "_log", failing)
    run_dir = offline / "run"
    assert cli.main(_flags(run_dir, "--track", "mlflow", "--checkpoint-every", "1", "--no-plots")) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("mlflow: tracking stopped (log: ConnectionError"), err
    assert [r["iteration"] for r in _rows(run_dir)] == list(range(1, ITERATIONS + 1))
    assert checkpoints.list_checkpoints(run_dir) == [2, 3, 4]  # chunks of one evaluated iteration, 3 kept
    _, state = checkpoints.restore_latest(run_dir)
    assert int(state.iteration) == ITERATIONS
    assert calls["n"] > 0
