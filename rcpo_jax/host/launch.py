"""What ``rcpo-train`` does once its flags are parsed (``cli``): resolve the config from a preset
and the flags, check the run folder, the devices and the sweep, then train, resume or sweep,
and report how the run ended in one line (docs/runs.md).

``args`` is the namespace ``cli.build_parser().parse_args`` returns (a config field or a
``RUN_OPTIONS`` name not given is ``None``); ``parser`` the ``flags.Command`` that refuses input.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import os
import pathlib
import signal
import sys
from typing import Any, Dict, Optional, Sequence

import jax

from rcpo_jax.core import parallel
from rcpo_jax.core.config import RCPOConfig, merge_env_kwargs
from rcpo_jax.core.presets import list_presets, load_preset
from rcpo_jax.envs.resolve import build_env
from rcpo_jax.envs.locomotion import LOCOMOTION
from rcpo_jax.envs.playground import PREFIX as PLAYGROUND_PREFIX, ModelsNotDownloaded
from rcpo_jax.host import checkpoints, render, run_folder
from rcpo_jax.host.checkpoints import CheckpointHook, checkpoint_dir, list_checkpoints, load_policy
from rcpo_jax.host.cpu import limit_cpu_threads
from rcpo_jax.host.flags import flag
from rcpo_jax.host.hooks import NonFiniteError, RunInterrupted, file_system_error, stop_on_signals
from rcpo_jax.host.logs import JsonlLogger
from rcpo_jax.host.runner import default_hooks, run_sweep, run_training, with_resolved_devices
from rcpo_jax.host.sweep import SweepSpec
from rcpo_jax.host.trackers import TrackerUnavailable, make_tracker

PROG = "rcpo-train"
RUN_OPTIONS = {
    "log_every": 10,
    "checkpoint_every": 50,
    "keep_checkpoints": 3,
    "tensorboard": True,
    "plots": True,
    "track": [],
    "video": False,
}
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


class PresetNotFound(ValueError):
    """No preset for the env/cost and not every size given; the message lists the presets."""


def _start_processes(args: Any, parser) -> None:
    """``jax.distributed.initialize`` when ``--distributed``: before anything touches a device."""
    given = [
        flag
        for flag, value in (
            ("--coordinator-address", args.coordinator_address),
            ("--num-processes", args.num_processes),
            ("--process-id", args.process_id),
        )
        if value is not None
    ]
    if not args.distributed:
        if given:
            parser.error(f"{', '.join(given)}: only with --distributed")
        return
    parallel.initialize_distributed(args.coordinator_address, args.num_processes, args.process_id)


def _limit_cpu_threads(args: Any, parser) -> None:
    """``--cpu-threads``: before anything starts a JAX backend (its pool size is fixed then)."""
    if args.cpu_threads is None:
        return
    try:
        limit_cpu_threads(args.cpu_threads)
    except (ValueError, RuntimeError) as error:
        parser.error(str(error))


def _with_devices(cfg: RCPOConfig, args: Any, parser) -> RCPOConfig:
    """``cfg`` with ``num_devices`` resolved to a device count (``--distributed`` defaults it to
    0, all devices), checked against the devices present before anything compiles."""
    if args.distributed and args.num_devices is None:
        cfg = cfg.replace(num_devices=0)
    if cfg.num_devices == 1:
        return cfg
    try:  # replace() validates the split of num_envs and the minibatches over the devices
        return cfg.replace(num_devices=parallel.resolve_num_devices(cfg.num_devices))
    except ValueError as error:
        parser.error(str(error))


def _say(*args, **kwargs) -> None:
    """``print`` on process 0 only (every process runs the CLI in a multi-process run)."""
    if parallel.is_main_process():
        print(*args, **kwargs)


def _sweep_requested(args: Any) -> bool:
    return bool(args.seeds or args.cost_limits or args.fixed_lambda)


def _sweep_spec(args: Any, cfg: RCPOConfig, parser):
    """The validated ``SweepSpec`` of the sweep flags (usage error if it does not fit ``cfg``)."""
    try:
        spec = SweepSpec(args.seeds or 1, args.cost_limits or (), args.fixed_lambda or ())
        spec.validate(cfg)
    except ValueError as error:
        parser.error(str(error))
    return spec


def _sweep(args: Any, cfg: RCPOConfig, spec, run_dir: pathlib.Path, prog: str = PROG, state=None) -> int:
    """Sweep mode: seeds x (cost limits + fixed-lambda baselines) vmapped in one jit; exit
    status 3 if every member went non-finite (the runner's failure policy)."""
    try:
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
            state=state,  # a resumed sweep's
        )
    except NonFiniteError as error:
        return _report_nonfinite(error, run_dir, prog)
    return 0


def _has_gpu() -> bool:
    return any(d.platform == "gpu" for d in jax.devices())


def resolve_config(args: Any, has_gpu: Optional[bool] = None) -> tuple:
    """The run's config: a preset's values overridden by the config flags given.

    The preset is ``--preset``; else ``ENV_COST`` of ``--env`` and ``--cost`` (``ENV_COST_cpu``
    where ``has_gpu`` is false, default: no GPU present, and that preset exists); else, with
    every ``SIZE_FIELDS`` flag given or ``--defaults``, none (``RCPOConfig``'s defaults).
    ``--defaults`` also takes the place of an existing ENV_COST preset.

    Returns:
      ``(cfg, preset name or None, note)``: the note says where the values came from when that
      is not the preset asked for (printed before the run's header), else ``""``.

    Raises:
      PresetNotFound listing the presets and the ways on, for an env/cost with no preset;
      ValueError for ``--defaults`` with ``--preset`` and for invalid values.
    """
    overrides = _explicit_fields(args)
    if args.preset is not None:
        if args.defaults:
            raise ValueError("--defaults: not with --preset (it replaces the preset)")
        return _with_overrides(load_preset(args.preset), overrides), args.preset, ""
    env = overrides.get("env", RCPOConfig.env)
    cost = overrides.get("cost", RCPOConfig.cost)
    sizes = f"{RCPOConfig.num_envs} envs, {RCPOConfig.num_timesteps} env steps"
    if args.defaults:
        note = (
            f"--defaults: RCPOConfig's defaults, sized for Ant on a GPU ({sizes}), for every field not given as a flag"
        )
        return _with_overrides({}, overrides), None, note
    name, presets = f"{env}_{cost}", list_presets()
    if name not in presets and isinstance(env, str) and env.startswith(PLAYGROUND_PREFIX):
        name = f"playground_{cost}"  # one preset per cost for every Playground task
    if name in presets:
        if has_gpu is None:
            has_gpu = _has_gpu()
        if not has_gpu and f"{name}_cpu" in presets:
            note = (
                f"no GPU found: using the reduced CPU preset '{name}_cpu' (see configs/); "
                f"pass --preset {name} for the full run"
            )
            return _with_overrides(load_preset(f"{name}_cpu"), overrides), f"{name}_cpu", note
        return _with_overrides(load_preset(name), overrides), name, ""
    missing = [flag(f) for f in SIZE_FIELDS if f not in overrides]
    if missing:
        raise PresetNotFound(
            f"no preset for env {env!r} and cost {cost!r} (configs/{name}.json); the presets are "
            f"{', '.join(presets)}. Pass --preset NAME, or size the run yourself with every one of "
            f"{', '.join(flag(f) for f in SIZE_FIELDS)} (missing: {', '.join(missing)}), or pass "
            f"--defaults for RCPOConfig's defaults, sized for Ant on a GPU ({sizes})"
        )
    note = f"no preset for {env}/{cost}: the sizes given, RCPOConfig's defaults for the other fields"
    return _with_overrides({}, overrides), None, note


def _with_overrides(values: Dict[str, Any], overrides: Dict[str, Any]) -> RCPOConfig:
    """``RCPOConfig`` of a preset's ``values`` with the flags' ``overrides`` over them
    (``env_kwargs`` merged over the preset's, not replacing them)."""
    values = dict(values)
    overrides = dict(overrides)
    if "env_kwargs" in overrides:
        overrides["env_kwargs"] = merge_env_kwargs(values.get("env_kwargs", ()), overrides["env_kwargs"])
    values.update(overrides)
    return RCPOConfig.from_dict(values)


def run(
    cfg: RCPOConfig,
    run_dir: pathlib.Path,
    log_every: int = RUN_OPTIONS["log_every"],
    quiet: bool = False,
    preset: Optional[str] = None,
    state=None,
    checkpoint_every: int = RUN_OPTIONS["checkpoint_every"],
    keep_checkpoints: int = RUN_OPTIONS["keep_checkpoints"],
    progress: str = "auto",
    tensorboard: bool = True,
    plots: bool = True,
    env=None,
    track: Sequence[str] = (),
    video: bool = False,
    prog: str = PROG,
) -> Dict[str, Any]:
    """Trains ``cfg``, writing ``config.json``, ``metrics.jsonl`` and ``summary.json`` to ``run_dir``.

    ``state`` (a restored ``TrainState``) resumes a run: ``metrics.jsonl`` is appended to, not
    cleared. Checkpoints go to ``run_dir/checkpoints`` (see ``rcpo_jax.host.checkpoints``). ``env``:
    the unbatched env if built already (default: built from ``cfg``).

    ``progress`` (``logs.PROGRESS_MODES``; ``quiet`` means ``"none"``), ``tensorboard`` and
    ``plots`` choose the results hooks (``runner.default_hooks``): metrics.csv always. ``track``:
    the ``trackers.TRACKERS`` to log to as well, after the checkpoints. ``video``: then
    ``write_video`` (its messages start ``prog: --video:``).

    Returns:
      The summary dict (final metrics, wall time, throughput).
    """
    cfg = with_resolved_devices(cfg)
    if parallel.is_main_process():
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(cfg.to_json() + "\n")
        if state is None:
            (run_dir / "metrics.jsonl").write_text("")
    hooks = [JsonlLogger()] + default_hooks("none" if quiet else progress, tensorboard, plots=plots)
    options = {"tensorboard": tensorboard, "plots": plots, "track": list(track), "video": video}
    hooks.append(CheckpointHook(checkpoint_every, keep_checkpoints, log_every, run_options=options))
    hooks += [make_tracker(name) for name in dict.fromkeys(track)]
    summary = run_training(cfg, run_dir, hooks, log_every=log_every, state=state, env=env)
    summary["preset"] = preset
    _say(done_line(summary, run_dir), flush=True)
    if video and parallel.is_main_process():
        write_video(run_dir, env, prefix=f"{prog}: --video")
    return summary


def done_line(summary: Dict[str, Any], run_dir: pathlib.Path) -> str:
    """The line a finished run prints: its time, then the final evaluation's return and J_C vs
    alpha (feasible or not), episode length and episode count, then the training figures."""
    last = summary["final"]
    timing = (
        f"done: {int(last['env_steps'])} env steps in {summary['train_seconds']:.1f}s "
        f"({summary['env_steps_per_second']:.0f}/s, compile {summary['compile_seconds']:.1f}s, "
        f"evaluations {summary['eval_seconds']:.1f}s)"
    )
    train = f"train reward {_fmt(last['episode_reward'])}, train J_C {_fmt(last['constraint_estimate'])}"
    lam = f"lambda {_fmt(last['lagrange_multiplier'])}"
    evaluation = summary.get("final_eval")
    if evaluation is None:
        return f"{timing}; final {train} vs alpha {last['cost_limit']:g}, {lam}; run folder {run_dir}"
    verdict = {True: "feasible", False: "VIOLATED", None: "unknown"}[evaluation["feasible"]]
    return (
        f"{timing}; final eval of {evaluation['num_episodes']} episodes: return "
        f"{_fmt(evaluation['return_mean']).strip()} +- {_fmt(evaluation['return_std']).strip()}, J_C "
        f"{_fmt(evaluation['J_C']).strip()} vs alpha {evaluation['cost_limit']:g} ({verdict}), length "
        f"{_fmt(evaluation['episode_length']).strip()}; {train}, {lam}; run folder {run_dir}"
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
    result = render.render_policy(
        cfg,
        policy,
        run_dir / render.RENDER_DIR,
        jax.random.PRNGKey(0),
        env=env,
        stream=sys.stderr if stream is None else stream,
        prefix=prefix,
    )
    if result["mp4"] is not None:
        print(f"video: {result['mp4']}", flush=True)
    return result["mp4"]


def _check_video(args: Any, cfg: RCPOConfig, env, parser):
    """Refuses ``--video`` (exit 2, before anything compiles or is written) for an env with no
    physics pipeline to draw. Returns ``env``, built from ``cfg`` if ``None`` and needed."""
    if not args.video:
        return env
    env = _build_env(cfg, parser) if env is None else env
    if not render.renderable(env):
        _fail(
            parser,
            f"--video: env {cfg.env!r} has no physics pipeline to film; only the MJX envs "
            f"({', '.join(LOCOMOTION)}) and other Brax PipelineEnvs can be rendered",
        )
    return env


def _fmt(value) -> str:
    return "   n/a" if value is None else f"{value:8.4g}"


def train(args, parser, from_shell: bool = False) -> int:
    """Trains, resumes or sweeps as ``args`` say; returns the exit status: 0; 1 when the file
    system stops the run (full, read-only, a size limit, no permission); 2 for refused input,
    before anything is built; 3 for a run that went non-finite; 130 / 143 / 129 when SIGINT /
    SIGTERM / SIGHUP stopped it. Each failure is one line on stderr. ``from_shell``: the
    command's own process (``--video`` may restart it with EGL)."""
    prog = parser.prog
    if args.resume and _sweep_requested(args):
        parser.error("--resume: not available for sweeps (--seeds, --cost-limits, --fixed-lambda)")
    if args.video and _sweep_requested(args):
        parser.error("--video: not available for sweeps (--seeds, --cost-limits, --fixed-lambda)")
    if from_shell and args.video:
        render.restart_with_egl()  # MuJoCo reads MUJOCO_GL when first imported
    _limit_cpu_threads(args, parser)
    _start_processes(args, parser)
    with stop_on_signals():
        with contextlib.ExitStack() as held:  # the run folder's lock, released however main ends
            try:
                return _train(args, parser, held)
            except RunInterrupted as stop:
                return _report_stop(stop, args, prog)
            except KeyboardInterrupt:  # before the handler was in place, or after it
                return _report_stop(RunInterrupted(signal.SIGINT), args, prog)
            except Exception as error:
                line = file_system_error(error)
                if line is None and isinstance(error, checkpoints.CheckpointError):
                    line = str(error)
                if line is None:
                    raise
                return _report_failure(line, _run_dir_of(args), prog, status=1)


def _run_dir_of(args: Any) -> Optional[pathlib.Path]:
    folder = args.resume or args.run_dir
    return None if folder is None else pathlib.Path(folder)


def _report_stop(stop: RunInterrupted, args: Any, prog: str) -> int:
    """One line on stderr for a run a signal stopped: where it stopped and how to go on."""
    run_dir = _run_dir_of(args)
    steps = list_checkpoints(run_dir) if run_dir is not None else []
    where = "" if stop.iteration is None else f" after iteration {stop.iteration}"
    if steps:
        go_on = f"checkpoint {checkpoint_dir(run_dir) / str(steps[-1])}; continue with: {prog} --resume {run_dir}"
    else:
        go_on = "no checkpoint saved, nothing to resume"
    _say(f"{prog}: {stop}{where}; {go_on}", file=sys.stderr, flush=True)
    return stop.exit_status


def _train(args: Any, parser, held: contextlib.ExitStack) -> int:
    state = env = None  # a resumed run builds its env from the saved config
    if args.resume:
        resumed = _resume(args, parser, held)  # run options: the run's, unless given
        if resumed is None:
            return 0
        cfg, preset, run_dir, state = resumed
        if (run_dir / "sweep.json").exists():  # a sweep folder: its members go on together
            return _sweep(args, cfg, None, run_dir, parser.prog, state)
        _check_trackers(args.track, parser)
    else:
        _resolve_run_options(args, {})
        _check_trackers(args.track, parser)
        try:
            cfg, preset, note = resolve_config(args)
        except (PresetNotFound, ModelsNotDownloaded) as error:
            _fail(parser, str(error))
        except (ValueError, TypeError) as error:
            parser.error(str(error))
        cfg = _with_devices(cfg, args, parser)
        if note:
            _say(note, flush=True)
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        # "playground:TASK" -> "playground-TASK": no ':' in a folder name (Windows refuses it)
        run_dir = pathlib.Path(args.run_dir or f"runs/{cfg.env.replace(':', '-')}_{cfg.cost}_{stamp}")
        _check_folder_path(run_dir, "--run-dir", parser)
        env = _check_video(args, cfg, _build_env(cfg, parser), parser)
        spec = _sweep_spec(args, cfg, parser) if _sweep_requested(args) else None
        if spec is not None and args.track:
            parser.error("--track: not available for sweeps (--seeds, --cost-limits, --fixed-lambda)")
        _claim_run_dir(run_dir, parser, held, fresh=True)
        if spec is not None:
            return _sweep(args, cfg, spec, run_dir, parser.prog)
    try:
        run(
            cfg,
            run_dir,
            log_every=args.log_every,
            quiet=args.quiet,
            preset=preset,
            state=state,
            checkpoint_every=args.checkpoint_every,
            keep_checkpoints=args.keep_checkpoints,
            progress=args.progress,
            tensorboard=args.tensorboard,
            plots=args.plots,
            env=env,
            track=args.track,
            video=args.video,
            prog=parser.prog,
        )
    except NonFiniteError as error:
        return _report_nonfinite(error, run_dir, parser.prog)
    return 0


def _check_trackers(track: Sequence[str], parser) -> None:
    """Exit status 2 with one line naming the extra when a ``--track`` package is missing
    (before anything is built or compiled)."""
    for name in dict.fromkeys(track):
        try:
            make_tracker(name)
        except TrackerUnavailable as error:
            _fail(parser, str(error))


def _resolve_run_options(args: Any, saved: Dict[str, Any]) -> None:
    """Sets each run option not given as a flag to its ``saved`` value, else its default."""
    for name, default in RUN_OPTIONS.items():
        if getattr(args, name) is None:
            setattr(args, name, saved.get(name, default))


def _check_folder_path(path: pathlib.Path, flag: str, parser) -> None:
    """Refuses ``path`` if it, or the nearest of its parents that exists, is not a folder, or
    is a symbolic link to nothing."""
    for existing in (path, *path.parents):
        if existing.is_symlink() and not existing.exists():
            parser.error(f"{flag}: {existing} is a symbolic link to {os.readlink(existing)}, which does not exist")
        if existing.exists():
            if not existing.is_dir():
                parser.error(f"{flag}: {existing} is a file, not a folder")
            return


def _build_env(cfg: RCPOConfig, parser):
    """The run's unbatched env, built before the run folder is made: constructor arguments
    (``--env-kwargs``, merged over the preset's) that the env refuses are a one-line error."""
    try:
        return build_env(cfg)
    except Exception as error:  # the env's own checks raise what they like
        if not cfg.env_kwargs:
            raise
        detail = "".join(str(error).strip().splitlines()[:1])
        parser.error(f"env_kwargs: env {cfg.env!r} refused {dict(cfg.env_kwargs)}: {type(error).__name__}: {detail}")


# ----- checkpoints and --resume (docs/runs.md) -----


def _explicit_fields(args: Any) -> Dict[str, Any]:
    """The config fields given as flags."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(RCPOConfig) if getattr(args, f.name) is not None}


def _fail(parser, message: str):
    """Exit status 2 with one line on stderr (no usage dump: the flags parsed fine)."""
    parser.error(message)


def _claim_run_dir(run_dir: pathlib.Path, parser, held: contextlib.ExitStack, fresh: bool) -> None:
    """Takes the run folder's lock (process 0; kept in ``held``) so no other run writes there,
    and, for a new run (``fresh``), refuses a folder that holds checkpoints already. Exit status 2
    if another live process holds it; a refused new run writes nothing."""
    try:
        if fresh:
            run_folder.check_run_dir_free(run_dir)  # "in use" first: it is the reason
            run_folder.check_fresh_run_dir(run_dir)
        if parallel.is_main_process():
            held.enter_context(run_folder.RunDirLock(run_dir))
        if fresh:  # again under the lock: a run that ended meanwhile may have saved some
            run_folder.check_fresh_run_dir(run_dir)
    except checkpoints.CheckpointError as error:
        _fail(parser, str(error))


def _resume(args: Any, parser, held: contextlib.ExitStack):
    """Restores ``--resume RUN_DIR`` -> ``(cfg, None, run_dir, state)``, or ``None`` if the run is
    complete already. Refused (exit 2, nothing written) if another process holds the folder, the
    checkpoint cannot be read or the flags change the math; otherwise the folder is locked (in
    ``held``) and the metrics rows after the checkpoint are dropped."""
    run_dir = pathlib.Path(args.resume)
    _check_folder_path(run_dir, "--resume", parser)
    try:
        run_folder.check_run_dir_free(run_dir)
    except checkpoints.CheckpointError as error:
        _fail(parser, str(error))
    if args.preset is not None or args.defaults:
        flag = "--preset" if args.preset is not None else "--defaults"
        _fail(
            parser,
            f"{flag} cannot be combined with --resume: the run continues with the config saved in its checkpoint",
        )
    if args.run_dir is not None and pathlib.Path(args.run_dir).resolve() != run_dir.resolve():
        _fail(
            parser,
            f"--run-dir {args.run_dir} differs from --resume {args.resume}: a resumed run writes to its own folder",
        )
    try:
        saved, state = checkpoints.restore_latest(run_dir)
    except checkpoints.CheckpointError as error:
        _fail(parser, str(error))
    iteration = checkpoints.iteration_of(state)
    latest = checkpoints.checkpoint_dir(run_dir) / str(iteration)
    try:
        _resolve_run_options(args, checkpoints.read_meta(latest).get("run_options", {}))
        checkpoints.check_same_run(run_dir, saved)
    except checkpoints.CheckpointError as error:
        _fail(parser, str(error))
    overrides = _explicit_fields(args)
    try:
        if overrides.get("num_devices") == 0:  # "all devices": compare the count it means here
            overrides["num_devices"] = parallel.resolve_num_devices(0)
        cfg = checkpoints.resume_config(saved, overrides, iteration)
    except (ValueError, TypeError) as error:
        _fail(parser, str(error))
    _check_video(args, cfg, None, parser)
    if iteration >= cfg.num_iterations:
        _say(
            f"{run_dir}: complete at iteration {iteration} of {cfg.num_iterations}; nothing to "
            "do (pass a larger --num-timesteps to train on)",
            flush=True,
        )
        return None
    _claim_run_dir(run_dir, parser, held, fresh=False)
    if checkpoints.list_checkpoints(run_dir)[-1:] != [iteration]:  # another run saved meanwhile
        _fail(
            parser,
            f"{run_dir}: its checkpoints changed while this resume was reading them "
            "(another run wrote there); run --resume again",
        )
    kept, notes = 0, []
    if parallel.is_main_process():
        try:
            kept, notes = run_folder.resume_logs(run_dir, iteration)
        except checkpoints.CheckpointError as error:
            _fail(parser, str(error))
    _say(
        f"resuming {run_dir} from {checkpoints.checkpoint_dir(run_dir) / str(iteration)}: "
        f"iteration {iteration} of {cfg.num_iterations}, {kept} metric rows kept"
        + "".join(f"; {note}" for note in notes),
        flush=True,
    )
    return cfg, None, run_dir, state


def _report_nonfinite(error: Exception, run_dir: pathlib.Path, prog: str = PROG) -> int:
    """One clear message on stderr (no traceback) and exit status 3."""
    steps = list_checkpoints(run_dir)
    where = (
        f"last good checkpoint: {checkpoint_dir(run_dir) / str(steps[-1])}"
        if steps
        else "no checkpoint was saved before the failure"
    )
    _say(f"{prog}: error: {error}\n{where}", file=sys.stderr, flush=True)
    return 3


def _report_failure(line: str, run_dir: Optional[pathlib.Path], prog: str, status: int) -> int:
    """``prog: error: LINE; last good checkpoint ...`` on stderr; returns ``status``."""
    steps = list_checkpoints(run_dir) if run_dir is not None else []
    where = f"; last good checkpoint: {checkpoint_dir(run_dir) / str(steps[-1])}" if steps else ""
    _say(f"{prog}: error: {line}{where}", file=sys.stderr, flush=True)
    return status
