"""Metric sinks and progress: CSV, TensorBoard event files, progress bar / plain lines, from a
tiny bandit run of the CLI (trains in seconds) evaluated twice, so only some rows hold the
``eval/`` values."""

import contextlib
import csv
import gzip
import io
import json
import types

import numpy as np
import pytest

from rcpo_jax.host import cli, evals, logs, results
from rcpo_jax.host.hooks import RunContext
from rcpo_jax.core.config import RCPOConfig
import tiny_bandit

BANDIT_FLAGS = [*tiny_bandit.BANDIT, "--num-timesteps", "160", "--no-normalize-observations", "--num-evals", "2"]
EVALUATED = (5, 10)  # the iterations of its evaluations


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """A 10-iteration run in plain-lines mode, evaluated after 5 and 10: (run folder, printed
    output, JSONL rows)."""
    run_dir = tmp_path_factory.mktemp("logs") / "run"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert (
            cli.main(
                BANDIT_FLAGS
                + ["--run-dir", str(run_dir), "--log-every", "5", "--progress", "lines", "--checkpoint-every", "0"]
            )
            == 0
        )
    rows = results.read_jsonl(run_dir / "metrics.jsonl")
    return run_dir, out.getvalue(), rows


def test_csv_has_one_row_per_iteration_with_the_metric_columns(cli_run):
    run_dir, _, rows = cli_run
    with open(run_dir / "metrics.csv", newline="") as f:
        table = list(csv.DictReader(f))
        f.seek(0)
        header = next(csv.reader(f))
    assert len(table) == len(rows) == 10
    assert header[: len(results.LEADING_COLUMNS)] == list(results.LEADING_COLUMNS)
    for name in ("actor_loss", "critic_loss", "entropy", "approx_kl", "actor_param_norm"):
        assert name in header, name
    for csv_row, json_row in zip(table, rows):
        for name in (
            "env_steps",
            "constraint_estimate",
            "lagrange_multiplier",
            "lambda_lr",
            "actor_lr",
            "critic_lr",
            "wall_time",
        ):
            assert float(csv_row[name]) == pytest.approx(json_row[name], rel=1e-12), name
    # The learning rates are the ones in force at each update (constant here: the flags' values).
    np.testing.assert_allclose([float(r["lambda_lr"]) for r in table], 1e-3, rtol=1e-6)
    # The evaluations' columns are in the header from the first row; empty where none was made.
    for name in evals.EVAL_METRICS:
        assert name in header, name
        for csv_row, json_row in zip(table, rows):
            if json_row["iteration"] in EVALUATED:
                assert float(csv_row[name]) == pytest.approx(json_row[name], rel=1e-12), name
            else:
                assert csv_row[name] == "" and name not in json_row, name
    metrics = results.load_metrics(run_dir)
    assert np.isfinite(metrics[evals.EVAL_RETURN]).tolist() == [k in EVALUATED for k in range(1, 11)]


def test_tensorboard_events_hold_every_metric_the_rates_and_the_config(cli_run):
    run_dir, _, rows = cli_run
    event_files = list((run_dir / "tensorboard").glob("events.out.tfevents.*"))
    assert len(event_files) == 1
    scalars = results.read_tensorboard_scalars(run_dir / "tensorboard")
    steps = np.array([r["env_steps"] for r in rows])
    for name, tag in (
        ("constraint_estimate", "rcpo/constraint_estimate"),
        ("lagrange_multiplier", "rcpo/lagrange_multiplier"),
        ("cost_limit", "rcpo/cost_limit"),
        ("lambda_lr", "lr/lambda_lr"),
        ("actor_lr", "lr/actor_lr"),
        ("critic_lr", "lr/critic_lr"),
        ("actor_loss", "loss/actor_loss"),
        ("episode_cost", "rcpo/episode_cost"),
    ):
        tb_steps, values = scalars[tag]
        np.testing.assert_array_equal(tb_steps, steps, err_msg=tag)
        np.testing.assert_allclose(values, [r[name] for r in rows], rtol=1e-6, err_msg=tag)
    for name in evals.EVAL_METRICS:  # Brax's tags, at the evaluated iterations only
        tb_steps, values = scalars[name]
        np.testing.assert_array_equal(tb_steps, [16 * k for k in EVALUATED], err_msg=name)
        np.testing.assert_allclose(values, [r[name] for r in rows if r["iteration"] in EVALUATED], rtol=1e-6)
    rate_steps, rates = scalars["time/env_steps_per_second"]
    assert len(rate_steps) == 2 and np.all(rates > 0)  # one per chunk of 5 iterations
    ((_, config_text),) = [scalars["text/config"]]
    assert "cost_limit" in config_text[0] and "resolved_cost_limit (alpha)" in config_text[0]
    assert "final" in scalars["text/summary"][1][0]
    config = json.loads((run_dir / "config.json").read_text())
    assert RCPOConfig.from_dict(config).env == "bandit"


def test_plain_lines_show_progress_with_eta_and_plots_are_announced(cli_run):
    run_dir, out, rows = cli_run
    lines = [line for line in out.splitlines() if line.startswith("[")]
    assert len(lines) == 2
    assert lines[0].startswith("[ 5/10  50.0%]") and lines[1].startswith("[10/10 100.0%]")
    for line, row in zip(lines, [rows[4], rows[9]]):
        assert "steps/s" in line and "lambda" in line and "ETA" in line
        # the evaluation leads, the training episodes' figures follow under their own names
        shown = (
            f"eval return {logs.format_value(row[evals.EVAL_RETURN])} | "
            f"eval J_C {logs.format_value(row[evals.EVAL_J_C])} (alpha 0.25) | eval length        1 | "
            f"train reward {logs.format_value(row['episode_reward'])} | "
            f"train J_C {logs.format_value(row['constraint_estimate'])} | lambda"
        )
        assert shown in line, line
    assert "compiling" in out and "plots:" in out
    (done,) = [line for line in out.splitlines() if line.startswith("done:")]
    assert f"final eval of 128 episodes: return {rows[-1][evals.EVAL_RETURN]:.4g} +- " in done
    verdict = "feasible" if rows[-1][evals.EVAL_J_C] <= 0.25 else "VIOLATED"
    assert f"J_C {rows[-1][evals.EVAL_J_C]:.4g} vs alpha 0.25 ({verdict}), length 1; train reward" in done
    assert "train reward" in done and "train J_C" in done
    for name in ("training.png", "eval.png"):
        assert (run_dir / "plots" / name).stat().st_size > 0


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _ctx(tmp_path, iterations=10, train_seconds=0.0, **changes):
    cfg = tiny_bandit.config(iterations, **changes)
    return RunContext(cfg, tmp_path, None, train_seconds=train_seconds)


def _row(iteration, **extra):
    row = {
        "iteration": iteration,
        "env_steps": 16.0 * iteration,
        "steps_this_run": 16.0 * iteration,
        "episode_reward": 0.5,
        "constraint_estimate": 0.2,
        "cost_limit": 0.25,
        "lagrange_multiplier": 0.1,
        "wall_time": 1.0,
    }
    row.update(extra)
    return row


def test_progress_bar_on_a_terminal_counts_only_training_time_in_its_eta(tmp_path):
    terminal = _Terminal()
    (hook,) = logs.make_progress("auto", terminal)
    assert hook.mode == "bar"
    ctx = _ctx(tmp_path)
    hook.on_start(ctx, types.SimpleNamespace(iteration=np.int32(0)))
    # Compilation "took" long before the first chunk; 5 iterations trained in 10 s.
    ctx.train_seconds = 10.0
    hook.on_chunk(ctx, None, [_row(i) for i in range(1, 6)])
    assert hook.bar.n == 5
    rate = hook.bar.format_dict["n"] / hook.bar.format_dict["elapsed"]
    assert rate == pytest.approx(0.5, rel=0.05)  # 2 s per iteration: the ETA is about 10 s
    hook.on_end(ctx, None, {})
    out = terminal.getvalue()
    assert "5/10" in out and "train J_C" in out and "lambda" in out


def test_progress_keeps_showing_the_latest_evaluation_until_the_next():
    out = io.StringIO()
    (hook,) = logs.make_progress("lines", out)
    ctx = _ctx(tmp_path=None, iterations=6, train_seconds=1.0)
    hook.on_start(ctx, types.SimpleNamespace(iteration=np.int32(0)))
    hook.on_chunk(ctx, None, [_row(1), _row(2)])  # no evaluation yet: the training figures
    evaluated = {name: 0.0 for name in evals.EVAL_METRICS}
    evaluated.update({evals.EVAL_RETURN: 7.5, evals.EVAL_J_C: 0.125, evals.EVAL_LENGTH: 1000.0})
    hook.on_chunk(ctx, None, [_row(3), _row(4, **evaluated)])
    hook.on_chunk(ctx, None, [_row(5), _row(6)])  # shows the evaluation after 4
    first, second, third = out.getvalue().splitlines()[1:]
    assert "eval" not in first and "train reward      0.5 | train J_C      0.2 (alpha 0.25) | lambda" in first
    shown = "eval return      7.5 | eval J_C    0.125 (alpha 0.25) | eval length     1000 | train reward      0.5"
    assert shown in second and shown in third


def test_csv_takes_the_evaluation_columns_from_the_start_when_the_run_evaluates(tmp_path):
    ctx = _ctx(tmp_path, iterations=4, num_evals=2)
    logger = logs.CsvLogger()
    logger.on_start(ctx, types.SimpleNamespace(iteration=np.int32(0)))
    logger.on_chunk(ctx, None, [_row(1)])
    logger.on_chunk(ctx, None, [_row(2, **{name: 0.5 for name in evals.EVAL_METRICS})])
    with open(tmp_path / "metrics.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert table[0][evals.EVAL_RETURN] == "" and float(table[1][evals.EVAL_RETURN]) == 0.5
    unevaluated = tmp_path / "none"
    unevaluated.mkdir()
    logger = logs.CsvLogger()
    ctx = _ctx(unevaluated, iterations=4, num_evals=0)
    logger.on_start(ctx, types.SimpleNamespace(iteration=np.int32(0)))
    logger.on_chunk(ctx, None, [_row(1)])
    assert evals.EVAL_RETURN not in (unevaluated / "metrics.csv").read_text()


def test_auto_mode_falls_back_to_plain_lines_off_a_terminal_and_none_is_quiet():
    assert logs.resolve_progress_mode("auto", io.StringIO()) == "lines"
    assert logs.resolve_progress_mode("auto", _Terminal()) == "bar"
    assert logs.make_progress("none") == []
    with pytest.raises(ValueError, match="progress: must be one of"):
        logs.make_progress("fancy")
    args = cli.build_parser().parse_args(["--quiet", "--no-tensorboard", "--no-plots"])
    assert args.quiet and args.tensorboard is False and args.plots is False


def test_csv_of_a_resumed_run_appends_under_the_same_header(tmp_path):
    ctx = _ctx(tmp_path)
    first = logs.CsvLogger()
    first.on_start(ctx, types.SimpleNamespace(iteration=np.int32(0)))
    first.on_chunk(ctx, None, [_row(1), _row(2)])
    resumed = logs.CsvLogger()
    resumed.on_start(ctx, types.SimpleNamespace(iteration=np.int32(2)))
    resumed.on_chunk(ctx, None, [_row(3, new_metric=1.0), _row(4, episode_reward=None)])
    with open(tmp_path / "metrics.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in table] == [1, 2, 3, 4]
    assert "new_metric" not in table[0] and table[3]["episode_reward"] == ""
    metrics = results.load_metrics(tmp_path)  # falls back to the CSV when there is no JSONL
    assert np.isnan(metrics["episode_reward"][3]) and metrics["env_steps"][-1] == 64.0
    # A fresh run in the same folder starts the file anew.
    fresh = logs.CsvLogger()
    fresh.on_start(ctx, types.SimpleNamespace(iteration=np.int32(0)))
    assert not (tmp_path / "metrics.csv").exists()


def test_format_helpers():
    assert logs.format_duration(3725.2) == "1:02:05"
    assert logs.format_duration(None) == "?"
    assert logs.format_value(None).strip() == "n/a"
    assert logs.tensorboard_tag("lambda_lr") == "lr/lambda_lr"
    assert logs.tensorboard_tag("something_new") == "other/something_new"
    assert logs.tensorboard_tag("eval/episode_reward") == "eval/episode_reward"  # Brax's tag
    assert results.ordered_columns(["z", "env_steps", "iteration"]) == ["iteration", "env_steps", "z"]


def test_load_metrics_reads_an_archived_gzipped_jsonl(tmp_path):
    rows = [
        dict(iteration=1, env_steps=32.0, episode_reward=None),
        dict(iteration=2, env_steps=64.0, episode_reward=1.5),
    ]
    with gzip.open(tmp_path / "metrics.jsonl.gz", "wt") as f:
        f.write("".join(json.dumps(r) + "\n" for r in rows))
    metrics = results.load_metrics(tmp_path)
    assert metrics["env_steps"].tolist() == [32.0, 64.0]
    assert np.isnan(metrics["episode_reward"][0]) and metrics["episode_reward"][1] == 1.5
    (tmp_path / "metrics.jsonl.gz").unlink()
    with pytest.raises(FileNotFoundError, match="no metrics.jsonl, metrics.jsonl.gz or metrics.csv"):
        results.load_metrics(tmp_path)
