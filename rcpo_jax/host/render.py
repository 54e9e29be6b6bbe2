"""Rendering one episode of a policy (``rollout``: a jitted ``lax.scan`` of the unbatched env that
keeps its physics states; only Brax ``PipelineEnv``s, the MJX locomotion tasks, have them) as
Brax's self-contained HTML viewer (``save_html``: the trajectory embedded, the JavaScript from a
CDN when opened; no GPU needed) and as an MP4 (``save_mp4``: ``mujoco.Renderer``, encoded by
imageio-ffmpeg of the ``[render]`` extra, else an animated GIF). The MP4 needs an OpenGL context:
headless, ``MUJOCO_GL=egl`` before Python starts (``restart_with_egl`` sets it for the command
and ``rcpo-train --video`` where libEGL is found and no display is set); without one it is
skipped, one line saying what is missing.

Command: ``rcpo-render RUN_DIR`` (or ``python -m rcpo_jax.host.render RUN_DIR``) renders the run's
latest checkpoint into ``RUN_DIR/render/rollout.html`` and ``rollout.mp4``.
"""

from __future__ import annotations

import ctypes.util
import dataclasses
import os
import pathlib
import sys
import types
import warnings
from typing import Any, Callable, Dict, List, Optional, TextIO, Union

import jax
import jax.numpy as jnp
import numpy as np
import tyro
from brax.envs.wrappers import training as brax_training
from brax.io import html
from typing_extensions import Annotated

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.evaluate import accepts_key
from rcpo_jax.core.rollout import COST_KEY
from rcpo_jax.envs.resolve import build_env
from rcpo_jax.host.checkpoints import load_policy
from rcpo_jax.host.flags import Command, integer, policy_mode, value

RENDER_DIR = "render"


@dataclasses.dataclass(frozen=True)
class Rollout:
    """One rendered episode of ``T`` agent steps: pipeline ``states`` stacked on a leading
    ``[T + 1]`` axis (the reset state first), their ``[T + 1, nq]`` joint positions ``qpos`` (for
    MuJoCo's renderer), ``[T]`` per-step ``reward`` and penalty ``cost`` c_t, and ``dt``, the
    simulated seconds per agent step (env ``dt`` x ``action_repeat``)."""

    states: Any
    qpos: np.ndarray
    reward: np.ndarray
    cost: np.ndarray
    dt: float

    @property
    def num_steps(self) -> int:
        return int(self.reward.shape[0])


def renderable(env) -> bool:
    """Whether ``env`` has a physics pipeline with a MuJoCo model to draw (``env.sys``)."""
    try:
        return getattr(env, "sys", None) is not None
    except Exception:  # noqa: BLE001 - wrappers delegate attribute lookups to the env
        return False


def rollout(cfg: RCPOConfig, policy: Callable, key, num_steps: Optional[int] = None, env=None) -> Rollout:
    """Plays one episode of jittable ``policy(obs [B, obs], key) -> action [B, ...]`` (e.g.
    ``make_policy``'s) on ``cfg``'s unbatched env (or ``env``) until done or ``num_steps``
    (default ``episode_length / action_repeat``), ``key`` for the reset and a stochastic
    policy. ValueError, before compiling, if the env has no physics pipeline (the bandit)."""
    base_env = build_env(cfg, env, num_worlds=1)
    if not renderable(base_env):
        raise ValueError(
            f"env {cfg.env!r} has no physics pipeline to draw; only Brax "
            "PipelineEnvs (the MJX locomotion envs) can be rendered"
        )
    steps = num_steps if num_steps is not None else -(-cfg.episode_length // cfg.action_repeat)
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"num_steps: must be a positive integer, got {num_steps!r}")
    wrapped = brax_training.EpisodeWrapper(base_env, cfg.episode_length, cfg.action_repeat)
    with_key = accepts_key(policy)

    def play(key):
        reset_key, loop_key = jax.random.split(key)
        state = wrapped.reset(reset_key)

        def step(carry, _):
            state, key = carry
            key, action_key = jax.random.split(key)
            obs = state.obs[None]
            action = (policy(obs, action_key) if with_key else policy(obs))[0]
            nxt = wrapped.step(state, action)
            return (nxt, key), (nxt.pipeline_state, nxt.reward, nxt.info[COST_KEY], nxt.done)

        _, (states, rewards, costs, dones) = jax.lax.scan(step, (state, loop_key), None, length=steps)
        states = jax.tree.map(lambda first, rest: jnp.concatenate([first[None], rest]), state.pipeline_state, states)
        return states, rewards, costs, dones

    states, rewards, costs, dones = jax.device_get(jax.jit(play)(key))
    dones = np.asarray(dones)
    # The env keeps stepping after done inside the fixed-length scan; cut at the first done.
    length = int(np.argmax(dones > 0)) + 1 if np.any(dones > 0) else steps
    states = jax.tree.map(lambda x: x[: length + 1], states)
    return Rollout(
        states=states,
        qpos=np.asarray(states.q),
        reward=np.asarray(rewards[:length]),
        cost=np.asarray(costs[:length]),
        dt=float(base_env.dt) * cfg.action_repeat,
    )


def save_html(path: Union[str, pathlib.Path], env, ro: Rollout, height: int = 480) -> pathlib.Path:
    """Writes Brax's HTML viewer of the rollout (``env.sys`` and each step's body transforms,
    ``x``: all that ``brax.io.html.render`` reads of a state)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    steps = [types.SimpleNamespace(x=jax.tree.map(lambda a, i=i: a[i], ro.states.x)) for i in range(len(ro.qpos))]
    path.write_text(html.render(env.sys, steps, height=height))
    return path


class RendererUnavailable(RuntimeError):
    """MuJoCo's renderer could not get an OpenGL context."""


def _camera(mj_model, camera):
    """``camera`` if given, else the model's first named camera, else a tracking camera on body 1."""
    import mujoco  # only an MP4 needs MuJoCo's renderer

    if camera is not None:
        return camera
    if mj_model.ncam > 0:
        return 0
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(mj_model, cam)
    if mj_model.nbody > 1:
        cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        cam.trackbodyid = 1
    return cam


def gl_hint() -> str:
    """How to get an OpenGL context for MuJoCo here, given ``MUJOCO_GL`` and the libraries found."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    if backend == "egl" and ctypes.util.find_library("EGL") is None:
        return (
            "libEGL is missing: install a GPU driver or Mesa's (Debian/Ubuntu: apt-get install libegl1 libgl1-mesa-dri)"
        )
    if backend == "osmesa" and ctypes.util.find_library("OSMesa") is None:
        return "libOSMesa is missing: apt-get install libosmesa6 (Debian/Ubuntu), or use MUJOCO_GL=egl"
    if backend in ("egl", "osmesa"):
        return f"MUJOCO_GL={backend} is set and its library found, but it made no context (a driver problem?)"
    return (
        "on a headless machine start Python with MUJOCO_GL=egl (a GPU driver, or Mesa: apt-get install "
        "libegl1 libgl1-mesa-dri) or MUJOCO_GL=osmesa (apt-get install libosmesa6)"
    )


def render_frames(mj_model, qpos: np.ndarray, width: int = 640, height: int = 480, camera=None) -> np.ndarray:
    """``[T, height, width, 3]`` uint8 frames of a ``[T, nq]`` qpos trajectory;
    RendererUnavailable when no OpenGL context can be made (headless without ``MUJOCO_GL``)."""
    import mujoco  # only an MP4 needs MuJoCo's renderer

    try:
        renderer = mujoco.Renderer(mj_model, height, width)
    except Exception as error:  # noqa: BLE001 - mujoco raises FatalError, RuntimeError, ...
        detail = " ".join(f"{type(error).__name__}: {error}".split())[:300]
        raise RendererUnavailable(f"MuJoCo's renderer has no OpenGL context ({detail}); {gl_hint()}") from None
    try:
        data = mujoco.MjData(mj_model)
        cam = _camera(mj_model, camera)
        frames = []
        for q in np.asarray(qpos):
            data.qpos[:] = q
            mujoco.mj_forward(mj_model, data)
            renderer.update_scene(data, camera=cam)
            frames.append(renderer.render().copy())
        return np.stack(frames)
    finally:
        renderer.close()


def save_mp4(
    path: Union[str, pathlib.Path],
    mj_model,
    qpos: np.ndarray,
    fps: float,
    width: int = 640,
    height: int = 480,
    camera=None,
    stream: Optional[TextIO] = None,
    prefix: str = "render",
) -> Optional[pathlib.Path]:
    """Renders ``qpos [T, nq]`` and encodes an H.264 MP4 at ``fps``; returns its path, or a
    ``.gif`` beside it when imageio-ffmpeg is missing, or ``None`` when MuJoCo cannot render
    here (each with a one-line message on ``stream``, default stdout, starting ``prefix:``)."""
    out = sys.stdout if stream is None else stream
    path = pathlib.Path(path)
    try:
        frames = render_frames(mj_model, qpos, width, height, camera)
    except RendererUnavailable as error:
        print(f"{prefix}: MP4 skipped: {error}", file=out, flush=True)
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import imageio_ffmpeg  # optional dependency: the [render] extra
    except ImportError:
        from PIL import Image  # matplotlib's dependency, for the GIF fallback

        gif = path.with_suffix(".gif")
        images = [Image.fromarray(f) for f in frames]
        images[0].save(gif, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        print(
            f"{prefix}: imageio-ffmpeg not installed (pip install 'rcpo-jax[render]'): wrote {gif} instead of an MP4",
            file=out,
            flush=True,
        )
        return gif
    writer = imageio_ffmpeg.write_frames(
        str(path), (width, height), fps=fps, quality=7, macro_block_size=1, ffmpeg_log_level="error"
    )
    with warnings.catch_warnings():
        # JAX warns at every fork; the child here execs ffmpeg at once and runs no JAX.
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        writer.send(None)  # starts the encoder
    for frame in frames:
        writer.send(np.ascontiguousarray(frame))
    writer.close()
    return path


def render_policy(
    cfg: RCPOConfig,
    policy: Callable,
    out_dir: Union[str, pathlib.Path],
    key,
    num_steps: Optional[int] = None,
    mp4: bool = True,
    env=None,
    width: int = 640,
    height: int = 480,
    stream: Optional[TextIO] = None,
    prefix: str = "render",
) -> Dict[str, Any]:
    """One rollout of ``policy`` saved as ``out_dir/rollout.html`` and (if GL) ``rollout.mp4``
    (``stream``, ``prefix``: ``save_mp4``'s); returns ``{"html": path, "mp4": path or None,
    "steps": T, "reward": sum, "cost": sum}``."""
    base_env = build_env(cfg, env, num_worlds=1)
    ro = rollout(cfg, policy, key, num_steps, env=base_env)
    out_dir = pathlib.Path(out_dir)
    result = {
        "html": save_html(out_dir / "rollout.html", base_env, ro),
        "mp4": None,
        "steps": ro.num_steps,
        "reward": float(ro.reward.sum()),
        "cost": float(ro.cost.sum()),
    }
    if mp4:
        size = dict(width=width, height=height, stream=stream, prefix=prefix)
        result["mp4"] = save_mp4(out_dir / "rollout.mp4", base_env.sys.mj_model, ro.qpos, fps=1.0 / ro.dt, **size)
    return result


def restart_with_egl() -> None:
    """Starts this Python command again, same arguments, with ``MUJOCO_GL=egl`` when headless,
    with no backend chosen and libEGL present: MuJoCo picks its GL backend when first imported,
    before any flag is read. Else returns; call it before anything is written."""
    chosen = any(os.environ.get(name) for name in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY"))
    if not chosen and ctypes.util.find_library("EGL") is not None:
        os.environ["MUJOCO_GL"] = "egl"
        sys.stdout.flush()
        sys.stderr.flush()
        os.execv(sys.executable, [sys.executable, *sys.orig_argv[1:]])


PositiveInt = Annotated[int, value(integer(1, allowed="a positive integer"), "N")]


@dataclasses.dataclass(frozen=True)
class RenderFlags:
    run_dir: Annotated[pathlib.Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
    """a run folder written by rcpo-train (its checkpoints/)"""
    steps: Annotated[Optional[int], value(integer(1, allowed="a positive integer"), "N")] = None
    """agent steps, a positive integer; none: one full episode"""
    seed: Annotated[int, value(integer(0), "N")] = 0
    """PRNG seed of the reset, an integer >= 0"""
    stochastic: bool = False
    """sample actions (with neither this nor --deterministic: as the run's evaluations did)"""
    deterministic: bool = False
    """take the policy's mode (with neither: as the run's evaluations did)"""
    out: Annotated[Optional[pathlib.Path], value(pathlib.Path, "DIR")] = None
    """output folder; none: RUN_DIR/render"""
    mp4: bool = True
    """write rollout.mp4 beside rollout.html"""
    width: Annotated[PositiveInt, tyro.conf.arg(metavar="PIXELS")] = 640
    """video width, a positive integer"""
    height: Annotated[PositiveInt, tyro.conf.arg(metavar="PIXELS")] = 480
    """video height, a positive integer"""


def build_parser(prog: str = "rcpo-render") -> Command:
    """The flags of ``rcpo-render`` (also ``python -m rcpo_jax.host.render``)."""
    return Command(
        RenderFlags,
        prog,
        "Render a rollout of a run's latest checkpoint as Brax's HTML viewer and an MP4.",
        "examples:\n  rcpo-render runs/ant\n  rcpo-render runs/ant --no-mp4 --steps 200\n"
        "  rcpo-render runs/ant --stochastic --seed 3 --width 1280 --height 720",
    )


def main(argv: Optional[List[str]] = None, prog: str = "rcpo-render") -> int:
    """``rcpo-render``: returns the exit status (0; 1 if the run cannot be read; 2 for bad flags)."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    mode = policy_mode(args, parser)
    if not args.run_dir.is_dir():
        parser.error(f"RUN_DIR: {args.run_dir} is not a folder")
    if argv is None and args.mp4:
        restart_with_egl()
    try:
        cfg, policy = load_policy(args.run_dir, deterministic=mode)
        result = render_policy(
            cfg,
            policy,
            args.out or args.run_dir / RENDER_DIR,
            jax.random.PRNGKey(args.seed),
            args.steps,
            mp4=args.mp4,
            width=args.width,
            height=args.height,
        )
    except (RuntimeError, FileNotFoundError, ValueError) as error:
        print(f"render: {error}", file=sys.stderr)
        return 1
    print(f"rollout: {result['steps']} steps, reward {result['reward']:.4g}, cost sum {result['cost']:.4g}")
    print(f"html: {result['html']}")
    if result["mp4"]:
        print(f"video: {result['mp4']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(prog="python -m rcpo_jax.host.render"))
