"""What ``rcpo-train`` does once its flags are parsed (``cli``): the config from a preset (or the
resumed run's) and the flags; checks of the flags, devices, env, run folder and sweep, refused in
one line before anything compiles or is written; then the run, resume or sweep, and one line
saying how it ended (docs/runs.md). ``args`` is ``cli.build_parser().parse_args``'s namespace (a
config field or a ``RUN_OPTIONS`` name not given is ``None``); ``parser`` the ``flags.Command``.
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import os
import pathlib
import signal
import sys
from typing import Any, Dict, Optional

import jax

from rcpo_jax.core import parallel
from rcpo_jax.core.config import RCPOConfig, merge_env_kwargs
from rcpo_jax.core.presets import list_presets, load_preset
from rcpo_jax.envs.locomotion import LOCOMOTION
from rcpo_jax.envs.playground import PREFIX as PLAYGROUND_PREFIX
from rcpo_jax.envs.resolve import build_env
from rcpo_jax.host import checkpoints, render, run_folder
from rcpo_jax.host.checkpoints import CheckpointError, CheckpointHook, checkpoint_dir, list_checkpoints, load_policy
from rcpo_jax.host.cpu import limit_cpu_threads
from rcpo_jax.host.flags import Refused, flag
from rcpo_jax.host.hooks import NonFiniteError, RunInterrupted, file_system_error, stop_on_signals
from rcpo_jax.host.logs import JsonlLogger
from rcpo_jax.host.runner import default_hooks, run_sweep, run_training, with_resolved_devices
from rcpo_jax.host.sweep import SweepSpec
from rcpo_jax.host.trackers import TrackerUnavailable, make_tracker

PROG = "rcpo-train"
RUN_OPTIONS = dict(
    log_every=10, checkpoint_every=50, keep_checkpoints=3, tensorboard=True, plots=True, track=[], video=False
)
"""Run options and their defaults: each checkpoint records them, and ``--resume`` keeps those of
the run unless they are given again. (``--quiet``, ``--progress`` and ``--cpu-threads`` are
the terminal's and the machine's, given anew to each command.)"""
SIZE_FIELDS = (
    "num_envs",
    "num_timesteps",
    "episode_length",
    "unroll_length",
    "batch_size",
    "num_minibatches",
    "num_epochs",
)
"""The fields that size a run. An env/cost without a preset trains only if every one of them is
given as a flag, or with ``--defaults`` (``RCPOConfig``'s, sized for Ant on a GPU): the defaults
of one task are no size for another (a one-step bandit at 4096 envs x 50M steps)."""
REFUSED = (Refused, ValueError, TypeError, CheckpointError, TrackerUnavailable)
"""What the checks before a run raise: each is one line and exit status 2 (``train``)."""


class PresetNotFound(ValueError):
    """No preset for the env/cost and not every size given; the message lists the presets."""


def resolve_config(args: Any, has_gpu: Optional[bool] = None) -> tuple:
    """The run's config: a preset's values overridden by the config flags given.

    The preset is ``--preset``; else ``ENV_COST`` of ``--env`` and ``--cost`` (``ENV_COST_cpu``
    where ``has_gpu`` is false, default: no GPU present, and that preset exists; ``playground_COST``
    for a Playground task); else, with every ``SIZE_FIELDS`` flag given or ``--defaults``
    (which also takes the place of an existing ENV_COST preset), none: ``RCPOConfig``'s defaults.

    Returns:
      ``(cfg, preset name or None, note)``: the note says where the values came from when that
      is not the preset asked for (printed before the run's header), else ``""``.

    Raises:
      PresetNotFound listing the presets and the ways on, for an env/cost with no preset;
      ValueError for ``--defaults`` with ``--preset`` and for invalid values.
    """
    given = {name: v for name in RCPOConfig.__dataclass_fields__ if (v := getattr(args, name)) is not None}
    env, cost = given.get("env", RCPOConfig.env), given.get("cost", RCPOConfig.cost)
    sizes = f"{RCPOConfig.num_envs} envs, {RCPOConfig.num_timesteps} env steps"
    preset, presets, note = args.preset, list_presets(), ""
    if preset is not None and args.defaults:
        raise ValueError("--defaults: not with --preset (it replaces the preset)")
    if args.defaults:
        note = (
            f"--defaults: RCPOConfig's defaults, sized for Ant on a GPU ({sizes}), for every field not given as a flag"
        )
    elif preset is None:
        preset = f"{env}_{cost}"
        if preset not in presets and isinstance(env, str) and env.startswith(PLAYGROUND_PREFIX):
            preset = f"playground_{cost}"  # one preset per cost for every Playground task
        if preset in presets and f"{preset}_cpu" in presets and not (_has_gpu() if has_gpu is None else has_gpu):
            note = f"no GPU found: using the reduced CPU preset '{preset}_cpu' (see configs/); pass --preset {preset}"
            note += " for the full run"
            preset += "_cpu"
        elif preset not in presets:
            missing = [flag(f) for f in SIZE_FIELDS if f not in given]
            if missing:
                raise PresetNotFound(
                    f"no preset for env {env!r} and cost {cost!r} (configs/{preset}.json); the presets are "
                    f"{', '.join(presets)}. Pass --preset NAME, or size the run yourself with every one of "
                    f"{', '.join(flag(f) for f in SIZE_FIELDS)} (missing: {', '.join(missing)}), or pass "
                    f"--defaults for RCPOConfig's defaults, sized for Ant on a GPU ({sizes})"
                )
            preset, note = (
                None,
                f"no preset for {env}/{cost}: the sizes given, RCPOConfig's defaults for the other fields",
            )
    values = load_preset(preset) if preset is not None else {}
    if "env_kwargs" in given:  # merged over the preset's, not replacing them
        given["env_kwargs"] = merge_env_kwargs(values.get("env_kwargs", ()), given["env_kwargs"])
    return RCPOConfig.from_dict({**values, **given}), preset, note


def _has_gpu() -> bool:
    return any(d.platform == "gpu" for d in jax.devices())


def train(args, parser, from_shell: bool = False) -> int:
    """Trains, resumes or sweeps as ``args`` say; returns the exit status: 0; 1 when the file
    system stops the run (full, read-only, a size limit, no permission); 2 for refused input,
    before anything is built; 3 for a run that went non-finite; 130 / 143 / 129 when SIGINT /
    SIGTERM / SIGHUP stopped it. Each failure is one line on stderr. ``from_shell``: the
    command's own process (``--video`` may restart it with EGL)."""
    prog = parser.prog
    with stop_on_signals(), contextlib.ExitStack() as held:  # held: the run folder's lock, however it ends
        try:
            try:
                start = _prepare(args, held, prog, from_shell)
            except REFUSED as error:
                parser.error(str(error))
            if start is not None:
                start()
            return 0
        except NonFiniteError as error:  # every member of a sweep, or the run
            last = _last_checkpoint(args.run_dir)
            where = f"last good checkpoint: {last}" if last else "no checkpoint was saved before the failure"
            return _say(f"{prog}: error: {error}\n{where}", status=3)
        except (RunInterrupted, KeyboardInterrupt) as stop:  # KeyboardInterrupt: before the handler was in place
            stop = stop if isinstance(stop, RunInterrupted) else RunInterrupted(signal.SIGINT)
            last, where = (
                _last_checkpoint(args.run_dir),
                "" if stop.iteration is None else f" after iteration {stop.iteration}",
            )
            go_on = (
                f"checkpoint {last}; continue with: {prog} --resume {args.run_dir}"
                if last
                else "no checkpoint saved, nothing to resume"
            )
            return _say(f"{prog}: {stop}{where}; {go_on}", status=stop.exit_status)
        except Exception as error:
            line = file_system_error(error) or (str(error) if isinstance(error, CheckpointError) else None)
            if line is None:
                raise
            last = _last_checkpoint(args.run_dir)
            return _say(f"{prog}: error: {line}" + (f"; last good checkpoint: {last}" if last else ""), status=1)


def _prepare(args: Any, held: contextlib.ExitStack, prog: str, from_shell: bool):
    """The checks before a run (each refusal one of ``REFUSED``): returns the run to start (its
    folder locked in ``held``, ``args`` resolved: run options, ``run_dir``), or ``None`` when a
    resumed run is complete already."""
    sweep = bool(args.seeds or args.cost_limits or args.fixed_lambda)
    for name in ("resume", "video", "track") if sweep else ():
        if getattr(args, name):
            raise Refused(f"--{name}: not available for sweeps (--seeds, --cost-limits, --fixed-lambda)")
    if from_shell and args.video:
        render.restart_with_egl()  # MuJoCo reads MUJOCO_GL when first imported
    if args.cpu_threads is not None:  # before anything starts a JAX backend (its pool size is fixed then)
        try:
            limit_cpu_threads(args.cpu_threads)
        except RuntimeError as error:
            raise Refused(str(error)) from None
    process_flags = [
        flag(n) for n in ("coordinator_address", "num_processes", "process_id") if getattr(args, n) is not None
    ]
    if process_flags and not args.distributed:
        raise Refused(f"{', '.join(process_flags)}: only with --distributed")
    if args.distributed:  # before anything touches a device
        parallel.initialize_distributed(args.coordinator_address, args.num_processes, args.process_id)
    if args.resume:
        return _resume(args, held, prog)
    _resolve_run_options(args, {})
    _check_trackers(args.track)
    cfg, preset, note = resolve_config(args)
    if args.distributed and args.num_devices is None:
        cfg = cfg.replace(num_devices=0)  # all the processes' devices
    if cfg.num_devices != 1:  # replace() checks the split of num_envs and the minibatches over the devices
        cfg = cfg.replace(num_devices=parallel.resolve_num_devices(cfg.num_devices))
    if note:
        _say(note)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    # "playground:TASK" -> "playground-TASK": no ':' in a folder name (Windows refuses it)
    run_dir = pathlib.Path(args.run_dir or f"runs/{cfg.env.replace(':', '-')}_{cfg.cost}_{stamp}")
    _check_folder(run_dir, "--run-dir")
    env = _check_video(args, cfg, _build_env(cfg))
    spec = SweepSpec(args.seeds or 1, args.cost_limits or (), args.fixed_lambda or ()) if sweep else None
    if spec is not None:
        spec.validate(cfg)
    run_folder.check_run_dir_free(run_dir)  # "in use" first: it is the reason
    run_folder.check_fresh_run_dir(run_dir)  # a new run refuses another run's files
    _lock(run_dir, held)
    run_folder.check_fresh_run_dir(run_dir)  # again under the lock: a run that ended meanwhile may have saved some
    args.run_dir = str(run_dir)
    if spec is not None:
        return functools.partial(_sweep, cfg, spec, run_dir, args)
    return functools.partial(run, cfg, run_dir, args, preset, env=env, prog=prog)


def _resume(args: Any, held: contextlib.ExitStack, prog: str):
    """``--resume RUN_DIR``: the run's config and run options with the flags that may change, its
    folder locked and its metrics after the checkpoint dropped; refused (nothing written) if
    another process holds the folder, the checkpoint cannot be read or the flags change the math."""
    run_dir = pathlib.Path(args.resume)
    _check_folder(run_dir, "--resume")
    run_folder.check_run_dir_free(run_dir)
    if args.preset is not None or args.defaults:
        raise Refused(
            f"{'--preset' if args.preset is not None else '--defaults'} cannot be combined with --resume: the run "
            "continues with the config saved in its checkpoint"
        )
    if args.run_dir is not None and pathlib.Path(args.run_dir).resolve() != run_dir.resolve():
        raise Refused(
            f"--run-dir {args.run_dir} differs from --resume {args.resume}: a resumed run writes to its own folder"
        )
    args.run_dir = str(run_dir)
    saved, state = checkpoints.restore_latest(run_dir)
    iteration = checkpoints.iteration_of(state)
    _resolve_run_options(args, checkpoints.read_meta(checkpoint_dir(run_dir) / str(iteration)).get("run_options", {}))
    checkpoints.check_same_run(run_dir, saved)
    given = {name: v for name in RCPOConfig.__dataclass_fields__ if (v := getattr(args, name)) is not None}
    if given.get("num_devices") == 0:  # "all devices": compare the count it means here
        given["num_devices"] = parallel.resolve_num_devices(0)
    cfg = checkpoints.resume_config(saved, given, iteration)
    _check_video(args, cfg, None)
    if iteration >= cfg.num_iterations:
        _say(
            f"{run_dir}: complete at iteration {iteration} of {cfg.num_iterations}; nothing to do (pass a larger "
            "--num-timesteps to train on)"
        )
        return None
    _lock(run_dir, held)
    if list_checkpoints(run_dir)[-1:] != [iteration]:  # another run saved meanwhile
        raise Refused(
            f"{run_dir}: its checkpoints changed while this resume was reading them (another run wrote there); "
            "run --resume again"
        )
    kept, notes = run_folder.resume_logs(run_dir, iteration) if parallel.is_main_process() else (0, [])
    _say(
        f"resuming {run_dir} from {checkpoint_dir(run_dir) / str(iteration)}: iteration {iteration} of "
        f"{cfg.num_iterations}, {kept} metric rows kept" + "".join(f"; {note}" for note in notes)
    )
    if (run_dir / "sweep.json").exists():  # a sweep folder: its members go on together
        return functools.partial(_sweep, cfg, None, run_dir, args, state)
    _check_trackers(args.track)
    return functools.partial(run, cfg, run_dir, args, state=state, prog=prog)


def _resolve_run_options(args: Any, saved: Dict[str, Any]) -> None:
    """Sets each run option not given as a flag to its ``saved`` value, else its default."""
    for name, default in RUN_OPTIONS.items():
        if getattr(args, name) is None:
            setattr(args, name, saved.get(name, default))


def _check_trackers(track) -> None:
    """Each ``--track`` package must be there, before anything is built."""
    for name in dict.fromkeys(track):
        make_tracker(name)  # TrackerUnavailable names the extra to install


def _check_folder(path: pathlib.Path, flag: str) -> None:
    """Refuses ``path`` if it, or the nearest of its parents that exists, is not a folder, or is a
    symbolic link to nothing."""
    for existing in (path, *path.parents):
        if existing.is_symlink() and not existing.exists():
            raise Refused(f"{flag}: {existing} is a symbolic link to {os.readlink(existing)}, which does not exist")
        if existing.exists():
            if not existing.is_dir():
                raise Refused(f"{flag}: {existing} is a file, not a folder")
            return


def _build_env(cfg: RCPOConfig):
    """The run's unbatched env, built before the run folder is made: constructor arguments
    (``--env-kwargs``, merged over the preset's) that the env refuses are one line."""
    try:
        return build_env(cfg)
    except Exception as error:  # the env's own checks raise what they like
        if not cfg.env_kwargs:
            raise
        detail = "".join(str(error).strip().splitlines()[:1])
        raise Refused(f"env_kwargs: env {cfg.env!r} refused {dict(cfg.env_kwargs)}: {type(error).__name__}: {detail}")


def _check_video(args: Any, cfg: RCPOConfig, env):
    """Refuses ``--video`` for an env with no physics pipeline to draw; returns ``env`` (built if
    ``None`` and needed)."""
    if args.video:
        env = _build_env(cfg) if env is None else env
        if not render.renderable(env):
            raise Refused(
                f"--video: env {cfg.env!r} has no physics pipeline to film; only the MJX envs "
                f"({', '.join(LOCOMOTION)}) and other Brax PipelineEnvs can be rendered"
            )
    return env


def _lock(run_dir: pathlib.Path, held: contextlib.ExitStack) -> None:
    """Takes the run folder's lock (process 0; kept in ``held``): no other run writes there."""
    if parallel.is_main_process():
        held.enter_context(run_folder.RunDirLock(run_dir))


def _last_checkpoint(run_dir) -> Optional[pathlib.Path]:
    steps = list_checkpoints(run_dir) if run_dir is not None else []
    return checkpoint_dir(run_dir) / str(steps[-1]) if steps else None


def _say(line: str, status: Optional[int] = None) -> Optional[int]:
    """``line`` on process 0 (every process runs the command in a multi-process run): on stdout,
    or on stderr where it reports an exit ``status``, which it returns."""
    if parallel.is_main_process():
        print(line, file=sys.stdout if status is None else sys.stderr, flush=True)
    return status


def _sweep(cfg: RCPOConfig, spec: Optional[SweepSpec], run_dir: pathlib.Path, args: Any, state=None) -> None:
    """Seeds x (cost limits + fixed-lambda baselines) vmapped in one jit (``spec``: ``None`` for a
    resumed sweep, ``state`` its); ``NonFiniteError`` if every member went non-finite."""
    run_sweep(
        cfg,
        spec,
        run_dir,
        log_every=args.log_every,
        progress="none" if args.quiet else args.progress,
        tensorboard=args.tensorboard,
        plots=args.plots,
        checkpoint_every=args.checkpoint_every,
        keep_checkpoints=args.keep_checkpoints,
        state=state,
    )


def run(cfg: RCPOConfig, run_dir: pathlib.Path, args: Any, preset=None, state=None, env=None, prog=PROG) -> Dict:
    """Trains ``cfg``, writing ``config.json``, ``metrics.jsonl``, ``summary.json`` and
    ``checkpoints/`` to ``run_dir``, as ``args``' run options say (``RUN_OPTIONS``, ``quiet``,
    ``progress``): their results hooks (``runner.default_hooks``), then the checkpoints, then the
    ``--track`` trackers; then ``write_video`` for ``--video`` (its lines start ``prog: --video``).
    ``state`` (a restored ``TrainState``) resumes a run, appending to ``metrics.jsonl``; ``env``:
    the unbatched env if built already. Returns the summary dict (final metrics, wall time, ...)."""
    cfg = with_resolved_devices(cfg)
    if parallel.is_main_process():
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(cfg.to_json() + "\n")
        if state is None:
            (run_dir / "metrics.jsonl").write_text("")
    hooks = [JsonlLogger(), *default_hooks("none" if args.quiet else args.progress, args.tensorboard, plots=args.plots)]
    options = {name: getattr(args, name) for name in ("tensorboard", "plots", "track", "video")}
    hooks.append(CheckpointHook(args.checkpoint_every, args.keep_checkpoints, args.log_every, run_options=options))
    hooks += [make_tracker(name) for name in dict.fromkeys(args.track)]
    summary = run_training(cfg, run_dir, hooks, log_every=args.log_every, state=state, env=env)
    summary["preset"] = preset
    _say(done_line(summary, run_dir))
    if args.video and parallel.is_main_process():
        write_video(run_dir, env, prefix=f"{prog}: --video")
    return summary


def done_line(summary: Dict[str, Any], run_dir: pathlib.Path) -> str:
    """The line a finished run prints: its time, then the final evaluation's return and J_C vs
    alpha (feasible or not), episode length and episode count, then the training figures."""
    last, evaluation = summary["final"], summary.get("final_eval")
    fmt = lambda value: "   n/a" if value is None else f"{value:8.4g}"
    timing = (
        f"done: {int(last['env_steps'])} env steps in {summary['train_seconds']:.1f}s "
        f"({summary['env_steps_per_second']:.0f}/s, compile {summary['compile_seconds']:.1f}s, "
        f"evaluations {summary['eval_seconds']:.1f}s)"
    )
    train = f"train reward {fmt(last['episode_reward'])}, train J_C {fmt(last['constraint_estimate'])}"
    lam = f"lambda {fmt(last['lagrange_multiplier'])}"
    if evaluation is None:
        return f"{timing}; final {train} vs alpha {last['cost_limit']:g}, {lam}; run folder {run_dir}"
    figures = {key: fmt(evaluation[key]).strip() for key in ("return_mean", "return_std", "J_C", "episode_length")}
    verdict = {True: "feasible", False: "VIOLATED", None: "unknown"}[evaluation["feasible"]]
    return (
        f"{timing}; final eval of {evaluation['num_episodes']} episodes: return {figures['return_mean']} +- "
        f"{figures['return_std']}, J_C {figures['J_C']} vs alpha {evaluation['cost_limit']:g} ({verdict}), length "
        f"{figures['episode_length']}; {train}, {lam}; run folder {run_dir}"
    )


def write_video(
    run_dir: pathlib.Path, env=None, prefix: str = f"{PROG}: --video", stream=None
) -> Optional[pathlib.Path]:
    """``--video``: one episode of the final checkpoint's deterministic policy (the one deployed),
    rendered into ``RUN_DIR/render/rollout.mp4`` and ``rollout.html`` as ``rcpo-render RUN_DIR``
    renders them (``render.render_policy``, seed 0). ``env``: the run's unbatched env, if built.

    Returns:
      The video's path (a ``.gif`` without imageio-ffmpeg), printed as ``video: PATH``; ``None``
      where MuJoCo cannot render here, after one line on ``stream`` (default stderr) saying what
      is missing. The run and its checkpoints stand either way.
    """
    cfg, policy = load_policy(run_dir, deterministic=True, env=env)
    stream = sys.stderr if stream is None else stream
    result = render.render_policy(
        cfg, policy, run_dir / render.RENDER_DIR, jax.random.PRNGKey(0), env=env, stream=stream, prefix=prefix
    )
    if result["mp4"] is not None:
        print(f"video: {result['mp4']}", flush=True)
    return result["mp4"]
