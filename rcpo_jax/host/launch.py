"""What ``rcpo-train`` does once ``cli`` has parsed its flags into ``args`` (a config field or a
``RUN_OPTIONS`` name not given is ``None``): the config from a preset (or the resumed run's) and the
flags; checks of the flags, devices, env, run folder and sweep, each refusal one line before anything
compiles or is written; then the run, resume or sweep, and one line saying how it ended (docs/runs.md).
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
from rcpo_jax.envs.names import check_env_and_cost
from rcpo_jax.envs.registry import NAVIGATION_PREFIX, list_envs
from rcpo_jax.envs.resolve import build_env
from rcpo_jax.host import checkpoints, render, run_folder
from rcpo_jax.host.checkpoints import CheckpointError, CheckpointHook, checkpoint_dir, list_checkpoints, load_policy
from rcpo_jax.host.cpu import limit_cpu_threads
from rcpo_jax.host.evals import policy_name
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
"""Run options and their defaults: each checkpoint records them, and ``--resume`` keeps the run's unless
given again (``--quiet``, ``--progress``, ``--cpu-threads``: the terminal's and the machine's, given anew)."""
SIZE_FIELDS = (
    "num_envs",
    "num_timesteps",
    "episode_length",
    "unroll_length",
    "batch_size",
    "num_minibatches",
    "num_epochs",
)
"""The fields that size a run: an env/cost without a preset trains only with every one given, or with
``--defaults`` (the defaults of one task are no size for another: a bandit at 4096 envs x 50M steps)."""
FAMILY_PRESETS = ((PLAYGROUND_PREFIX, "playground"), (NAVIGATION_PREFIX, "navigation"))
"""``(env name prefix, preset family)``: an env of the family without an ``ENV_COST`` preset takes
``FAMILY_COST`` (``configs/playground_torque.json``), else ``FAMILY`` (``configs/navigation.json``,
for every cost of the navigation tasks)."""
REFUSED = (Refused, ValueError, TypeError, CheckpointError, TrackerUnavailable)
"""What the checks before a run raise: one line, exit status 2."""


def resolve_config(args: Any, has_gpu: Optional[bool] = None) -> tuple:
    """``(cfg, preset or None, note)``: the preset's values overridden by the config flags given (the
    note, printed before the run, says where the values came from when that is not the preset asked
    for). The preset is ``--preset``; else ``ENV_COST`` of ``--env``, ``--cost`` (``ENV_COST_cpu`` where
    ``has_gpu`` is false, default: no GPU here, and it exists; ``FAMILY_COST`` or ``FAMILY`` for a family
    of ``FAMILY_PRESETS``); else none, with every ``SIZE_FIELDS`` flag or ``--defaults`` (which also
    replaces an ENV_COST preset), else a ``ValueError`` listing the presets and the ways on. An env
    without RCPOConfig's default cost takes its first registered one when ``--cost`` is not given."""
    given = {name: v for name in RCPOConfig.__dataclass_fields__ if (v := getattr(args, name)) is not None}
    env = given.get("env", RCPOConfig.env)
    if "cost" not in given and RCPOConfig.cost not in (costs := list_envs().get(env, (RCPOConfig.cost,))):
        given["cost"] = costs[0]  # a task with costs of its own (Safety-Gymnasium's): its first one
    cost = given.get("cost", RCPOConfig.cost)
    if env in list_envs():  # a cost the env lacks is named as such, not as a missing preset
        for name in str(cost).split(","):
            check_env_and_cost(env, name.strip())
    sizes = f"sized for Ant on a GPU ({RCPOConfig.num_envs} envs, {RCPOConfig.num_timesteps} env steps)"
    preset, presets, note = args.preset, list_presets(), ""
    several = isinstance(cost, str) and "," in cost
    if preset is not None and args.defaults:
        raise ValueError("--defaults: not with --preset (it replaces the preset)")
    if args.defaults:
        note = f"--defaults: RCPOConfig's defaults, {sizes}, for every field not given as a flag"
    elif preset is None:
        # several costs: the first cost's preset sizes the run (its own limit and kind dropped below)
        first = cost.split(",")[0].strip() if several else cost
        preset = f"{env}_{first}"
        family = next((name for prefix, name in FAMILY_PRESETS if str(env).startswith(prefix)), None)
        if preset not in presets and family is not None:  # one preset for every task of the family
            preset = f"{family}_{first}" if f"{family}_{first}" in presets or family not in presets else family
        gpu = has_gpu if has_gpu is not None else any(d.platform == "gpu" for d in jax.devices())
        if preset in presets and f"{preset}_cpu" in presets and not gpu:
            note = f"no GPU found: using the reduced CPU preset '{preset}_cpu' (see configs/); pass --preset {preset} "
            preset, note = f"{preset}_cpu", note + "for the full run"
        elif preset not in presets:
            if missing := [flag(f) for f in SIZE_FIELDS if f not in given]:
                raise ValueError(
                    f"no preset for env {env!r} and cost {cost!r} (configs/{preset}.json); the presets are "
                    f"{', '.join(presets)}. Pass --preset NAME, or size the run yourself with every one of "
                    f"{', '.join(map(flag, SIZE_FIELDS))} (missing: {', '.join(missing)}), or pass --defaults for "
                    f"RCPOConfig's defaults, {sizes}"
                )
            preset, note = (
                None,
                f"no preset for {env}/{cost}: the sizes given, RCPOConfig's defaults for the other fields",
            )
    values = load_preset(preset) if preset is not None else {}
    if several and preset is not None and args.preset is None:
        values = {k: v for k, v in values.items() if k not in ("cost", "cost_limit", "constraint")}
        note = (note + "; " if note else "") + (
            f"several costs: preset '{preset}' (of the first) sizes the run; each cost's registered alpha and "
            "kind unless --cost-limit, --constraint say"
        )
    if "env_kwargs" in given:  # merged over the preset's, not replacing them
        given["env_kwargs"] = merge_env_kwargs(values.get("env_kwargs", ()), given["env_kwargs"])
    return RCPOConfig.from_dict({**values, **given}), preset, note


def train(args: Any, parser, from_shell: bool = False) -> int:
    """Trains, resumes or sweeps as ``args`` say; returns the exit status: 0; 1 when the file system
    stops the run (full, read-only, a size limit, no permission); 2 for input ``parser`` refuses,
    before anything is built; 3 for a run that went non-finite; 130 / 143 / 129 when SIGINT / SIGTERM
    / SIGHUP stopped it; each failure one line on stderr. ``from_shell``: the command's own process
    (``--video`` may restart it with EGL)."""
    with stop_on_signals(), contextlib.ExitStack() as held:  # held: the run folder's lock, however it ends
        try:
            try:
                start = _prepare(args, held, parser.prog, from_shell)
            except REFUSED as error:
                parser.error(str(error))
            if start is not None:
                start()
            return 0
        except (Exception, KeyboardInterrupt) as error:  # KeyboardInterrupt: before the handler was in place
            status = _report(error, args.run_dir, parser.prog)
            if status is None:
                raise
            return status


def _report(error: BaseException, run_dir: Optional[str], prog: str) -> Optional[int]:
    """One line on stderr for a run that stopped (a signal, non-finite values, the file system, a
    checkpoint), where it stopped and how to go on; returns the exit status (``None``: not one of those)."""
    steps = list_checkpoints(run_dir) if run_dir is not None else []
    last = checkpoint_dir(run_dir) / str(steps[-1]) if steps else None
    error = RunInterrupted(signal.SIGINT) if isinstance(error, KeyboardInterrupt) else error
    if isinstance(error, RunInterrupted):
        where = "" if error.iteration is None else f" after iteration {error.iteration}"
        go_on = (
            f"checkpoint {last}; continue with: {prog} --resume {run_dir}"
            if last
            else "no checkpoint saved, nothing to resume"
        )
        _say(f"{prog}: {error}{where}; {go_on}", sys.stderr)
        return error.exit_status
    if isinstance(error, NonFiniteError):  # the run's, or every member's of a sweep
        _say(
            f"{prog}: error: {error}\n"
            + (f"last good checkpoint: {last}" if last else "no checkpoint was saved before the failure"),
            sys.stderr,
        )
        return 3
    line = file_system_error(error) or (str(error) if isinstance(error, CheckpointError) else None)
    if line is not None:
        _say(f"{prog}: error: {line}" + (f"; last good checkpoint: {last}" if last else ""), sys.stderr)
        return 1
    return None


def _prepare(args: Any, held: contextlib.ExitStack, prog: str, from_shell: bool):
    """The checks before a run (each refusal one of ``REFUSED``); returns the run to start, its folder
    locked in ``held`` and ``args`` resolved (run options, ``run_dir``), or ``None`` for a complete run."""
    sweep = bool(args.seeds or args.cost_limits or args.fixed_lambda or args.baselines)
    for name in ("resume", "video", "track") if sweep else ():
        if getattr(args, name):
            raise Refused(f"--{name}: not available for sweeps (--seeds, --cost-limits, --fixed-lambda, --baselines)")
    if from_shell and args.video:
        render.restart_with_egl()  # MuJoCo reads MUJOCO_GL when first imported
    if args.cpu_threads is not None:  # before anything starts a JAX backend (its pool size is fixed then)
        try:
            limit_cpu_threads(args.cpu_threads)
        except RuntimeError as error:
            raise Refused(str(error)) from None
    if not args.distributed and (
        named := [
            flag(n) for n in ("coordinator_address", "num_processes", "process_id") if getattr(args, n) is not None
        ]
    ):
        raise Refused(f"{', '.join(named)}: only with --distributed")
    if args.distributed:  # before anything touches a device
        parallel.initialize_distributed(args.coordinator_address, args.num_processes, args.process_id)
    if args.resume:
        return _resume(args, held, prog)
    vars(args).update({name: v for name, v in RUN_OPTIONS.items() if getattr(args, name) is None})
    for name in dict.fromkeys(args.track):
        make_tracker(name)  # TrackerUnavailable names the extra to install
    cfg, preset, note = resolve_config(args)
    if args.distributed and args.num_devices is None:
        cfg = cfg.replace(num_devices=0)  # all the processes' devices
    if cfg.num_devices != 1:  # replace() checks the split of num_envs and the minibatches over the devices
        cfg = cfg.replace(num_devices=parallel.resolve_num_devices(cfg.num_devices))
    if note:
        _say(note)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")  # no ':' of "playground:TASK" in a folder name
    run_dir = pathlib.Path(args.run_dir or f"runs/{cfg.env.replace(':', '-')}_{cfg.cost}_{stamp}")
    _check_folder(run_dir, "--run-dir")
    env = _env(args, cfg, build=True)
    spec = None
    if sweep:
        spec = SweepSpec(args.seeds or 1, args.cost_limits or (), args.fixed_lambda or (), args.baselines or ())
        spec.validate(cfg)
    run_folder.check_run_dir_free(run_dir)  # "in use" first: it is the reason
    run_folder.check_fresh_run_dir(run_dir)  # a new run refuses another run's files
    if parallel.is_main_process():
        held.enter_context(run_folder.RunDirLock(run_dir))
    run_folder.check_fresh_run_dir(run_dir)  # again under the lock: a run that ended meanwhile may have saved some
    args.run_dir = str(run_dir)
    if spec is not None:
        return functools.partial(_sweep, cfg, spec, run_dir, args)
    return functools.partial(run, cfg, run_dir, args, preset, env=env, prog=prog)


def _resume(args: Any, held: contextlib.ExitStack, prog: str):
    """``--resume RUN_DIR``: the saved config with the flags that may change it and the run's options
    where not given; refused, nothing written, if another process holds the folder, the checkpoint
    cannot be read or the flags change the math; else the folder is locked and the metrics rows after
    the checkpoint dropped."""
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
    options = checkpoints.read_meta(checkpoint_dir(run_dir) / str(iteration)).get("run_options", {})
    vars(args).update({name: options.get(name, v) for name, v in RUN_OPTIONS.items() if getattr(args, name) is None})
    checkpoints.check_same_run(run_dir, saved)
    given = {name: v for name in RCPOConfig.__dataclass_fields__ if (v := getattr(args, name)) is not None}
    if given.get("num_devices") == 0:  # "all devices": compare the count it means here
        given["num_devices"] = parallel.resolve_num_devices(0)
    cfg = checkpoints.resume_config(saved, given, iteration)
    _env(args, cfg, build=False)
    if iteration >= cfg.num_iterations:
        more = "nothing to do (pass a larger --num-timesteps to train on)"
        return _say(f"{run_dir}: complete at iteration {iteration} of {cfg.num_iterations}; {more}")
    if parallel.is_main_process():
        held.enter_context(run_folder.RunDirLock(run_dir))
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
    for name in dict.fromkeys(args.track):
        make_tracker(name)
    return functools.partial(run, cfg, run_dir, args, state=state, prog=prog)


def _check_folder(path: pathlib.Path, flag: str) -> None:
    """Refuses ``path`` if it, or its nearest parent that exists, is not a folder or is a link to nothing."""
    for existing in (path, *path.parents):
        if existing.is_symlink() and not existing.exists():
            raise Refused(f"{flag}: {existing} is a symbolic link to {os.readlink(existing)}, which does not exist")
        if existing.exists():
            if not existing.is_dir():
                raise Refused(f"{flag}: {existing} is a file, not a folder")
            return


def _env(args: Any, cfg: RCPOConfig, build: bool):
    """The run's unbatched env (``build``; else for ``--video`` only), built before the run folder is
    made; refused in one line: constructor arguments the env refuses (``--env-kwargs``, merged over the
    preset's), or ``--video`` of an env with no physics pipeline to film."""
    if not (build or args.video):
        return None
    try:
        env = build_env(cfg)
    except Exception as error:  # the env's own checks raise what they like
        if not cfg.env_kwargs:
            raise
        detail = "".join(str(error).strip().splitlines()[:1])
        raise Refused(f"env_kwargs: env {cfg.env!r} refused {dict(cfg.env_kwargs)}: {type(error).__name__}: {detail}")
    if args.video and not render.renderable(env):
        raise Refused(
            f"--video: env {cfg.env!r} has no physics pipeline to film; only the MJX envs ({', '.join(LOCOMOTION)}) "
            "and other Brax PipelineEnvs can be rendered"
        )
    return env


def _say(line: str, stream=None) -> None:
    """``line`` on process 0 only (every process runs the command in a multi-process run)."""
    if parallel.is_main_process():
        print(line, file=stream or sys.stdout, flush=True)


def _sweep(cfg: RCPOConfig, spec: Optional[SweepSpec], run_dir: pathlib.Path, args: Any, state=None) -> None:
    """Seeds x (cost limits + fixed-lambda baselines) in one jit (``spec`` ``None``: resumed from ``state``)."""
    options = {name: getattr(args, name) for name in ("log_every", "tensorboard", "plots", "checkpoint_every")}
    progress = "none" if args.quiet else args.progress
    run_sweep(cfg, spec, run_dir, progress=progress, keep_checkpoints=args.keep_checkpoints, state=state, **options)


def run(cfg: RCPOConfig, run_dir: pathlib.Path, args: Any, preset=None, state=None, env=None, prog=PROG) -> Dict:
    """Trains ``cfg`` into ``run_dir`` (``config.json``, ``metrics.jsonl``, ``summary.json``,
    ``checkpoints/``) with ``args``' run options: results hooks (``runner.default_hooks``), checkpoints,
    ``--track``'s trackers, then ``--video`` (``write_video``, its lines start ``prog: --video``).
    ``state`` (restored) resumes it, appending to ``metrics.jsonl``; ``env``: the unbatched env if built.
    Returns the summary (final metrics, wall time, throughput)."""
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
    summary = {**run_training(cfg, run_dir, hooks, log_every=args.log_every, state=state, env=env), "preset": preset}
    _say(done_line(summary, run_dir))
    if args.video and parallel.is_main_process():
        write_video(run_dir, env, prefix=f"{prog}: --video")
    return summary


def done_line(summary: Dict[str, Any], run_dir: pathlib.Path) -> str:
    """The line a finished run prints: its time, then the final evaluation's return and J_C vs alpha
    (feasible or not), episode length and episode count ("sampled" where the evaluations sample),
    then the training figures."""
    last, evaluation = summary["final"], summary.get("final_eval")
    fmt = lambda v: "   n/a" if v is None else f"{v:8.4g}"
    done = (
        f"done: {int(last['env_steps'])} env steps in {summary['train_seconds']:.1f}s "
        f"({summary['env_steps_per_second']:.0f}/s, compile {summary['compile_seconds']:.1f}s, "
        f"evaluations {summary['eval_seconds']:.1f}s); final "
    )
    if "constraint_estimate" not in last:  # K costs: each constraint's own line
        return done + constraints_done_line(summary, run_dir)
    train = f"train reward {fmt(last['episode_reward'])}, train J_C {fmt(last['constraint_estimate'])}"
    lam = f"lambda {fmt(last['lagrange_multiplier'])}; run folder {run_dir}"
    if evaluation is None:
        return f"{done}{train} vs alpha {last['cost_limit']:g}, {lam}"
    shown = {key: fmt(evaluation[key]).strip() for key in ("return_mean", "return_std", "J_C", "episode_length")}
    verdict = {True: "feasible", False: "VIOLATED", None: "unknown"}[evaluation["feasible"]]
    return (
        f"{done}eval of {_episodes(evaluation)}: return {shown['return_mean']} +- {shown['return_std']}, "
        f"J_C {shown['J_C']} vs alpha {evaluation['cost_limit']:g} ({verdict}), length {shown['episode_length']}; "
        f"{train}, {lam}"
    )


def _episodes(evaluation: Dict[str, Any]) -> str:
    """ "N episodes", or "N sampled episodes" for a stochastic evaluation's ``final_eval``."""
    sampled = " sampled" if evaluation.get("policy") == policy_name(False) else ""
    return f"{evaluation['num_episodes']}{sampled} episodes"


def constraints_done_line(summary: Dict[str, Any], run_dir: pathlib.Path) -> str:
    """``done_line``'s figures of a run of K > 1 costs: the final evaluation's return, then per
    constraint J_C (the evaluation's, else the training tail's) vs alpha, feasible or not, and lambda."""
    last, evaluation = summary["final"], summary.get("final_eval")
    verdict = {True: "feasible", False: "VIOLATED", None: "unknown"}
    alphas, shown = summary["cost_limit"], []
    j_cs = summary["train_final_cost"] or [None] * len(alphas)
    costs = summary["costs"]
    for i, (cost, alpha) in enumerate(zip(costs, alphas)):
        j_c = evaluation["constraints"][cost]["J_C"] if evaluation else j_cs[i]
        ok = None if j_c is None else j_c <= alpha
        lam = last.get(f"lagrange_multiplier_{cost}")
        shown.append(
            f"{cost} J_C {'n/a' if j_c is None else f'{j_c:.4g}'} vs alpha {alpha:g} ({verdict[ok]}), "
            f"lambda {'n/a' if lam is None else f'{lam:.4g}'}"
        )
    head = f"eval of {_episodes(evaluation)}: return {evaluation['return_mean']:.4g}; " if evaluation else ""
    return f"{head}{'; '.join(shown)}; overall {verdict[summary['feasible']]}; run folder {run_dir}"


def write_video(
    run_dir: pathlib.Path, env=None, prefix: str = f"{PROG}: --video", stream=None
) -> Optional[pathlib.Path]:
    """``--video``: one episode of the final checkpoint's policy, as its evaluations play it, into
    ``RUN_DIR/render/rollout.mp4`` and ``rollout.html``, as ``rcpo-render RUN_DIR`` renders them (seed 0;
    ``env``: the run's unbatched env, if built). Returns the video's path (a ``.gif`` without
    imageio-ffmpeg), printed; ``None`` where MuJoCo cannot render here, after one line on ``stream``
    (default stderr) saying what is missing. The run and its checkpoints stand either way."""
    cfg, policy = load_policy(run_dir, deterministic=None, env=env)
    stream = sys.stderr if stream is None else stream
    out = run_dir / render.RENDER_DIR
    mp4 = render.render_policy(cfg, policy, out, jax.random.PRNGKey(0), env=env, stream=stream, prefix=prefix)["mp4"]
    if mp4 is not None:
        print(f"video: {mp4}", flush=True)
    return mp4
