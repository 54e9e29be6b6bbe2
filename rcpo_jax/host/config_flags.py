"""``RCPOConfig``'s fields as command-line flags: one ``--field-name`` per field, its value parser
derived from the field's annotation (``bool`` fields are ``--x/--no-x``), its help the field's
docstring with its default and, for names, the allowed values; grouped for ``--help``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from typing import Any, Callable, Dict, List, Optional

from rcpo_jax.core.config import FIELD_CHOICES, RCPOConfig, field_docs
from rcpo_jax.core.schedules import Schedule
from rcpo_jax.envs.registry import list_envs
from rcpo_jax.host.flags import on_off, parse_float, parse_int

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
(``build_parser`` checks it). The last group also holds the multi-process flags."""
_FORMAT_NOTES = {
    "env_kwargs": "a JSON object, merged over the preset's env_kwargs: a name given "
    "here replaces the preset's value, its other names stay"
}
# ----- value parsers (errors say what was expected, never "invalid <lambda> value") -----


def _parse_rate(text: str):
    """A float, or a schedule as JSON: '{"kind": "inverse_power", "init": 3e-4, "tau": 50, "power": 0.7}'."""
    text = text.strip()
    if not text.startswith("{"):
        try:
            return float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                'must be a number or a schedule as a JSON object, e.g. \'{"kind": '
                f'"inverse_power", "init": 3e-4, "tau": 100, "power": 0.6}}\', got {text!r}'
            ) from None
    try:
        values = json.loads(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(
            f"must be a number or a schedule, not valid JSON ({error}): {text!r}"
        ) from None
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


def _parse_env_kwargs(text: str) -> tuple:
    """A JSON object of env constructor arguments -> ``((name, value), ...)``."""
    try:
        value = json.loads(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"must be a JSON object, not valid JSON ({error}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(
            f"must be a JSON object of env constructor arguments, e.g. '{{\"slip_prob\": 0.1}}', got {text!r}"
        )
    return tuple(value.items())


def _parse_optional(convert: Callable[[str], Any], what: str):
    """``none``/``null``/empty -> ``None``, else ``convert(text)``; ``what`` words the error."""

    def parse(text: str):
        if text.strip().lower() in ("none", "null", ""):
            return None
        try:
            return convert(text)
        except (ValueError, argparse.ArgumentTypeError):
            raise argparse.ArgumentTypeError(f"must be {what} or none, got {text!r}") from None

    return parse


_PARSERS: Dict[Any, tuple] = {
    int: (parse_int, "N"),
    float: (parse_float, "X"),
    str: (str, "NAME"),
    typing.Union[float, Schedule]: (_parse_rate, "RATE"),
    typing.Tuple[int, ...]: (_parse_sizes, "W,W,..."),
    typing.Tuple[typing.Tuple[str, Any], ...]: (_parse_env_kwargs, "JSON"),
}
"""``annotation -> (value parser, metavar)`` of the config fields' annotations (``bool`` fields
are ``--x/--no-x`` switches instead; ``Optional[T]`` takes T's parser or ``none``)."""
_WHAT = {int: "an integer", float: "a number", str: "a name"}


def _value_parser(name: str, annotation) -> tuple:
    """``(parser, metavar)`` of config field ``name`` from its annotation.

    Raises:
      TypeError naming the field for an annotation without a parser (add it to ``_PARSERS``).
    """
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is typing.Union and type(None) in args:
        inner = typing.Union[tuple(a for a in args if a is not type(None))]
        convert, metavar = _value_parser(name, inner)
        return _parse_optional(convert, _WHAT.get(inner, "a value")), metavar
    if annotation not in _PARSERS:
        raise TypeError(f"{name}: no command-line parser for its annotation {annotation!r}")
    return _PARSERS[annotation]


def _shown(value) -> str:
    """A default as the help shows it (as it would be typed)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return on_off(value)
    if isinstance(value, Schedule):
        return json.dumps(dataclasses.asdict(value))
    if isinstance(value, tuple):
        if value and not all(isinstance(v, int) for v in value):
            return json.dumps(dict(value))
        return ",".join(str(v) for v in value) if value else "{}"
    return str(value)


def _allowed(name: str) -> Optional[str]:
    """The allowed names of a name field (the choice tuples and the env registry), else None."""
    if name in FIELD_CHOICES:
        return ", ".join(FIELD_CHOICES[name])
    registry = list_envs()
    if name == "env":
        return ", ".join(registry)
    if name == "cost":
        by_costs: Dict[tuple, List[str]] = {}
        for env, costs in registry.items():
            by_costs.setdefault(tuple(costs), []).append(env)
        return "; ".join(f"{', '.join(costs)} ({', '.join(envs)})" for costs, envs in by_costs.items())
    return None


def field_help(field: dataclasses.Field) -> str:
    """A config flag's help: the field's docstring, its default and, for a name, the allowed
    values (for numbers the docstring gives the range)."""
    parts = [field_docs()[field.name]]
    if field.name in _FORMAT_NOTES:
        parts.append(f"On the command line {_FORMAT_NOTES[field.name]}.")
    allowed = _allowed(field.name)
    if allowed:
        parts.append(f"One of: {allowed}.")
    parts.append(f"Default: {_shown(field.default)}.")
    return " ".join(parts).replace("%", "%%")


def flag(name: str) -> str:
    """The flag of config field ``name``: ``--num-envs`` for ``num_envs``."""
    return "--" + name.replace("_", "-")


def add_config_flags(groups: Dict[str, Any]) -> None:
    """One flag per ``RCPOConfig`` field, into ``groups`` (``{title: argument group}`` of
    ``FIELD_GROUPS``); each defaults to ``None``: not given, the preset's value stands."""
    fields = {f.name: f for f in dataclasses.fields(RCPOConfig)}
    grouped = [name for _, names in FIELD_GROUPS for name in names]
    if sorted(grouped) != sorted(fields):
        raise AssertionError(
            f"FIELD_GROUPS must name every RCPOConfig field once: missing "
            f"{sorted(set(fields) - set(grouped))}, extra or repeated "
            f"{sorted(n for n in grouped if n not in fields or grouped.count(n) > 1)}"
        )
    hints = typing.get_type_hints(RCPOConfig)
    for title, names in FIELD_GROUPS:
        group = groups[title]
        for name in names:
            field = fields[name]
            if hints[name] is bool:
                group.add_argument(
                    flag(name), dest=name, action=argparse.BooleanOptionalAction, default=None, help=field_help(field)
                )
            else:
                convert, metavar = _value_parser(name, hints[name])
                group.add_argument(
                    flag(name), dest=name, type=convert, default=None, metavar=metavar, help=field_help(field)
                )
