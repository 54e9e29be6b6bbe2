"""Checkpoints through the CLI: exact resume, kill -9 during a save, damaged checkpoints, refused
config changes, and the round trip of the full TrainState (bandit and MJX Ant).

The bandit run below is 8 iterations of 16 env steps, evaluated after each (the default 10
evaluations, at most one per iteration), so every CLI run here executes the same compiled chunk of
one iteration (docs/runs.md) and the metric rows compared hold the evaluations too.
"""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import jax
import numpy as np
import pytest

import rcpo_jax
from rcpo_jax.host import checkpoints, run_folder, cli
from rcpo_jax.host.hooks import NonFiniteError, RunContext
import tiny_bandit

STEPS_PER_ITERATION = tiny_bandit.STEPS_PER_ITERATION
BANDIT = [*tiny_bandit.BANDIT, *tiny_bandit.QUIET, "--no-normalize-observations", "--log-every", "2"]
QUIET = ["--quiet", "--no-plots", "--no-tensorboard"]  # run options for resumes
RUN_ONLY_COLUMNS = ("wall_time", "steps_this_run")  # differ between processes by design


def bandit_flags(iterations, *extra):
    return BANDIT + ["--num-timesteps", str(iterations * STEPS_PER_ITERATION), *extra]


def metric_rows(run_dir):
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in row.items() if k not in RUN_ONLY_COLUMNS} for row in rows]


def assert_same_tree(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(a)[0], jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, jax.tree_util.keystr(path)
        np.testing.assert_array_equal(x, y, err_msg=jax.tree_util.keystr(path))  # NaN == NaN here


def snapshot(run_dir):
    """{relative path: bytes} of every file under ``run_dir``."""
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
    """8 iterations straight through, checkpoints every 2 (the last 2 kept)."""
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    assert (
        cli.main(bandit_flags(8, "--run-dir", str(run_dir), "--checkpoint-every", "2", "--keep-checkpoints", "2")) == 0
    )
    cfg, state = checkpoints.restore_latest(run_dir)
    return run_dir, cfg, state


def test_checkpoints_are_kept_pruned_and_hold_the_config(straight_run):
    run_dir, cfg, state = straight_run
    assert checkpoints.list_checkpoints(run_dir) == [6, 8]
    assert sorted(p.name for p in checkpoints.checkpoint_dir(run_dir).iterdir()) == ["6", "8"]
    assert int(state.iteration) == 8 and cfg.num_iterations == 8
    meta = checkpoints.read_meta(checkpoints.checkpoint_dir(run_dir) / "8")
    assert meta["iteration"] == 8 and meta["env_steps"] == 8 * STEPS_PER_ITERATION
    assert rcpo_jax.RCPOConfig.from_dict(meta["config"]) == cfg
    assert rcpo_jax.RCPOConfig.from_dict(json.loads((run_dir / "config.json").read_text())) == cfg
    assert not (run_dir / run_folder.RUN_LOCK).exists()  # the run removed its lock when it ended


def test_resume_with_extended_timesteps_is_bit_identical(straight_run, tmp_path):
    """4 updates, then --resume to 8 (with another --log-every: a logging-only change) ==
    8 straight: parameters, optimizer states, lambda, env state, RNG and every metric."""
    run_dir, _, straight_state = straight_run
    half = tmp_path / "half"
    assert cli.main(bandit_flags(4, "--run-dir", str(half), "--checkpoint-every", "2")) == 0
    assert checkpoints.list_checkpoints(half) == [2, 4]
    assert (
        cli.main(["--resume", str(half), "--num-timesteps", str(8 * STEPS_PER_ITERATION), "--log-every", "4"] + QUIET)
        == 0
    )
    cfg, state = checkpoints.restore_latest(half)
    assert cfg.num_iterations == 8
    assert_same_tree(straight_state, state)
    assert metric_rows(half) == metric_rows(run_dir)
    assert all("eval/J_C" in row for row in metric_rows(half))  # evaluated alike, bit for bit


def test_a_checkpoint_of_another_format_version_is_refused_with_one_clear_line(straight_run, tmp_path, capsys):
    """A checkpoint written by another version of the format (rcpo-jax < 1.0 wrote version 1,
    whose configs left fields ``None``) is refused by ``restore`` and by ``--resume``: one line
    naming the version found, the version this code reads and what to do; nothing is written."""
    straight_dir, _, _ = straight_run
    old = tmp_path / "old"
    shutil.copytree(straight_dir, old)
    for step in checkpoints.list_checkpoints(old):
        meta_file = checkpoints.checkpoint_dir(old) / str(step) / checkpoints.META_ITEM / "metadata"
        meta = json.loads(meta_file.read_text())
        meta["format"] = 1
        meta["config"]["lambda_lr"] = None  # what such a run recorded
        meta_file.write_text(json.dumps(meta))
    before = snapshot(old)
    expected = (
        f"checkpoint {checkpoints.checkpoint_dir(old) / '8'}: format version 1, this rcpo-jax "
        f"reads version {checkpoints.FORMAT_VERSION}; retrain with this version, or resume and "
        "evaluate it with rcpo-jax < 1.0"
    )
    with pytest.raises(checkpoints.CheckpointError) as error:
        checkpoints.restore_latest(old)
    assert str(error.value) == expected
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--resume", str(old), "--num-timesteps", str(16 * STEPS_PER_ITERATION)] + QUIET)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"rcpo-train: error: {expected}"]
    assert snapshot(old) == before
    # the learner's actor step factor and average (rcpo-jax after 1.0) made format 3, the
    # stacked reward and cost critics format 4, the multiplier state of every rule (issue 49.4) format 5,
    # the learner without the averaged actor format 6
    assert (
        checkpoints.FORMAT_VERSION == 6
        and 5 in checkpoints.WRITTEN_BY
        and 4 in checkpoints.WRITTEN_BY
        and checkpoints.WRITTEN_BY[2] == "1.0"
        and 3 in checkpoints.WRITTEN_BY
    )


_PAUSING_CLI = textwrap.dedent("""
    # The CLI with orbax's commit step paused at one folder: the test kills this process there.
    import os, pathlib, sys, time
    import orbax.checkpoint as ocp

    temporary_path = ocp.path.atomicity.AtomicRenameTemporaryPath
    finalize = temporary_path.finalize

    async def paused_finalize(self, *args, **kwargs):
        if str(self.get_final()).endswith(os.environ["PAUSE_AT"]):
            pathlib.Path(os.environ["PAUSE_MARKER"]).write_text(str(self.get()))
            time.sleep(600)
        return await finalize(self, *args, **kwargs)

    temporary_path.finalize = paused_finalize
    from rcpo_jax.host import cli
    sys.exit(cli.main(sys.argv[1:]))
""")


def _start_paused(tmp_path, run_dir, pause_at):
    """The CLI (8 bandit iterations, a checkpoint every 2) in a subprocess, returned once it is
    paused at orbax's commit of ``pause_at`` (it sleeps there, holding the run folder)."""
    marker = tmp_path / "paused"
    script = tmp_path / "pausing_cli.py"
    script.write_text(_PAUSING_CLI)
    env = {**os.environ, "PAUSE_AT": pause_at, "PAUSE_MARKER": str(marker)}
    with open(tmp_path / "log", "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, str(script)] + bandit_flags(8, "--run-dir", str(run_dir), "--checkpoint-every", "2"),
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.monotonic() + 240
        while not marker.exists():
            assert proc.poll() is None, (tmp_path / "log").read_text()
            assert time.monotonic() < deadline, f"the save at {pause_at} never started"
            time.sleep(0.05)
    except BaseException:
        _kill_9(proc)
        raise
    return proc


def _kill_9(proc):
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL


@pytest.mark.parametrize(
    "pause_at",
    [
        "checkpoints/4.orbax-checkpoint-tmp/state",  # mid-save: metadata item done, arrays not committed
        # everything written, folder not yet renamed (same mechanism; slow to keep CI short)
        pytest.param("checkpoints/4", marks=pytest.mark.slow),
    ],
)
def test_kill_9_during_a_save_keeps_the_previous_checkpoint_and_resume_is_exact(straight_run, tmp_path, pause_at):
    straight_dir, _, straight_state = straight_run
    run_dir = tmp_path / "run"
    _kill_9(_start_paused(tmp_path, run_dir, pause_at))
    ckpt_dir = checkpoints.checkpoint_dir(run_dir)
    assert (ckpt_dir / "4.orbax-checkpoint-tmp").is_dir()  # the kill hit the save of 4
    assert checkpoints.list_checkpoints(run_dir) == [2]
    _, state = checkpoints.restore_latest(run_dir)
    assert int(state.iteration) == 2
    # Rows 3 and 4 were logged before the save; resuming drops them and logs them again.
    assert [r["iteration"] for r in metric_rows(run_dir)] == [1, 2, 3, 4]

    assert cli.main(["--resume", str(run_dir), "--log-every", "2"] + QUIET) == 0
    assert not (ckpt_dir / "4.orbax-checkpoint-tmp").exists()  # cleaned up by the next writer
    _, resumed = checkpoints.restore_latest(run_dir)
    assert_same_tree(straight_state, resumed)
    assert metric_rows(run_dir) == metric_rows(straight_dir)
    if (run_dir / "metrics.csv").exists():  # the results hooks' CSV twin: no duplicates either
        with open(run_dir / "metrics.csv", newline="") as f:
            assert [int(r["iteration"]) for r in csv.DictReader(f)] == list(range(1, 9))


def test_a_second_run_on_a_folder_in_use_is_refused_and_a_dead_holder_does_not_block(straight_run, tmp_path, capsys):
    """While a run holds its folder (paused in the save of iteration 4), a --resume and a new run
    into the same folder are refused at once (exit 2, naming the folder and the holder's pid) and
    write nothing; once the holder is killed, its lock is no obstacle: --resume continues it and
    ends bit-identical to the straight run, one row per update."""
    straight_dir, _, straight_state = straight_run
    run_dir = tmp_path / "run"
    holder = _start_paused(tmp_path, run_dir, "checkpoints/4.orbax-checkpoint-tmp/state")
    try:
        before = snapshot(run_dir)
        for argv in (["--resume", str(run_dir)] + QUIET, bandit_flags(8, "--run-dir", str(run_dir))):
            with pytest.raises(SystemExit) as exit_info:
                cli.main(argv)
            assert exit_info.value.code == 2
            err = capsys.readouterr().err
            assert f"{run_dir} is in use by pid {holder.pid}" in err, err
            assert snapshot(run_dir) == before
    finally:
        _kill_9(holder)
    assert cli.main(["--resume", str(run_dir), "--log-every", "2"] + QUIET) == 0
    _, resumed = checkpoints.restore_latest(run_dir)
    assert_same_tree(straight_state, resumed)
    assert metric_rows(run_dir) == metric_rows(straight_dir)


def test_two_runs_started_at_once_on_one_folder_do_not_mix(straight_run, tmp_path):
    """Two CLI processes (seeds 0 and 1) started together on one new folder: one trains, the
    other exits 2 saying the folder is in use or already holds checkpoints; the folder holds the
    winner's run alone: its config, one CSV header, one row per update, its checkpoints."""
    straight_dir, _, straight_state = straight_run
    run_dir = tmp_path / "run"
    procs = {
        seed: subprocess.Popen(
            [sys.executable, "-m", "rcpo_jax.host.cli"]
            + bandit_flags(8, "--run-dir", str(run_dir), "--checkpoint-every", "2", "--seed", str(seed)),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for seed in (0, 1)
    }
    results = {seed: (proc.wait(timeout=300), proc.stderr.read()) for seed, proc in procs.items()}
    codes = sorted(code for code, _ in results.values())
    assert codes == [0, 2], results
    winner = next(seed for seed, (code, _) in results.items() if code == 0)
    loser_err = next(err for code, err in results.values() if code == 2)
    # "in use by another process" when the loser looks between the winner's lock and its note
    assert "is in use by" in loser_err or "already holds checkpoints" in loser_err, loser_err
    cfg, state = checkpoints.restore_latest(run_dir)
    assert cfg.seed == winner and int(state.iteration) == 8
    assert json.loads((run_dir / "config.json").read_text())["seed"] == winner
    assert [r["iteration"] for r in metric_rows(run_dir)] == list(range(1, 9))
    with open(run_dir / "metrics.csv", newline="") as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == list(range(1, 9))
    if winner == 0:  # the straight run's seed: the same run exactly
        assert_same_tree(straight_state, state)
        assert metric_rows(run_dir) == metric_rows(straight_dir)


def _truncate(path):  # as a full disk or an interrupted copy would
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _flip_a_byte(path):  # bit rot: same size, one byte changed
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", [_truncate, _flip_a_byte], ids=["truncated", "bit_flip"])
def test_damaged_checkpoint_is_refused_naming_its_path_and_nothing_is_written(straight_run, tmp_path, damage):
    run_dir = tmp_path / "run"
    shutil.copytree(straight_run[0], run_dir)
    latest = checkpoints.checkpoint_dir(run_dir) / "8"
    data = [p for p in (latest / "state").rglob("*") if p.is_file() and p.parent.name == "d"]
    assert data
    for path in data:  # every array data file of the state
        damage(path)
    before = snapshot(run_dir)
    with pytest.raises(checkpoints.CheckpointError, match=str(latest)) as error:
        checkpoints.restore_latest(run_dir)
    assert "earlier checkpoints: [6]" in str(error.value)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--resume", str(run_dir), "--num-timesteps", "1000"])
    assert exit_info.value.code == 2
    assert snapshot(run_dir) == before
    # The earlier checkpoint is untouched and loads.
    _, state = checkpoints.restore(run_dir, step=6)
    assert int(state.iteration) == 6


def _delete(path):  # a lost file
    path.unlink()


@pytest.mark.parametrize(
    "damage",
    [
        _truncate,
        pytest.param(_flip_a_byte, marks=pytest.mark.slow),
        pytest.param(_delete, marks=pytest.mark.slow),
    ],
    ids=["truncated", "bit_flip", "deleted"],
)
def test_damage_to_any_one_file_of_a_checkpoint_is_refused_or_harmless(straight_run, tmp_path, capsys, damage):
    """Every file of the latest checkpoint in turn: either the checkpoint is refused
    (``CheckpointError`` naming it and the earlier one to fall back on; ``--resume`` exits 2 with
    that one line and writes nothing), or the file is one restoring does not read and the state
    comes back bit for bit. Never a half-loaded or different state, never a traceback."""
    source, _, saved_state = straight_run
    latest = checkpoints.checkpoint_dir(source) / "8"
    files = sorted(str(p.relative_to(source)) for p in latest.rglob("*") if p.is_file())
    assert len(files) >= 8, files
    refused = []
    for i, name in enumerate(files):
        run_dir = tmp_path / str(i)
        shutil.copytree(source, run_dir)
        damage(run_dir / name)
        before = snapshot(run_dir)
        try:
            _, state = checkpoints.restore_latest(run_dir)
        except checkpoints.CheckpointError as error:
            message = str(error)
            assert message.startswith(f"checkpoint {run_dir / 'checkpoints' / '8'}"), (name, message)
            assert "earlier checkpoints: [6]" in message, (name, message)
            with pytest.raises(SystemExit) as exit_info:
                cli.main(["--resume", str(run_dir)] + QUIET)
            assert exit_info.value.code == 2, name
            err = capsys.readouterr().err  # the same refusal (which array fails first may vary)
            assert err.startswith(f"rcpo-train: error: checkpoint {run_dir / 'checkpoints' / '8'}"), (name, err)
            assert err.count("\n") == 1 and "earlier checkpoints: [6]" in err, (name, err)
            assert snapshot(run_dir) == before, name
            refused.append(name)
        else:
            assert_same_tree(saved_state, state)
    # what holds the state and its description is always among the refused
    for needed in (
        "checkpoints/8/meta/metadata",
        "checkpoints/8/state/manifest.ocdbt",
        "checkpoints/8/state/_METADATA",
    ):
        assert needed in refused, (needed, refused)
    assert any(name.startswith("checkpoints/8/state/d/") for name in refused), refused


def test_unreadable_or_mismatched_metadata_is_refused_naming_the_path(straight_run, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(straight_run[0], run_dir)
    meta_file = checkpoints.checkpoint_dir(run_dir) / "8" / "meta" / "metadata"
    meta = json.loads(meta_file.read_text())
    meta["leaves"][0][1] = [3, 3]  # a TrainState of another layout
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(checkpoints.CheckpointError, match="does not match the TrainState") as error:
        checkpoints.restore_latest(run_dir)
    assert str(checkpoints.checkpoint_dir(run_dir) / "8") in str(error.value)
    assert meta["leaves"][0][0] in str(error.value)
    meta_file.write_text('{"format": 1, "conf')
    with pytest.raises(checkpoints.CheckpointError, match=f"{meta_file}"):
        checkpoints.restore_latest(run_dir)


def test_resume_refuses_math_changes_naming_the_fields(straight_run, capsys):
    run_dir = straight_run[0]
    before = snapshot(run_dir)
    for flags, expected in [
        (["--cost-limit", "0.1", "--discount", "0.5"], ["cost_limit", "discount", "0.5"]),
        (["--seed", "3"], ["seed"]),
        # refused as a change first, not as the timescale ordering the new rates also break
        (
            ["--seed", "3", "--lambda-lr", "0.5", "--actor-lr", "1e-5"],
            ["cannot change lambda_lr (checkpoint 0.001, given 0.5), actor_lr", "seed (checkpoint 0, given 3)"],
        ),
        (["--num-timesteps", str(6 * STEPS_PER_ITERATION)], ["num_timesteps", "iteration 8"]),
        (["--preset", "ant_torque"], ["--preset cannot be combined"]),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["--resume", str(run_dir)] + flags)
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert "usage:" not in err
        for text in expected:
            assert text in err, (flags, err)
    # Equal values and logging-only options are fine; a complete run has nothing to do.
    assert (
        cli.main(
            [
                "--resume",
                str(run_dir),
                "--discount",
                str(straight_run[1].discount),
                "--log-every",
                "1",
                "--checkpoint-every",
                "1",
            ]
        )
        == 0
    )
    assert "nothing to do" in capsys.readouterr().out
    assert snapshot(run_dir) == before


def test_a_new_run_into_a_folder_with_checkpoints_is_refused(straight_run, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(bandit_flags(8, "--run-dir", str(straight_run[0])))
    assert exit_info.value.code == 2
    assert "--resume" in capsys.readouterr().err


def test_load_policy_from_a_run_folder(straight_run):
    run_dir, cfg, state = straight_run
    loaded_cfg, policy = rcpo_jax.load_policy(run_dir)
    assert loaded_cfg == cfg
    obs = np.ones((3, 1), np.float32)
    action = np.asarray(jax.jit(policy)(obs))
    np.testing.assert_array_equal(action, np.asarray(rcpo_jax.make_policy(cfg, state)(obs)))
    assert action.shape == (3, 1) and np.all(np.abs(action) <= 1)
    _, sampler = rcpo_jax.load_policy(run_dir, deterministic=False)
    assert np.all(np.isfinite(sampler(obs, jax.random.PRNGKey(0))))


def test_restore_and_load_policy_take_a_run_its_checkpoints_or_one_checkpoints_folder(straight_run, tmp_path):
    """The policy is built from the actor and the normaliser alone; a foreign folder named like a
    checkpoint and an uncommitted (tmp) one are refused naming them."""
    run_dir, cfg, state = straight_run
    obs = np.ones((3, 1), np.float32)
    expected = np.asarray(rcpo_jax.make_policy(cfg, state)(obs))
    for path in (run_dir, run_dir / "checkpoints", run_dir / "checkpoints" / "8"):
        loaded_cfg, policy = rcpo_jax.load_policy(path)
        assert loaded_cfg == cfg
        np.testing.assert_array_equal(np.asarray(jax.jit(policy)(obs)), expected)
    assert int(checkpoints.restore(run_dir / "checkpoints" / "6")[1].iteration) == 6
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    (copy / "checkpoints" / "7" / "stuff").mkdir(parents=True)  # not ours
    with pytest.raises(checkpoints.CheckpointError, match=f"checkpoint {copy / 'checkpoints' / '7'}: cannot read"):
        checkpoints.restore(copy, step=7)
    shutil.copytree(copy / "checkpoints" / "8", copy / "checkpoints" / "9.orbax-checkpoint-tmp")
    assert checkpoints.list_checkpoints(copy) == [6, 7, 8]
    with pytest.raises(checkpoints.CheckpointError, match="not a committed checkpoint"):
        checkpoints.load_policy(copy / "checkpoints" / "9.orbax-checkpoint-tmp")


def test_a_failed_save_quiets_only_checkpoint_io_tracebacks_afterwards(straight_run, tmp_path, monkeypatch):
    """After a save fails (a full disk), the tracebacks orbax's threads log later are dropped, but a
    library or notebook process keeps every other logged traceback."""
    import errno
    import logging

    _, cfg, state = straight_run
    manager = checkpoints.open_manager(tmp_path / "run", keep=2)

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "run"))

    monkeypatch.setattr(manager, "save", full_disk)
    monkeypatch.setattr(checkpoints._WRITE_ERROR_LOGS, "after_failure", False)
    with pytest.raises(OSError):
        checkpoints.save_checkpoint(manager, state, cfg)
    log = logging.getLogger("absl")
    try:
        assert checkpoints._WRITE_ERROR_LOGS.after_failure

        def record(error, pathname):
            return logging.LogRecord("absl", logging.ERROR, pathname, 1, "failed", None, (type(error), error, None))

        users = record(ValueError("a user's own error"), "/home/user/notebook.py")
        assert all(f.filter(users) for f in log.filters)
        orbax_thread = record(RuntimeError("late write"), "/site-packages/orbax/checkpoint/async_utils.py")
        assert not all(f.filter(orbax_thread) for f in log.filters)
    finally:
        log.removeFilter(checkpoints._WRITE_ERROR_LOGS)
        logging.getLogger("asyncio").removeFilter(checkpoints._WRITE_ERROR_LOGS)


def test_the_lock_is_on_the_folder_so_deleting_its_file_does_not_free_it(tmp_path):
    """Released, the lock deletes its file; while held, deleting (or replacing) run.lock does
    not free the folder: the flock is on the folder itself, so two runs can never write there
    at once however the file is handled."""
    run_dir = tmp_path / "run"
    lock = run_folder.RunDirLock(run_dir)
    path = run_dir / run_folder.RUN_LOCK
    assert path.read_text().startswith(f"pid {os.getpid()} on ")
    with pytest.raises(run_folder.RunDirInUse, match="is in use by pid"):
        run_folder.RunDirLock(run_dir)
    path.unlink()
    with pytest.raises(run_folder.RunDirInUse, match="is in use by another process"):
        run_folder.check_run_dir_free(run_dir)
    with pytest.raises(run_folder.RunDirInUse):
        run_folder.RunDirLock(run_dir)
    lock.release()
    assert not path.exists()
    with run_folder.RunDirLock(run_dir):  # free again
        assert path.exists()
    assert not path.exists()


def test_truncating_the_logs_drops_later_and_torn_rows(tmp_path):
    log = tmp_path / "metrics.jsonl"
    log.write_text("".join(json.dumps({"iteration": i, "x": i}) + "\n" for i in range(1, 6)) + '{"iteration": 6, "x"')
    assert run_folder.truncate_metrics(log, 3) == 3
    assert [json.loads(line)["iteration"] for line in log.read_text().splitlines()] == [1, 2, 3]
    assert run_folder.truncate_metrics(tmp_path / "missing.jsonl", 3) == 0
    table = tmp_path / "metrics.csv"
    table.write_text("iteration,x\n" + "".join(f"{i},{i}\n" for i in range(1, 6)) + "6,")
    assert run_folder.truncate_csv(table, 3) == 3
    assert table.read_text() == "iteration,x\n1,1\n2,2\n3,3\n"
    assert run_folder.truncate_csv(tmp_path / "missing.csv", 3) == 0


def _ant_config():
    return rcpo_jax.RCPOConfig(
        env="ant",
        cost="torque",
        num_envs=4,
        unroll_length=4,
        batch_size=4,
        num_minibatches=2,
        num_epochs=2,
        episode_length=6,
        num_timesteps=4 * 4 * 2 * 2,
        lambda_lr=1e-3,
        policy_hidden_sizes=(16,),
        value_hidden_sizes=(16,),
    )


def _random_like(abstract, seed=0):
    """Arrays of ``abstract``'s structure filled with random bits' worth of values."""
    rng = np.random.default_rng(seed)

    def fill(s):
        if np.issubdtype(s.dtype, np.floating):
            value = rng.standard_normal(s.shape)
        elif s.dtype == np.bool_:
            value = rng.integers(0, 2, s.shape)
        else:
            value = rng.integers(0, 1000, s.shape)
        return jax.device_put(np.asarray(value, s.dtype), s.sharding)

    return jax.tree.map(fill, abstract)


def test_mjx_ant_state_round_trips(tmp_path):
    """The MJX Data (with its zero-size arrays), the env ``info`` dict and every other leaf of an
    Ant TrainState survive save -> restore bit for bit, and the restored state drives a policy.
    Random values in the exact structure avoid compiling ``init`` (tens of CPU seconds; real Ant
    training through --resume is the slow test below)."""
    cfg = _ant_config()
    trainer = rcpo_jax.make_trainer(cfg)
    abstract = checkpoints.abstract_state(trainer)
    assert any(0 in leaf.shape for leaf in jax.tree.leaves(abstract))  # orbax can't save those
    state = _random_like(abstract).replace(iteration=jax.numpy.asarray(3, jax.numpy.int32))
    manager = checkpoints.open_manager(tmp_path, keep=1)
    checkpoints.save_checkpoint(manager, state, cfg)
    manager.close()
    loaded_cfg, restored = checkpoints.restore_latest(tmp_path)
    assert loaded_cfg == cfg
    assert_same_tree(state, restored)
    assert set(restored.envs.env_state.info) >= {"cost", "first_obs", "first_pipeline_state", "steps"}
    # (load_policy = restore + make_policy; tested on the bandit, one Ant restore is enough here)
    policy = rcpo_jax.make_policy(loaded_cfg, restored)
    assert policy(restored.envs.env_state.obs).shape == (4, 8)


def test_a_nonfinite_state_is_never_saved(tmp_path):
    cfg = cli.resolve_config(cli.build_parser().parse_args(bandit_flags(8)))[0]
    trainer = rcpo_jax.make_trainer(cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    hook = checkpoints.CheckpointHook(every=1)
    ctx = RunContext(cfg, tmp_path, trainer)
    hook.on_start(ctx, state)
    bad = state.replace(
        iteration=state.iteration + 1, multiplier=state.multiplier.replace(value=jax.numpy.asarray(np.nan, np.float32))
    )
    with pytest.raises(NonFiniteError, match="multiplier.value"):
        hook.on_chunk(ctx, bad, [{"iteration": 1}])
    assert checkpoints.list_checkpoints(tmp_path) == []
    hook.on_chunk(ctx, state.replace(iteration=state.iteration + 1), [{"iteration": 1}])
    assert checkpoints.list_checkpoints(tmp_path) == [1]


@pytest.mark.slow
def test_mjx_ant_resume_is_bit_identical(tmp_path):
    """Real Ant training through the CLI: 2 updates straight == 1 + --resume + 1."""
    flags = [
        "--env",
        "ant",
        "--cost",
        "torque",
        "--num-envs",
        "4",
        "--unroll-length",
        "4",
        "--batch-size",
        "4",
        "--num-minibatches",
        "2",
        "--num-epochs",
        "2",
        "--episode-length",
        "6",
        "--lambda-lr",
        "0.001",
        "--policy-hidden-sizes",
        "16",
        "--value-hidden-sizes",
        "16",
        "--log-every",
        "1",
        "--checkpoint-every",
        "1",
    ] + QUIET
    steps = 4 * 4 * 2
    assert cli.main(flags + ["--num-timesteps", str(2 * steps), "--run-dir", str(tmp_path / "a")]) == 0
    assert cli.main(flags + ["--num-timesteps", str(steps), "--run-dir", str(tmp_path / "b")]) == 0
    assert cli.main(["--resume", str(tmp_path / "b"), "--num-timesteps", str(2 * steps)] + QUIET) == 0
    _, straight = checkpoints.restore_latest(tmp_path / "a")
    _, resumed = checkpoints.restore_latest(tmp_path / "b")
    assert_same_tree(straight, resumed)
    assert metric_rows(tmp_path / "a") == metric_rows(tmp_path / "b")


def _complete_rows(run_dir):
    """The metric rows of ``run_dir``'s log, without a last line torn by a kill."""
    rows = []
    path = run_dir / "metrics.jsonl"
    for line in path.read_text().splitlines() if path.exists() else []:
        try:
            rows.append(json.loads(line))
        except ValueError:
            pass
    return rows


def _kill_at_a_random_point(argv, run_dir, rng, last_row=6):
    """Runs the CLI in a subprocess and sends it SIGKILL at a random moment of its training:
    once its log holds 1 to 4 rows past its latest checkpoint (at most ``last_row``), after a
    random delay of up to 0.25 s. Returns whether the kill landed before it ended by itself."""
    start = (checkpoints.list_checkpoints(run_dir) or [0])[-1]  # a resume logs on from there
    target = min(start + int(rng.integers(1, 5)), last_row)
    proc = subprocess.Popen(
        [sys.executable, "-m", "rcpo_jax.host.cli"] + argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 240
        while len(_complete_rows(run_dir)) < target and proc.poll() is None:
            assert time.monotonic() < deadline, "the run never started training"
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.25))
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    return proc.returncode == -signal.SIGKILL


def _assert_nothing_lost_or_mixed(run_dir):
    """After a kill: the log holds updates 1, 2, ... once each (a torn last line aside), every
    committed checkpoint's updates are logged, and the latest checkpoint loads, finite."""
    iterations = [row["iteration"] for row in _complete_rows(run_dir)]
    assert iterations == list(range(1, len(iterations) + 1)), iterations
    steps = checkpoints.list_checkpoints(run_dir)
    if steps:
        assert steps[-1] <= len(iterations), (steps, iterations)
        _, state = checkpoints.restore_latest(run_dir)
        assert int(state.iteration) == steps[-1]
        assert checkpoints.nonfinite_fields(state) == []


@pytest.mark.parametrize(
    "rounds,seed",
    [
        (1, 0),
        pytest.param(3, 1, marks=pytest.mark.slow),
        pytest.param(6, 2, marks=pytest.mark.slow),
    ],
    ids=["one_round", "three_rounds", "six_rounds"],
)
def test_kill_9_at_random_points_loses_and_mixes_nothing_and_resume_is_exact(straight_run, tmp_path, rounds, seed):
    """Kills the CLI (a checkpoint every 2 updates) at random points, resuming it each time;
    after each kill nothing is lost or mixed, and the finished run is bit-identical to the
    straight one, with one row per update."""
    straight_dir, _, straight_state = straight_run
    run_dir = tmp_path / "run"
    rng = np.random.default_rng(seed)
    fresh = bandit_flags(8, "--run-dir", str(run_dir), "--checkpoint-every", "2", "--keep-checkpoints", "2")
    resume = ["--resume", str(run_dir)] + QUIET
    landed = []
    for _ in range(rounds):
        argv = resume if checkpoints.list_checkpoints(run_dir) else fresh
        landed.append(_kill_at_a_random_point(argv, run_dir, rng))
        _assert_nothing_lost_or_mixed(run_dir)
    assert any(landed), "no kill landed before its run ended"
    if checkpoints.list_checkpoints(run_dir):
        code = cli.main(resume)
    else:  # killed before the first save: a new run into the folder is allowed
        code = cli.main(fresh)
    assert code == 0
    _, state = checkpoints.restore_latest(run_dir)
    assert_same_tree(straight_state, state)
    assert metric_rows(run_dir) == metric_rows(straight_dir)


def test_resume_keeps_the_run_options_of_the_run_unless_given_again(tmp_path):
    run_dir = tmp_path / "run"
    flags = bandit_flags(4, "--run-dir", str(run_dir), "--checkpoint-every", "1", "--keep-checkpoints", "5")
    flags[flags.index("--log-every") + 1] = "1"
    assert cli.main(flags) == 0
    assert checkpoints.list_checkpoints(run_dir) == [1, 2, 3, 4]
    # Resumed without them: a checkpoint every update, 5 kept, one update per chunk, as before.
    assert cli.main(["--resume", str(run_dir), "--num-timesteps", str(8 * STEPS_PER_ITERATION)] + QUIET) == 0
    assert checkpoints.list_checkpoints(run_dir) == [4, 5, 6, 7, 8]
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert len({row["wall_time"] for row in rows[4:]}) == 4  # each chunk's rows share a wall_time
    # Given again, an option replaces the saved one; the others stay.
    assert (
        cli.main(
            ["--resume", str(run_dir), "--num-timesteps", str(10 * STEPS_PER_ITERATION), "--checkpoint-every", "2"]
            + QUIET
        )
        == 0
    )
    assert checkpoints.list_checkpoints(run_dir) == [5, 6, 7, 8, 10]
    meta = checkpoints.read_meta(checkpoints.checkpoint_dir(run_dir) / "10")
    assert meta["run_options"] == {
        "log_every": 1,
        "checkpoint_every": 2,
        "keep_checkpoints": 5,
        "tensorboard": False,
        "plots": False,
        "track": [],
        "video": False,
    }
