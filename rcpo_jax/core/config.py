"""The frozen, validated RCPO configuration.

Every field is checked in ``__post_init__``, on the host, before anything is traced or compiled;
a bad value raises ``ValueError`` naming the field and its allowed range. Derived sizes are
read-only properties. Change a config with ``cfg.replace(field=value)``, which validates again.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import typing
from typing import Any, Dict, Optional, Tuple

import numpy as np

from envs.registry import cost_spec, list_envs
from rcpo_jax.core.lagrange import LAMBDA_UPDATES, MultiplierRule
from rcpo_jax.core.schedules import LearningRate, Schedule, as_schedule, check_timescales

CONSTRAINTS = ("mean", "sum", "discounted")
CRITIC_DTYPES = ("float32", "bfloat16")
ESTIMATORS = ("rollout", "episodes")
UPDATE_DEFAULTS: Dict[str, Dict[str, Any]] = {
    "paper": {"lambda_lr": 0.02, "pid_kp": 0.0, "pid_kd": 0.0, "pid_smoothing": 0.0},
    "normalized": {"lambda_lr": None, "pid_kp": 1.0, "pid_kd": 1.0, "pid_smoothing": 0.5},
}
"""What ``lambda_lr`` and the PID fields take when left ``None``, per ``lambda_update`` (their
units differ: see ``RCPOConfig``). The normalized update's ``None`` rate is
``NORMALIZED_RATE_FRACTION`` of the actor's per-iteration rate (``resolved_lambda_lr``)."""
NORMALIZED_RATE_FRACTION = 0.5
"""eta1(k) / eta2(k) of the normalized update's default rate: lambda one timescale below the actor
by a fixed factor, whatever the actor's schedule and the number of SGD updates per iteration."""
CUSTOM_ENV = "custom"
"""``env`` value for an environment passed to ``make_train(cfg, env=...)`` instead of by name."""


@dataclasses.dataclass(frozen=True)
class RCPOConfig:
    """Configuration of one RCPO run (defaults: Brax's published Ant PPO settings).

    Algorithm (the notation of Tessler, Mankowitz & Mannor 2019):
      cost_limit: alpha, the bound on J_C; ``None`` takes the env/cost default.
      constraint: how J_C aggregates one episode's penalties: "mean" (per-step average, the
        paper's torque constraint), "sum", or "discounted" (sum of discount^t c_t); ``None`` takes
        the env/cost default.
      constraint_estimator: the Monte-Carlo estimate of J_C that drives lambda each iteration:
        "rollout" uses every transition of the iteration's rollout; "episodes" uses the episodes
        that ended during it (lambda does not move in an iteration where none ended).
      lambda_update: how lambda moves (``rcpo_jax.core.lagrange``). "paper": Algorithm 1's
        lambda <- Gamma_lambda[lambda + eta1 (J_C - alpha)], eta1 in lambda per unit of J_C.
        "normalized" (default): lambda = kappa x mu, kappa the ratio of the per-step reward and
        cost spreads of the first rollout, and mu dimensionless, moved in log space by the
        violation (J_C - alpha) / max_so_far |J_C - alpha|; the same config then gives the same
        relative trajectory (lambda x cost scale, J_C / alpha) whatever the cost's units
        (docs/multiplier.md).
      lambda_init, lambda_max: lambda_0 and the projection Gamma_lambda onto [0, lambda_max].
        With "normalized", ``lambda_max`` bounds mu (lambda <= lambda_max x kappa) and
        ``lambda_init`` is lambda only in iteration 0 (and for fixed-lambda runs); the update
        starts from mu_0 = ``multiplier_init`` once kappa is known (after iteration 0).
      multiplier_init: mu_0 of the "normalized" update, in units of kappa.
      gap_decay: the "normalized" update's gap scale G_k = max(|J_C,k - alpha|, gap_decay x
        G_{k-1}): 1 keeps the largest gap of the run, below 1 lets G follow the recent gaps once
        the first transient is over (0.999, the default: a half-life of 693 iterations; 0.99: 69).
      pid_kp, pid_kd, pid_smoothing: the "normalized" update's PID-Lagrangian terms (Stooke,
        Achiam & Abbeel 2020): proportional and derivative gains on an exponential moving
        average (factor ``pid_smoothing``) of v added to the integral term (whose gain is eta1),
        in log mu per unit of v. "paper" is Algorithm 1 exactly and has none (``None`` or 0
        only). ``None`` takes the update's default (``UPDATE_DEFAULTS``).
      bounded_penalty: train the critic and the actor on (r - lambda c) / (1 + lambda / u) instead
        of the paper's r - lambda c, u = kappa ("normalized") or 1 ("paper"): a positive factor
        per iteration, so the Lagrangian's maximiser at a given lambda is unchanged, but the
        penalized reward stays a convex combination of r and -u c whatever lambda grows to, and
        the critic's targets do not grow with lambda. Off by default (docs/multiplier.md).
      learn_lambda: false holds lambda at ``lambda_init``: the fixed-penalty reward-shaping
        baseline of the paper's comparison (the timescale check still applies).
      lambda_lr, actor_lr, critic_lr: eta1 < eta2 < eta3; a float or a ``Schedule`` over
        iterations. Compared per iteration, see ``schedules.check_timescales``. ``lambda_lr``
        is in the update's units ("normalized": log mu per unit of v, so lambda changes by
        about lambda_lr x lambda x (J_C - alpha) / (2 alpha) per iteration near the limit);
        ``None`` takes the update's default.
      theta_max: radius of the L2 ball Gamma_theta projects the actor parameters onto after each
        actor update; ``None`` disables the projection.
      max_grad_norm: global-norm gradient clipping for actor and critic; ``None`` disables it.
      flat_optimizer_state: keep each network's Adam moments as one flat vector
        (``optax.flatten``) instead of one array per parameter: the same updates, in fewer and
        larger kernels per SGD step, which is launch-bound on a GPU (kernel counts and timings:
        docs/benchmarks.md). On by default; checkpoints whose config lacks the field (one array
        per parameter) restore with it off (``checkpoint.LEGACY_DEFAULTS``).
      critic_dtype: the critic's compute dtype, "float32" or "bfloat16" (mixed precision: the
        matmuls and activations of its hidden layers in bfloat16; its output layer, parameters,
        gradients, Adam states and values in float32). The critic holds most of the FLOPs
        (Ant: 5 layers of 256 against the actor's 4 of 32); the actor stays float32 because
        PPO's probability ratios need it. bfloat16 shortens an Ant step on a GPU, but the MJX
        learning checks have not shown that it keeps results (both in docs/benchmarks.md), so
        "float32" is the default.
      physics_impl: MJX's implementation for the MJX envs: "jax" (default; Brax's MJX pipeline)
        or "warp" (MJX's Warp implementation of the same model and options; needs the [warp]
        extra; one device, ``num_devices = 1``). See ``envs.physics`` and docs/benchmarks.md for
        where the two differ.
    PPO learner:
      num_envs, unroll_length, batch_size, num_minibatches, num_epochs: each iteration collects
        ``batch_size * num_minibatches`` segments of ``unroll_length`` steps (``num_envs`` at a
        time) and runs ``num_epochs`` passes of ``num_minibatches`` minibatches of ``batch_size``
        segments, as Brax PPO does.
      discount, gae_lambda: GAE(gamma, lambda); ``gae_lambda=1`` is the pure Monte-Carlo
        advantage the paper names for when the guiding-penalty assumption fails.
      clip_epsilon, entropy_cost, reward_scaling, normalize_observations, normalize_advantage.
      policy_hidden_sizes, value_hidden_sizes: MLP widths (Brax PPO's defaults).
    Run:
      env, cost, env_kwargs: registered env and cost names and constructor overrides.
      num_timesteps, episode_length, action_repeat, seed.
      stagger_episodes: start each env's first episode at a random point of its time limit (its
        step counter drawn uniformly from [0, episode_length), in multiples of action_repeat),
        as rsl_rl's ``OnPolicyRunner.learn(init_at_random_ep_len=True)`` does for legged_gym.
        Without it all envs reset together and, in an env that never terminates (swimmer,
        halfcheetah), every episode ends in the same iteration forever: each iteration's
        rollout then sees one window of the episode, so the
        "rollout" J_C estimate swings with the episode's phase (swimmer velocity: large in the
        iteration after each reset, near 0 between; docs/results.md) and lambda with it. The
        shortened first episodes are not samples of J_C or of the episode reward: an episode
        truncated before its full ``episode_length`` is left out of ``episode_cost``,
        ``episode_reward`` and the "episodes" estimator (one that terminates is kept). On by
        default; checkpoints whose config lacks the field ran without it
        (``checkpoint.LEGACY_DEFAULTS``).
      num_devices: data parallelism (docs/multidevice.md). 1 (default): one device, the
        single-device trainer. N > 1: the first N devices of ``jax.devices()`` (every process's,
        in a multi-process run) each step ``num_envs / N`` envs and take ``1 / N`` of every
        minibatch; gradients, normaliser statistics, J_C and metrics are averaged across them,
        so parameters, optimizer states and lambda are the same on every device. 0: all devices,
        resolved when the trainer is built (``parallel.resolve_num_devices``). ``num_envs`` and
        ``batch_size * unroll_length`` (a minibatch's transitions) must be multiples of N.
    """

    env: str = "ant"
    cost: str = "torque"
    cost_limit: Optional[float] = None
    constraint: Optional[str] = None
    constraint_estimator: str = "rollout"
    lambda_update: str = "normalized"
    lambda_init: float = 0.0
    lambda_max: float = 100.0
    multiplier_init: float = 1.0
    gap_decay: float = 0.999
    learn_lambda: bool = True
    pid_kp: Optional[float] = None
    pid_kd: Optional[float] = None
    pid_smoothing: Optional[float] = None
    bounded_penalty: bool = False
    lambda_lr: Optional[LearningRate] = None
    actor_lr: LearningRate = 3e-4
    critic_lr: LearningRate = 1e-3
    theta_max: Optional[float] = None
    max_grad_norm: Optional[float] = None
    flat_optimizer_state: bool = True
    critic_dtype: str = "float32"
    physics_impl: str = "jax"
    num_envs: int = 4096
    num_timesteps: int = 50_000_000
    episode_length: int = 1000
    action_repeat: int = 1
    stagger_episodes: bool = True
    unroll_length: int = 5
    batch_size: int = 2048
    num_minibatches: int = 32
    num_epochs: int = 4
    discount: float = 0.97
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.3
    entropy_cost: float = 1e-2
    reward_scaling: float = 10.0
    normalize_observations: bool = True
    normalize_advantage: bool = True
    policy_hidden_sizes: Tuple[int, ...] = (32, 32, 32, 32)
    value_hidden_sizes: Tuple[int, ...] = (256, 256, 256, 256, 256)
    env_kwargs: Tuple[Tuple[str, Any], ...] = ()
    seed: int = 0
    num_devices: int = 1

    def __post_init__(self):
        # Normalise container fields so configs compare equal whatever their source (JSON, CLI).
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

    def resolved(self, name: str) -> Any:
        """``lambda_lr`` or a PID field, its ``lambda_update``'s default where ``None``."""
        value = getattr(self, name)
        return UPDATE_DEFAULTS[self.lambda_update][name] if value is None else value

    @property
    def resolved_lambda_lr(self) -> LearningRate:
        """eta1 as the multiplier update reads it: ``lambda_lr``, else the update's default (for
        "normalized", ``NORMALIZED_RATE_FRACTION`` x actor_lr(k) x SGD updates per iteration)."""
        if self.lambda_lr is None and self.lambda_update == "normalized":
            actor = as_schedule(self.actor_lr)
            return dataclasses.replace(
                actor, init=actor.init * self.sgd_updates_per_iteration * NORMALIZED_RATE_FRACTION)
        return self.resolved("lambda_lr")

    @property
    def multiplier_rule(self) -> MultiplierRule:
        """The static settings of lambda's update."""
        return MultiplierRule(update=self.lambda_update, rate=self.resolved_lambda_lr,
                              lambda_max=float(self.lambda_max), kp=float(self.resolved("pid_kp")),
                              kd=float(self.resolved("pid_kd")),
                              smoothing=float(self.resolved("pid_smoothing")),
                              initial=float(self.multiplier_init), gap_decay=float(self.gap_decay))

    @property
    def resolved_cost_limit(self) -> float:
        """alpha: ``cost_limit`` or the env/cost default."""
        if self.cost_limit is not None:
            return float(self.cost_limit)
        return _registered_cost(self).default_limit

    @property
    def resolved_constraint(self) -> str:
        """``constraint`` or the env/cost default."""
        if self.constraint is not None:
            return self.constraint
        return _registered_cost(self).constraint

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
    _require(pairs is not None and all(isinstance(k, str) for k, _ in pairs), "env_kwargs",
             "a dict of env constructor arguments (name -> value)", value)
    return tuple(sorted(pairs))


def merge_env_kwargs(base, override) -> Tuple[Tuple[str, Any], ...]:
    """``override``'s env constructor arguments merged over ``base``'s (each a dict or pairs):
    a name in both takes ``override``'s value, the others keep theirs. Sorted pairs, as
    ``RCPOConfig.env_kwargs`` holds them."""
    return _env_kwargs_pairs({**dict(_env_kwargs_pairs(base)), **dict(_env_kwargs_pairs(override))})


def _registered_cost(cfg: RCPOConfig):
    return cost_spec(cfg.env, cfg.cost)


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


def _int_tuple(name: str, value) -> Tuple[int, ...]:
    """A list or tuple of positive ints as a tuple; anything else raises ``ValueError``."""
    ok = isinstance(value, (list, tuple)) and len(value) > 0 and all(_is_int(v) and v > 0 for v in value)
    _require(ok, name, "a non-empty tuple of positive ints", value)
    return tuple(value)


def _check_names(cfg: RCPOConfig) -> None:
    """Every ``str`` (or ``Optional[str]``) field holds a string (or ``None``), from the
    annotations, before the checks that look it up in a table of names."""
    for name, types in _field_types():
        if str in types:
            optional = type(None) in types
            value = getattr(cfg, name)
            _require(isinstance(value, str) or (optional and value is None), name,
                     "a name (a string)" + (" or None" if optional else ""), value)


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
    return tuple((f.name, typing.get_args(hints[f.name]) or (hints[f.name],))
                 for f in dataclasses.fields(RCPOConfig))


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
        else:
            _check_float32(name, value)


def _check_float32_schedules(cfg: RCPOConfig) -> None:
    """The schedule half of ``check_float32_fields`` (needs valid sizes and rates)."""
    k = np.arange(cfg.num_iterations)
    for name in ("lambda_lr", "actor_lr", "critic_lr"):
        rate = cfg.resolved_lambda_lr if name == "lambda_lr" else getattr(cfg, name)
        rates = as_schedule(rate).numpy(k)
        low = np.nonzero(rates < FLOAT32_TINY)[0]
        if low.size:
            raise ValueError(
                f"{name}: must stay in float32's range ({FLOAT32_RANGE}) over the run's "
                f"{cfg.num_iterations} iterations, but falls to {rates[low[0]]:.4g}, below float32's "
                f"smallest normal {FLOAT32_TINY:.4g} (0 on the device), at iteration k={int(low[0])}")


def check_divisible_by_devices(cfg: RCPOConfig, num_devices: int) -> None:
    """Raises ``ValueError`` naming the field unless ``cfg`` splits evenly over ``num_devices``:
    every device steps ``num_envs / num_devices`` envs and takes ``batch_size * unroll_length /
    num_devices`` transitions of each minibatch. Called at construction for ``num_devices > 1``
    and, for ``num_devices = 0``, once the device count is known (before any compile)."""
    _require(cfg.num_envs % num_devices == 0, "num_envs",
             f"a multiple of num_devices={num_devices} (each device steps num_envs / num_devices envs)",
             cfg.num_envs)
    minibatch = cfg.batch_size * cfg.unroll_length
    _require(minibatch % num_devices == 0, "batch_size",
             f"such that batch_size * unroll_length (the transitions of one minibatch) is a multiple "
             f"of num_devices={num_devices}", f"{cfg.batch_size} (x {cfg.unroll_length} = {minibatch})")


def _validate(cfg: RCPOConfig) -> None:
    """All field checks, in one place; see ``RCPOConfig``."""
    _check_names(cfg)
    _check_float32_values(cfg)
    for name in ("num_envs", "num_timesteps", "episode_length", "action_repeat", "unroll_length",
                 "batch_size", "num_minibatches", "num_epochs"):
        value = getattr(cfg, name)
        _require(_is_int(value) and value > 0, name, "a positive integer", value)
    # jax.random.PRNGKey folds a seed to 32 bits (2**32 gives seed 0's key) or overflows
    _require(_is_int(cfg.seed) and 0 <= cfg.seed < 2**32, "seed", "an integer in [0, 2**32)", cfg.seed)
    _require(_is_int(cfg.num_devices) and cfg.num_devices >= 0, "num_devices",
             "0 (all devices), 1 (one device) or a device count N > 1", cfg.num_devices)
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
    _require(_finite(cfg.discount) and 0 <= cfg.discount < 1, "discount", "in [0, 1)", cfg.discount)
    _require(_finite(cfg.gae_lambda) and 0 <= cfg.gae_lambda <= 1, "gae_lambda", "in [0, 1]", cfg.gae_lambda)
    _require(_finite(cfg.clip_epsilon) and cfg.clip_epsilon > 0, "clip_epsilon", "> 0", cfg.clip_epsilon)
    _require(_finite(cfg.entropy_cost) and cfg.entropy_cost >= 0, "entropy_cost", ">= 0", cfg.entropy_cost)
    _require(_finite(cfg.reward_scaling) and cfg.reward_scaling > 0, "reward_scaling", "> 0", cfg.reward_scaling)
    _require(_finite(cfg.lambda_max) and cfg.lambda_max > 0, "lambda_max", "finite and > 0", cfg.lambda_max)
    _require(
        _finite(cfg.lambda_init) and 0 <= cfg.lambda_init <= cfg.lambda_max,
        "lambda_init", f"in [0, lambda_max={cfg.lambda_max}]", cfg.lambda_init,
    )
    _require(cfg.lambda_update in LAMBDA_UPDATES, "lambda_update", f"one of {LAMBDA_UPDATES}", cfg.lambda_update)
    for name in ("pid_kp", "pid_kd"):
        value = cfg.resolved(name)
        _require(_finite(value) and value >= 0, name, "None or finite and >= 0", getattr(cfg, name))
    smoothing = cfg.resolved("pid_smoothing")
    _require(_finite(smoothing) and 0 <= smoothing < 1, "pid_smoothing", "None or in [0, 1)", cfg.pid_smoothing)
    for name in ("pid_kp", "pid_kd", "pid_smoothing"):
        _require(cfg.lambda_update == "normalized" or cfg.resolved(name) == 0, name,
                 "None or 0 with lambda_update 'paper' (Algorithm 1 has no PID terms; the "
                 "'normalized' update reads them)", getattr(cfg, name))
    _require(_finite(cfg.multiplier_init) and 0 < cfg.multiplier_init <= cfg.lambda_max, "multiplier_init",
             f"in (0, lambda_max={cfg.lambda_max}]", cfg.multiplier_init)
    _require(_finite(cfg.gap_decay) and 0 < cfg.gap_decay <= 1, "gap_decay", "in (0, 1]", cfg.gap_decay)
    for name in ("theta_max", "max_grad_norm"):
        value = getattr(cfg, name)
        _require(value is None or (_finite(value) and value > 0), name, "None or finite and > 0", value)
    for name in ("normalize_observations", "normalize_advantage", "learn_lambda", "flat_optimizer_state",
                 "stagger_episodes", "bounded_penalty"):
        _require(isinstance(getattr(cfg, name), bool), name, "a bool", getattr(cfg, name))
    _require(cfg.constraint is None or cfg.constraint in CONSTRAINTS, "constraint", f"one of {CONSTRAINTS}", cfg.constraint)
    _require(cfg.critic_dtype in CRITIC_DTYPES, "critic_dtype", f"one of {CRITIC_DTYPES}", cfg.critic_dtype)
    _require(cfg.physics_impl in ("jax", "warp"), "physics_impl", "one of ('jax', 'warp')", cfg.physics_impl)
    _require(cfg.physics_impl == "jax" or cfg.num_devices == 1, "physics_impl",
             "'jax' when num_devices != 1 (Warp's contact buffer is shared by the envs of one call, "
             "not split over devices)", cfg.physics_impl)
    _require(cfg.constraint_estimator in ESTIMATORS, "constraint_estimator", f"one of {ESTIMATORS}", cfg.constraint_estimator)
    if cfg.env == CUSTOM_ENV:
        _require(cfg.cost_limit is not None, "cost_limit", f"set explicitly when env={CUSTOM_ENV!r}", None)
        _require(cfg.constraint is not None, "constraint", f"set explicitly when env={CUSTOM_ENV!r}", None)
    else:
        valid = list_envs()
        _require(cfg.env in valid, "env", f"one of {sorted(valid) + [CUSTOM_ENV]}", cfg.env)
        _require(cfg.cost in valid[cfg.env], "cost", f"one of {list(valid[cfg.env])} for env {cfg.env!r}", cfg.cost)
    limit = cfg.cost_limit
    _require(limit is None or (_finite(limit) and limit >= 0), "cost_limit", "finite and >= 0 (alpha)", limit)
    for name in ("actor_lr", "critic_lr", "lambda_lr"):  # lambda's default follows actor_lr
        value = cfg.resolved_lambda_lr if name == "lambda_lr" else getattr(cfg, name)
        _require(isinstance(value, Schedule) or (_finite(value) and value > 0), name,
                 "None, a finite number > 0 or a Schedule" if name == "lambda_lr"
                 else "a finite number > 0 or a Schedule", getattr(cfg, name))
        as_schedule(value).validate(name)
    _check_float32_schedules(cfg)
    check_timescales(cfg.resolved_lambda_lr, cfg.actor_lr, cfg.critic_lr, cfg.num_iterations,
                     cfg.sgd_updates_per_iteration)
