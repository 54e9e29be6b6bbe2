"""The frozen, validated RCPO configuration.

Every field is checked in ``__post_init__``, on the host, before anything is traced or compiled;
a bad value raises ``ValueError`` naming the field and its allowed range. Derived sizes are
read-only properties. Change a config with ``cfg.replace(field=value)``, which validates again.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Dict, Optional, Tuple

from rcpo_jax.schedules import LearningRate, Schedule, as_schedule, check_timescales

CONSTRAINTS = ("mean", "sum", "discounted")
CRITIC_DTYPES = ("float32", "bfloat16")
ESTIMATORS = ("rollout", "episodes")
CUSTOM_ENV = "custom"
"""``env`` value for an environment passed to ``make_train(cfg, env=...)`` instead of by name."""


@dataclasses.dataclass(frozen=True)
class RCPOConfig:
    """Configuration of one RCPO run (defaults: Brax's published Ant PPO settings).

    Algorithm (seed notation):
      cost_limit: alpha, the bound on J_C; ``None`` takes the env/cost default.
      constraint: how J_C aggregates one episode's penalties: "mean" (per-step average, the
        paper's torque constraint), "sum", or "discounted" (sum of discount^t c_t); ``None`` takes
        the env/cost default.
      constraint_estimator: the Monte-Carlo estimate of J_C that drives lambda each iteration:
        "rollout" uses every transition of the iteration's rollout; "episodes" uses the episodes
        that ended during it (lambda does not move in an iteration where none ended).
      lambda_init, lambda_max: lambda_0 and the projection Gamma_lambda onto [0, lambda_max].
      pid_kp, pid_kd, pid_smoothing: the PID-Lagrangian option (Stooke et al. 2020): proportional
        and derivative gains on an exponential moving average (factor ``pid_smoothing``) of J_C,
        added to the integral term (whose gain is eta1). 0, 0 (default): the paper's update.
      learn_lambda: false holds lambda at ``lambda_init``: the fixed-penalty reward-shaping
        baseline of the paper's comparison (the timescale check still applies).
      lambda_lr, actor_lr, critic_lr: eta1 < eta2 < eta3; a float or a ``Schedule`` over
        iterations. Compared per iteration, see ``schedules.check_timescales``.
      theta_max: radius of the L2 ball Gamma_theta projects the actor parameters onto after each
        actor update; ``None`` disables the projection.
      max_grad_norm: global-norm gradient clipping for actor and critic; ``None`` disables it.
      flat_optimizer_state: keep each network's Adam moments as one flat vector
        (``optax.flatten``) instead of one array per parameter: the same updates, in fewer and
        larger kernels per SGD step (XLA:CPU: 152 fused kernels per minibatch step instead of
        190 for Ant's networks); 8.8 ms of a 355 ms Ant step less on an H100. On by default;
        checkpoints saved before it existed (one array per parameter) restore with it off
        (``checkpoint.LEGACY_DEFAULTS``).
      critic_dtype: the critic's compute dtype, "float32" or "bfloat16" (mixed precision: the
        matmuls and activations of its hidden layers in bfloat16; its output layer, parameters,
        gradients, Adam states and values in float32). The critic holds most of the FLOPs
        (Ant: 5 layers of 256 against the actor's 4 of 32); the actor stays float32 because
        PPO's probability ratios need it. bfloat16 saved 19.3 ms of a 355 ms Ant step on an
        H100; MJX learning checks have not shown it keeps results (docs/benchmarks.md), so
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
        advantage the seed names for when the guiding-penalty assumption fails.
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
        "rollout" J_C estimate swings with the episode's phase (swimmer velocity: 521 in the
        iteration after each reset, ~0 between; docs/results.md) and lambda with it. The
        shortened first episodes are not samples of J_C or of the episode reward: an episode
        truncated before its full ``episode_length`` is left out of ``completed_episode_cost``,
        ``episode_reward`` and the "episodes" estimator (one that terminates is kept). On by
        default; runs saved before it existed ran without it (``checkpoint.LEGACY_DEFAULTS``).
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
    lambda_init: float = 0.0
    lambda_max: float = 100.0
    learn_lambda: bool = True
    pid_kp: float = 0.0
    pid_kd: float = 0.0
    pid_smoothing: float = 0.0
    lambda_lr: LearningRate = 0.02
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
        object.__setattr__(self, "policy_hidden_sizes", tuple(int(x) for x in self.policy_hidden_sizes))
        object.__setattr__(self, "value_hidden_sizes", tuple(int(x) for x in self.value_hidden_sizes))
        env_kwargs = self.env_kwargs.items() if isinstance(self.env_kwargs, dict) else self.env_kwargs
        object.__setattr__(self, "env_kwargs", tuple(sorted((str(k), v) for k, v in env_kwargs)))
        for name in ("lambda_lr", "actor_lr", "critic_lr"):
            value = getattr(self, name)
            if isinstance(value, dict):
                object.__setattr__(self, name, Schedule(**value))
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


def _registered_cost(cfg: RCPOConfig):
    from envs.registry import cost_spec  # light: no env is built

    return cost_spec(cfg.env, cfg.cost)


def _require(ok: bool, field: str, allowed: str, value: Any) -> None:
    if not ok:
        raise ValueError(f"{field}: must be {allowed}, got {value!r}")


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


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
    for name in ("num_envs", "num_timesteps", "episode_length", "action_repeat", "unroll_length",
                 "batch_size", "num_minibatches", "num_epochs"):
        value = getattr(cfg, name)
        _require(_is_int(value) and value > 0, name, "a positive integer", value)
    _require(_is_int(cfg.seed), "seed", "an integer", cfg.seed)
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
    for name in ("pid_kp", "pid_kd"):
        _require(_finite(getattr(cfg, name)) and getattr(cfg, name) >= 0, name, "finite and >= 0", getattr(cfg, name))
    _require(_finite(cfg.pid_smoothing) and 0 <= cfg.pid_smoothing < 1, "pid_smoothing", "in [0, 1)", cfg.pid_smoothing)
    for name in ("theta_max", "max_grad_norm"):
        value = getattr(cfg, name)
        _require(value is None or (_finite(value) and value > 0), name, "None or finite and > 0", value)
    for name in ("policy_hidden_sizes", "value_hidden_sizes"):
        value = getattr(cfg, name)
        _require(len(value) > 0 and all(v > 0 for v in value), name, "a non-empty tuple of positive ints", value)
    for name in ("normalize_observations", "normalize_advantage", "learn_lambda", "flat_optimizer_state",
                 "stagger_episodes"):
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
        from envs.registry import list_envs

        valid = list_envs()
        _require(cfg.env in valid, "env", f"one of {sorted(valid) + [CUSTOM_ENV]}", cfg.env)
        _require(cfg.cost in valid[cfg.env], "cost", f"one of {list(valid[cfg.env])} for env {cfg.env!r}", cfg.cost)
    limit = cfg.cost_limit
    _require(limit is None or (_finite(limit) and limit >= 0), "cost_limit", "finite and >= 0 (alpha)", limit)
    for name in ("lambda_lr", "actor_lr", "critic_lr"):
        value = getattr(cfg, name)
        _require(isinstance(value, Schedule) or _finite(value), name, "a float or a Schedule", value)
        as_schedule(value).validate(name)
    check_timescales(cfg.lambda_lr, cfg.actor_lr, cfg.critic_lr, cfg.num_iterations,
                     cfg.sgd_updates_per_iteration)
