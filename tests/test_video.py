"""``rcpo-train --video``: refused before anything is built for an env with no physics, and for
sweeps; after an MJX run, an MP4 of the final policy in the run folder where MuJoCo can render,
else one line saying what is missing, the run and its checkpoints standing (slow: MJX Ant
training on the CPU)."""

import ctypes.util
import importlib.util
import json
import os
import pathlib
import subprocess
import sys

import pytest

import tiny_bandit
from rcpo_jax.host import checkpoints, cli

ROOT = pathlib.Path(__file__).resolve().parent.parent
TINY_ANT = (
    "--env ant --cost torque --num-envs 4 --unroll-length 4 --batch-size 4 --num-minibatches 2 --num-epochs 1 "
    "--episode-length 20 --num-timesteps 32 --policy-hidden-sizes 8 --value-hidden-sizes 8 --lambda-lr 0.0005"
).split()
"""MJX Ant at the smallest sizes the config admits: one iteration, one compile."""


def _train(flags, env_changes=None, timeout=120):
    """``python train.py FLAGS`` in a fresh process (MuJoCo reads MUJOCO_GL when imported)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT)}
    env.pop("MUJOCO_GL", None)
    env.update(env_changes or {})
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *flags],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=timeout,
    )


def test_video_of_an_env_without_physics_is_one_line_and_writes_nothing(tmp_path):
    run_dir = tmp_path / "run"
    done = _train([*tiny_bandit.BANDIT, "--num-timesteps", "16", "--video", "--run-dir", str(run_dir)])
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    assert done.stderr.startswith("train.py: error: --video: env 'bandit' has no physics pipeline to film")
    assert "only the MJX envs (ant, halfcheetah" in done.stderr
    assert not run_dir.exists()


@pytest.mark.slow
def test_video_on_resume_of_an_env_without_physics_is_refused_before_the_logs_are_touched(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert cli.main([*tiny_bandit.BANDIT, "--num-timesteps", "32", *tiny_bandit.QUIET, "--run-dir", str(run_dir)]) == 0
    rows = (run_dir / "metrics.jsonl").read_text()
    with pytest.raises(SystemExit) as stop:
        cli.main(["--resume", str(run_dir), "--num-timesteps", "64", "--video", "--quiet"])
    assert stop.value.code == 2
    assert "--video: env 'bandit' has no physics pipeline to film" in capsys.readouterr().err
    assert (run_dir / "metrics.jsonl").read_text() == rows
    assert checkpoints.list_checkpoints(run_dir) == [2]


def test_video_is_not_for_sweeps(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main([*tiny_bandit.BANDIT, "--seeds", "2", "--video", "--run-dir", str(tmp_path / "run")])
    assert stop.value.code == 2
    assert "--video: not available for sweeps" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_video_after_an_mjx_run_is_an_mp4_in_the_run_folder(tmp_path):
    """Without MUJOCO_GL the command starts itself again with EGL where libEGL is found."""
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        pytest.skip("imageio-ffmpeg is not installed (the [render] extra)")
    if ctypes.util.find_library("EGL") is None:
        pytest.skip("no libEGL on this machine: no OpenGL context for MuJoCo's renderer")
    run_dir = tmp_path / "run"
    done = _train([*TINY_ANT, *tiny_bandit.QUIET, "--video", "--run-dir", str(run_dir)], timeout=600)
    if "MP4 skipped" in done.stderr:
        pytest.skip("EGL present but unusable here: " + done.stderr.strip().splitlines()[-1])
    assert done.returncode == 0, done.stderr[-3000:]
    video = run_dir / "render" / "rollout.mp4"
    assert f"video: {video}" in done.stdout
    data = video.read_bytes()
    assert data[4:8] == b"ftyp" and len(data) > 1000  # an MP4 container
    assert (run_dir / "render" / "rollout.html").is_file()
    (step,) = checkpoints.list_checkpoints(run_dir)
    meta = checkpoints.read_meta(checkpoints.checkpoint_dir(run_dir) / str(step))
    assert meta["run_options"]["video"] is True  # --resume keeps it


@pytest.mark.slow
def test_video_without_a_renderer_is_one_line_and_the_run_stands(tmp_path):
    if ctypes.util.find_library("OSMesa") is not None:
        pytest.skip("libOSMesa is installed: MUJOCO_GL=osmesa renders here")
    run_dir = tmp_path / "run"
    done = _train([*TINY_ANT, *tiny_bandit.QUIET, "--video", "--run-dir", str(run_dir)], {"MUJOCO_GL": "osmesa"}, 600)
    assert done.returncode == 0, done.stderr[-3000:]
    lines = [line for line in done.stderr.splitlines() if "--video" in line]
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("train.py: --video: MP4 skipped: MuJoCo's renderer has no OpenGL context")
    assert "libOSMesa is missing: apt-get install libosmesa6" in lines[0]
    assert not (run_dir / "render" / "rollout.mp4").exists()
    (step,) = checkpoints.list_checkpoints(run_dir)  # the final one, intact
    assert json.loads((run_dir / "summary.json").read_text())["final"]["iteration"] == step
    assert checkpoints.restore_latest(run_dir)[1].iteration == step
