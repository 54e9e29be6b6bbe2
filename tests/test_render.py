"""Rendering: Brax's HTML viewer of an MJX Ant rollout (CPU, a few steps: one compile), and the
MP4 through MuJoCo's renderer where an OpenGL context can be had (EGL), else a clear skip."""

import base64
import ctypes.util
import io
import json
import os
import re
import subprocess
import sys
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import tiny_ant_config
from rcpo_jax.host import render
import tiny_bandit

STEPS = 5


@pytest.fixture(scope="module")
def ant_rollout():
    """(cfg, env, Rollout) of an untrained policy on MJX Ant (the network as ``init`` makes it)."""
    from rcpo_jax import envs

    from rcpo_jax.core.train import make_networks, observation_size

    cfg = tiny_ant_config(episode_length=50, num_timesteps=64)
    env = envs.make("ant", cost="torque")
    networks = make_networks(cfg, env)
    params = networks.actor.init(jax.random.PRNGKey(0), jnp.zeros((1, observation_size(env))))

    def policy(obs, key):  # what make_policy builds, without its env probe
        return networks.distribution.mode(networks.actor.apply(params, obs))

    return cfg, env, render.rollout(cfg, policy, jax.random.PRNGKey(1), num_steps=STEPS, env=env)


def test_html_viewer_file_holds_the_ant_and_its_trajectory(ant_rollout, tmp_path):
    cfg, env, ro = ant_rollout
    assert ro.num_steps == STEPS and ro.qpos.shape == (STEPS + 1, env.sys.mj_model.nq)
    assert np.all(np.isfinite(ro.qpos)) and np.all(ro.cost >= 0)
    assert ro.dt == pytest.approx(env.dt)
    path = render.save_html(tmp_path / "render" / "rollout.html", env, ro)
    page = path.read_text()
    assert "<title>Brax visualizer</title>" in page and "brax-viewer" in page
    assert "visualizer/js/viewer.js" in page
    # The system and trajectory are embedded as base64 zlib JSON.
    (encoded,) = re.findall(r'var system = "([^"]+)"', page)
    system = json.loads(zlib.decompress(base64.b64decode(encoded)))
    assert "torso" in system["geoms"]
    assert len(system["states"]["x"]) == STEPS + 1
    positions = np.array([x["pos"] for x in system["states"]["x"]])
    assert positions.shape[0] == STEPS + 1 and not np.allclose(positions[0], positions[-1])


def test_mp4_is_written_where_mujoco_can_render_else_skipped_with_a_message(ant_rollout, tmp_path):
    _, env, ro = ant_rollout
    out = io.StringIO()
    path = render.save_mp4(
        tmp_path / "rollout.mp4", env.sys.mj_model, ro.qpos, fps=1 / ro.dt, width=160, height=120, stream=out
    )
    if path is None:  # this process has no GL context (headless, MUJOCO_GL unset)
        assert "MP4 skipped" in out.getvalue() and "MUJOCO_GL=egl" in out.getvalue()
    else:
        assert path.stat().st_size > 0


@pytest.mark.slow
def test_mp4_through_egl_in_a_fresh_process(ant_rollout, tmp_path):
    """MuJoCo picks its GL backend at import, so EGL is tried in a process that starts with it."""
    pytest.importorskip("imageio_ffmpeg")
    if ctypes.util.find_library("EGL") is None:
        pytest.skip("no libEGL on this machine")
    _, _, ro = ant_rollout
    np.save(tmp_path / "qpos.npy", ro.qpos)
    script = (
        "import sys, numpy as np, envs\n"
        "from rcpo_jax.host import render\n"
        "env = envs.make('ant', cost='torque')\n"
        "path = render.save_mp4(sys.argv[1], env.sys.mj_model, np.load(sys.argv[2]), fps=20,"
        " width=160, height=120)\n"
        "print('WROTE', path)\n"
    )
    env = {**os.environ, "MUJOCO_GL": "egl", "JAX_PLATFORMS": "cpu"}
    done = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "r.mp4"), str(tmp_path / "qpos.npy")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    if "MP4 skipped" in done.stdout:
        pytest.skip("EGL present but unusable here: " + done.stdout.strip().splitlines()[-1])
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"WROTE {tmp_path / 'r.mp4'}" in done.stdout
    data = (tmp_path / "r.mp4").read_bytes()
    assert data[4:8] == b"ftyp" and len(data) > 1000  # an MP4 container


def test_an_env_without_physics_is_refused_before_compiling():
    cfg = tiny_bandit.config()
    with pytest.raises(ValueError, match="^env 'bandit' has no physics pipeline"):
        render.rollout(cfg, lambda obs: obs, jax.random.PRNGKey(0))


def test_the_command_prefixes_its_errors_once(monkeypatch, tmp_path, capsys):
    cfg = tiny_bandit.config()
    monkeypatch.setattr(render, "load_policy", lambda run_dir, deterministic: (cfg, lambda obs: obs))
    assert render.main([str(tmp_path), "--no-mp4"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("render: env 'bandit' has no physics pipeline"), err
    assert err.count("render:") == 1


def test_train_video_without_a_renderer_says_what_is_missing_in_one_line(ant_rollout, tmp_path, monkeypatch):
    """``rcpo-train --video``'s writer where MuJoCo gets no GL context (MUJOCO_GL=osmesa, no
    libOSMesa): one line naming the library and how to install it; the HTML viewer still written."""
    import mujoco

    from rcpo_jax.host import launch  # where rcpo-train's --video is written

    cfg, env, ro = ant_rollout

    def no_context(*args, **kwargs):
        raise mujoco.FatalError("an OpenGL platform library has not been loaded into this process\nsecond line")

    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    monkeypatch.setattr(mujoco, "Renderer", no_context)
    monkeypatch.setattr(render, "rollout", lambda *args, **kwargs: ro)  # the fixture's: no second compile
    monkeypatch.setattr(launch, "load_policy", lambda run_dir, deterministic, env: (cfg, None))
    out = io.StringIO()
    assert launch.write_video(tmp_path, env, prefix="rcpo-train: --video", stream=out) is None
    (line,) = out.getvalue().splitlines()
    assert line.startswith("rcpo-train: --video: MP4 skipped: MuJoCo's renderer has no OpenGL context (FatalError: ")
    assert line.endswith("libOSMesa is missing: apt-get install libosmesa6 (Debian/Ubuntu), or use MUJOCO_GL=egl")
    assert (tmp_path / "render" / "rollout.html").is_file()
    assert not (tmp_path / "render" / "rollout.mp4").exists()


@pytest.mark.parametrize(
    "backend, found, expected",
    [
        ("egl", None, "libEGL is missing: install a GPU driver or Mesa's (Debian/Ubuntu: apt-get install libegl1"),
        ("osmesa", None, "libOSMesa is missing: apt-get install libosmesa6"),
        ("egl", "libEGL.so.1", "MUJOCO_GL=egl is set and its library found, but it made no context"),
        ("", "libEGL.so.1", "on a headless machine start Python with MUJOCO_GL=egl"),
    ],
)
def test_the_gl_hint_names_what_is_missing(monkeypatch, backend, found, expected):
    monkeypatch.setenv("MUJOCO_GL", backend)
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: found)
    assert render.gl_hint().startswith(expected)
