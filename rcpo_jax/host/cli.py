"""The training command, ``rcpo-train`` (also ``python train.py``): its flags, parsed by tyro
(``flags.Command``); ``launch.train`` does what they say. Each ``RCPOConfig`` field is a flag in
its ``FIELD_GROUPS`` group, its help the field's docstring, allowed values
(``config.allowed_values``) and default, its parser the annotation's (``_PARSERS``): a new field
needs no change here. Not it is ``None`` in the namespace ``parse_args`` returns: the
preset's (or the resumed run's) value stands.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import textwrap
import types
import typing
from typing import Any, List, Literal, Optional, Tuple

import tyro
from typing_extensions import Annotated

from rcpo_jax.core.config import FIELD_CHOICES, RCPOConfig, allowed_values, field_docs
from rcpo_jax.core.presets import list_presets
from rcpo_jax.core.schedules import LearningRate, Schedule
from rcpo_jax.envs.registry import list_envs
from rcpo_jax.host import launch
from rcpo_jax.host.flags import Command, checked, flag, integer, optional, parse_float, value
from rcpo_jax.host.launch import PROG, RUN_OPTIONS, SIZE_FIELDS, resolve_config, write_video  # noqa: F401
from rcpo_jax.host.logs import PROGRESS_MODES
from rcpo_jax.host.sweep import MAX_MEMBERS, SweepSpec, parse_float_list
from rcpo_jax.host.trackers import TRACKERS

# fmt: off
FIELD_GROUPS = (
    ("environment and run", ("env", "cost", "env_kwargs", "num_timesteps", "num_envs", "episode_length",
                             "action_repeat", "stagger_episodes", "physics_impl", "seed",
                             "max_nonfinite_resets")),
    ("constraint and multiplier", ("cost_limit", "constraint", "constraint_estimator", "lambda_update", "lambda_lr",
                                   "lambda_init", "lambda_max", "learn_lambda", "multiplier_scale", "multiplier_init",
                                   "gap_decay", "pid_kp", "pid_kd", "pid_smoothing")),
    ("PPO learner", ("critic", "advantage_refresh", "actor_lr", "critic_lr", "unroll_length", "batch_size",
                     "num_minibatches", "num_epochs", "discount", "gae_lambda", "clip_epsilon", "entropy_cost",
                     "target_kl", "reward_scaling", "policy_average_fraction",
                     "normalize_observations", "normalize_advantage", "max_grad_norm", "theta_max",
                     "flat_optimizer_state")),
    ("evaluation", ("num_evals", "num_eval_envs")),
    ("networks", ("policy_hidden_sizes", "value_hidden_sizes", "critic_dtype")),
    ("devices and processes (docs/performance.md)", ("num_devices",)),
)
# fmt: on
"""The help's groups of config flags, in order; every ``RCPOConfig`` field is in exactly one
(checked when the flags are built). The last group also holds the multi-process flags."""
EXAMPLES = """\
examples:
  rcpo-train --env ant --cost torque
      RCPO on MJX Ant under the torque constraint (preset ant_torque; ant_torque_cpu without a GPU)
  rcpo-train --env bandit --cost square --run-dir runs/bandit
      the one-step bandit with a known optimum (preset bandit_square), seconds on a CPU
  rcpo-train --env ant --cost torque --seeds 3 --fixed-lambda 0
      a sweep in one jit: 3 seeds of RCPO beside 3 seeds of PPO with lambda held at 0
  rcpo-train --resume runs/bandit --num-timesteps 768000
      continue runs/bandit from its latest checkpoint, to twice its budget
  rcpo-eval runs/bandit --episodes 100
      its policy on 100 fresh episodes: reward, J_C against alpha, the violation rate"""
"""The help's example commands (``python train.py`` takes the same flags as ``rcpo-train``)."""
SCHEDULE = '{"kind": "inverse_power", "init": 3e-4, "tau": 100, "power": 0.6}'


def _json(text: str, what: str) -> Any:
    try:
        return json.loads(text)
    except ValueError as error:
        raise ValueError(f"must be {what}, not valid JSON ({error}): {text!r}") from None


def _parse_rate(text: str) -> LearningRate:
    """A number, or a schedule as a JSON object (``SCHEDULE``)."""
    if text.strip().startswith("{"):
        return Schedule.from_dict(_json(text, "a number or a schedule"))
    return checked(float, f"a number or a schedule as a JSON object, e.g. '{SCHEDULE}'")(text)


def _parse_env_kwargs(text: str) -> tuple:
    """A JSON object of env constructor arguments -> ``((name, value), ...)``."""
    kwargs = _json(text, "a JSON object")
    if not isinstance(kwargs, dict):
        raise ValueError(
            f"must be a JSON object of env constructor arguments, e.g. '{{\"slip_prob\": 0.1}}', got {text!r}"
        )
    return tuple(kwargs.items())


def _sweep_values(what: str, field: str):
    """Comma-separated, distinct, finite numbers >= 0 (``SweepSpec``'s checks of ``field``)."""

    def parse(text: str) -> tuple:
        values = parse_float_list(text, what)
        try:
            SweepSpec(**{field: values})
        except ValueError as error:
            raise ValueError(str(error).partition(": ")[2]) from None
        return values

    return parse


_sizes = lambda text: tuple(int(x) for x in text.split(",") if x.strip())  # layer widths: 64,64 -> (64, 64)
_PARSERS = {
    int: (integer(), "N"),
    float: (parse_float, "X"),
    str: (str, "NAME"),
    Optional[float]: (optional(float, "a number"), "X"),
    Optional[str]: (optional(str, "a name"), "NAME"),
    LearningRate: (_parse_rate, "RATE"),
    Tuple[int, ...]: (checked(_sizes, "comma-separated positive integers", lambda s: s and min(s) >= 1), "W,W,..."),
    Tuple[Tuple[str, Any], ...]: (_parse_env_kwargs, "JSON"),
}
"""``annotation -> (value parser, metavar)`` of the config fields (``bool`` fields are ``--x/--no-x``)."""


def _shown(default) -> str:
    """A default as the help shows it (as it would be typed)."""
    if default is None or isinstance(default, bool):
        return {None: "none", True: "on", False: "off"}[default]
    if isinstance(default, tuple):
        return ",".join(str(v) for v in default) if default else "{}"
    return str(default)


def field_help(name: str) -> str:
    """A config flag's help: the field's docstring, its allowed values and its default."""
    parts = [field_docs()[name]]
    if name == "env_kwargs":
        parts.append("On the command line a JSON object, merged over the preset's env_kwargs: a name given here")
        parts.append("replaces the preset's value, its other names stay.")
    by_costs = {}
    for env, costs in list_envs().items():
        by_costs.setdefault(", ".join(costs), []).append(env)
    names = dict(FIELD_CHOICES, env=list_envs(), cost=[f"{c} ({', '.join(e)})" for c, e in by_costs.items()])
    if name in names:
        parts.append(f"One of: {(', ' if name != 'cost' else '; ').join(names[name])}.")
    elif name in allowed_values():
        parts.append(f"Must be {allowed_values()[name]}.")
    parts.append(f"Default: {_shown(RCPOConfig.__dataclass_fields__[name].default)}.")
    return " ".join(parts)


def _config_flag(name: str, annotation) -> tuple:
    """``(name, annotation, field)`` of config field ``name``'s flag for ``make_dataclass``."""
    if annotation is not bool and annotation not in _PARSERS:
        raise TypeError(f"{name}: no command-line parser for its annotation {annotation!r}")
    parser = tyro.conf.DisallowNone if annotation is bool else value(*_PARSERS[annotation])
    about = tyro.conf.arg(help=field_help(name), help_behavior_hint="")
    return name, Annotated[Optional[annotation], parser, about], dataclasses.field(default=None)


POSITIVE, COUNT = value(integer(1, allowed="a positive integer"), "N"), value(integer(0), "N")
Text = lambda metavar: Annotated[Optional[str], value(str, metavar)]


def _kept(name: str, parser=tyro.conf.DisallowNone):
    """A run option's flag (``parser``; default: a switch), ``None`` until resolved (``RUN_OPTIONS``, or the run's)."""
    hint = tyro.conf.arg(help_behavior_hint=f"(default: {_shown(RUN_OPTIONS[name])}; --resume keeps the run's)")
    return Annotated[Optional[type(RUN_OPTIONS[name])], parser, hint]


@dataclasses.dataclass(frozen=True)
class PresetFlags:
    preset: Text("NAME_OR_PATH") = None
    """a preset name (configs/NAME.json) or a JSON file of config fields; none: ENV_COST of --env, --cost"""
    defaults: bool = False
    """start from RCPOConfig's defaults (sized for Ant on a GPU) instead of a preset, e.g. for a new env/cost"""


@dataclasses.dataclass(frozen=True)
class ProcessFlags:
    distributed: bool = False
    """multi-process run: jax.distributed.initialize, then all processes' devices; process 0 logs"""
    coordinator_address: Text("HOST:PORT") = None
    """process 0's address; none: detected (SLURM, Open MPI, ...)"""
    num_processes: Annotated[Optional[int], POSITIVE] = None
    """processes in the run, a positive integer; none: detected"""
    process_id: Annotated[Optional[int], COUNT] = None
    """this process's index, 0 to N-1; none: detected"""
    cpu_threads: Annotated[Optional[int], POSITIVE] = None
    """run on the first N CPUs only (XLA's CPU pool, Linux); 1 avoids MJX's LAPACK deadlock (host/cpu.py)"""


TRACK = "(repeatable; default: none; --resume keeps the run's)"


@dataclasses.dataclass(frozen=True)
class RunFlags:
    run_dir: Text("DIR") = None
    """output folder; none: runs/ENV_COST_TIMESTAMP"""
    log_every: _kept("log_every", POSITIVE) = None
    """most iterations between progress lines, a positive integer"""
    quiet: bool = False
    """print only the final summary"""
    progress: Literal[PROGRESS_MODES] = "auto"
    """auto: a progress bar on a terminal, plain lines otherwise (CI, nohup); --quiet means none"""
    tensorboard: _kept("tensorboard") = None
    """write TensorBoard event files to RUN_DIR/tensorboard"""
    plots: _kept("plots") = None
    """write PNG plots to RUN_DIR/plots at the end"""
    track: Annotated[
        Tuple[Literal[TRACKERS], ...], tyro.conf.UseAppendAction, tyro.conf.arg(help_behavior_hint=TRACK)
    ] = ()
    """also log to Weights & Biases or MLflow (extras [wandb], [mlflow])"""
    video: _kept("video") = None
    """write RUN_DIR/render/rollout.mp4 of the final policy (MJX envs, [render], OpenGL)"""


@dataclasses.dataclass(frozen=True)
class CheckpointFlags:
    resume: Text("RUN_DIR") = None
    """continue RUN_DIR from its latest checkpoint; config flags may only extend --num-timesteps"""
    checkpoint_every: _kept("checkpoint_every", COUNT) = None
    """save the training state every N updates, N >= 0 (0: at the end only)"""
    keep_checkpoints: _kept("keep_checkpoints", POSITIVE) = None
    """keep the last K checkpoints, a positive integer"""


@dataclasses.dataclass(frozen=True)
class SweepFlags:
    seeds: Annotated[Optional[int], value(integer(1, MAX_MEMBERS), "N")] = None
    """train N seeds (--seed, --seed + 1, ...) at once, N in [1, 10000] (at most 10000 runs in all)"""
    cost_limits: Annotated[Optional[tuple], value(_sweep_values("alpha", "cost_limits"), "A,B,...")] = None
    """RCPO members at each cost limit alpha (distinct, finite and >= 0), e.g. 0.1,0.2,0.4"""
    fixed_lambda: Annotated[Optional[tuple], value(_sweep_values("lambda", "fixed_lambdas"), "X,Y,...")] = None
    """reward-shaping baselines with lambda held fixed (distinct, finite and >= 0), e.g. 0,0.1,1"""


def _train_flags() -> type:
    """The dataclass of every flag, one field per help group: config fields and run options."""
    hints = typing.get_type_hints(RCPOConfig)
    grouped = [name for _, names in FIELD_GROUPS for name in names]
    if sorted(grouped) != sorted(hints):
        raise AssertionError(f"FIELD_GROUPS must name every RCPOConfig field once: {sorted(set(hints) ^ set(grouped))}")
    groups = [("preset", PresetFlags)]
    for i, (title, names) in enumerate(FIELD_GROUPS):
        base = (ProcessFlags,) if i == len(FIELD_GROUPS) - 1 else ()
        fields = [_config_flag(n, hints[n]) for n in names]
        groups.append((title, dataclasses.make_dataclass(f"Group{i}", fields, bases=base, frozen=True)))
    groups += [
        ("run folder and logging (docs/results-tools.md)", RunFlags),
        ("checkpoints (docs/runs.md)", CheckpointFlags),
        ("sweeps: vmap whole runs in one jit (docs/results-tools.md)", SweepFlags),
    ]
    about = lambda title, group: Annotated[group, tyro.conf.arg(name=title, help="")]
    fields = [(f"group{i}", about(*g), dataclasses.field(default=g[1]())) for i, g in enumerate(groups)]
    return dataclasses.make_dataclass("TrainFlags", fields, frozen=True)


def preset_rule() -> str:
    """How the command picks its preset, as its help states it."""
    return (
        f"Without --preset, --env ENV --cost COST starts from configs/ENV_COST.json (ENV_COST_cpu.json when "
        f"no GPU is present and it exists), and flags override its values. An env/cost with no preset is "
        f"refused unless every size is given ({', '.join(flag(f) for f in SIZE_FIELDS)}) or --defaults takes "
        f"RCPOConfig's defaults, sized for Ant on a GPU. The defaults shown with each flag are RCPOConfig's. "
        f"Presets: {', '.join(list_presets())}."
    )


class TrainCommand(Command):
    """``rcpo-train``'s flags; ``parse_args`` returns one flat namespace of every flag."""

    def parse_args(self, argv: Optional[List[str]] = None) -> types.SimpleNamespace:
        """``argv`` parsed: a config field or a ``RUN_OPTIONS`` name not given is ``None``."""
        args = types.SimpleNamespace(
            **{k: v for g in vars(super().parse_args(argv)).values() for k, v in vars(g).items()}
        )
        args.track = list(args.track) or None
        return args


def build_parser(prog: str = PROG) -> TrainCommand:
    """The flags of ``rcpo-train``: run options in their groups, and one ``--field-name`` per
    ``RCPOConfig`` field in ``FIELD_GROUPS``; presets, value formats and examples after them."""
    values = (
        f"RATE is a number or a schedule as JSON, '{SCHEDULE}': init / (1 + k / tau)^power at iteration k. "
        'W,W,... are layer widths. "none" clears an optional value. Every flag also takes underscores for '
        "its dashes: --num_timesteps is --num-timesteps, --no_plots is --no-plots."
    )
    fill = lambda text: textwrap.fill(text, 98, initial_indent="  ", subsequent_indent="  ", break_on_hyphens=False)
    description = (
        "Train RCPO (Reward Constrained Policy Optimization; Tessler, Mankowitz & Mannor 2019) on a "
        'constrained env. Config flags override the preset\'s values (see "presets" below); run '
        "options set where and how it runs."
    )
    epilog = f"presets:\n{fill(preset_rule())}\n\nvalues:\n{fill(values)}\n\n{EXAMPLES}"
    return TrainCommand(_train_flags(), prog, description, epilog)


def main(argv: Optional[List[str]] = None, prog: str = PROG) -> int:
    """``rcpo-train``: parses ``argv`` (default ``sys.argv[1:]``), trains, returns the exit
    status (``launch.train``). ``prog`` names the command in its usage and error lines."""
    parser = build_parser(prog)
    return launch.train(parser.parse_args(argv), parser, from_shell=argv is None)


if __name__ == "__main__":
    sys.exit(main())
