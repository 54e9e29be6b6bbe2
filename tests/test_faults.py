"""The fault suite: what a run does when its env, its folder, a signal or the file system
misbehaves. Each promise of docs/runs.md ("Faults") names its test here. Where the promise is
what a process prints or its exit status, the test runs a real process (``fault_envs.py``,
the commands with the test envs registered); the many-case rounds are ``slow``."""

import json
import os
import pathlib
import resource
import shutil
import signal
import subprocess
import sys
import tracemalloc

import jax
import pytest

import tiny_bandit
from rcpo_jax.core.evaluate import evaluate_policy
from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.host import checkpoints, cli, run_folder
from rcpo_jax.host.hooks import file_system_error

REPO = pathlib.Path(__file__).resolve().parents[1]
LAUNCHER = [sys.executable, str(REPO / "tests" / "fault_envs.py")]
SIZES = tiny_bandit.SIZES[2:]  # the tiny run's flags without "--cost square"
RUN = ["--log-every", "1", "--checkpoint-every", "1", "--keep-checkpoints", "10"]


def _launch(*args, preexec_fn=None, timeout=300):
    """``fault_envs.py ARGS`` as a process: ``(exit status, stdout, stderr)``."""
    done = subprocess.run(
        [*LAUNCHER, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout, preexec_fn=preexec_fn
    )
    return done.returncode, done.stdout, done.stderr


def _one_line(err: str) -> str:
    """The one line a failed command printed on stderr (no traceback)."""
    assert "Traceback" not in err and "Event loop is closed" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A tiny bandit run of 4 iterations, a checkpoint after each (in-process: compiled once)."""
    run_dir = tmp_path_factory.mktemp("faults") / "run"
    flags = [*tiny_bandit.BANDIT, *tiny_bandit.QUIET, *RUN, "--num-timesteps", "64", "--run-dir", str(run_dir)]
    assert cli.main(flags) == 0
    return run_dir


@pytest.fixture
def run_copy(finished_run, tmp_path):
    """A copy of ``finished_run`` with its last checkpoint (4) removed: a resume has work to do."""
    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir)
    shutil.rmtree(checkpoints.checkpoint_dir(run_dir) / "4")
    return run_dir


def _resume(run_dir, *flags):
    return cli.main(["--resume", str(run_dir), "--quiet", *flags])


# ----- non-finite rewards and costs: an error of the run, never a result -----


def test_an_env_with_nan_costs_fails_the_run_naming_env_field_and_steps(tmp_path):
    """Fails if the resets hide the NaN costs (exit 0, "feasible": true) or the line does not
    name the env, the field and the count."""
    run_dir = tmp_path / "run"
    code, out, err = _launch(
        "train", "--env", "nan_cost_bandit", "--cost", "nan", *SIZES, *tiny_bandit.QUIET, "--num-timesteps", "64",
        "--run-dir", str(run_dir),
    )  # fmt: skip
    assert code == 3, (out, err)
    assert "env 'nan_cost_bandit' returned a non-finite" in err and "cost in " in err and "env steps of update 1" in err
    assert "Traceback" not in err
    assert not (run_dir / "summary.json").exists()


def test_nonfinite_resets_beyond_the_tolerated_fraction_fail_the_run():
    """``max_nonfinite_resets``: physics resets up to the fraction pass, more fail; a reward or
    cost fails at any count. Fails if the rule or its message changes."""
    from rcpo_jax.core.guard import env_nonfinite_failure

    row = {"iteration": 3, "nonfinite_env_resets": 2.0, "nonfinite_reward_steps": 0.0, "nonfinite_cost_steps": 0.0}
    assert env_nonfinite_failure(row, "ant", 100, 0.02) is None
    assert "2 of the 100 env steps of update 3 were reset for non-finite physics" in env_nonfinite_failure(
        row, "ant", 100, 0.01
    )
    row.update(nonfinite_env_resets=1.0, nonfinite_reward_steps=1.0)
    assert "returned a non-finite (NaN, inf or float32-overflowing) reward in 1 of the 100" in env_nonfinite_failure(
        row, "ant", 100, 1.0
    )
    with pytest.raises(ValueError, match="max_nonfinite_resets: must be in \\[0, 1\\]"):
        tiny_bandit.config(1, max_nonfinite_resets=1.5)


def test_an_env_without_info_cost_is_one_clear_error():
    """Fails if the bare ``KeyError: 'cost'`` comes back."""
    import jax

    import rcpo_jax
    from rcpo_jax.envs.tiny import ConstrainedBandit

    cfg = tiny_bandit.config(1, env="custom", cost_limit=0.25, constraint="mean")
    trainer = rcpo_jax.make_trainer(cfg, env=ConstrainedBandit())
    with pytest.raises(ValueError, match=r"env ConstrainedBandit: its step\(\) must write the step's cost"):
        jax.jit(trainer.train_step)(jax.jit(trainer.init)(jax.random.PRNGKey(0)))


# ----- the run folder stays whole -----


def test_a_new_run_refuses_a_folder_holding_another_runs_files(finished_run, tmp_path, capsys):
    """Fails if a new run writes into a folder with another run's logs (checkpoints removed)."""
    run_dir = tmp_path / "other"
    shutil.copytree(finished_run, run_dir)
    shutil.rmtree(checkpoints.checkpoint_dir(run_dir))
    before = (run_dir / "metrics.jsonl").read_text()
    flags = [*tiny_bandit.BANDIT, *tiny_bandit.QUIET, "--num-timesteps", "32", "--run-dir", str(run_dir)]
    with pytest.raises(SystemExit) as stop:
        cli.main(flags)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "holds another run's files (config.json, metrics.jsonl, metrics.csv, summary.json" in err
    assert (run_dir / "metrics.jsonl").read_text() == before


def test_resume_refuses_checkpoints_of_another_run(run_copy, capsys):
    """Fails if a checkpoint whose config differs from the folder's config.json is resumed."""
    config = json.loads((run_copy / "config.json").read_text())
    config["entropy_cost"] = 0.5
    (run_copy / "config.json").write_text(json.dumps(config))
    with pytest.raises(SystemExit) as stop:
        _resume(run_copy)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "config.json belongs to another run (entropy_cost (0.5 there, " in err
    assert json.loads((run_copy / "config.json").read_text())["entropy_cost"] == 0.5  # not overwritten


def test_resume_rebuilds_a_deleted_or_garbled_log_from_its_twin_and_says_so(run_copy, capsys):
    """Fails if metrics.jsonl is restarted at the checkpoint (3 rows short of 4) or a garbled
    row is dropped without a word."""
    (run_copy / "metrics.jsonl").unlink()
    assert _resume(run_copy, "--no-plots") == 0
    out = capsys.readouterr().out
    assert "metrics.jsonl: rebuilt iterations 1-3 from metrics.csv" in out
    rows = [json.loads(line) for line in (run_copy / "metrics.jsonl").read_text().splitlines()]
    assert [row["iteration"] for row in rows] == [1, 2, 3, 4]
    lines = (run_copy / "metrics.jsonl").read_text().splitlines()
    lines[1] = lines[1][:20] + "#garbage"
    (run_copy / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    (run_copy / "metrics.csv").write_text((run_copy / "metrics.csv").read_text().splitlines()[0] + "\n")
    shutil.rmtree(checkpoints.checkpoint_dir(run_copy) / "4")
    with pytest.raises(SystemExit) as stop:
        _resume(run_copy)
    assert stop.value.code == 2
    assert "lacks iterations 2 (the checkpoint is at iteration 3) and metrics.csv does not hold" in (
        capsys.readouterr().err
    )


def test_resume_keeps_every_run_option(run_copy):
    """Fails if --no-tensorboard / --no-plots (or the other run options) are lost on --resume."""
    meta = checkpoints.read_meta(checkpoints.checkpoint_dir(run_copy) / "3")
    assert meta["run_options"] == {
        "checkpoint_every": 1,
        "keep_checkpoints": 10,
        "log_every": 1,
        "tensorboard": False,
        "plots": False,
        "track": [],
        "video": False,
    }
    assert set(meta["run_options"]) == set(cli.RUN_OPTIONS)
    assert _resume(run_copy) == 0
    assert not (run_copy / "tensorboard").exists() and not (run_copy / "plots").exists()


def test_a_renamed_checkpoint_folder_is_one_clear_error(run_copy, capsys):
    """Fails if ``checkpoints/3`` renamed to ``1000`` gives a traceback or is resumed."""
    base = checkpoints.checkpoint_dir(run_copy)
    (base / "3").rename(base / "1000")
    with pytest.raises(SystemExit) as stop:
        _resume(run_copy)
    assert stop.value.code == 2
    assert "its metadata says iteration 3, not 1000 (a renamed or copied folder?)" in capsys.readouterr().err


def test_deleting_run_lock_does_not_let_a_second_run_in(tmp_path):
    """Fails if the lock lives only in the file: deleting it would free the folder."""
    run_dir = tmp_path / "run"
    with run_folder.RunDirLock(run_dir):
        (run_dir / run_folder.RUN_LOCK).unlink()
        with pytest.raises(run_folder.RunDirInUse):
            run_folder.RunDirLock(run_dir)


def test_a_dangling_symlink_run_dir_is_refused(tmp_path, capsys):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "nowhere")
    with pytest.raises(SystemExit) as stop:
        cli.main([*tiny_bandit.BANDIT, "--num-timesteps", "16", "--run-dir", str(link)])
    assert stop.value.code == 2
    assert "is a symbolic link to" in capsys.readouterr().err


# ----- sizes -----


def test_validation_memory_does_not_grow_with_num_timesteps():
    """Fails if a check allocates an array of num_iterations (2**27 iterations here)."""
    tracemalloc.start()
    try:
        tiny_bandit.config(1, num_timesteps=2**31 - 1)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 200e6, peak
    for field, value in (("num_timesteps", 10**13), ("episode_length", 2**31), ("num_envs", 2**40)):
        with pytest.raises(ValueError, match=f"{field}: must be below 2\\*\\*31"):
            RCPOConfig.from_dict({**tiny_bandit.config(1).to_dict(), field: value})


def test_evaluate_bounds_its_counts(capsys):
    from rcpo_jax.host import evaluate

    for flag, value in (("--episodes", "100000000000"), ("--episode-length", str(2**31))):
        with pytest.raises(SystemExit) as stop:
            evaluate.build_parser().parse_args(["run", flag, value])
        assert stop.value.code == 2
        assert "must be an integer in [1, " in capsys.readouterr().err
    cfg = RCPOConfig(env="bandit", cost="square")
    for field, kwargs in (("num_episodes", {"num_episodes": 10**11}), ("episode_length", {"episode_length": 2**31})):
        arguments = {"num_episodes": 4, **kwargs}
        with pytest.raises(ValueError, match=rf"{field}: must be an integer in \[1, "):
            evaluate_policy(cfg, lambda obs: obs[..., :1], key=jax.random.PRNGKey(0), **arguments)


def test_plot_of_a_garbled_log_is_one_line(finished_run, tmp_path, capsys):
    """Fails if a garbage row gives a JSONDecodeError traceback; a torn last line is skipped."""
    from rcpo_jax.host import plots

    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir, ignore=shutil.ignore_patterns("checkpoints"))
    log = run_dir / "metrics.jsonl"
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines) + "\n" + lines[0][:30])  # torn: being written
    assert plots.main([str(run_dir)]) == 0
    log.write_text("\n".join([lines[0], "garbage", *lines[1:]]) + "\n")
    capsys.readouterr()
    assert plots.main([str(run_dir)]) == 1
    assert f"{log}: line 2 is not a metrics row" in capsys.readouterr().err


# ----- signals and the file system -----


def test_file_system_errors_are_named_along_the_chain():
    """Fails if an ENOSPC wrapped by orbax (or only in a message) is not found."""
    try:
        try:
            raise OSError(28, os.strerror(28), "/run/checkpoints/3/state")
        except OSError as inner:
            raise RuntimeError("save failed") from inner
    except RuntimeError as error:
        assert file_system_error(error) == "cannot write /run/checkpoints/3/state: No space left on device (ENOSPC)"
    assert "(EFBIG)" in file_system_error(ValueError("WRITE failed: File too large [tensorstore]"))
    assert file_system_error(ValueError("bad value")) is None


def _start_long_run(run_dir, *flags):
    """A tiny bandit run of 10,000 iterations as a process, returned once it has logged its first
    progress line (the signal handlers are in place by then)."""
    process = subprocess.Popen(
        [*LAUNCHER, "train", *tiny_bandit.BANDIT, "--no-plots", "--progress", "lines", "--log-every", "1",
         "--num-timesteps", str(16 * 10000), "--run-dir", str(run_dir), *flags],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    for line in process.stdout:
        if line.startswith("[") and "steps" in line:
            break
    return process


def test_sigint_stops_at_a_safe_point_with_one_line_and_status_130(tmp_path):
    """Fails if Ctrl-C prints a KeyboardInterrupt traceback, exits otherwise than 130, or
    loses the iterations done (a checkpoint is saved where it stopped, and --resume goes on)."""
    run_dir = tmp_path / "run"
    process = _start_long_run(run_dir, "--no-tensorboard", "--checkpoint-every", "1000")
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    line = _one_line(err)
    assert line.startswith("rcpo-train: interrupted by SIGINT after iteration "), line
    assert f"continue with: rcpo-train --resume {run_dir}" in line
    stopped = int(line.split("after iteration ")[1].split(";")[0])
    assert checkpoints.list_checkpoints(run_dir) == [stopped]
    assert len((run_dir / "metrics.jsonl").read_text().splitlines()) == stopped


@pytest.mark.parametrize(
    "command, signum",
    [
        ("eval", "SIGTERM"),
        ("plot", "SIGINT"),
        pytest.param("eval", "SIGINT", marks=pytest.mark.slow),
        pytest.param("plot", "SIGTERM", marks=pytest.mark.slow),
    ],
)
def test_eval_and_plot_stop_on_a_signal_with_one_line_and_write_nothing(finished_run, tmp_path, command, signum):
    """Fails if SIGINT or SIGTERM during rcpo-eval or rcpo-plot prints a traceback, exits otherwise
    than 128 + the signal, or leaves a file written."""
    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir, ignore=shutil.ignore_patterns("plots"))
    before = sorted(p.relative_to(run_dir) for p in run_dir.rglob("*"))
    done = subprocess.run(
        [*LAUNCHER, command, str(run_dir)], cwd=REPO, capture_output=True, text=True, timeout=300,
        env={**os.environ, "FAULT_SIGNAL": signum},
    )  # fmt: skip
    assert done.returncode == 128 + signal.Signals[signum], done.stderr
    assert _one_line(done.stderr).startswith(f"rcpo-{command}: interrupted by {signum}")
    assert sorted(p.relative_to(run_dir) for p in run_dir.rglob("*")) == before


# ----- the slow rounds: more cases of each class, each a real process -----


@pytest.mark.slow
@pytest.mark.parametrize(
    "flags, expected",
    [
        (["--env", "inf_reward_bandit", "--cost", "square", *SIZES], "env 'inf_reward_bandit' returned a non-finite"),
        (
            ["--env", "mars_rover", "--cost", "crater", "--env-kwargs", '{"step_reward": 1e39}', "--num-envs", "8",
             "--batch-size", "8", "--num-minibatches", "1", "--unroll-length", "4", "--episode-length", "20",
             "--lambda-lr", "0.001"],
            "env 'mars_rover' returned a non-finite (NaN, inf or float32-overflowing) reward",
        ),
    ],
)  # fmt: skip
def test_overflowing_rewards_fail_the_run(tmp_path, flags, expected):
    code, out, err = _launch(
        "train", *flags, *tiny_bandit.QUIET, "--num-timesteps", "64", "--run-dir", str(tmp_path / "r")
    )
    assert code == 3, (out, err)
    assert expected in err and "Traceback" not in err


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_stop_with_one_line_and_128_plus_the_signal(tmp_path, signum):
    run_dir = tmp_path / "run"
    process = _start_long_run(run_dir)
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 128 + signum, err
    assert _one_line(err).startswith(f"rcpo-train: interrupted by {signal.Signals(signum).name} after iteration ")
    assert len(checkpoints.list_checkpoints(run_dir)) == 1


@pytest.mark.slow
def test_a_second_sigint_stops_at_once_with_one_line_and_keeps_the_checkpoints(tmp_path):
    """The first Ctrl-C asks for a stop at the next safe point, a second one stops wherever the run
    is (a save included): one line, status 130, and a resume from what is on disk goes on."""
    run_dir = tmp_path / "run"
    process = _start_long_run(run_dir, "--no-tensorboard", "--checkpoint-every", "1")
    process.send_signal(signal.SIGINT)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert _one_line(err).startswith("rcpo-train: interrupted by SIGINT")
    assert checkpoints.list_checkpoints(run_dir)
    code, _, err = _launch("train", "--resume", str(run_dir), "--quiet", "--num-timesteps", str(16 * 40))
    assert code == 0, err


def _file_size_limit(limit_bytes):
    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))


@pytest.mark.slow
@pytest.mark.parametrize("tensorboard", ["--tensorboard", "--no-tensorboard"])
def test_a_file_size_limit_ends_the_run_with_one_line_not_a_hang(tmp_path, tensorboard):
    """``ulimit -f 40``: fails if the run hangs (the TensorBoard writer's thread died) or prints
    a traceback; the checkpoints complete before stay restorable."""
    run_dir = tmp_path / "run"
    code, out, err = _launch(
        "train", *tiny_bandit.BANDIT, "--quiet", "--no-plots", tensorboard, *RUN, "--num-timesteps",
        str(16 * 400), "--run-dir", str(run_dir), preexec_fn=_file_size_limit(40 * 1024), timeout=240,
    )  # fmt: skip
    assert code == 1, (out, err)
    line = _one_line(err)
    assert "File too large" in line and "(EFBIG)" in line, line
    steps = checkpoints.list_checkpoints(run_dir)
    if steps:
        checkpoints.restore(run_dir, steps[-1])


@pytest.mark.slow
def test_a_full_disk_during_a_write_is_one_line(finished_run, tmp_path):
    """``summary.json`` on ``/dev/full`` (every write ENOSPC): fails on a traceback or another
    status; the checkpoints saved before stay restorable."""
    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir)
    shutil.rmtree(checkpoints.checkpoint_dir(run_dir) / "4")
    (run_dir / "summary.json").unlink()
    os.symlink("/dev/full", run_dir / "summary.json")
    code, out, err = _launch("train", "--resume", str(run_dir), "--quiet")
    assert code == 1, (out, err)
    assert "No space left on device (ENOSPC)" in _one_line(err)
    assert checkpoints.list_checkpoints(run_dir)[:3] == [1, 2, 3]
    checkpoints.restore(run_dir, 3)


def _mount_tmpfs(path: pathlib.Path, size_bytes: int) -> bool:
    """A tmpfs of ``size_bytes`` at ``path`` (needs root and a kernel that allows it)."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_bytes}", "tmpfs", str(path)], capture_output=True)
    return done.returncode == 0


@pytest.mark.slow
def test_a_full_disk_during_a_checkpoint_save_is_one_line_and_keeps_the_saved_ones(finished_run, tmp_path):
    """The run folder on a small tmpfs with less room left than one checkpoint: the resumed run's
    next orbax save hits ENOSPC. Fails on a traceback, another status or a damaged checkpoint 3."""
    small = tmp_path / "small"
    small.mkdir()
    folder_bytes = sum(p.stat().st_size for p in finished_run.rglob("*") if p.is_file())
    if not _mount_tmpfs(small, folder_bytes + (4 << 20)):
        pytest.skip("needs root and a tmpfs mount")
    try:
        run_dir = small / "run"
        shutil.copytree(finished_run, run_dir)
        shutil.rmtree(checkpoints.checkpoint_dir(run_dir) / "4")
        step_bytes = sum(p.stat().st_size for p in (checkpoints.checkpoint_dir(run_dir) / "3").rglob("*"))
        stats = os.statvfs(small)
        free = stats.f_bavail * stats.f_frsize
        # leave a third of a checkpoint free: the metrics rows fit, the next save does not
        (small / "filler").write_bytes(b"\0" * max(0, free - step_bytes // 3))
        code, out, err = _launch("train", "--resume", str(run_dir), "--quiet")
        assert code == 1, (out, err)
        line = _one_line(err)
        assert "(ENOSPC)" in line and "last good checkpoint" in line, line
        assert checkpoints.list_checkpoints(run_dir)[:3] == [1, 2, 3]
        checkpoints.restore(run_dir, 3)
    finally:
        subprocess.run(["umount", str(small)], check=False)


@pytest.mark.slow
@pytest.mark.skipif(os.geteuid() == 0, reason="root writes to read-only folders")
def test_a_read_only_run_folder_is_one_line_for_each_command(finished_run, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir)
    shutil.rmtree(checkpoints.checkpoint_dir(run_dir) / "4")
    for path in [run_dir, *run_dir.rglob("*")]:
        if path.is_dir():
            path.chmod(0o555)
    try:
        for args in (["train", "--resume", str(run_dir), "--quiet"], ["eval", str(run_dir)], ["plot", str(run_dir)]):
            code, out, err = _launch(*args)
            assert code == 1, (args, out, err)
            assert "Permission denied" in _one_line(err) or "not writable" in _one_line(err)
            assert "J_C" not in out  # evaluate says it cannot write before evaluating
    finally:
        for path in [run_dir, *run_dir.rglob("*")]:
            if path.is_dir():
                path.chmod(0o755)


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["truncate_manifest", "delete_manifest", "truncate_data"])
def test_a_damaged_checkpoint_is_one_line_in_a_real_process(finished_run, tmp_path, damage):
    """Fails if the one-line error is followed by "Event loop is closed" tracebacks (they only
    show in a real process, at its exit)."""
    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir)
    shutil.rmtree(checkpoints.checkpoint_dir(run_dir) / "4")
    for step in ("1", "2"):
        shutil.rmtree(checkpoints.checkpoint_dir(run_dir) / step)
    state = checkpoints.checkpoint_dir(run_dir) / "3" / "state"
    manifest = next(state.rglob("manifest.ocdbt"))
    if damage == "truncate_manifest":
        manifest.write_bytes(manifest.read_bytes()[:10])
    elif damage == "delete_manifest":
        manifest.unlink()
    else:
        for data in (p for p in state.rglob("*") if p.is_file() and "d" == p.parent.name):
            data.write_bytes(data.read_bytes()[:8])
    code, out, err = _launch("train", "--resume", str(run_dir), "--quiet")
    assert code == 2, (out, err)
    assert "is damaged or truncated and cannot be restored" in _one_line(err)
