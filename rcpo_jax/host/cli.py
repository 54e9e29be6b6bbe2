"""Command-line driver: parse flags into a config, run the jitted ``train_step`` from a host loop,
print progress and write the run folder (resolved config, per-update metrics as JSON lines)."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import json
import math
import pathlib
import sys
from typing import Any, Dict, List, Optional

import jax

from rcpo_jax.core.config import RCPOConfig, merge_env_kwargs
from rcpo_jax.core import parallel
from rcpo_jax.core.presets import list_presets, load_preset
from rcpo_jax.core.schedules import Schedule
from rcpo_jax.core.train import build_env
from rcpo_jax.host import checkpoint
from rcpo_jax.host.checkpoint import CheckpointHook, checkpoint_dir, list_checkpoints
from rcpo_jax.host.cpu import limit_cpu_threads
from rcpo_jax.host.hooks import NonFiniteError
from rcpo_jax.host.logs import PROGRESS_MODES, JsonlLogger
from rcpo_jax.host.runner import default_hooks, run_sweep, run_training, with_resolved_devices
from rcpo_jax.host.sweep import SweepSpec, parse_float_list

_TUPLE_FIELDS = ("policy_hidden_sizes", "value_hidden_sizes")
_RATE_FIELDS = ("lambda_lr", "actor_lr", "critic_lr")
_OPTIONAL_FLOAT_FIELDS = ("cost_limit", "theta_max", "max_grad_norm", "pid_kp", "pid_kd", "pid_smoothing")
_OPTIONAL_STR_FIELDS = ("constraint",)
RUN_OPTIONS = {"log_every": 10, "checkpoint_every": 50, "keep_checkpoints": 3}
"""Run options and their defaults: each checkpoint records them, and ``--resume`` keeps those of
the run unless they are given again."""
_FIELD_HELP = {
    "env_kwargs": "JSON object of env constructor arguments, merged over the preset's env_kwargs: "
                  "a name given here replaces the preset's value, the preset's other names stay "
                  "(e.g. '{\"slip_prob\": 0.1}' on mars_rover_crater keeps its layout and rewards)",
}


def _parse_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"must be true or false, got {text!r}")


def _parse_float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None


def _parse_rate(text: str):
    """A float, or a schedule as JSON: '{"kind": "inverse_power", "init": 3e-4, "tau": 50, "power": 0.7}'."""
    text = text.strip()
    if not text.startswith("{"):
        try:
            return float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                "must be a number or a schedule as a JSON object, e.g. '{\"kind\": "
                f"\"inverse_power\", \"init\": 3e-4, \"tau\": 100, \"power\": 0.6}}', got {text!r}") from None
    try:
        values = json.loads(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"must be a number or a schedule, not valid JSON ({error}): "
                                         f"{text!r}") from None
    try:
        return Schedule.from_dict(values)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _parse_sizes(text: str) -> tuple:
    """Layer widths ``64,64`` -> ``(64, 64)``."""
    try:
        sizes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"must be comma-separated positive integers, got {text!r}")
    return sizes


def _parse_int(text: str) -> int:
    """An integer, also written as a float with no fraction (``1e6``); anything else (``1.5``,
    ``1e400``, ``abc``) is refused rather than truncated."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value == int(value)):
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}")
    return int(value)


def _int_at_least(minimum: int, allowed: Optional[str] = None):
    """``_parse_int`` of a value ``>= minimum``; ``allowed`` words the range in the error."""
    def parse(text: str) -> int:
        try:
            value = _parse_int(text)
        except argparse.ArgumentTypeError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(
                f"must be {allowed or f'an integer >= {minimum}'}, got {text!r}")
        return value
    return parse


_positive_int = _int_at_least(1, "a positive integer")


def _parse_env_kwargs(text: str) -> tuple:
    """A JSON object of env constructor arguments -> ``((name, value), ...)``."""
    try:
        value = json.loads(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"must be a JSON object, not valid JSON ({error}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(
            f"must be a JSON object of env constructor arguments, e.g. '{{\"slip_prob\": 0.1}}', "
            f"got {text!r}")
    return tuple(value.items())


def _parse_optional(convert, what: str):
    """``none``/``null``/empty -> ``None``, else ``convert(text)``; ``what`` words the error."""
    def parse(text: str):
        if text.strip().lower() in ("none", "null", ""):
            return None
        try:
            return convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what} or none, got {text!r}") from None
    return parse


def _field_parser(field: dataclasses.Field):
    name = field.name
    if name in _TUPLE_FIELDS:
        return _parse_sizes
    if name in _RATE_FIELDS:
        return _parse_rate
    if name in _OPTIONAL_FLOAT_FIELDS:
        return _parse_optional(float, "a number")
    if name in _OPTIONAL_STR_FIELDS:
        return _parse_optional(str, "a name")
    if name == "env_kwargs":
        return _parse_env_kwargs
    default = field.default
    if isinstance(default, bool):
        return _parse_bool
    if isinstance(default, int):
        return _parse_int
    if isinstance(default, float):
        return _parse_float
    return str


def build_parser() -> argparse.ArgumentParser:
    """Flags: run options plus one ``--field-name`` per ``RCPOConfig`` field."""
    parser = argparse.ArgumentParser(
        prog="train.py",
        description="Train RCPO (Reward Constrained Policy Optimization) on a constrained env.",
        allow_abbrev=False,
    )
    run = parser.add_argument_group("run")
    run.add_argument("--preset", help=f"a preset name ({', '.join(list_presets())}) or JSON path; "
                     "default: ENV_COST, or ENV_COST_cpu when no GPU is present")
    run.add_argument("--run-dir", help="output folder (default runs/ENV_COST_TIMESTAMP)")
    run.add_argument("--log-every", type=_positive_int, metavar="N",
                     help=f"iterations between progress lines (default {RUN_OPTIONS['log_every']}; "
                     "--resume keeps the run's)")
    run.add_argument("--quiet", action="store_true", help="print only the final summary")
    _add_checkpoint_flags(parser)
    _add_results_flags(parser)
    _add_distributed_flags(parser)
    fields = parser.add_argument_group("config fields (override the preset)")
    for field in dataclasses.fields(RCPOConfig):
        flag = "--" + field.name.replace("_", "-")
        fields.add_argument(flag, dest=field.name, type=_field_parser(field), default=None,
                            metavar=field.name.upper(), help=_FIELD_HELP.get(field.name))
    return parser


def _add_checkpoint_flags(parser: argparse.ArgumentParser) -> None:
    """--resume, --checkpoint-every, --keep-checkpoints (docs/checkpoints.md)."""
    group = parser.add_argument_group("checkpoints (docs/checkpoints.md)")
    group.add_argument("--resume", metavar="RUN_DIR",
                       help="continue RUN_DIR from its latest checkpoint, appending to its "
                       "metrics.jsonl; config flags may only extend --num-timesteps")
    group.add_argument("--checkpoint-every", type=_int_at_least(0), metavar="N",
                       help="save the full training state every N updates, at the first log "
                       "chunk end at or after each multiple of N (0: only at the end; default "
                       f"{RUN_OPTIONS['checkpoint_every']}; --resume keeps the run's)")
    group.add_argument("--keep-checkpoints", type=_positive_int, metavar="K",
                       help=f"keep the last K checkpoints (default {RUN_OPTIONS['keep_checkpoints']}; "
                       "--resume keeps the run's)")


def _add_distributed_flags(parser: argparse.ArgumentParser) -> None:
    """--distributed and its coordinator settings (docs/multidevice.md); --num-devices is the
    config field."""
    group = parser.add_argument_group("devices and processes (docs/multidevice.md)")
    group.add_argument("--distributed", action="store_true",
                       help="multi-process (multi-host) run: call jax.distributed.initialize "
                       "first and train over every process's devices (--num-devices defaults "
                       "to 0, all of them); only process 0 prints and writes logs")
    group.add_argument("--coordinator-address", metavar="HOST:PORT",
                       help="process 0's address (default: detected from SLURM, Open MPI, ...)")
    group.add_argument("--num-processes", type=_positive_int, metavar="N",
                       help="processes in the run (default: detected)")
    group.add_argument("--process-id", type=int, metavar="I",
                       help="this process's index, 0 to N-1 (default: detected)")
    group.add_argument("--cpu-threads", type=_positive_int, metavar="N",
                       help="run on the first N CPUs only, which sizes XLA's CPU thread pool "
                       "(Linux). 1 avoids jaxlib's CPU LAPACK deadlock that MJX can hit with "
                       "many envs per call (rcpo_jax/host/cpu.py; the run warns when at risk)")


def _start_processes(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """``jax.distributed.initialize`` when ``--distributed``: before anything touches a device."""
    given = [flag for flag, value in (("--coordinator-address", args.coordinator_address),
                                      ("--num-processes", args.num_processes),
                                      ("--process-id", args.process_id)) if value is not None]
    if not args.distributed:
        if given:
            parser.error(f"{', '.join(given)}: only with --distributed")
        return
    parallel.initialize_distributed(args.coordinator_address, args.num_processes, args.process_id)


def _limit_cpu_threads(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """``--cpu-threads``: before anything starts a JAX backend (its pool size is fixed then)."""
    if args.cpu_threads is None:
        return
    try:
        limit_cpu_threads(args.cpu_threads)
    except (ValueError, RuntimeError) as error:
        parser.error(str(error))


def _with_devices(cfg: RCPOConfig, args: argparse.Namespace, parser: argparse.ArgumentParser) -> RCPOConfig:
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


def _add_results_flags(parser: argparse.ArgumentParser) -> None:
    """--progress, --tensorboard, --plots and the sweep flags (docs/results-tools.md)."""
    group = parser.add_argument_group("results (docs/results-tools.md)")
    group.add_argument("--progress", choices=PROGRESS_MODES, default="auto",
                       help="auto: a progress bar with ETA on a terminal, plain lines otherwise "
                       "(CI, nohup); --quiet means none")
    group.add_argument("--tensorboard", type=_parse_bool, default=True, metavar="BOOL",
                       help="write TensorBoard event files to RUN_DIR/tensorboard (default true)")
    group.add_argument("--plots", type=_parse_bool, default=True, metavar="BOOL",
                       help="write PNG plots to RUN_DIR/plots at the end (default true)")
    sweep = parser.add_argument_group("sweeps: vmap whole runs in one jit (docs/results-tools.md)")
    sweep.add_argument("--seeds", type=_positive_int, metavar="N",
                       help="train N seeds (--seed, --seed + 1, ...) at once")
    sweep.add_argument("--cost-limits", type=_float_list("alpha"), metavar="A,B,...",
                       help="RCPO members at each cost limit alpha, e.g. 0.1,0.2,0.4")
    sweep.add_argument("--fixed-lambda", type=_float_list("lambda"), metavar="X,Y,...",
                       help="reward-shaping baselines with lambda held fixed, e.g. 0,0.1,1")


def _float_list(what: str):
    """Comma-separated floats, each finite and >= 0 (checked while parsing: before any compile)."""
    def parse(text: str):
        try:
            values = parse_float_list(text, what)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
        for value in values:
            if not (math.isfinite(value) and value >= 0):
                raise argparse.ArgumentTypeError(
                    f"every {what} must be finite and >= 0, got {value:g}")
        if len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"values must be distinct, got {text!r}")
        return values
    return parse


def _sweep_requested(args: argparse.Namespace) -> bool:
    return bool(args.seeds or args.cost_limits or args.fixed_lambda)


def _sweep_spec(args: argparse.Namespace, cfg: RCPOConfig, parser: argparse.ArgumentParser):
    """The validated ``SweepSpec`` of the sweep flags (usage error if it does not fit ``cfg``)."""
    try:
        spec = SweepSpec(args.seeds or 1, args.cost_limits or (), args.fixed_lambda or ())
        spec.validate(cfg)
    except ValueError as error:
        parser.error(str(error))
    return spec


def _sweep(args: argparse.Namespace, cfg: RCPOConfig, spec, run_dir: pathlib.Path) -> int:
    """Sweep mode: seeds x (cost limits + fixed-lambda baselines) vmapped in one jit; exit
    status 3 if every member went non-finite (the runner's failure policy)."""
    try:
        run_sweep(cfg, spec, run_dir, log_every=args.log_every,
                  progress="none" if args.quiet else args.progress,
                  tensorboard=args.tensorboard, plots=args.plots)
    except NonFiniteError as error:
        return _report_nonfinite(error, run_dir)
    return 0


def _has_gpu() -> bool:
    return any(d.platform == "gpu" for d in jax.devices())


def resolve_config(args: argparse.Namespace, has_gpu: Optional[bool] = None) -> tuple:
    """Preset values overridden by explicit flags -> ``(RCPOConfig, preset name, note)``."""
    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(RCPOConfig)
                 if getattr(args, f.name) is not None}
    note = ""
    preset = args.preset
    if preset is None:
        env = overrides.get("env", RCPOConfig.env)
        cost = overrides.get("cost", RCPOConfig.cost)
        preset = f"{env}_{cost}"
        if has_gpu is None:
            has_gpu = _has_gpu()
        if not has_gpu and f"{preset}_cpu" in list_presets():
            preset = f"{preset}_cpu"
            note = (f"no GPU found: using the reduced CPU preset {preset!r} (see configs/); "
                    f"pass --preset {env}_{cost} for the full run")
        if preset not in list_presets():
            preset, note = None, f"no preset for {env}/{cost}: using RCPOConfig defaults"
    values = load_preset(preset) if preset else {}
    if "env_kwargs" in overrides:  # merged over the preset's, not replacing them
        overrides["env_kwargs"] = merge_env_kwargs(values.get("env_kwargs", ()), overrides["env_kwargs"])
    values.update(overrides)
    return RCPOConfig.from_dict(values), preset, note


def run(cfg: RCPOConfig, run_dir: pathlib.Path, log_every: int = RUN_OPTIONS["log_every"],
        quiet: bool = False, preset: Optional[str] = None, state=None,
        checkpoint_every: int = RUN_OPTIONS["checkpoint_every"],
        keep_checkpoints: int = RUN_OPTIONS["keep_checkpoints"],
        progress: str = "auto", tensorboard: bool = True, plots: bool = True,
        env=None) -> Dict[str, Any]:
    """Trains ``cfg``, writing ``config.json``, ``metrics.jsonl`` and ``summary.json`` to ``run_dir``.

    ``state`` (a restored ``TrainState``) resumes a run: ``metrics.jsonl`` is appended to, not
    cleared. Checkpoints go to ``run_dir/checkpoints`` (see ``rcpo_jax.host.checkpoint``). ``env``:
    the unbatched env if built already (default: built from ``cfg``).

    ``progress`` (``logs.PROGRESS_MODES``; ``quiet`` means ``"none"``), ``tensorboard`` and
    ``plots`` choose the results hooks (``runner.default_hooks``): metrics.csv always.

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
    hooks.append(CheckpointHook(checkpoint_every, keep_checkpoints, log_every))
    summary = run_training(cfg, run_dir, hooks, log_every=log_every, state=state, env=env)
    summary["preset"] = preset
    last = summary["final"]
    _say(f"done: {int(last['env_steps'])} env steps in {summary['train_seconds']:.1f}s "
         f"({summary['env_steps_per_second']:.0f}/s, compile {summary['compile_seconds']:.1f}s); final "
         f"reward {_fmt(last['episode_reward'])}, J_C {_fmt(last['constraint_estimate'])} vs alpha "
         f"{last['cost_limit']:g}, lambda {_fmt(last['lagrange_multiplier'])}; run folder {run_dir}",
         flush=True)
    return summary


def _fmt(value) -> str:
    return "   n/a" if value is None else f"{value:8.4g}"


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.resume and _sweep_requested(args):
        parser.error("--resume: not available for sweeps (--seeds, --cost-limits, --fixed-lambda)")
    _limit_cpu_threads(args, parser)
    _start_processes(args, parser)
    with contextlib.ExitStack() as held:  # the run folder's lock, released however main ends
        return _train(args, parser, held)


def _train(args: argparse.Namespace, parser: argparse.ArgumentParser,
           held: contextlib.ExitStack) -> int:
    state = env = None  # a resumed run builds its env from the saved config
    if args.resume:
        resumed = _resume(args, parser, held)  # run options: the run's, unless given
        if resumed is None:
            return 0
        cfg, preset, run_dir, state = resumed
    else:
        _resolve_run_options(args, {})
        try:
            cfg, preset, note = resolve_config(args)
        except (ValueError, TypeError) as error:
            parser.error(str(error))
        cfg = _with_devices(cfg, args, parser)
        if note:
            _say(note, flush=True)
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        run_dir = pathlib.Path(args.run_dir or f"runs/{cfg.env}_{cfg.cost}_{stamp}")
        _check_folder_path(run_dir, "--run-dir", parser)
        env = _build_env(cfg, parser)
        spec = _sweep_spec(args, cfg, parser) if _sweep_requested(args) else None
        _claim_run_dir(run_dir, parser, held, fresh=True)
        if spec is not None:
            return _sweep(args, cfg, spec, run_dir)
    try:
        run(cfg, run_dir, log_every=args.log_every, quiet=args.quiet, preset=preset, state=state,
            checkpoint_every=args.checkpoint_every, keep_checkpoints=args.keep_checkpoints,
            progress=args.progress, tensorboard=args.tensorboard, plots=args.plots, env=env)
    except NonFiniteError as error:
        return _report_nonfinite(error, run_dir)
    return 0


def _resolve_run_options(args: argparse.Namespace, saved: Dict[str, Any]) -> None:
    """Sets each run option not given as a flag to its ``saved`` value, else its default."""
    for name, default in RUN_OPTIONS.items():
        if getattr(args, name) is None:
            setattr(args, name, saved.get(name, default))


def _check_folder_path(path: pathlib.Path, flag: str, parser: argparse.ArgumentParser) -> None:
    """Refuses ``path`` if it, or the nearest of its parents that exists, is not a folder."""
    for existing in (path, *path.parents):
        if existing.exists():
            if not existing.is_dir():
                parser.error(f"{flag}: {existing} is a file, not a folder")
            return


def _build_env(cfg: RCPOConfig, parser: argparse.ArgumentParser):
    """The run's unbatched env, built before the run folder is made: constructor arguments
    (``--env-kwargs``, merged over the preset's) that the env refuses are a one-line error."""
    try:
        return build_env(cfg)
    except Exception as error:  # the env's own checks raise what they like
        if not cfg.env_kwargs:
            raise
        detail = "".join(str(error).strip().splitlines()[:1])
        parser.error(f"env_kwargs: env {cfg.env!r} refused {dict(cfg.env_kwargs)}: "
                     f"{type(error).__name__}: {detail}")


# ----- checkpoints and --resume (docs/checkpoints.md) -----

def _explicit_fields(args: argparse.Namespace) -> Dict[str, Any]:
    """The config fields given as flags."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(RCPOConfig)
            if getattr(args, f.name) is not None}


def _fail(parser: argparse.ArgumentParser, message: str):
    """Exit status 2 with one line on stderr (no usage dump: the flags parsed fine)."""
    parser.exit(2, f"{parser.prog}: error: {message}\n")


def _claim_run_dir(run_dir: pathlib.Path, parser: argparse.ArgumentParser,
                   held: contextlib.ExitStack, fresh: bool) -> None:
    """Takes the run folder's lock (process 0; kept in ``held``) so no other run writes there,
    and, for a new run (``fresh``), refuses a folder that holds checkpoints already. Exit status 2
    if another live process holds it; a refused new run writes nothing."""
    try:
        if fresh:
            checkpoint.check_run_dir_free(run_dir)  # "in use" first: it is the reason
            checkpoint.check_fresh_run_dir(run_dir)
        if parallel.is_main_process():
            held.enter_context(checkpoint.RunDirLock(run_dir))
        if fresh:  # again under the lock: a run that ended meanwhile may have saved some
            checkpoint.check_fresh_run_dir(run_dir)
    except checkpoint.CheckpointError as error:
        _fail(parser, str(error))


def _resume(args: argparse.Namespace, parser: argparse.ArgumentParser, held: contextlib.ExitStack):
    """Restores ``--resume RUN_DIR`` -> ``(cfg, None, run_dir, state)``, or ``None`` if the run is
    complete already. Refused (exit 2, nothing written) if another process holds the folder, the
    checkpoint cannot be read or the flags change the math; otherwise the folder is locked (in
    ``held``) and the metrics rows after the checkpoint are dropped."""
    run_dir = pathlib.Path(args.resume)
    _check_folder_path(run_dir, "--resume", parser)
    try:
        checkpoint.check_run_dir_free(run_dir)
    except checkpoint.CheckpointError as error:
        _fail(parser, str(error))
    if args.preset is not None:
        _fail(parser, "--preset cannot be combined with --resume: the run continues with the "
                     "config saved in its checkpoint")
    if args.run_dir is not None and pathlib.Path(args.run_dir).resolve() != run_dir.resolve():
        _fail(parser, f"--run-dir {args.run_dir} differs from --resume {args.resume}: a resumed "
                     "run writes to its own folder")
    try:
        saved, state = checkpoint.restore_latest(run_dir)
    except checkpoint.CheckpointError as error:
        _fail(parser, str(error))
    iteration = int(parallel.host_value(state.iteration))
    latest = checkpoint.checkpoint_dir(run_dir) / str(iteration)
    _resolve_run_options(args, checkpoint.read_meta(latest).get("run_options", {}))
    overrides = _explicit_fields(args)
    try:
        if overrides.get("num_devices") == 0:  # "all devices": compare the count it means here
            overrides["num_devices"] = parallel.resolve_num_devices(0)
        cfg = checkpoint.resume_config(saved, overrides, iteration)
    except (ValueError, TypeError) as error:
        _fail(parser, str(error))
    if iteration >= cfg.num_iterations:
        _say(f"{run_dir}: complete at iteration {iteration} of {cfg.num_iterations}; nothing to "
             "do (pass a larger --num-timesteps to train on)", flush=True)
        return None
    _claim_run_dir(run_dir, parser, held, fresh=False)
    if checkpoint.list_checkpoints(run_dir)[-1:] != [iteration]:  # another run saved meanwhile
        _fail(parser, f"{run_dir}: its checkpoints changed while this resume was reading them "
                      "(another run wrote there); run --resume again")
    kept = 0
    if parallel.is_main_process():
        kept = checkpoint.truncate_metrics(run_dir / "metrics.jsonl", iteration)
        checkpoint.truncate_csv(run_dir / "metrics.csv", iteration)  # the CsvLogger's twin log
    _say(f"resuming {run_dir} from {checkpoint.checkpoint_dir(run_dir) / str(iteration)}: "
         f"iteration {iteration} of {cfg.num_iterations}, {kept} metric rows kept", flush=True)
    return cfg, None, run_dir, state


def _report_nonfinite(error: Exception, run_dir: pathlib.Path) -> int:
    """One clear message on stderr (no traceback) and exit status 3."""
    steps = list_checkpoints(run_dir)
    where = (f"last good checkpoint: {checkpoint_dir(run_dir) / str(steps[-1])}" if steps
             else "no checkpoint was saved before the failure")
    _say(f"train.py: error: {error}\n{where}", file=sys.stderr, flush=True)
    return 3


if __name__ == "__main__":
    sys.exit(main())
