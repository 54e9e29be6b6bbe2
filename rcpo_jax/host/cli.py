"""The training command, ``rcpo-train`` (also ``python train.py``): its flags, parsed by tyro
(``flags.Command``); ``launch.train`` does what they say. Each ``RCPOConfig`` field is a flag, its
help the field's docstring, allowed values (``config.allowed_values``) and default, its parser the
annotation's (``_PARSERS``): a new field needs no change here. Not given, it is ``None`` in the
namespace ``parse_args`` returns: the preset's value stands.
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
from rcpo_jax.host.flags import Command, flag, float_list, given, integer, optional, parse_float, value
from rcpo_jax.host.launch import PROG, RUN_OPTIONS, SIZE_FIELDS, done_line, resolve_config, run, write_video  # noqa: F401
from rcpo_jax.host.logs import PROGRESS_MODES
from rcpo_jax.host.sweep import MAX_MEMBERS, parse_float_list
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


def _parse_rate(text: str):
    """A float, or a schedule as JSON: '{"kind": "inverse_power", "init": 3e-4, "tau": 50, "power": 0.7}'."""
    if not text.strip().startswith("{"):
        try:
            return float(text)
        except ValueError:
            raise ValueError(
                'must be a number or a schedule as a JSON object, e.g. \'{"kind": "inverse_power", '
                f'"init": 3e-4, "tau": 100, "power": 0.6}}\', got {text!r}'
            ) from None
    try:
        return Schedule.from_dict(json.loads(text))
    except json.JSONDecodeError as error:
        raise ValueError(f"must be a number or a schedule, not valid JSON ({error}): {text!r}") from None


def _parse_sizes(text: str) -> tuple:
    """Layer widths ``64,64`` -> ``(64, 64)``."""
    try:
        sizes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 1:
        raise ValueError(f"must be comma-separated positive integers, got {text!r}")
    return sizes


def _parse_env_kwargs(text: str) -> tuple:
    """A JSON object of env constructor arguments -> ``((name, value), ...)``."""
    try:
        kwargs = json.loads(text)
    except ValueError as error:
        raise ValueError(f"must be a JSON object, not valid JSON ({error}): {text!r}") from None
    if not isinstance(kwargs, dict):
        raise ValueError(
            f"must be a JSON object of env constructor arguments, e.g. '{{\"slip_prob\": 0.1}}', got {text!r}"
        )
    return tuple(kwargs.items())


_PARSERS = {
    int: (integer(), "N"),
    float: (parse_float, "X"),
    str: (str, "NAME"),
    Optional[float]: (optional(parse_float, "a number"), "X"),
    Optional[str]: (optional(str, "a name"), "NAME"),
    LearningRate: (_parse_rate, "RATE"),
    Tuple[int, ...]: (_parse_sizes, "W,W,..."),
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


def _names(name: str) -> Optional[str]:
    """The allowed names of a name field (the choice tuples and the env registry), else None."""
    if name in FIELD_CHOICES:
        return ", ".join(FIELD_CHOICES[name])
    if name == "env":
        return ", ".join(list_envs())
    if name == "cost":
        by_costs = {}
        for env, costs in list_envs().items():
            by_costs.setdefault(tuple(costs), []).append(env)
        return "; ".join(f"{', '.join(costs)} ({', '.join(envs)})" for costs, envs in by_costs.items())
    return None


def field_help(name: str) -> str:
    """A config flag's help: the field's docstring, its allowed values and its default."""
    parts = [field_docs()[name]]
    if name == "env_kwargs":
        parts.append(
            "On the command line a JSON object, merged over the preset's env_kwargs: a name given here replaces"
        )
        parts.append("the preset's value, its other names stay.")
    names = _names(name)
    if names or name in allowed_values():
        parts.append(f"One of: {names}." if names else f"Must be {allowed_values()[name]}.")
    parts.append(f"Default: {_shown(RCPOConfig.__dataclass_fields__[name].default)}.")
    return " ".join(parts)


def _config_flag(name: str, annotation) -> tuple:
    """``(name, annotation, field)`` of config field ``name``'s flag for ``make_dataclass``."""
    if annotation is not bool and annotation not in _PARSERS:
        raise TypeError(f"{name}: no command-line parser for its annotation {annotation!r}")
    parser = () if annotation is bool else (value(*_PARSERS[annotation]),)
    about = tyro.conf.arg(help=field_help(name), help_behavior_hint="")
    default = RCPOConfig.__dataclass_fields__[name].default
    return name, Annotated[(annotation, *parser, about)], dataclasses.field(default=default)


PositiveInt = Annotated[int, value(integer(1, allowed="a positive integer"), "N")]
Count = Annotated[int, value(integer(0), "N")]


@dataclasses.dataclass(frozen=True)
class PresetFlags:
    preset: Annotated[Optional[str], value(str, "NAME_OR_PATH")] = None
    """a preset name (configs/NAME.json) or a JSON file of config fields; none: ENV_COST of --env, --cost"""
    defaults: bool = False
    """start from RCPOConfig's defaults (sized for Ant on a GPU) instead of a preset, e.g. for a new env/cost"""


@dataclasses.dataclass(frozen=True)
class ProcessFlags:
    distributed: bool = False
    """multi-process run: jax.distributed.initialize, then all processes' devices; process 0 logs"""
    coordinator_address: Annotated[Optional[str], value(str, "HOST:PORT")] = None
    """process 0's address; none: detected (SLURM, Open MPI, ...)"""
    num_processes: Optional[PositiveInt] = None
    """processes in the run, a positive integer; none: detected"""
    process_id: Optional[Count] = None
    """this process's index, 0 to N-1; none: detected"""
    cpu_threads: Optional[PositiveInt] = None
    """run on the first N CPUs only (XLA's CPU pool, Linux); 1 avoids MJX's LAPACK deadlock (host/cpu.py)"""


@dataclasses.dataclass(frozen=True)
class RunFlags:
    run_dir: Annotated[Optional[str], value(str, "DIR")] = None
    """output folder; none: runs/ENV_COST_TIMESTAMP"""
    log_every: PositiveInt = RUN_OPTIONS["log_every"]
    """most iterations between progress lines, a positive integer (--resume keeps the run's)"""
    quiet: bool = False
    """print only the final summary"""
    progress: Literal[PROGRESS_MODES] = "auto"
    """auto: a progress bar on a terminal, plain lines otherwise (CI, nohup); --quiet means none"""
    tensorboard: bool = RUN_OPTIONS["tensorboard"]
    """write TensorBoard event files to RUN_DIR/tensorboard (--resume keeps the run's)"""
    plots: bool = RUN_OPTIONS["plots"]
    """write PNG plots to RUN_DIR/plots at the end (--resume keeps the run's)"""
    track: Annotated[Tuple[Literal[TRACKERS], ...], tyro.conf.UseAppendAction] = ()
    """also log to Weights & Biases or MLflow (extras [wandb], [mlflow]; --resume keeps the run's)"""
    video: bool = RUN_OPTIONS["video"]
    """write RUN_DIR/render/rollout.mp4 of the final policy (MJX envs, [render], OpenGL; --resume keeps it)"""


@dataclasses.dataclass(frozen=True)
class CheckpointFlags:
    resume: Annotated[Optional[str], value(str, "RUN_DIR")] = None
    """continue RUN_DIR from its latest checkpoint; config flags may only extend --num-timesteps"""
    checkpoint_every: Count = RUN_OPTIONS["checkpoint_every"]
    """save the training state every N updates, N >= 0 (0: at the end only; --resume keeps the run's)"""
    keep_checkpoints: PositiveInt = RUN_OPTIONS["keep_checkpoints"]
    """keep the last K checkpoints, a positive integer (--resume keeps the run's)"""


@dataclasses.dataclass(frozen=True)
class SweepFlags:
    seeds: Annotated[Optional[int], value(integer(1, MAX_MEMBERS), "N")] = None
    """train N seeds (--seed, --seed + 1, ...) at once, N in [1, 10000] (at most 10000 runs in all)"""
    cost_limits: Annotated[Optional[tuple], value(float_list("alpha", parse_float_list), "A,B,...")] = None
    """RCPO members at each cost limit alpha (distinct, finite and >= 0), e.g. 0.1,0.2,0.4"""
    fixed_lambda: Annotated[Optional[tuple], value(float_list("lambda", parse_float_list), "X,Y,...")] = None
    """reward-shaping baselines with lambda held fixed (distinct, finite and >= 0), e.g. 0,0.1,1"""


def _train_flags() -> type:
    """The dataclass of every flag: run options and config fields, in their help groups."""
    hints = typing.get_type_hints(RCPOConfig)
    grouped = [name for _, names in FIELD_GROUPS for name in names]
    if sorted(grouped) != sorted(hints):
        raise AssertionError(f"FIELD_GROUPS must name every RCPOConfig field once: {sorted(set(hints) ^ set(grouped))}")
    groups = [("preset", PresetFlags)]
    for i, (title, names) in enumerate(FIELD_GROUPS):
        base = (ProcessFlags,) if i == len(FIELD_GROUPS) - 1 else ()
        group = dataclasses.make_dataclass(
            f"Group{i}", [_config_flag(n, hints[n]) for n in names], bases=base, frozen=True
        )
        groups.append((title, group))
    groups += [
        ("run folder and logging (docs/results-tools.md)", RunFlags),
        ("checkpoints (docs/runs.md)", CheckpointFlags),
    ]
    groups += [("sweeps: vmap whole runs in one jit (docs/results-tools.md)", SweepFlags)]
    fields = [
        (f"group{i}", Annotated[group, tyro.conf.arg(name=title, help="")], dataclasses.field(default=group()))
        for i, (title, group) in enumerate(groups)
    ]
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


def _epilog() -> str:
    """Presets, value formats and examples, after the flags in ``--help``."""
    values = (
        'RATE is a number or a schedule as JSON, \'{"kind": "inverse_power", "init": 3e-4, "tau": 100, '
        '"power": 0.6}\': init / (1 + k / tau)^power at iteration k. W,W,... are layer widths. "none" '
        "clears an optional value. Every flag also takes underscores for its dashes: --num_timesteps is "
        "--num-timesteps, --no_plots is --no-plots."
    )
    fill = lambda text: textwrap.fill(text, 98, initial_indent="  ", subsequent_indent="  ", break_on_hyphens=False)  # noqa: E731
    return f"presets:\n{fill(preset_rule())}\n\nvalues:\n{fill(values)}\n\n{EXAMPLES}"


class TrainCommand(Command):
    """``rcpo-train``'s flags; ``parse_args`` returns one flat namespace of every flag."""

    def parse_args(self, argv: Optional[List[str]] = None) -> types.SimpleNamespace:
        """``argv`` parsed: a config field or a ``RUN_OPTIONS`` name not given is ``None``."""
        argv = list(sys.argv[1:] if argv is None else argv)
        parsed = super().parse_args(argv)
        values = {}
        for group in dataclasses.fields(parsed):
            flags = getattr(parsed, group.name)
            values.update({f.name: getattr(flags, f.name) for f in dataclasses.fields(flags)})
        named = given(argv, values)
        for name in [f.name for f in dataclasses.fields(RCPOConfig)] + list(RUN_OPTIONS):
            values[name] = values[name] if name in named else None
        values["track"] = None if values["track"] is None else list(values["track"])
        return types.SimpleNamespace(**values)


def build_parser(prog: str = PROG) -> TrainCommand:
    """The flags of ``rcpo-train``: run options in their groups, and one ``--field-name`` per
    ``RCPOConfig`` field in ``FIELD_GROUPS``."""
    description = (
        "Train RCPO (Reward Constrained Policy Optimization; Tessler, Mankowitz & Mannor 2019) on a "
        'constrained env. Config flags override the preset\'s values (see "presets" below); run '
        "options set where and how it runs."
    )
    return TrainCommand(_train_flags(), prog, description, _epilog())


def main(argv: Optional[List[str]] = None, prog: str = PROG) -> int:
    """``rcpo-train``: parses ``argv`` (default ``sys.argv[1:]``), trains, returns the exit
    status (``launch.train``). ``prog`` names the command in its usage and error lines."""
    parser = build_parser(prog)
    return launch.train(parser.parse_args(argv), parser, from_shell=argv is None)


if __name__ == "__main__":
    sys.exit(main())
