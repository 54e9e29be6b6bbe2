#!/usr/bin/env python
"""The comparison as one command: RCPO, the fixed-lambda grid and Brax's own PPO on one task.

On one device in one process it trains, each as a *part* with its own compile:

  1. ``sweep``: RCPO on ``--seeds`` seeds and the reward-shaping baselines of ``--fixed-lambda``
     (lambda held, the paper's Figure 3 baseline), all vmapped in one program;
  2. ``brax_ppo``: ``brax.training.agents.ppo.train`` on the same env instance (our env and
     cost) at the PPO settings of our config (``brax_settings``), ``--brax-seeds`` runs;
  3. ``--variant NAME=...``: our learner with config overrides, each its own sweep at
     ``--variant-seeds`` seeds with lambda held at ``--variant-fixed-lambda`` (default 0), to
     measure one difference at a time between our PPO and Brax's.

Every member's final policy is then evaluated the same way: its deterministic policy on
``--eval-episodes`` fresh full-length episodes of the main config's env, cost and episode length,
all from the resets of one key (``make_learner_evaluator`` for ours, ``make_evaluator`` for
Brax's inference function), then its sampling policy on the same episodes; the summary judges
the policy ``deterministic_eval`` names. One table (CSV and Markdown) and a JSON of everything go to
``--out`` (``$OUT``, else ``runs/compare/``) after every part, so a job killed mid-way still
leaves the parts done; the Markdown is printed last.

Wall time: ``--part-seconds`` caps each part's training, ``--budget-s`` the whole command (the
parts left share what remains of it). Training stops at the chunk (ours) or the epoch (Brax's)
that would end past the part's deadline less the time its evaluation is expected to take; the
row then shows the env steps it reached.

Usage (see bench/README.md):
  python -m bench.compare --preset ant_torque --seeds 3 --fixed-lambda 0,0.3,1,3,10 --brax-ppo \\
      --eval-episodes 128 --num-timesteps 5000000 --budget-s 540
"""

import argparse
import csv
import dataclasses
import datetime
import functools
import inspect
import io
import json
import math
import os
import re
import shlex
import subprocess
import sys
import time
import traceback
from typing import Any, Callable, Dict, List, Optional, Sequence, TextIO, Tuple

import numpy as np

from rcpo_jax import RCPOConfig, Schedule, envs, make_trainer
from rcpo_jax.envs.resolve import make_evaluator, make_learner_evaluator
from rcpo_jax.core.guard import GUARDED_NAMES
from rcpo_jax.core.presets import load_preset
from rcpo_jax.host.brax_train import BRAX_KEYWORDS
from rcpo_jax.host.evals import policy_name
from rcpo_jax.host.runner import chunk_length
from rcpo_jax.host.sweep import BASELINE_LABELS, Member, SweepSpec, init_members, parse_float_list, sweep_rules

from .brax_ppo import _cost_metric_wrapper, install_device_put_replicated_shim
from .harness import device_memory, gpu_info, median, versions, write_json

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

BAND_LOW = 0.85
"""An RCPO seed is on target when its eval J_C lies in ``[BAND_LOW * alpha, alpha]``."""
FILES = ("compare.json", "compare.csv", "compare.md")
TASK_FIELDS = ("env", "cost", "env_kwargs", "constraint", "cost_limit", "physics_impl")
"""Config fields that define the task: a variant may not change them."""
EVAL_FIELDS = ("episode_length", "action_repeat", "discount")
"""Fields every member is evaluated at the main config's values of (its episodes and J_C)."""
KINDS = ("rcpo", "fixed_lambda", "brax_ppo", *BASELINE_LABELS)
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
CURVE_KEYS = ("episode_reward", "constraint_estimate", "lagrange_multiplier", "entropy")
"""Training metrics kept per member at each chunk's end (the JSON's training curves); the
policy's entropy tells how far its samples stand from the deterministic policy evaluated."""
TABLE_COLUMNS = (
    ("task", "task"),
    ("member", "member"),
    ("kind", "kind"),
    ("seed", "seed"),
    ("final lambda", "final_lambda"),
    ("eval return (std)", None),
    ("eval J_C", "J_C"),
    ("J_C / alpha", "J_C_over_alpha"),
    ("EpCost", "ep_cost"),
    ("EpLen", "ep_length"),
    ("feasible", "feasible"),
    ("sampled return", "sampled_return_mean"),
    ("sampled EpCost", "sampled_ep_cost"),
    ("train s", "train_s"),
    ("env steps", "env_steps"),
)
"""The Markdown table: (header, row field); the return column shows mean and std."""
SAMPLED_FIGURES = ("return_mean", "J_C", "J_C_over_alpha", "ep_cost", "feasible")
"""``episode_figures`` of the sampling policy kept beside the deterministic one's (``sampled_``)."""
BRAX_CALLBACKS = ("environment", "eval_env", "progress_fn", "policy_params_fn", "wrap_env_fn", "randomization_fn")
"""``ppo.train`` keywords ``--brax-keyword`` cannot set (this script passes them, or they take code)."""


# ----------------------------------------------------------------------------- the command line
def build_parser() -> argparse.ArgumentParser:
    """The command line (every flag has a default; ``--help`` lists them)."""
    p = argparse.ArgumentParser(
        prog="compare.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--preset", default="ant_torque", help="a preset name (configs/NAME.json) or a JSON file")
    p.add_argument(
        "--override", action="append", default=[], metavar="FIELD=JSON", help="a config field over the preset's"
    )
    p.add_argument("--num-timesteps", type=int, default=None, help="env steps per member (the preset's if unset)")
    p.add_argument("--seeds", type=int, default=3, help="seeds of the main sweep (0: no main sweep)")
    p.add_argument(
        "--fixed-lambda", default="0", help="comma-separated lambdas of the reward-shaping baselines ('' for none)"
    )
    p.add_argument(
        "--fixed-seeds",
        type=int,
        default=None,
        help="seeds of the main sweep's fixed-lambda members (default: --seeds)",
    )
    p.add_argument("--no-rcpo", action="store_true", help="the main sweep without its RCPO members")
    p.add_argument(
        "--baselines",
        default="",
        help="comma-separated Lagrangian baselines (ppo_lag, pid_lag) in the main sweep, at --seeds seeds",
    )
    p.add_argument("--brax-ppo", action="store_true", help="also train Brax's own PPO at our settings")
    p.add_argument("--brax-seeds", type=int, default=1, help="Brax PPO runs (seeds seed, seed + 1, ...)")
    p.add_argument("--brax-num-evals", type=int, default=None, help="Brax's num_evals (default: the config's)")
    p.add_argument(
        "--brax-keyword",
        action="append",
        default=[],
        metavar="KEYWORD=JSON",
        help="a ppo.train keyword over the mapped settings, e.g. bootstrap_on_timeout=true",
    )
    p.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME=OVERRIDES",
        help="our learner with overrides: NAME='{\"critic_lr\": 3e-4}' or NAME=FIELD=JSON,FIELD=JSON",
    )
    p.add_argument("--variant-seeds", type=int, default=1, help="seeds of each variant")
    p.add_argument("--variant-fixed-lambda", default="0", help="the fixed lambdas of each variant ('' for none)")
    p.add_argument("--variant-rcpo", action="store_true", help="each variant also trains RCPO members")
    p.add_argument("--eval-episodes", type=int, default=128, help="fresh full-length episodes per member")
    p.add_argument("--eval-seed", type=int, default=1000, help="the key of the evaluation's resets (every member)")
    p.add_argument("--part-seconds", type=float, default=0.0, help="wall-time cap of each part (0: none)")
    p.add_argument("--budget-s", type=float, default=0.0, help="wall-time budget of the whole command (0: none)")
    p.add_argument("--log-every", type=int, default=10, help="iterations per jitted chunk (between time checks)")
    p.add_argument("--out", default=None, help="output folder (default: $OUT, else runs/compare/)")
    return p


def parse_json_value(text: str, what: str) -> Any:
    """``text`` as JSON; a ``ValueError`` naming ``what`` if it is not."""
    try:
        return json.loads(text)
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not a JSON value (strings need quotes: '\"bfloat16\"')") from None


def parse_assignment(text: str, flag: str) -> Tuple[str, Any]:
    """``"FIELD=JSON"`` -> ``(FIELD, value)``.

    Raises:
      ValueError naming ``flag`` for a missing ``=`` or a value that is not JSON.
    """
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ValueError(f"{flag}: expected FIELD=JSON, got {text!r}")
    return name.strip(), parse_json_value(value, f"{flag} {name.strip()}")


def parse_assignments(items: Sequence[str], flag: str) -> Dict[str, Any]:
    """The ``{FIELD: value}`` of repeated ``FIELD=JSON`` flags (a field given twice is refused)."""
    out: Dict[str, Any] = {}
    for item in items:
        name, value = parse_assignment(item, flag)
        if name in out:
            raise ValueError(f"{flag}: {name} given twice")
        out[name] = value
    return out


def parse_variant(text: str) -> Tuple[str, Dict[str, Any]]:
    """``NAME={"field": value, ...}`` or ``NAME=FIELD=JSON,FIELD=JSON`` -> ``(NAME, overrides)``.

    Raises:
      ValueError naming ``--variant`` for a bad name, no overrides or a value that is not JSON.
    """
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not sep or not NAME_PATTERN.match(name):
        raise ValueError(
            f"--variant: expected NAME=OVERRIDES with NAME of letters, digits, '.', '_' and '-', got {text!r}"
        )
    if name in KINDS:
        raise ValueError(f"--variant: {name!r} is a kind of the main comparison; choose another name")
    rest = rest.strip()
    if rest.startswith("{"):
        overrides = parse_json_value(rest, f"--variant {name}")
        if not isinstance(overrides, dict):
            raise ValueError(f"--variant {name}: expected a JSON object of config fields")
    else:
        overrides, decoder, i = {}, json.JSONDecoder(), 0
        while i < len(rest):
            field, sep, _ = rest[i:].partition("=")
            if not sep or not field.strip():
                raise ValueError(f"--variant {name}: expected FIELD=JSON[,FIELD=JSON...], got {rest!r}")
            start = i + len(field) + 1
            try:
                value, end = decoder.raw_decode(rest, start)
            except ValueError:
                raise ValueError(f"--variant {name}: the value of {field.strip()} is not JSON in {rest!r}") from None
            overrides[field.strip()] = value
            i = end
            if i < len(rest) and rest[i] != ",":
                raise ValueError(f"--variant {name}: expected ',' after {field.strip()}'s value in {rest!r}")
            i += 1
    if not overrides:
        raise ValueError(f"--variant {name}: no overrides given")
    return name, overrides


def parse_lambdas(text: str, flag: str) -> Tuple[float, ...]:
    """``"0,0.3,1"`` -> ``(0.0, 0.3, 1.0)``; ``""`` -> ``()``."""
    return () if not text.strip() else parse_float_list(text, flag)


# ----------------------------------------------------------------------------- the plan
@dataclasses.dataclass(frozen=True)
class Part:
    """One trained unit of the comparison (its own compile, its own row group).

    Attributes:
      name: ``sweep``, ``brax_ppo_seedS`` or ``variant_NAME``.
      kind: ``sweep``, ``brax_ppo`` or ``variant``.
      cfg: the config it trains.
      members: our members (a sweep or variant), in the order of the vmapped axis.
      prefix: the variant's name, put before its members' names (``""`` for the main sweep).
      seed: Brax's seed.
      overrides: the variant's overrides of the main config.
    """

    name: str
    kind: str
    cfg: RCPOConfig
    members: Tuple[Member, ...] = ()
    prefix: str = ""
    seed: int = 0
    overrides: Tuple[Tuple[str, Any], ...] = ()

    def member_name(self, member: Member) -> str:
        return f"{self.prefix}_{member.name}" if self.prefix else member.name

    def member_kind(self, member: Member) -> str:
        return self.prefix or member.kind


@dataclasses.dataclass
class Plan:
    """Everything the command will do, checked before anything compiles.

    Attributes:
      cfg: the main config (the preset with ``--override`` and ``--num-timesteps``).
      preset: the ``--preset`` given.
      parts: in the order they run.
      eval_episodes, eval_seed: the evaluation every member gets.
      brax: ``brax_settings``'s dict (``None`` without ``--brax-ppo``).
      budget_s, part_seconds, log_every: wall-time limits and the chunk between time checks.
      out_dir: where the files go.
      command: the command line as typed.
    """

    cfg: RCPOConfig
    preset: str
    parts: List[Part]
    eval_episodes: int
    eval_seed: int
    brax: Optional[Dict[str, Any]]
    budget_s: float
    part_seconds: float
    log_every: int
    out_dir: str
    command: str

    @property
    def task(self) -> str:
        return f"{self.cfg.env}/{self.cfg.cost}"

    @property
    def alpha(self) -> float:
        return self.cfg.resolved_cost_limit


def config_of(values: Dict[str, Any], overrides: Dict[str, Any]) -> RCPOConfig:
    """``RCPOConfig`` of a preset's ``values`` with ``overrides`` over them (``env_kwargs``
    merged over the preset's).

    Raises:
      ValueError naming an unknown field or a value ``RCPOConfig`` refuses.
    """
    values = dict(values)
    overrides = dict(overrides)
    if isinstance(overrides.get("env_kwargs"), dict) and isinstance(values.get("env_kwargs"), dict):
        overrides["env_kwargs"] = {**values["env_kwargs"], **overrides["env_kwargs"]}
    values.update(overrides)
    try:
        return RCPOConfig.from_dict(values)
    except TypeError as error:  # a value of the wrong type in a field's check
        raise ValueError(f"config: {error}") from None


def _positive(value: int, flag: str, low: int = 1) -> None:
    if not (isinstance(value, int) and value >= low):
        raise ValueError(f"{flag}: must be an integer >= {low}, got {value!r}")


def eval_config(cfg: RCPOConfig, main: RCPOConfig) -> RCPOConfig:
    """``cfg`` (a variant's) evaluated on the main config's episodes: its networks and
    normalisation, ``main``'s ``EVAL_FIELDS``."""
    return cfg.replace(**{name: getattr(main, name) for name in EVAL_FIELDS})


def make_plan(args: argparse.Namespace, argv: Sequence[str]) -> Plan:
    """The checked plan of ``args``: configs, members, Brax's settings; nothing is built.

    Raises:
      ValueError naming the flag for an unknown preset, a bad value or list, a config field
      ``RCPOConfig`` refuses, a variant that changes the task, or a Brax keyword Brax lacks.
    """
    _positive(args.seeds, "--seeds", 0)
    _positive(args.eval_episodes, "--eval-episodes")
    _positive(args.log_every, "--log-every")
    if args.budget_s < 0 or args.part_seconds < 0:
        raise ValueError("--budget-s, --part-seconds: must be >= 0 (0: no limit)")
    values = load_preset(args.preset)
    overrides = parse_assignments(args.override, "--override")
    if args.num_timesteps is not None:
        overrides["num_timesteps"] = args.num_timesteps
    cfg = config_of(values, overrides)
    if cfg.num_iterations < 1:
        raise ValueError(
            f"--num-timesteps: {cfg.num_timesteps} env steps is less than one iteration "
            f"({cfg.env_steps_per_iteration} env steps)"
        )
    parts: List[Part] = []
    lambdas = parse_lambdas(args.fixed_lambda, "--fixed-lambda")
    fixed_seeds = args.seeds if args.fixed_seeds is None else args.fixed_seeds
    _positive(fixed_seeds, "--fixed-seeds", 0)
    if args.seeds:
        if args.no_rcpo and not lambdas:
            raise ValueError("--no-rcpo: the main sweep then needs --fixed-lambda values")
        baselines = tuple(filter(None, (b.strip() for b in args.baselines.split(","))))
        if args.no_rcpo and baselines:
            raise ValueError("--baselines: not with --no-rcpo (the baselines run beside RCPO's members)")
        members = [] if args.no_rcpo else SweepSpec(args.seeds, (), (), baselines).members(cfg)
        if lambdas and fixed_seeds:
            members += SweepSpec(fixed_seeds, (), lambdas).members(cfg.replace(learn_lambda=False))
        members = [dataclasses.replace(m, index=i) for i, m in enumerate(members)]  # the vmapped axis
        parts.append(Part("sweep", "sweep", cfg, tuple(members)))
    brax = None
    if args.brax_ppo:
        _positive(args.brax_seeds, "--brax-seeds")
        num_evals = cfg.num_evals if args.brax_num_evals is None else args.brax_num_evals
        _positive(num_evals, "--brax-num-evals")
        brax = brax_settings(cfg, num_evals, args.eval_episodes, parse_assignments(args.brax_keyword, "--brax-keyword"))
        parts += [
            Part(f"brax_ppo_seed{cfg.seed + s}", "brax_ppo", cfg, seed=cfg.seed + s) for s in range(args.brax_seeds)
        ]
    elif args.brax_keyword:
        raise ValueError("--brax-keyword: only with --brax-ppo")
    variant_lambdas = parse_lambdas(args.variant_fixed_lambda, "--variant-fixed-lambda")
    names = set()
    for text in args.variant:
        name, changes = parse_variant(text)
        if name in names:
            raise ValueError(f"--variant: {name!r} given twice")
        names.add(name)
        task = sorted(set(changes) & set(TASK_FIELDS))
        if task:
            raise ValueError(f"--variant {name}: {task} define the task; every member runs the main config's")
        _positive(args.variant_seeds, "--variant-seeds")
        vcfg = config_of(values, {**overrides, **changes})
        if not (variant_lambdas or args.variant_rcpo):
            raise ValueError("--variant-fixed-lambda: empty, and no --variant-rcpo: a variant would have no member")
        spec = SweepSpec(args.variant_seeds, (), variant_lambdas)
        members = spec.members(vcfg if args.variant_rcpo else vcfg.replace(learn_lambda=False))
        eval_config(vcfg, cfg)  # raises here, not after training, if the main episodes do not fit it
        parts.append(
            Part(f"variant_{name}", "variant", vcfg, tuple(members), prefix=name, overrides=tuple(changes.items()))
        )
    if not parts:
        raise ValueError("nothing to train: --seeds 0 and no --brax-ppo or --variant")
    out_dir = args.out or os.environ.get("OUT") or os.path.join(REPO, "runs", "compare")
    command = "python -m bench.compare " + shlex.join(list(argv))
    return Plan(
        cfg,
        args.preset,
        parts,
        args.eval_episodes,
        args.eval_seed,
        brax,
        args.budget_s,
        args.part_seconds,
        args.log_every,
        out_dir,
        command.strip(),
    )


# ----------------------------------------------------------------------------- Brax's settings
def _learning_rate(cfg: RCPOConfig) -> Tuple[float, Optional[str]]:
    """Brax's constant ``learning_rate`` for ``cfg.actor_lr`` and a note where it is not the same."""
    lr = cfg.actor_lr
    if isinstance(lr, Schedule):
        if lr.kind == "constant":
            return float(lr.init), None
        return float(lr.init), (
            f"actor_lr is the schedule {lr}; Brax's learning_rate is a constant: its initial value {lr.init:g}"
        )
    return float(lr), None


def brax_settings(
    cfg: RCPOConfig, num_evals: int, eval_episodes: int, extra: Optional[Dict[str, Any]] = None
) -> Dict[str, Any]:
    """The keywords of ``ppo.train`` at ``cfg``'s PPO settings and what is not the same.

    Every ``BRAX_KEYWORDS`` keyword that is a plain config field takes that field's value; then
    ``learning_rate`` = ``actor_lr``, ``network_factory`` = ``make_ppo_networks`` with our
    hidden sizes, ``ADAPTIVE_KL`` where ``target_kl`` is set, one device, and Brax's
    deterministic evaluation on ``eval_episodes`` episodes at ``num_evals`` points. ``extra``
    (``--brax-keyword``) goes over them.

    Returns:
      ``keywords`` (for ``ppo.train``, ``network_factory`` included), ``mapping`` (keyword ->
      ``"value (our field)"`` lines to print), ``notes`` (what differs: config fields without a
      Brax counterpart, Brax defaults unlike what rcpo-jax does).

    Raises:
      ValueError naming a ``--brax-keyword`` that ``ppo.train`` does not take or that this
      script sets itself.
    """
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train

    signature = inspect.signature(ppo_train.train).parameters
    keywords: Dict[str, Any] = {}
    source: Dict[str, str] = {}
    for keyword, rule in BRAX_KEYWORDS.items():
        if rule.field is not None and rule.field != "seed":
            keywords[keyword] = getattr(cfg, rule.field)
            source[keyword] = rule.field
    keywords["num_timesteps"] = cfg.num_iterations * cfg.env_steps_per_iteration
    source["num_timesteps"] = "num_iterations x env_steps_per_iteration"
    notes: List[str] = []
    keywords["learning_rate"], note = _learning_rate(cfg)
    source["learning_rate"] = "actor_lr"
    if note:
        notes.append(note)
    if cfg.target_kl is not None:
        keywords["learning_rate_schedule"], keywords["desired_kl"] = "ADAPTIVE_KL", cfg.target_kl
        source["learning_rate_schedule"] = source["desired_kl"] = "target_kl"
    keywords["network_factory"] = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=tuple(cfg.policy_hidden_sizes),
        value_hidden_layer_sizes=tuple(cfg.value_hidden_sizes),
    )
    source["network_factory"] = "policy_hidden_sizes, value_hidden_sizes"
    keywords["max_devices_per_host"] = cfg.num_devices
    source["max_devices_per_host"] = "num_devices"
    for keyword, value in dict(num_evals=num_evals, num_eval_envs=eval_episodes, deterministic_eval=True).items():
        keywords[keyword] = value
        source[keyword] = "this script"
    for keyword, value in (extra or {}).items():
        if keyword not in signature or keyword in BRAX_CALLBACKS or keyword == "seed":
            raise ValueError(
                f"--brax-keyword {keyword}: "
                + ("not a keyword of brax's ppo.train" if keyword not in signature else "set by this script")
            )
        keywords[keyword] = value
        source[keyword] = "--brax-keyword"
    mapped = {rule.field for rule in BRAX_KEYWORDS.values() if rule.field} | {
        "actor_lr",
        "target_kl",
        "policy_hidden_sizes",
        "value_hidden_sizes",
        "num_devices",
        "num_evals",
        "num_eval_envs",
    }
    mapped |= {"env", "cost", "env_kwargs", "physics_impl"}  # Brax steps the same env instance
    unmapped = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(RCPOConfig) if f.name not in mapped}
    notes.append(
        "our fields without a Brax counterpart (Brax trains the reward alone, as lambda fixed at 0; one Adam "
        "at learning_rate for policy and value, the value loss x vf_loss_coefficient): "
        + ", ".join(f"{k}={_short(v)}" for k, v in unmapped.items())
    )
    for keyword, rule in BRAX_KEYWORDS.items():
        if rule.field is None and not rule.handled and keyword in signature and keyword not in keywords:
            default = signature[keyword].default
            if not any(_same(default, accepted) for accepted in rule.accepted):
                notes.append(
                    f"Brax's {keyword}={default!r} kept (rcpo-jax: {rule.why}; align with --brax-keyword "
                    f"{keyword}={json.dumps(rule.accepted[0])})"
                )
    mapping = {k: f"{_short(v)} ({source[k]})" for k, v in keywords.items()}
    return {"keywords": keywords, "mapping": mapping, "notes": notes}


def _same(a, b) -> bool:
    try:
        return type(a) is type(b) and bool(a == b)
    except Exception:  # noqa: BLE001 - an odd default: not the same
        return False


def _short(value) -> str:
    """A compact text of a setting (a ``network_factory`` partial as its keywords)."""
    if isinstance(value, functools.partial):
        args = ", ".join(f"{k}={v}" for k, v in value.keywords.items())
        return f"{value.func.__name__}({args})"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


# ----------------------------------------------------------------------------- wall time
def part_deadline(now: float, start: float, budget_s: float, part_seconds: float, parts_left: int) -> float:
    """The time (``perf_counter``) a part must end by: ``part_seconds`` after ``now``, and its
    even share of what is left of ``budget_s`` (counted from ``start``) among the
    ``parts_left`` parts still to run, itself included; ``inf`` without limits."""
    deadline = math.inf
    if part_seconds > 0:
        deadline = now + part_seconds
    if budget_s > 0:
        deadline = min(deadline, now + max(0.0, start + budget_s - now) / max(parts_left, 1))
    return deadline


def keep_training(now: float, deadline: float, next_s: float, reserve_s: float) -> bool:
    """Whether another chunk (epoch) of ``next_s`` seconds still ends, with the ``reserve_s``
    its evaluation is expected to take after it, by ``deadline``."""
    return now + next_s + reserve_s <= deadline


def eval_reserve_s(eval_steps: int, rate: float, episode_length: int, step_s: float) -> float:
    """Seconds an evaluation of ``eval_steps`` env steps in all, one scan of
    ``episode_length`` steps, is expected to take after training that ran ``rate`` env steps/s
    and ``step_s`` seconds per step of its whole batch: the larger of the two, since a batch
    smaller than training's runs no faster per step (the accelerator is latency bound)."""
    return max(eval_steps / max(rate, 1e-9), episode_length * step_s)


# ----------------------------------------------------------------------------- the evaluation
def episode_figures(episodes: Dict[str, np.ndarray], alpha: float) -> Dict[str, Any]:
    """The row figures of one member's ``[E]`` episodes (``make_episode_runner``'s dict):
    return mean and std, J_C (the config's constraint) and J_C / alpha, EpCost (summed cost),
    episode length, the violation rate and feasibility (mean J_C <= alpha)."""
    e = {k: np.asarray(v, np.float64) for k, v in episodes.items()}
    jc = float(e["constraint"].mean())
    return {
        "return_mean": float(e["reward"].mean()),
        "return_std": float(e["reward"].std()),
        "J_C": jc,
        "J_C_std": float(e["constraint"].std()),
        "J_C_over_alpha": jc / alpha if alpha > 0 else None,
        "ep_cost": float(e["cost_sum"].mean()),
        "ep_length": float(e["length"].mean()),
        "violation_rate": float(np.mean(e["constraint"] > alpha)),
        "feasible": bool(jc <= alpha) if math.isfinite(jc) else None,
        "eval_episodes": int(e["reward"].size),
    }


def eval_key(seed: int):
    """The key every member's evaluation starts from (the same resets for all)."""
    import jax

    return jax.random.PRNGKey(seed)


# ----------------------------------------------------------------------------- our learner
@dataclasses.dataclass
class PartResult:
    """What one part did: its rows and timings, and (not in the JSON) its final state.

    Attributes:
      part: the ``Part``.
      status: ``ok``, ``cut: ...`` (stopped at its deadline), ``skipped: ...`` or ``failed: ...``.
      rows: one per member (or Brax run).
      info: timings, env steps, training curves, Brax's own evaluations, per-episode values.
      state: our members' final vmapped ``TrainState`` (leaves ``[M, ...]``).
      policy: Brax's ``(make_inference_fn, params)``.
    """

    part: Part
    status: str
    rows: List[Dict[str, Any]] = dataclasses.field(default_factory=list)
    info: Dict[str, Any] = dataclasses.field(default_factory=dict)
    state: Any = None
    policy: Any = None


def _row(plan: Plan, member: str, kind: str, seed: int, part: str, **fields) -> Dict[str, Any]:
    return {"task": plan.task, "member": member, "kind": kind, "seed": seed, "part": part, **fields}


POLICY_MODES = (True, False)
"""The evaluated policies, in the order of ``learner_evaluator``'s leading axis: mode, then sampling."""


def learner_evaluator(cfg: RCPOConfig, num_episodes: int) -> Callable:
    """``jit(evaluate)(learners [M, ...], key)`` -> ``{name: [2, M, E]}``: every member's
    deterministic policy, then the sampling one (``POLICY_MODES``), on the same ``E`` episodes
    (``make_learner_evaluator`` vmapped over members and over the mode): one program, so one
    compile and one scan of ``2 M E`` episodes, where two would each take a batch-latency-bound
    scan as long."""
    import jax
    import jax.numpy as jnp

    evaluate = jax.vmap(make_learner_evaluator(cfg, num_episodes), in_axes=(0, None, None))
    modes = jnp.asarray(POLICY_MODES)
    return jax.jit(lambda learners, key: jax.vmap(evaluate, in_axes=(None, None, 0))(learners, key, modes))


def train_members(part: Part, plan: Plan, deadline: float, say: Callable) -> PartResult:
    """Trains a sweep or variant part (its members vmapped in one program) until its last
    iteration or its deadline, then evaluates every member (``learner_evaluator``): its
    deterministic policy (the row's figures) and the sampling policy it trained (``sampled_``
    figures: the constraint binds on that one, so the two apart show what deployment adds).

    The evaluation is compiled before training, so the reserve kept for it is its expected
    run (``eval_reserve_s``): one scan of ``episode_length`` steps.
    """
    import jax

    cfg, members = part.cfg, list(part.members)
    wall = time.perf_counter()
    rules = sweep_rules(cfg, members)  # several where --baselines adds members of other rules
    trainer = make_trainer(cfg, rules=rules)
    state = init_members(trainer, cfg, members, rules)
    chunk = chunk_length(cfg.num_iterations, plan.log_every)
    step = jax.vmap(trainer.train_step)

    def train_chunk(s):
        return jax.lax.scan(lambda c, _: step(c), s, None, length=chunk)

    t = time.perf_counter()
    compiled = jax.jit(train_chunk, donate_argnums=0).lower(state).compile()
    compile_s = time.perf_counter() - t
    ecfg = eval_config(cfg, plan.cfg)
    key = eval_key(plan.eval_seed)
    t = time.perf_counter()
    evaluate = learner_evaluator(ecfg, plan.eval_episodes)
    try:
        evaluate = evaluate.lower(state.learner, key).compile()
    except Exception:  # noqa: BLE001 - AOT refused: the jitted call compiles after training
        pass
    eval_compile_s = time.perf_counter() - t
    say(f"[{part.name}] {len(members)} members, compile {compile_s:.1f}s (evaluation {eval_compile_s:.1f}s)")

    eval_steps = len(POLICY_MODES) * len(members) * plan.eval_episodes * ecfg.episode_length
    sequential = cfg.env_steps_per_iteration // cfg.num_envs  # env steps per env in a training iteration
    curves: List[List[Dict[str, Any]]] = [[] for _ in members]
    failures: List[Optional[str]] = [None] * len(members)
    done, chunk_s, reserve_s, cut = 0, 0.0, 0.0, False
    start = last_say = time.perf_counter()
    while done < cfg.num_iterations:
        if done and not keep_training(time.perf_counter(), deadline, chunk_s, reserve_s):
            cut = True
            break
        t = time.perf_counter()
        state, metrics = compiled(state)
        metrics = jax.device_get(metrics)  # {name: [chunk, M]}
        chunk_s = time.perf_counter() - t
        rate = len(members) * chunk * cfg.env_steps_per_iteration / max(chunk_s, 1e-9)
        step_s = chunk_s / (chunk * sequential)  # one step of every env, SGD included
        reserve_s = eval_reserve_s(eval_steps, rate, ecfg.episode_length, step_s)
        for i in range(len(members)):
            last = {k: float(np.asarray(v)[-1, i]) for k, v in metrics.items() if k in CURVE_KEYS or k == "env_steps"}
            curves[i].append(last)
            bad = [k for k in GUARDED_NAMES if k in metrics and np.any(np.asarray(metrics[k])[:, i])]
            if bad and failures[i] is None:
                failures[i] = f"non-finite update ({', '.join(bad)}) in iterations {done + 1}-{done + chunk}"
        done += chunk
        if time.perf_counter() - last_say > 10 or done >= cfg.num_iterations:
            last_say = time.perf_counter()
            say(
                f"[{part.name}] iteration {done}/{cfg.num_iterations}, {time.perf_counter() - start:.0f}s, "
                f"{rate:,.0f} env steps/s in all"
            )
    train_s = time.perf_counter() - start
    lam = np.asarray(jax.device_get(state.multiplier.value), np.float64)
    iterations = np.asarray(jax.device_get(state.iteration)).astype(int)

    t = time.perf_counter()
    evaluated = {k: np.asarray(v) for k, v in jax.device_get(evaluate(state.learner, key)).items()}  # [2, M, E]
    episodes, sampled = ({k: v[i] for k, v in evaluated.items()} for i in range(len(POLICY_MODES)))
    eval_s = time.perf_counter() - t
    status = f"cut at iteration {done} of {cfg.num_iterations} (deadline)" if cut else "ok"
    rows = []
    for i, m in enumerate(members):
        figures = episode_figures({k: v[i] for k, v in episodes.items()}, plan.alpha)
        drawn = episode_figures({k: v[i] for k, v in sampled.items()}, plan.alpha)
        figures.update({f"sampled_{k}": drawn[k] for k in SAMPLED_FIGURES})
        rows.append(
            _row(
                plan,
                part.member_name(m),
                part.member_kind(m),
                m.seed,
                part.name,
                final_lambda=float(lam[i]),
                lambda_init=m.lambda_init,
                learn_lambda=m.learn_lambda,
                **figures,
                train_s=train_s,
                env_steps=int(iterations[i]) * cfg.env_steps_per_iteration,
                status=failures[i] or ("ok" if not cut else "cut"),
            )
        )
    info = {
        "members": [part.member_name(m) for m in members],
        "compile_s": compile_s,
        "eval_compile_s": eval_compile_s,
        "train_s": train_s,
        "eval_s": eval_s,
        "wall_s": time.perf_counter() - wall,
        "iterations_planned": cfg.num_iterations,
        "iterations_done": done,
        "chunk_iterations": chunk,
        "env_steps_per_member": done * cfg.env_steps_per_iteration,
        "env_steps_per_s_all_members": len(members) * done * cfg.env_steps_per_iteration / max(train_s, 1e-9),
        "memory": device_memory(),
        "train_curves": {part.member_name(m): curves[i] for i, m in enumerate(members)},
        "episodes": {
            part.member_name(m): {k: v[i].tolist() for k, v in episodes.items()} for i, m in enumerate(members)
        },
        "sampled_episodes": {
            part.member_name(m): {k: v[i].tolist() for k, v in sampled.items()} for i, m in enumerate(members)
        },
    }
    return PartResult(part, status, rows, info, state=state)


# ----------------------------------------------------------------------------- Brax's PPO
class _BudgetStop(Exception):
    """Raised in Brax's ``progress_fn`` to stop its training at the part's deadline."""


def train_brax(part: Part, plan: Plan, deadline: float, say: Callable, eval_compile_s: float = 0.0) -> PartResult:
    """Brax's ``ppo.train`` on our env instance (``envs.make`` of the config's env and cost,
    its cost also a metric, so Brax's evaluation reports ``eval/episode_cost``) at
    ``plan.brax``'s keywords, then our evaluation of its final deterministic policy and of its
    sampling one in one program (``sampled_`` figures, as our members'; ``_brax_evaluation``).
    Stops after the epoch whose successor would end past ``deadline`` (less the evaluation's
    expected time, ``eval_compile_s`` included) and evaluates the policy that epoch left
    (``policy_params_fn``)."""
    import jax

    shim = install_device_put_replicated_shim()
    from brax.training.agents.ppo import train as ppo_train

    cfg = plan.cfg
    env = _cost_metric_wrapper(envs.make(cfg.env, cost=cfg.cost, **dict(cfg.env_kwargs)))
    keywords = dict(plan.brax["keywords"], seed=part.seed)
    records: List[Dict[str, Any]] = []
    latest: Dict[str, Any] = {}
    eval_steps = len(POLICY_MODES) * plan.eval_episodes * cfg.episode_length
    start = time.perf_counter()

    def policy_params_fn(step, make_policy, params):
        latest.update(step=int(step), make_policy=make_policy, params=params)

    def progress_fn(step, metrics):
        now = time.perf_counter()
        scalars = {k: float(np.asarray(v)) for k, v in metrics.items() if np.asarray(v).size == 1}
        records.append({"step": int(step), "time_s": now - start, **scalars})
        shown = scalars.get("eval/episode_reward", math.nan)
        say(f"[{part.name}] step {int(step)}: Brax eval/episode_reward {shown:.4g}, {now - start:.0f}s")
        if 0 < int(step) < keywords["num_timesteps"]:
            gap = records[-1]["time_s"] - (records[-2]["time_s"] if len(records) > 1 else 0.0)
            sps = scalars.get("training/sps") or math.inf
            per_step_s = cfg.num_envs / sps  # one step of every env
            reserve_s = eval_reserve_s(eval_steps, sps, cfg.episode_length, per_step_s)
            if not keep_training(now, deadline, gap, eval_compile_s + reserve_s):
                raise _BudgetStop

    status = "ok"
    try:
        make_policy, params, _ = ppo_train.train(
            environment=env, progress_fn=progress_fn, policy_params_fn=policy_params_fn, **keywords
        )
        steps = latest.get("step", 0)
    except _BudgetStop:
        make_policy, params, steps = latest["make_policy"], latest["params"], latest["step"]
        status = f"cut at step {steps} of {keywords['num_timesteps']} (deadline)"
    jax.block_until_ready(params)
    wall_s = time.perf_counter() - start
    walls = [r["training/walltime"] for r in records if r["step"] > 0 and "training/walltime" in r]
    epochs = [walls[0]] + [b - a for a, b in zip(walls, walls[1:])] if walls else []
    compile_s = epochs[0] - median(epochs[1:]) if len(epochs) > 1 else None
    train_s = (walls[-1] - (compile_s or 0.0)) if walls else wall_s

    t = time.perf_counter()
    evaluated = {k: np.asarray(v) for k, v in jax.device_get(_brax_evaluation(cfg, plan, make_policy, params)).items()}
    episodes, sampled = ({k: v[i] for k, v in evaluated.items()} for i in range(len(POLICY_MODES)))
    eval_s = time.perf_counter() - t
    figures = episode_figures(episodes, plan.alpha)
    drawn = episode_figures(sampled, plan.alpha)
    figures.update({f"sampled_{k}": drawn[k] for k in SAMPLED_FIGURES})
    own = [r for r in records if "eval/episode_reward" in r]
    row = _row(
        plan,
        part.name,
        "brax_ppo",
        part.seed,
        part.name,
        final_lambda=None,
        lambda_init=None,
        learn_lambda=False,
        **figures,
        train_s=train_s,
        env_steps=int(steps),
        status="ok" if status == "ok" else "cut",
        brax_eval_return=own[-1]["eval/episode_reward"] if own and own[-1]["step"] > 0 else None,
    )
    info = {
        "members": [part.name],
        "shim_installed": shim,
        "compile_s": compile_s,
        "compile_note": "first epoch minus the median later epoch (Brax times epochs itself)",
        "train_s": train_s,
        "train_note": "Brax's training/walltime (its epochs, no evaluation) less the compile estimate",
        "epoch_s": epochs,
        "eval_s": eval_s,
        "wall_s": wall_s,
        "env_steps_per_member": int(steps),
        "env_steps_per_s_all_members": int(steps) / max(train_s, 1e-9),
        "memory": device_memory(),
        "brax_progress": records,
        "episodes": {part.name: {k: v.tolist() for k, v in episodes.items()}},
        "sampled_episodes": {part.name: {k: v.tolist() for k, v in sampled.items()}},
    }
    return PartResult(part, status, [row], info, policy=(make_policy, params))


def _brax_evaluation(cfg: RCPOConfig, plan: Plan, make_policy: Callable, params) -> Dict[str, Any]:
    """``{name: [2, E]}``, per episode: Brax's deterministic policy, then its sampling one
    (``POLICY_MODES``; ``make_policy(params, deterministic)(obs, key) -> (action, extras)``) on
    the ``E = plan.eval_episodes`` episodes our members play, vmapped over the mode as
    ``learner_evaluator``: one compile and one scan, the run ``eval_reserve_s`` expects."""
    import jax
    import jax.numpy as jnp

    policies = [make_policy(params, mode) for mode in POLICY_MODES]  # Brax's mode is a Python bool

    def evaluate(deterministic):
        def policy(obs, key):
            mode_action, sampled_action = (p(obs, key)[0] for p in policies)
            return jnp.where(deterministic, mode_action, sampled_action)

        return make_evaluator(cfg, policy, plan.eval_episodes)(eval_key(plan.eval_seed))

    return jax.jit(jax.vmap(evaluate))(jnp.asarray(POLICY_MODES))


# ----------------------------------------------------------------------------- the summary
def _mean(values: Sequence[Optional[float]]) -> Optional[float]:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else None


def ratio(a: Optional[float], b: Optional[float]) -> Optional[float]:
    """``a / b``; ``None`` where either is missing or ``b`` is 0."""
    if a is None or b is None or b == 0:
        return None
    return a / b


def summarize(
    rows: Sequence[Dict[str, Any]], alpha: float, band_low: float = BAND_LOW, sampled: bool = False
) -> Dict[str, Any]:
    """The summary block of one task's rows (the table's), judged on each member's deterministic
    policy or, with ``sampled`` (a config whose ``deterministic_eval`` is off), on its sampling
    policy's ``sampled_`` figures.

    Returns:
      ``policy``: the one judged, named as run summaries name it (``policy_name``);
      ``rcpo``: per RCPO seed its eval J_C and whether it lies in ``[band_low alpha, alpha]``;
      ``best_fixed_lambda``: the feasible fixed-lambda member (eval J_C <= alpha) of highest
      eval return, and RCPO's return and episode length over its, per seed and their mean;
      ``best_fixed_lambda_setting``: the same over lambda settings (seed means);
      ``fixed_lambda0_over_brax_ppo``: the mean return of the lambda-0 members over Brax PPO's;
      ``variants``: per variant and lambda its mean return, over Brax PPO's and over the main
      sweep's members at the same lambda.
    """
    low = band_low * alpha
    prefix = "sampled_" if sampled else ""
    rows = [{**r, **{name: r.get(prefix + name) for name in ("J_C", "J_C_over_alpha", "return_mean")}} for r in rows]
    rcpo, fixed, brax = ([r for r in rows if r["kind"] == kind] for kind in ("rcpo", "fixed_lambda", "brax_ppo"))
    baselines = {kind: [r for r in rows if r["kind"] == kind] for kind in BASELINE_LABELS}

    def jc(r):
        return r.get("J_C")

    seeds = [
        {
            "member": r["member"],
            "seed": r["seed"],
            "J_C": jc(r),
            "J_C_over_alpha": r.get("J_C_over_alpha"),
            "in_band": jc(r) is not None and low <= jc(r) <= alpha,
        }
        for r in rcpo
    ]
    feasible = [r for r in fixed if jc(r) is not None and jc(r) <= alpha and r.get("return_mean") is not None]
    best = max(feasible, key=lambda r: r["return_mean"]) if feasible else None
    out: Dict[str, Any] = {
        "task": rows[0]["task"] if rows else None,
        "policy": policy_name(not sampled),
        "cost_limit": alpha,
        "band": [low, alpha],
        "rcpo": seeds,
        "rcpo_in_band": f"{sum(s['in_band'] for s in seeds)}/{len(seeds)}",
        "best_fixed_lambda": None,
    }
    if best is not None:
        returns = [ratio(r.get("return_mean"), best["return_mean"]) for r in rcpo]
        lengths = [ratio(r.get("ep_length"), best["ep_length"]) for r in rcpo]
        out["best_fixed_lambda"] = {
            "member": best["member"],
            "lambda": best.get("lambda_init"),
            "return_mean": best["return_mean"],
            "J_C": jc(best),
            "ep_length": best["ep_length"],
            "rcpo_return_over_it": returns,
            "rcpo_return_over_it_mean": ratio(_mean([r.get("return_mean") for r in rcpo]), best["return_mean"]),
            "rcpo_length_over_it": lengths,
            "rcpo_length_over_it_mean": ratio(_mean([r.get("ep_length") for r in rcpo]), best["ep_length"]),
        }
    settings: Dict[Any, List[Dict[str, Any]]] = {}
    for r in fixed:
        settings.setdefault(r.get("lambda_init"), []).append(r)
    means = [
        {
            "lambda": lam,
            "seeds": len(rs),
            "return_mean": _mean([r.get("return_mean") for r in rs]),
            "J_C_mean": _mean([jc(r) for r in rs]),
        }
        for lam, rs in settings.items()
    ]
    ok = [s for s in means if s["J_C_mean"] is not None and s["J_C_mean"] <= alpha and s["return_mean"] is not None]
    setting = max(ok, key=lambda s: s["return_mean"]) if ok else None
    if setting is not None:
        setting = dict(
            setting, rcpo_return_over_it=ratio(_mean([r.get("return_mean") for r in rcpo]), setting["return_mean"])
        )
    out["best_fixed_lambda_setting"] = setting
    rcpo_return = _mean([r.get("return_mean") for r in rcpo])
    out["baselines"] = [  # the Lagrangian baselines (--baselines) on RCPO's terms
        {
            "kind": kind,
            "label": BASELINE_LABELS[kind],
            "in_band": f"{sum(jc(r) is not None and low <= jc(r) <= alpha for r in rs)}/{len(rs)}",
            "return_mean": _mean([r.get("return_mean") for r in rs]),
            "J_C_over_alpha_mean": _mean([r.get("J_C_over_alpha") for r in rs]),
            "return_over_best_fixed": ratio(_mean([r.get("return_mean") for r in rs]), (best or {}).get("return_mean")),
            "return_over_rcpo": ratio(_mean([r.get("return_mean") for r in rs]), rcpo_return),
        }
        for kind, rs in baselines.items()
        if rs
    ]
    brax_return = _mean([r.get("return_mean") for r in brax])
    zero = _mean([r.get("return_mean") for r in settings.get(0.0, [])])
    out["fixed_lambda0_return"] = zero
    out["brax_ppo_return"] = brax_return
    out["fixed_lambda0_over_brax_ppo"] = ratio(zero, brax_return)
    variants: Dict[Tuple[str, Any, bool], List[Dict[str, Any]]] = {}
    for r in rows:
        if r["kind"] not in KINDS:
            variants.setdefault((r["kind"], r.get("lambda_init"), bool(r.get("learn_lambda"))), []).append(r)
    out["variants"] = []
    for (kind, lam, learned), rs in variants.items():
        mean = _mean([r.get("return_mean") for r in rs])
        if learned:
            main = [r for r in rcpo if r["seed"] in {v["seed"] for v in rs}]
        else:
            main = [r for r in settings.get(lam, []) if r["seed"] in {v["seed"] for v in rs}]
        out["variants"].append(
            {
                "kind": kind,
                "lambda": None if learned else lam,
                "members": len(rs),
                "return_mean": mean,
                "J_C_mean": _mean([jc(r) for r in rs]),
                "over_brax_ppo": ratio(mean, brax_return),
                "over_main_sweep": ratio(mean, _mean([r.get("return_mean") for r in main])),
            }
        )
    return out


def summary_lines(summary: Dict[str, Any]) -> List[str]:
    """The summary block as Markdown bullet lines."""
    alpha = summary["cost_limit"]
    lines = [
        f"- alpha = {alpha:g}; target band [{BAND_LOW:g} alpha, alpha] = [{summary['band'][0]:.4g}, {alpha:.4g}]; "
        f"judged on the {summary.get('policy', 'deterministic')} policy"
    ]
    for s in summary["rcpo"]:
        lines.append(
            f"- RCPO seed {s['seed']}: eval J_C {_fmt(s['J_C'])} = {_fmt(s['J_C_over_alpha'])} alpha: "
            f"{'in' if s['in_band'] else 'NOT in'} [{BAND_LOW:g}, 1] alpha"
        )
    if summary["rcpo"]:
        lines.append(f"- RCPO seeds in the band: {summary['rcpo_in_band']}")
    for b in summary.get("baselines", []):
        lines.append(
            f"- {b['label']}: seeds in the band {b['in_band']}, return {_fmt(b['return_mean'])}, J_C / alpha "
            f"{_fmt(b['J_C_over_alpha_mean'])}; return / best feasible fixed lambda {_fmt(b['return_over_best_fixed'])}"
            f", / RCPO {_fmt(b['return_over_rcpo'])}"
        )
    best = summary["best_fixed_lambda"]
    if best is None:
        lines.append("- best feasible fixed lambda: none (no fixed-lambda member has eval J_C <= alpha)")
    else:
        per_seed = ", ".join(_fmt(x) for x in best["rcpo_return_over_it"])
        lines.append(
            f"- best feasible fixed-lambda member: {best['member']} (return {_fmt(best['return_mean'])}, "
            f"J_C {_fmt(best['J_C'])}, EpLen {_fmt(best['ep_length'])}); RCPO return / it "
            f"{_fmt(best['rcpo_return_over_it_mean'])} (per seed {per_seed or 'n/a'}), RCPO EpLen / it "
            f"{_fmt(best['rcpo_length_over_it_mean'])}"
        )
    setting = summary["best_fixed_lambda_setting"]
    if setting is not None:
        lines.append(
            f"- best feasible fixed-lambda setting (seed means): lambda {setting['lambda']:g} (return "
            f"{_fmt(setting['return_mean'])}, J_C {_fmt(setting['J_C_mean'])}, {setting['seeds']} seeds); "
            f"RCPO return / it {_fmt(setting['rcpo_return_over_it'])}"
        )
    lines.append(
        f"- fixed lambda 0 return / Brax PPO return: {_fmt(summary['fixed_lambda0_over_brax_ppo'])} "
        f"({_fmt(summary['fixed_lambda0_return'])} / {_fmt(summary['brax_ppo_return'])})"
    )
    for v in summary["variants"]:
        what = "RCPO" if v["lambda"] is None else f"lambda {v['lambda']:g}"
        lines.append(
            f"- variant {v['kind']} ({what}, {v['members']} members): return {_fmt(v['return_mean'])}, "
            f"J_C {_fmt(v['J_C_mean'])}; / Brax PPO {_fmt(v['over_brax_ppo'])}, / main sweep at the same "
            f"lambda and seeds {_fmt(v['over_main_sweep'])}"
        )
    return lines


# ----------------------------------------------------------------------------- the files
def _fmt(value) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else "n/a"
    return str(value)


def markdown_table(rows: Sequence[Dict[str, Any]]) -> str:
    """The table: one line per member and per Brax PPO run (``TABLE_COLUMNS``)."""
    lines = ["| " + " | ".join(h for h, _ in TABLE_COLUMNS) + " |", "|" + "---|" * len(TABLE_COLUMNS)]
    for r in rows:
        cells = []
        for _, key in TABLE_COLUMNS:
            if key is None:
                cells.append(f"{_fmt(r.get('return_mean'))} ({_fmt(r.get('return_std'))})")
            elif key == "train_s":
                cells.append(_fmt(None if r.get(key) is None else round(r[key], 1)))
            else:
                cells.append(_fmt(r.get(key)))
        if r.get("status") not in (None, "ok"):
            cells[1] += f" ({r['status']})"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown(doc: Dict[str, Any]) -> str:
    """The Markdown report: the setting (card, date, versions, command), the table, the summary
    and the parts' timings."""
    meta = doc["meta"]
    vers = ", ".join(f"{k} {v}" for k, v in meta["versions"].items() if k != "python")
    cfg = doc["config"]
    lines = [
        f"# Comparison on {doc['task']}: RCPO, fixed lambda, Brax PPO",
        "",
        f"- card: {meta['card']} ({meta['platform']}); date {meta['date_utc']}",
        f"- versions: {vers}; python {meta['versions'].get('python')}; commit {meta['commit']}",
        f"- command: `{meta['command']}`",
        f"- preset {doc['preset']}: {cfg['num_envs']} envs, {cfg['num_timesteps']} env steps per member planned, "
        f"alpha {doc['cost_limit']:g} ({doc['constraint']} constraint)",
        f"- evaluation: {doc['eval']['episodes']} fresh episodes of up to {doc['eval']['episode_length']} env steps "
        f"per member, deterministic and sampling policy, the same resets for every member "
        f"(PRNGKey({doc['eval']['seed']}))",
    ]
    if doc.get("brax"):
        lines.append("- Brax PPO: " + ", ".join(f"{k}={v}" for k, v in doc["brax"]["mapping"].items()))
    lines += ["", markdown_table(doc["rows"]), "", f"## Summary: {doc['task']}", ""]
    lines += summary_lines(doc["summary"])
    lines += brax_eval_lines(doc)
    lines += ["", "## Parts", "", "| part | status | members | compile s | train s | eval s | env steps/s (all) |"]
    lines.append("|---|---|---|---|---|---|---|")
    for p in doc["parts"]:
        info = p.get("info", {})
        lines.append(
            f"| {p['name']} | {p['status']} | {len(info.get('members', []))} | {_fmt(_round(info.get('compile_s')))} | "
            f"{_fmt(_round(info.get('train_s')))} | {_fmt(_round(info.get('eval_s')))} | "
            f"{_fmt(_round(info.get('env_steps_per_s_all_members'), 0))} |"
        )
    return "\n".join(lines) + "\n"


def brax_eval_lines(doc: Dict[str, Any]) -> List[str]:
    """Per Brax PPO run: its own deterministic evaluations (``eval/episode_reward`` at each of its
    progress points) beside our evaluation of its final policy."""
    ours = {r["member"]: r for r in doc["rows"]}
    lines = []
    for part in doc["parts"]:
        progress = part.get("info", {}).get("brax_progress")
        if part["kind"] != "brax_ppo" or not progress or part["name"] not in ours:
            continue
        own = ", ".join(
            f"{_fmt(r['eval/episode_reward'])} at {r['step']}" for r in progress if "eval/episode_reward" in r
        )
        lines.append(
            f"- {part['name']}: Brax's own eval/episode_reward {own or 'n/a'} env steps; our evaluation of its "
            f"final policy {_fmt(ours[part['name']]['return_mean'])}"
        )
    return lines


def _round(value, digits: int = 1):
    return None if value is None else round(float(value), digits)


def _clean(value):
    """``value`` JSON-ready: non-finite floats as ``None``, numpy scalars as Python's."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_files(doc: Dict[str, Any], out_dir: str) -> str:
    """Writes ``compare.json`` (everything), ``compare.csv`` (the rows) and ``compare.md``
    (``markdown``) to ``out_dir``, each atomically; returns the Markdown."""
    os.makedirs(out_dir, exist_ok=True)
    write_json(os.path.join(out_dir, FILES[0]), _clean(doc))
    buffer = io.StringIO()
    fields: List[str] = []
    for row in doc["rows"]:
        fields += [k for k in row if k not in fields]
    writer = csv.DictWriter(buffer, fieldnames=fields)
    writer.writeheader()
    writer.writerows({k: ("" if v is None else v) for k, v in _clean(row).items()} for row in doc["rows"])
    text = markdown(doc)
    for name, content in ((FILES[1], buffer.getvalue()), (FILES[2], text)):
        path = os.path.join(out_dir, name)
        with open(path + ".tmp", "w") as f:
            f.write(content)
        os.replace(path + ".tmp", path)
    return text


def _commit() -> str:
    """HEAD's short hash, marked where tracked files differ from it (untracked ones, such as
    wheels carried to a GPU machine, do not change the code that ran)."""
    try:
        head = subprocess.run(["git", "-C", REPO, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
        dirty = subprocess.run(
            ["git", "-C", REPO, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
        )
    except OSError:
        return "unknown"
    if head.returncode:
        return "unknown"
    return head.stdout.strip() + (" (uncommitted changes)" if dirty.stdout.strip() else "")


def machine(command: str) -> Dict[str, Any]:
    """The card (``nvidia-smi``'s name, else JAX's device kind), date, versions, commit, command."""
    import jax

    device = jax.devices()[0]
    gpu = gpu_info() if device.platform == "gpu" else {"name": None}
    return {
        "card": gpu.get("name") or device.device_kind,
        "device_kind": device.device_kind,
        "platform": device.platform,
        "devices": len(jax.devices()),
        "gpu": gpu,
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": versions(),
        "commit": _commit(),
        "command": command,
    }


def document(plan: Plan, meta: Dict[str, Any], results: Sequence[PartResult]) -> Dict[str, Any]:
    """The JSON of the comparison so far: setting, Brax's settings, parts, rows, summary."""
    rows = [row for result in results for row in result.rows]
    brax = None
    if plan.brax is not None:
        brax = {"mapping": plan.brax["mapping"], "notes": plan.brax["notes"]}
    return {
        "meta": meta,
        "task": plan.task,
        "preset": plan.preset,
        "config": plan.cfg.to_dict(),
        "cost_limit": plan.alpha,
        "constraint": plan.cfg.resolved_constraint,
        "eval": {
            "episodes": plan.eval_episodes,
            "seed": plan.eval_seed,
            "deterministic": True,
            "episode_length": plan.cfg.episode_length,
            "band_low": BAND_LOW,
        },
        "limits": {"budget_s": plan.budget_s, "part_seconds": plan.part_seconds, "log_every": plan.log_every},
        "brax": brax,
        "parts": [
            {
                "name": r.part.name,
                "kind": r.part.kind,
                "status": r.status,
                "overrides": dict(r.part.overrides),
                "config": r.part.cfg.to_dict() if r.part.kind == "variant" else None,
                "info": r.info,
            }
            for r in results
        ],
        "rows": rows,
        "summary": summarize(rows, plan.alpha, sampled=not plan.cfg.deterministic_eval),
    }


# ----------------------------------------------------------------------------- the command
@dataclasses.dataclass
class Report:
    """What ``run_plan`` returns: the plan, each part's result, the JSON and the Markdown."""

    plan: Plan
    results: List[PartResult]
    doc: Dict[str, Any]
    markdown: str


def run_plan(plan: Plan, stream: Optional[TextIO] = None) -> Report:
    """Runs the parts in order, each to its deadline, writing the files after every part; a part
    that fails is recorded (``failed: ...``) and the next runs."""
    out = sys.stdout if stream is None else stream

    def say(text: str) -> None:
        print(text, file=out, flush=True)

    start = time.perf_counter()
    meta = machine(plan.command)
    say(f"compare: {plan.task} on {meta['card']}; {len(plan.parts)} parts: {', '.join(p.name for p in plan.parts)}")
    if plan.brax is not None:
        say("Brax PPO keywords (value (our field)):")
        for keyword, text in plan.brax["mapping"].items():
            say(f"  {keyword} = {text}")
        for note in plan.brax["notes"]:
            say(f"  note: {note}")
    results: List[PartResult] = []
    text = ""
    for index, part in enumerate(plan.parts):
        now = time.perf_counter()
        if plan.budget_s > 0 and now >= start + plan.budget_s:
            results.append(PartResult(part, "skipped: the budget was spent"))
        else:
            deadline = part_deadline(now, start, plan.budget_s, plan.part_seconds, len(plan.parts) - index)
            try:
                if part.kind == "brax_ppo":
                    compiled = [r.info.get("eval_compile_s") for r in results if r.info.get("eval_compile_s")]
                    results.append(train_brax(part, plan, deadline, say, max(compiled, default=0.0)))
                else:
                    results.append(train_members(part, plan, deadline, say))
            except Exception as error:  # noqa: BLE001 - the other parts still run and are written
                traceback.print_exc(file=out)
                results.append(PartResult(part, f"failed: {type(error).__name__}: {error}"))
        say(f"[{part.name}] {results[-1].status}")
        doc = document(plan, meta, results)
        text = write_files(doc, plan.out_dir)
    say(f"files: {', '.join(os.path.join(plan.out_dir, f) for f in FILES)}")
    say("")
    say(text.rstrip("\n"))
    return Report(plan, results, doc, text)


def run_command(argv: Sequence[str], stream: Optional[TextIO] = None) -> Report:
    """Parses ``argv``, plans (every check before anything compiles: a bad flag exits with
    status 2 and one line naming it) and runs the plan."""
    parser = build_parser()
    argv = list(argv)
    args = parser.parse_args(argv)
    try:
        plan = make_plan(args, argv)
    except ValueError as error:
        parser.error(str(error))
    return run_plan(plan, stream)


def main(argv: Optional[Sequence[str]] = None, stream: Optional[TextIO] = None) -> int:
    """The command; exit status 1 if a part failed (its error is in the files), else 0."""
    report = run_command(sys.argv[1:] if argv is None else argv, stream)
    return 0 if all(not r.status.startswith("failed") for r in report.results) else 1


if __name__ == "__main__":
    sys.exit(main())
