"""The frozen, validated RCPO configuration.

Every field is checked in ``__post_init__``, on the host, before anything is traced or compiled;
a bad value raises ``ValueError`` naming the field and its allowed range. Derived sizes are
read-only properties. Change a config with ``cfg.replace(field=value)``, which validates again.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import math
import textwrap
import typing
from types import MappingProxyType
from typing import Any, Dict, Mapping, Optional, Tuple, Union

import numpy as np

from rcpo_jax.core import catalogue
from rcpo_jax.core.lagrange import LAMBDA_UPDATES, RULES, MultiplierRule
from rcpo_jax.core.schedules import LearningRate, Schedule, as_schedule, check_timescales, iteration_chunks

CRITIC_DTYPES = ("float32", "bfloat16")
CRITICS = ("separate", "penalized")
ADVANTAGE_REFRESHES = ("minibatch", "iteration")
ESTIMATORS = ("rollout", "episodes")
CONSTRAINTS = ("mean", "sum", "discounted")
"""How J_C aggregates an episode's penalties (``lagrange.episode_constraint_value``)."""
PHYSICS_IMPLS = ("jax", "warp")
"""MJX implementations an MJX env can be built on (``envs.physics`` builds them)."""
COST_SEPARATOR = ","
"""Separates the names of several costs (constraints) in ``cost`` and of their kinds in ``constraint``."""
MAX_CONSTRAINTS = 16
"""Most costs constrained at once: each is a critic, a multiplier and a column of every log."""
CostLimit = Union[float, Tuple[float, ...]]
"""alpha: one number per cost (a number for one cost, a tuple of K for K costs)."""
CUSTOM_ENV = "custom"
"""``env`` value for an environment passed to ``make_train(cfg, env=...)`` instead of by name."""
FIELD_CHOICES: Dict[str, Tuple[str, ...]] = {
    "constraint": CONSTRAINTS,
    "constraint_estimator": ESTIMATORS,
    "lambda_update": LAMBDA_UPDATES,
    "critic": CRITICS,
    "advantage_refresh": ADVANTAGE_REFRESHES,
    "critic_dtype": CRITIC_DTYPES,
    "physics_impl": PHYSICS_IMPLS,
}
"""The names a ``str`` field may take (``env`` and ``cost``: the registry's, ``envs.registry``)."""


MAX_EVAL_EPISODES = 1_000_000
"""Most episodes of one evaluation (they run at once, vmapped: each is memory on the device)."""
MAX_EVALS = 10_000
"""Most evaluations of one run."""


@dataclasses.dataclass(frozen=True)
class Range:
    """The numbers a field may take, stated once: ``_validate`` checks it, and the command line's
    help and ``allowed_values`` show it. ``low`` / ``high`` bound the value (``None``: no bound; a
    string names the field that is the bound, e.g. ``"lambda_max"``), ``ends`` says which ends are
    closed (``"[]"``, ``"[)"``, ``"(]"``); ``integer`` admits ints only, ``optional`` also None,
    ``schedule`` also a ``Schedule`` (validated on its own); ``words`` state it instead of the
    interval."""

    low: Union[float, str, None] = None
    high: Union[float, str, None] = None
    ends: str = "[]"
    integer: bool = False
    optional: bool = False
    schedule: bool = False
    words: str = ""

    def describe(self, cfg: Optional["RCPOConfig"] = None) -> str:
        """The range as a refusal states it (``in [0, lambda_max=100.0]`` with ``cfg``, else
        ``in [0, lambda_max]``)."""
        if self.words:
            return self.words
        low, high = (b if not isinstance(b, str) or cfg is None else f"{b}={getattr(cfg, b)}" for b in self.bounds)
        if high is None:
            text = f"{'>=' if self.ends[0] == '[' else '>'} {low}"
        else:
            text = f"in {self.ends[0]}{low}, {high}{self.ends[1]}"
        return "an integer " * self.integer + text + " or a Schedule" * self.schedule + " or None" * self.optional

    @property
    def bounds(self) -> Tuple[Any, Any]:
        return self.low, self.high

    def admits(self, value: Any, cfg: "RCPOConfig") -> bool:
        """Whether ``value`` is in the range, its field bounds read from ``cfg``."""
        if value is None or isinstance(value, Schedule):
            return self.optional if value is None else self.schedule
        if not (_is_int(value) if self.integer else _finite(value)):
            return False
        low, high = (getattr(cfg, b) if isinstance(b, str) else b for b in self.bounds)
        above = low is None or (value >= low if self.ends[0] == "[" else value > low)
        return above and (high is None or (value <= high if self.ends[1] == "]" else value < high))


def _ranged(default: Any, **spec) -> Any:
    """A field with ``default`` whose allowed values are ``Range(**spec)`` (in its metadata)."""
    return dataclasses.field(default=default, metadata={"range": Range(**spec)})


_COUNT = dict(low=1, integer=True, words="a positive integer")
"""The range of a size or count: each is also counted in int32 on the device (``INT32_FIELDS``)."""


@dataclasses.dataclass(frozen=True)
class RCPOConfig:
    """Configuration of one RCPO run (Tessler, Mankowitz & Mannor 2019).

    The defaults are Brax's published Ant PPO settings under the paper's torque constraint, with
    the "normalized" multiplier update. The docstring under each field is its ``--help``, with
    the allowed values its ``Range`` (the field's metadata) or ``FIELD_CHOICES`` state once
    (``allowed_values``); the longer explanations are in docs/algorithm.md.
    """

    env: str = "ant"
    """Registered environment name, or "custom" for an env passed to make_train(cfg, env=...)."""
    cost: str = "torque"
    """Registered cost of the env: the per-step penalty c_t whose J_C is constrained (several: a,b,...)."""
    cost_limit: Optional[CostLimit] = _ranged(None, low=0, optional=True)
    """alpha, the bound on J_C (one per cost); None: the env/cost's registered default."""
    constraint: Optional[str] = None
    """How J_C aggregates an episode's penalties (one kind, or one per cost); None: each cost's default."""
    constraint_estimator: str = "rollout"
    """The J_C estimate that drives lambda: every rollout transition, or the episodes that ended."""
    lambda_update: str = "pid"
    """How lambda moves: scale-free PID from 0, Algorithm 1, log-space, PPO-Lag or PID-Lag (raw units)."""
    critic: str = "separate"
    """A reward and a cost critic (Lagrangian PPO), or the paper's one critic of r - lambda c."""
    advantage_refresh: str = "minibatch"
    """When GAE is computed: each minibatch step, with its critics (Brax's PPO), or once per iteration."""
    lambda_init: float = _ranged(0.0, low=0, high="lambda_max")
    """lambda_0 ("normalized": lambda in iteration 0, and while not learned)."""
    lambda_max: float = _ranged(100.0, low=0, ends="(]")
    """Upper end of lambda's projection onto [0, lambda_max] ("normalized": the bound on mu)."""
    multiplier_init: float = _ranged(1.0, low=0, high="lambda_max", ends="(]")
    """mu_0 of the "normalized" update (lambda = kappa x mu)."""
    multiplier_scale: float = _ranged(1.0, low=0, high="lambda_max", ends="(]")
    """m of the "pid" update's integral mu = m (exp(u) - 1): additive below m, relative above."""
    gap_decay: float = _ranged(0.999, low=0, high=1, ends="(]")
    """Decay of the "normalized" update's gap scale G_k; 1 keeps the run's largest gap."""
    learn_lambda: bool = True
    """Learn lambda; off holds it at lambda_init (the fixed-penalty reward-shaping baseline)."""
    pid_kp: float = _ranged(1.0, low=0)
    """Proportional gain Kp: of "pid", "normalized" per unit of violation, "pid_lag" per unit of cost."""
    pid_kd: float = _ranged(1.0, low=0)
    """Derivative gain Kd: of "pid", "normalized" per unit of violation, "pid_lag" per unit of cost."""
    pid_smoothing: float = _ranged(0.5, low=0, high=1, ends="[)")
    """Moving-average factor of the violation the P and D terms read ("pid_lag": of J_C, J_C - alpha)."""
    lambda_lr: LearningRate = _ranged(0.0192, low=0, ends="(]", schedule=True)
    """eta1, lambda's step per iteration in its update's units (pid_lag: Ki): a number or a schedule."""
    actor_lr: LearningRate = _ranged(3e-4, low=0, ends="(]", schedule=True)
    """eta2, the actor's Adam step size per SGD update: a number or a schedule."""
    critic_lr: LearningRate = _ranged(1e-3, low=0, ends="(]", schedule=True)
    """eta3, the critic's Adam step size per SGD update; eta1 < eta2 < eta3 per iteration."""
    theta_max: Optional[float] = _ranged(None, low=0, ends="(]", optional=True)
    """Radius of the L2 ball the actor parameters are projected onto; None: no projection."""
    max_grad_norm: Optional[float] = _ranged(None, low=0, ends="(]", optional=True)
    """Global-norm clipping of the actor's and the critic's gradients; None: no clipping."""
    flat_optimizer_state: bool = True
    """Keep each network's Adam moments as one flat vector: the same updates in fewer kernels."""
    critic_dtype: str = "float32"
    """Compute dtype of the critic's hidden layers ("bfloat16": mixed precision, float32 output)."""
    physics_impl: str = "jax"
    """MJX implementation of the MJX envs ("warp": needs the [warp] extra and num_devices 1)."""
    num_envs: int = _ranged(4096, **_COUNT)
    """Environments stepped at once; batch_size x num_minibatches its multiple."""
    num_timesteps: int = _ranged(50_000_000, **_COUNT)
    """Environment steps of the whole run (counting repeated actions), at least one iteration's."""
    episode_length: int = _ranged(1000, **_COUNT)
    """Time limit of an episode in environment steps."""
    action_repeat: int = _ranged(1, **_COUNT)
    """Environment steps per agent action."""
    stagger_episodes: bool = True
    """Start each env's first episode at a random point of its time limit (envs out of phase)."""
    max_nonfinite_resets: float = _ranged(0.01, low=0, high=1)
    """Share of an iteration's env steps that may reset for diverged physics; more fails."""
    unroll_length: int = _ranged(5, **_COUNT)
    """Agent steps per rollout segment."""
    batch_size: int = _ranged(2048, **_COUNT)
    """Segments per minibatch."""
    num_minibatches: int = _ranged(32, **_COUNT)
    """Minibatches per epoch; an iteration collects batch_size x this many segments."""
    num_epochs: int = _ranged(4, **_COUNT)
    """Passes of SGD over each iteration's segments."""
    discount: float = _ranged(0.97, low=0, high=1, ends="[)")
    """gamma, the discount of the rewards (and of a "discounted" J_C)."""
    gae_lambda: float = _ranged(0.95, low=0, high=1)
    """lambda of GAE; 1 is the pure Monte-Carlo advantage."""
    clip_epsilon: float = _ranged(0.3, low=0, ends="(]")
    """PPO's clipping range of the probability ratio."""
    entropy_cost: float = _ranged(1e-2, low=0)
    """Weight of the entropy bonus in the actor's loss."""
    target_kl: Optional[float] = _ranged(None, low=0, ends="(]", optional=True)
    """KL-adaptive actor rate (rsl_rl's): shrunk while approx_kl > 2 x this; None: constant."""
    reward_scaling: float = _ranged(10.0, low=0, ends="(]")
    """Factor on the penalized reward that the critic and the actor train on."""
    normalize_observations: bool = True
    """Normalise observations by their running mean and standard deviation."""
    normalize_advantage: bool = True
    """Normalise the advantages of each minibatch to mean 0 and standard deviation 1."""
    policy_hidden_sizes: Tuple[int, ...] = (32, 32, 32, 32)
    """Widths of the actor MLP's hidden layers, one or more positive integers."""
    value_hidden_sizes: Tuple[int, ...] = (256, 256, 256, 256, 256)
    """Widths of the critic MLP's hidden layers, one or more positive integers."""
    env_kwargs: Tuple[Tuple[str, Any], ...] = ()
    """Env constructor arguments (name -> value), as the env accepts them."""
    num_evals: int = _ranged(10, low=0, high=MAX_EVALS, integer=True)
    """Evaluations of the policy, evenly spaced, the last at the end; 0: none."""
    num_eval_envs: int = _ranged(128, low=1, high=MAX_EVAL_EPISODES, integer=True)
    """Episodes of each evaluation, run at once (Brax's num_eval_envs)."""
    deterministic_eval: bool = True
    """Evaluations play the policy's mode (as Brax's); off, they sample it (lambda's policy)."""
    seed: int = _ranged(0, low=0, high=2**32, ends="[)", integer=True, words="an integer in [0, 2**32)")
    """Seed of the run's PRNG key."""
    num_devices: int = _ranged(1, low=0, integer=True, words="0 (all devices), 1 (one device) or a device count N > 1")
    """Data-parallel devices: 1 (one device), N > 1 (the first N) or 0 (all); N divides num_envs."""

    def __post_init__(self):
        # Normalise container fields so configs compare equal whatever their source (JSON, CLI).
        if isinstance(self.cost_limit, (list, tuple)):
            # one alpha per cost; one cost's alone is the number itself (as a single run holds it)
            limits = tuple(self.cost_limit)
            object.__setattr__(self, "cost_limit", limits[0] if len(limits) == 1 else limits)
        for name in ("policy_hidden_sizes", "value_hidden_sizes"):
            object.__setattr__(self, name, _int_tuple(name, getattr(self, name)))
        object.__setattr__(self, "env_kwargs", _env_kwargs_pairs(self.env_kwargs))
        for name in ("lambda_lr", "actor_lr", "critic_lr"):
            value = getattr(self, name)
            if isinstance(value, dict):
                try:
                    object.__setattr__(self, name, Schedule.from_dict(value))
                except ValueError as error:
                    raise ValueError(f"{name}: {error}") from None
        _validate(self)

    # ----- derived sizes -----
    @property
    def unrolls_per_iteration(self) -> int:
        """Sequential unrolls of all ``num_envs`` envs in one iteration."""
        return self.batch_size * self.num_minibatches // self.num_envs

    @property
    def env_steps_per_iteration(self) -> int:
        """Environment steps (counting repeated actions) consumed by one iteration."""
        return self.num_envs * self.unroll_length * self.unrolls_per_iteration * self.action_repeat

    @property
    def num_iterations(self) -> int:
        """RCPO iterations in the run: ``num_timesteps // env_steps_per_iteration``."""
        return self.num_timesteps // self.env_steps_per_iteration

    @property
    def sgd_updates_per_iteration(self) -> int:
        """Optimizer updates the actor (and the critic) take in one iteration."""
        return self.num_epochs * self.num_minibatches

    @property
    def eval_iterations(self) -> Tuple[int, ...]:
        """The iterations (1-based counts of completed iterations) after which the policy is
        evaluated: ``min(num_evals, num_iterations)`` evenly spaced, the last the run's end."""
        count = min(self.num_evals, self.num_iterations)
        return tuple(sorted({math.ceil(i * self.num_iterations / count) for i in range(1, count + 1)})) if count else ()

    @property
    def multiplier_rule(self) -> MultiplierRule:
        """The static settings of lambda's update, a ``lagrange.MultiplierRule`` of the
        ``lambda_update`` named (the "paper" update, Algorithm 1, reads no PID gains)."""
        rule = RULES[self.lambda_update]
        settings = {attribute: float(getattr(self, name)) for attribute, name in rule.config_fields.items()}
        return rule(lambda_lr=self.lambda_lr, lambda_max=float(self.lambda_max), **settings)

    @property
    def num_critics(self) -> int:
        """Critics trained: 1 + K (reward and one per cost) for critic "separate", else 1."""
        return 1 + self.num_constraints if self.critic == "separate" else 1

    @property
    def costs(self) -> Tuple[str, ...]:
        """The K cost names of ``cost`` (one for a single cost)."""
        return tuple(part.strip() for part in self.cost.split(COST_SEPARATOR))

    @property
    def num_constraints(self) -> int:
        """K, the costs constrained at once; with K > 1 the costs, alphas, lambdas and J_C
        estimates are ``[K]`` vectors on the device."""
        return len(self.costs)

    @property
    def resolved_cost_limits(self) -> Tuple[float, ...]:
        """alpha_i of each cost: ``cost_limit`` or each env/cost default (``[K]``)."""
        if self.cost_limit is None:
            return tuple(_registered_cost(self, name).default_limit for name in self.costs)
        limits = self.cost_limit if isinstance(self.cost_limit, tuple) else (self.cost_limit,)
        return tuple(float(limit) for limit in limits)

    @property
    def resolved_constraints(self) -> Tuple[str, ...]:
        """Each cost's constraint kind: ``constraint`` (one for all, or one per cost) or each
        env/cost default (``[K]``)."""
        if self.constraint is None:
            return tuple(_registered_cost(self, name).constraint for name in self.costs)
        kinds = tuple(part.strip() for part in self.constraint.split(COST_SEPARATOR))
        return kinds * self.num_constraints if len(kinds) == 1 else kinds

    @property
    def constraint_kinds(self) -> Union[str, Tuple[str, ...]]:
        """The constraint as the device functions take it: the kind for one cost, the K kinds
        (a tuple, ``[K]`` costs) for several."""
        kinds = self.resolved_constraints
        return kinds[0] if len(kinds) == 1 else kinds

    @property
    def resolved_cost_limit(self) -> CostLimit:
        """alpha: ``cost_limit`` or the env/cost default (a tuple of K for K > 1 costs)."""
        limits = self.resolved_cost_limits
        return limits[0] if self.num_constraints == 1 else limits

    @property
    def resolved_constraint(self) -> str:
        """``constraint`` or the env/cost default (K > 1: the K kinds, comma-separated)."""
        return COST_SEPARATOR.join(self.resolved_constraints)

    # ----- conversions -----
    def replace(self, **changes) -> "RCPOConfig":
        """A copy with ``changes`` applied (and validated)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> Dict[str, Any]:
        """JSON-ready dict: schedules become dicts, tuples lists."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Schedule):
                value = dataclasses.asdict(value)
            elif f.name == "env_kwargs":
                value = dict(value)
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, values: Dict[str, Any]) -> "RCPOConfig":
        """Builds a config from a dict (e.g. a preset); unknown keys raise ``ValueError``."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown config field(s) {unknown}; valid: {sorted(known)}")
        return cls(**values)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


@functools.lru_cache(maxsize=None)
def field_docs() -> Mapping[str, str]:
    """``{name: docstring}`` of every ``RCPOConfig`` field, whitespace collapsed to single spaces:
    the string literal on the line after the field in the class's source. Python keeps no such
    attribute docstrings at run time, so the source is read (``inspect.getsource``) and parsed
    (``ast``), once per process; a field without one, or a package installed without its sources,
    gives ``""``. Read-only (it is cached)."""
    try:
        source = textwrap.dedent(inspect.getsource(RCPOConfig))
    except (OSError, TypeError):
        return MappingProxyType({f.name: "" for f in dataclasses.fields(RCPOConfig)})
    body = ast.parse(source).body[0].body
    docs = {}
    for node, after in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.split())
    return MappingProxyType({f.name: docs.get(f.name, "") for f in dataclasses.fields(RCPOConfig)})


def _env_kwargs_pairs(value) -> Tuple[Tuple[str, Any], ...]:
    """``env_kwargs`` as sorted ``(name, value)`` pairs, from a dict or from pairs.

    Raises:
      ValueError naming the field for anything else (a list of values, a number, ...).
    """
    pairs = value.items() if isinstance(value, dict) else value
    try:
        pairs = [(k, v) for k, v in pairs]
    except (TypeError, ValueError):
        pairs = None
    _require(
        pairs is not None and all(isinstance(k, str) for k, _ in pairs),
        "env_kwargs",
        "a dict of env constructor arguments (name -> value)",
        value,
    )
    return tuple(sorted(pairs))


def merge_env_kwargs(base, override) -> Tuple[Tuple[str, Any], ...]:
    """``override``'s env constructor arguments merged over ``base``'s (each a dict or pairs):
    a name in both takes ``override``'s value, the others keep theirs. Sorted pairs, as
    ``RCPOConfig.env_kwargs`` holds them."""
    return _env_kwargs_pairs({**dict(_env_kwargs_pairs(base)), **dict(_env_kwargs_pairs(override))})


def _registered_cost(cfg: RCPOConfig, cost: str):
    names = catalogue.catalogue()
    if names is None:
        raise ValueError(f"cost_limit, constraint: set them; no env registry to read {cfg.env!r}'s defaults from")
    return names.cost_spec(cfg.env, cost)


def _require(ok: bool, field: str, allowed: str, value: Any) -> None:
    if not ok:
        raise ValueError(f"{field}: must be {allowed}, got {value!r}")


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _finite(x) -> bool:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:  # an int beyond any float
        return False


MAX_LAYER_WIDTH = 2**16
"""Widest hidden layer: a layer of n units after one of m holds n x m parameters (2**32 at this width)."""
MAX_HIDDEN_LAYERS = 64


def _int_tuple(name: str, value) -> Tuple[int, ...]:
    """A list or tuple of 1 to ``MAX_HIDDEN_LAYERS`` ints in [1, ``MAX_LAYER_WIDTH``] as a tuple;
    anything else raises ``ValueError``."""
    ok = (
        isinstance(value, (list, tuple))
        and 0 < len(value) <= MAX_HIDDEN_LAYERS
        and all(_is_int(v) and 0 < v <= MAX_LAYER_WIDTH for v in value)
    )
    _require(ok, name, f"1 to {MAX_HIDDEN_LAYERS} layer widths, each an int in [1, {MAX_LAYER_WIDTH}]", value)
    return tuple(value)


def _check_names(cfg: RCPOConfig) -> None:
    """Every ``str`` (or ``Optional[str]``) field holds a string (or ``None``), from the
    annotations, before the checks that look it up in a table of names."""
    for name, types in _field_types():
        if str in types:
            optional = type(None) in types
            value = getattr(cfg, name)
            _require(
                isinstance(value, str) or (optional and value is None),
                name,
                "a name (a string)" + (" or None" if optional else ""),
                value,
            )


FLOAT32_TINY = float(np.finfo(np.float32).tiny)  # the smallest normal float32
FLOAT32_MAX = float(np.finfo(np.float32).max)
FLOAT32_RANGE = f"0 or {FLOAT32_TINY:.4g} <= |x| < {FLOAT32_MAX:.4g}"
"""The magnitudes a float field may take: what float32 holds as a normal number (smaller ones
become 0 on accelerators, which flush subnormals, and larger ones inf)."""


@functools.lru_cache(maxsize=None)
def _field_types() -> Tuple[Tuple[str, Tuple[Any, ...]], ...]:
    """``(name, the types its annotation admits)`` of every ``RCPOConfig`` field, e.g.
    ``(float, NoneType)`` for ``Optional[float]``: the generic checks follow the annotations, so
    a new field is covered by them."""
    hints = typing.get_type_hints(RCPOConfig)
    return tuple((f.name, typing.get_args(hints[f.name]) or (hints[f.name],)) for f in dataclasses.fields(RCPOConfig))


def _check_float32(name: str, value) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``value`` is a number (not a bool) that is
    finite and inside ``FLOAT32_RANGE``."""
    _require(isinstance(value, (int, float)) and not isinstance(value, bool), name, "a number", value)
    try:
        magnitude = abs(float(value))
    except OverflowError:  # an int beyond any float
        magnitude = math.inf
    ok = math.isfinite(magnitude) and magnitude < FLOAT32_MAX and (magnitude == 0 or magnitude >= FLOAT32_TINY)
    _require(ok, name, f"a finite number that float32 holds ({FLOAT32_RANGE})", value)


def check_float32_fields(cfg: RCPOConfig) -> None:
    """Every float field of ``cfg`` (and every number of a ``Schedule``) against
    ``FLOAT32_RANGE``, and every learning-rate schedule over the run's iterations: the device
    computes in float32, so a value it cannot hold would silently be 0 or inf there.

    Raises:
      ValueError naming the field (``actor_lr.tau`` for a schedule's parameter), the allowed
      range and the value, or for a schedule the first iteration where it falls below it.
    """
    _check_float32_values(cfg)
    _check_float32_schedules(cfg)


def _check_float32_values(cfg: RCPOConfig) -> None:
    """The per-field half of ``check_float32_fields``: runs before the checks that compare
    fields with each other, so a value float32 cannot hold is named first."""
    for name, types in _field_types():
        value = getattr(cfg, name)
        if float not in types or (value is None and type(None) in types):
            continue
        if isinstance(value, Schedule) and Schedule in types:
            for part in ("init", "tau", "power"):
                _check_float32(f"{name}.{part}", getattr(value, part))
        elif isinstance(value, tuple):  # one value per cost (cost_limit)
            for i, part in enumerate(value):
                _check_float32(f"{name}[{i}]", part)
        else:
            _check_float32(name, value)


def _check_float32_schedules(cfg: RCPOConfig) -> None:
    """The schedule half of ``check_float32_fields`` (needs valid sizes and rates)."""
    for name in ("lambda_lr", "actor_lr", "critic_lr"):
        for k in iteration_chunks(cfg.num_iterations):  # O(1) memory however long the run
            rates = as_schedule(getattr(cfg, name)).numpy(k)
            low = np.nonzero(rates < FLOAT32_TINY)[0]
            if low.size:
                raise ValueError(
                    f"{name}: must stay in float32's range ({FLOAT32_RANGE}) over the run's "
                    f"{cfg.num_iterations} iterations, but falls to {rates[low[0]]:.4g}, below float32's "
                    f"smallest normal {FLOAT32_TINY:.4g} (0 on the device), at iteration k={int(k[low[0]])}"
                )


def check_divisible_by_devices(cfg: RCPOConfig, num_devices: int) -> None:
    """Raises ``ValueError`` naming the field unless ``cfg`` splits evenly over ``num_devices``:
    every device steps ``num_envs / num_devices`` envs and takes ``batch_size * unroll_length /
    num_devices`` transitions of each minibatch. Called at construction for ``num_devices > 1``
    and, for ``num_devices = 0``, once the device count is known (before any compile)."""
    _require(
        cfg.num_envs % num_devices == 0,
        "num_envs",
        f"a multiple of num_devices={num_devices} (each device steps num_envs / num_devices envs)",
        cfg.num_envs,
    )
    if cfg.advantage_refresh == "minibatch":
        _require(
            cfg.batch_size % num_devices == 0,
            "batch_size",
            f"a multiple of num_devices={num_devices} with advantage_refresh='minibatch' (each device "
            "takes batch_size / num_devices whole segments of each minibatch)",
            cfg.batch_size,
        )
    minibatch = cfg.batch_size * cfg.unroll_length
    _require(
        minibatch % num_devices == 0,
        "batch_size",
        f"such that batch_size * unroll_length (the transitions of one minibatch) is a multiple "
        f"of num_devices={num_devices}",
        f"{cfg.batch_size} (x {cfg.unroll_length} = {minibatch})",
    )


INT32_FIELDS = tuple(f.name for f in dataclasses.fields(RCPOConfig) if f.metadata.get("range") == Range(**_COUNT))
"""The sizes and counts, each also below 2**31: the device counts them in int32."""


def ranges() -> Mapping[str, Range]:
    """``{name: Range}`` of every field with a declared range, in field order."""
    fields = dataclasses.fields(RCPOConfig)
    return MappingProxyType({f.name: f.metadata["range"] for f in fields if "range" in f.metadata})


def allowed_values() -> Mapping[str, str]:
    """``{name: allowed values in words}`` of every field with a range or a table of names (the
    help of each flag, and docs, show these; ``env`` and ``cost`` are the registry's)."""
    allowed = {name: spec.describe() for name, spec in ranges().items()}
    allowed.update({name: "one of " + ", ".join(choices) for name, choices in FIELD_CHOICES.items()})
    return MappingProxyType({f.name: allowed[f.name] for f in dataclasses.fields(RCPOConfig) if f.name in allowed})


def _check_constraints(cfg: RCPOConfig) -> None:
    """``cost`` names K distinct costs, and ``cost_limit`` and ``constraint`` give one value
    (K = 1) or K (``cost_limit`` a tuple of K; ``constraint`` one kind for all or K)."""
    costs = cfg.costs
    _require(
        all(costs) and len(set(costs)) == len(costs) and len(costs) <= MAX_CONSTRAINTS,
        "cost",
        f"a cost name, or 2 to {MAX_CONSTRAINTS} distinct ones comma-separated (e.g. 'torque,velocity')",
        cfg.cost,
    )
    if isinstance(cfg.cost_limit, tuple) or (cfg.cost_limit is not None and len(costs) > 1):
        count = len(cfg.cost_limit) if isinstance(cfg.cost_limit, tuple) else 1
        _require(
            count == len(costs), "cost_limit", f"{len(costs)} values, one per cost of cost={cfg.cost!r}", cfg.cost_limit
        )
    if cfg.constraint is not None:
        count = len(cfg.constraint.split(COST_SEPARATOR))
        _require(
            count in (1, len(costs)),
            "constraint",
            f"one kind for every cost or {len(costs)}, one per cost of cost={cfg.cost!r}",
            cfg.constraint,
        )


def _validate(cfg: RCPOConfig) -> None:
    """All field checks, in one place; see ``RCPOConfig``."""
    _check_names(cfg)
    _check_float32_values(cfg)
    # each field against its own range first, then those bounded by another field (lambda_max)
    for name, spec in sorted(ranges().items(), key=lambda item: any(isinstance(b, str) for b in item[1].bounds)):
        value = getattr(cfg, name)
        for i, part in enumerate(value) if isinstance(value, tuple) else ((None, value),):
            _require(spec.admits(part, cfg), name if i is None else f"{name}[{i}]", spec.describe(cfg), part)
    for name in INT32_FIELDS:
        value = getattr(cfg, name)
        _require(value < 2**31, name, "below 2**31 (it is counted in int32 on the device)", value)
    total_segments = cfg.batch_size * cfg.num_minibatches
    _require(
        total_segments % cfg.num_envs == 0 and total_segments >= cfg.num_envs,
        "batch_size",
        f"such that batch_size * num_minibatches is a positive multiple of num_envs={cfg.num_envs}",
        f"{cfg.batch_size} (x {cfg.num_minibatches} = {total_segments})",
    )
    if cfg.num_devices > 1:
        check_divisible_by_devices(cfg, cfg.num_devices)
    _require(
        cfg.num_timesteps >= cfg.env_steps_per_iteration,
        "num_timesteps",
        f">= one iteration's env steps ({cfg.env_steps_per_iteration})",
        cfg.num_timesteps,
    )
    _check_constraints(cfg)
    for name, choices in FIELD_CHOICES.items():  # constraint=None takes the env/cost's
        value = getattr(cfg, name)
        if name == "constraint" and value is not None:  # one kind, or one per cost
            for part in value.split(COST_SEPARATOR):
                _require(part.strip() in choices, name, f"one of {choices} (or one per cost, comma-separated)", value)
            continue
        _require(value in choices or (name == "constraint" and value is None), name, f"one of {choices}", value)
    for name, types in _field_types():
        if bool in types:
            _require(isinstance(getattr(cfg, name), bool), name, "a bool", getattr(cfg, name))
    _require(
        cfg.physics_impl == "jax" or cfg.num_devices == 1,
        "physics_impl",
        "'jax' when num_devices != 1 (Warp's contact buffer is shared by the envs of one call, not split over devices)",
        cfg.physics_impl,
    )
    if cfg.env == CUSTOM_ENV:
        _require(cfg.cost_limit is not None, "cost_limit", f"set explicitly when env={CUSTOM_ENV!r}", None)
        _require(cfg.constraint is not None, "constraint", f"set explicitly when env={CUSTOM_ENV!r}", None)
    elif catalogue.catalogue() is not None:  # the names are the envs layer's (core.catalogue)
        for cost in cfg.costs:
            catalogue.catalogue().check_env_and_cost(cfg.env, cost)
    for name in ("actor_lr", "critic_lr", "lambda_lr"):
        as_schedule(getattr(cfg, name)).validate(name)
    _check_float32_schedules(cfg)
    check_timescales(cfg.lambda_lr, cfg.actor_lr, cfg.critic_lr, cfg.num_iterations, cfg.sgd_updates_per_iteration)
