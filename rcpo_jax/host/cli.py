"""The training command, ``rcpo-train`` (also ``python train.py``), parsed by tyro (``flags.Command``);
``launch.train`` does what it says. Each ``RCPOConfig`` field is a flag of its ``FIELD_GROUPS`` group: its
help the field's docstring, allowed values and default, its parser the annotation's (``_PARSERS``), so a new
field needs no change here. Not given, a flag is ``None``: the preset's (or the resumed run's) value stands."""

from __future__ import annotations

import dataclasses
import json
import sys
import textwrap
import types
from typing import Annotated, Any, List, Literal, Optional, Tuple, get_type_hints

import tyro

from rcpo_jax.core.config import FIELD_CHOICES, CostLimit, RCPOConfig, allowed_values, field_docs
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
FIELD_GROUPS = tuple((title, tuple(names.split())) for title, names in (
    ("environment and run", "env cost env_kwargs num_timesteps num_envs episode_length action_repeat stagger_episodes "
                            "physics_impl seed max_nonfinite_resets"),
    ("constraint and multiplier", "cost_limit constraint constraint_estimator lambda_update lambda_lr lambda_init "
                                  "lambda_max learn_lambda multiplier_scale multiplier_init gap_decay pid_kp pid_kd "
                                  "pid_smoothing"),
    ("PPO learner", "critic advantage_refresh actor_lr critic_lr unroll_length batch_size num_minibatches num_epochs "
                    "discount gae_lambda clip_epsilon entropy_cost target_kl reward_scaling "
                    "normalize_observations normalize_advantage max_grad_norm theta_max flat_optimizer_state"),
    ("evaluation", "num_evals num_eval_envs deterministic_eval"),
    ("networks", "policy_hidden_sizes value_hidden_sizes critic_dtype"),
    ("devices and processes (docs/performance.md)", "num_devices"),
))
# fmt: on
"""The help's groups of config flags: every ``RCPOConfig`` field in one (checked); the last one also --distributed."""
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
SCHEDULE = '{"kind": "inverse_power", "init": 3e-4, "tau": 100, "power": 0.6}'
ENV_KWARGS = "a JSON object of env constructor arguments, e.g. '{\"slip_prob\": 0.1}'"


def _parse_rate(text: str) -> LearningRate:
    """A number, or a schedule as a JSON object (``SCHEDULE``)."""
    if not text.strip().startswith("{"):
        return checked(float, f"a number or a schedule as a JSON object, e.g. '{SCHEDULE}'")(text)
    try:
        values = json.loads(text)
    except ValueError as error:
        raise ValueError(f"must be a number or a schedule, not valid JSON ({error}): {text!r}") from None
    return Schedule.from_dict(values)


def _sweep_values(what: str, field: str):
    """Comma-separated, distinct, finite numbers >= 0: ``SweepSpec``'s checks of ``field``."""

    def parse(text: str) -> tuple:
        try:
            values = parse_float_list(text, what, tuples=field == "cost_limits")  # a:b: one alpha per cost
            return getattr(SweepSpec(**{field: values}), field)
        except ValueError as error:  # "cost_limits: every alpha must be ...": the flag names the field
            raise ValueError(str(error).removeprefix(f"{field}: ")) from None

    return parse


def _sweep_rules(text: str) -> tuple:
    """Comma-separated, distinct multiplier rules: ``SweepSpec``'s checks of ``baselines``."""
    names = tuple(filter(None, (part.strip() for part in text.split(","))))
    if not names:
        raise ValueError(f"expected at least one rule, got {text!r}")
    try:
        return SweepSpec(baselines=names).baselines
    except ValueError as error:
        raise ValueError(str(error).removeprefix("baselines: ")) from None


_sizes = lambda text: tuple(int(x) for x in text.split(",") if x.strip())  # layer widths: 64,64 -> (64, 64)
_one_limit = optional(float, "a number")
_per_cost = checked(lambda text: tuple(float(x) for x in text.split(",")), "numbers, one per cost (comma-separated)")
_limits = lambda text: _per_cost(text) if "," in text else _one_limit(text)  # alpha, or one per cost: 0.12,0.5
_PARSERS = {  # annotation -> parser of the config fields' flags
    bool: tyro.conf.DisallowNone,  # --x / --no-x, None unless given
    int: value(integer(), "N"),
    float: value(parse_float, "X"),
    str: value(str, "NAME"),
    Optional[float]: value(optional(float, "a number"), "X"),
    Optional[CostLimit]: value(_limits, "X[,X...]"),
    Optional[str]: value(optional(str, "a name"), "NAME"),
    LearningRate: value(_parse_rate, "RATE"),
    Tuple[int, ...]: value(checked(_sizes, "comma-separated positive integers", lambda s: s and min(s) > 0), "W,W,..."),
    Tuple[Tuple[str, Any], ...]: value(checked(lambda t: tuple(json.loads(t).items()), ENV_KWARGS), "JSON"),
}


def _shown(default) -> str:
    """A default as the help shows it (as it would be typed)."""
    if default is None or isinstance(default, bool):
        return {None: "none", True: "on", False: "off"}[default]
    if isinstance(default, tuple):
        return ",".join(str(v) for v in default) if default else "{}"
    return str(default)


def field_help(name: str) -> str:
    """A config flag's help: the field's docstring, its allowed values and its default."""
    by_costs = {}
    for env, costs in list_envs().items():
        by_costs.setdefault(", ".join(costs), []).append(env)
    names = {**FIELD_CHOICES, "env": list_envs(), "cost": [f"{c} ({', '.join(e)})" for c, e in by_costs.items()]}
    parts = [field_docs()[name]]
    if name == "env_kwargs":
        parts.append("On the command line a JSON object, merged over the preset's env_kwargs: a name given here")
        parts.append("replaces the preset's value, its other names stay.")
    if name in names:
        parts.append(f"One of: {(', ' if name != 'cost' else '; ').join(names[name])}.")
    elif name in allowed_values():
        parts.append(f"Must be {allowed_values()[name]}.")
    return " ".join([*parts, f"Default: {_shown(RCPOConfig.__dataclass_fields__[name].default)}."])


def _config_flag(name: str, annotation) -> tuple:
    """``(name, annotation, field)`` of config field ``name``'s flag for ``make_dataclass``."""
    if annotation not in _PARSERS:
        raise TypeError(f"{name}: no command-line parser for its annotation {annotation!r}")
    about = tyro.conf.arg(help=field_help(name), help_behavior_hint="")
    return name, Annotated[Optional[annotation], _PARSERS[annotation], about], dataclasses.field(default=None)


POSITIVE, COUNT = value(integer(1, allowed="a positive integer"), "N"), value(integer(0), "N")
Text = lambda metavar: Annotated[Optional[str], value(str, metavar)]


def _kept(name: str, parser=tyro.conf.DisallowNone):
    """A run option's flag (``parser``; default: a switch), ``None`` until resolved (``RUN_OPTIONS``, or the run's)."""
    default = _shown(RUN_OPTIONS[name]) if name != "track" else "none; repeatable"
    kind = Tuple[Literal[TRACKERS], ...] if name == "track" else Optional[type(RUN_OPTIONS[name])]
    return Annotated[kind, parser, tyro.conf.arg(help_behavior_hint=f"(default: {default}; --resume keeps the run's)")]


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
    track: _kept("track", tyro.conf.UseAppendAction) = ()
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
    """RCPO members at each cost limit alpha (distinct, finite and >= 0), e.g. 0.1,0.2,0.4; several costs: a:b,c:d"""
    fixed_lambda: Annotated[Optional[tuple], value(_sweep_values("lambda", "fixed_lambdas"), "X,Y,...")] = None
    """reward-shaping baselines with lambda held fixed (distinct, finite and >= 0), e.g. 0,0.1,1"""
    baselines: Annotated[Optional[tuple], value(_sweep_rules, "RULE,...")] = None
    """the field's Lagrangian baselines beside RCPO at every alpha and seed, by rule: ppo_lag
    (OmniSafe's PPO-Lag), pid_lag (Stooke et al.'s PID Lagrangian), e.g. ppo_lag,pid_lag"""


def _train_flags() -> type:
    """The dataclass of every flag, one field per help group: config fields and run options."""
    hints = get_type_hints(RCPOConfig)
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


class TrainCommand(Command):
    """``rcpo-train``'s flags; ``parse_args`` returns one flat namespace of every flag (not given: ``None``)."""

    def parse_args(self, argv: Optional[List[str]] = None) -> types.SimpleNamespace:
        groups = vars(super().parse_args(argv)).values()
        args = types.SimpleNamespace(**{name: v for group in groups for name, v in vars(group).items()})
        args.track = list(args.track) or None
        return args


def build_parser(prog: str = PROG) -> TrainCommand:
    """The flags of ``rcpo-train`` in their groups; presets, value formats and examples after them."""
    rule = (
        f"Without --preset, --env ENV --cost COST starts from configs/ENV_COST.json (ENV_COST_cpu.json when "
        f"no GPU is present and it exists), and flags override its values. An env/cost with no preset is "
        f"refused unless every size is given ({', '.join(map(flag, SIZE_FIELDS))}) or --defaults takes "
        f"RCPOConfig's defaults, sized for Ant on a GPU. The defaults shown with each flag are RCPOConfig's. "
        f"Presets: {', '.join(list_presets())}."
    )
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
    epilog = f"presets:\n{fill(rule)}\n\nvalues:\n{fill(values)}\n\n{EXAMPLES}"
    return TrainCommand(_train_flags(), prog, description, epilog)


def main(argv: Optional[List[str]] = None, prog: str = PROG) -> int:
    """``rcpo-train``: parses ``argv`` (``None``: ``sys.argv[1:]``), trains, returns the exit status."""
    parser = build_parser(prog)
    return launch.train(parser.parse_args(argv), parser, from_shell=argv is None)


if __name__ == "__main__":
    sys.exit(main())
