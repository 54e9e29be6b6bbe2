"""Registry of constrained environments and their cost functions.

Listing names and costs imports nothing heavy (no MJX model is built, Brax's env modules are not
imported): factories run on ``make``. The default constraint limits (alpha) of every env and cost
are in the one table ``DEFAULT_LIMITS`` below; docs/envs.md says how each was chosen.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from typing import Callable, Dict, Mapping, Optional

from .costs import CostFn, center_of_mass_xy, crater_cost, make_velocity_cost, torque_cost
from .locomotion import LOCOMOTION, locomotion_factory
from .physics import check_physics_impl
from .navigation_tasks import TASKS
from .playground import DM_CONTROL_TASKS, PREFIX, SPEEDS, task_costs, unlisted_task_error

CONSTRAINTS = ("mean", "sum", "discounted")
NAVIGATION_PREFIX = "Safety"
"""Safety-Gymnasium's task names (``SafetyPointGoal1``): the navigation tasks of envs/navigation.py."""
# Safety-Gymnasium's navigation envs: name -> (robot, task, level), as envs/navigation_tasks.py has them.
NAVIGATION = {
    f"Safety{robot}{task}{level}": (robot, task, level)
    for task in ("Goal", "Button", "Push")
    for robot in ("Point", "Car")
    for level in (0, 1, 2)
}


def navigation_terms(name: str) -> tuple:
    """The cost terms of navigation env ``name`` other than hazards, each a cost of its own
    (``vases``, ``buttons``, ``gremlins``, ``pillars``: the constrained kinds its level has)."""
    _, task, level = NAVIGATION[name]
    kinds = TASKS[task].levels[level].kinds()
    return tuple(kind for kind, spec in kinds if spec.constrained and kind != "hazards")


_PLAYGROUND_LIMITS = {"torque": 0.25, "velocity": 25.0}

DEFAULT_LIMITS: Mapping[str, Mapping[str, float]] = {
    # torque: J_C = episode mean of mean_i |a_i|; alpha about half the torque of the unconstrained
    # policy trained on a GPU (lambda fixed at 0; docs/envs.md has the trained torques).
    # velocity: Safety-Gymnasium's 25 per 1000 steps.
    "ant": {"torque": 0.12, "velocity": 25.0},
    "halfcheetah": {"torque": 0.25, "velocity": 25.0},
    "hopper": {"torque": 0.25, "velocity": 25.0},
    "walker2d": {"torque": 0.25, "velocity": 25.0},
    "humanoid": {"torque": 0.25, "velocity": 25.0},
    "swimmer": {"torque": 0.25, "velocity": 25.0},
    # P(crater) per episode: about half the shortest route's risk (0.096), 80x the safe route's.
    "mars_rover": {"crater": 0.05},
    # E[a^2] <= 0.25, so the best feasible action is a* = 0.5.
    "bandit": {"square": 0.25},
    # two constraints at once: a* = (0.5, 0.3), lambda* = (1, 5/3)
    "bandit_pair": {"square0": 0.25, "square1": 0.09},
    # P(crater) <= 0.1 = half the shortcut's risk: the optimum jumps with probability 0.5.
    "risky_chain": {"crater": 0.1},
    # MuJoCo Playground's DM Control tasks, one rule: torque 0.25 (as the Brax tasks but ant);
    # velocity (tasks whose reward has a target speed) 25 steps per 1000 over half that speed.
    **{PREFIX + task: {c: _PLAYGROUND_LIMITS[c] for c in task_costs(task)} for task in DM_CONTROL_TASKS},
    # Safety-Gymnasium's navigation tasks: EpCost <= 25 per 1000-step episode; each term alone
    # (a constraint of a vector cost) gets the same bound.
    **{name: dict.fromkeys(("cost", "hazards") + navigation_terms(name), 25.0) for name in NAVIGATION},
}


@dataclasses.dataclass(frozen=True)
class CostSpec:
    """A named per-step penalty with the constraint it is meant for.

    Attributes:
      fn: the jittable ``cost_fn(state, action, next_state) -> []`` penalty.
      default_limit: alpha used when the config does not set ``cost_limit``.
      constraint: how J_C aggregates the penalties of an episode: "mean", "sum" or "discounted".
      description: one line for listings and the README.
    """

    fn: CostFn
    default_limit: float
    constraint: str
    description: str


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """A named environment: how to build it and which costs it supports."""

    factory: Callable[..., object]
    costs: Mapping[str, CostSpec]
    description: str


def _cost(env_name: str, cost: str, fn: CostFn, constraint: str, description: str) -> CostSpec:
    """The built-in cost ``cost`` of ``env_name``, its alpha from ``DEFAULT_LIMITS``."""
    return CostSpec(fn, float(DEFAULT_LIMITS[env_name][cost]), constraint, description)


_TORQUE_DESCRIPTION = "mean |a| over actuators per step; J_C = its episode average"


def _locomotion_spec(name: str) -> EnvSpec:
    task = LOCOMOTION[name]
    speed = "planar speed" if task.planar else "forward speed vx"
    velocity = (
        f"1 per step with {speed} of the {task.position_name} > "
        f"{task.velocity_threshold} m/s (Safety-Gymnasium v1); J_C = per-episode count"
    )
    velocity_fn = make_velocity_cost(task.velocity_threshold, task.position_fn, task.planar)
    return EnvSpec(
        factory=locomotion_factory(name),
        costs={
            "torque": _cost(name, "torque", torque_cost, "mean", _TORQUE_DESCRIPTION),
            "velocity": _cost(name, "velocity", velocity_fn, "sum", velocity),
        },
        description=f"Brax {task.brax_name} on the MJX backend",
    )


def _playground_spec(task: str) -> EnvSpec:
    name = PREFIX + task
    costs = {"torque": _cost(name, "torque", torque_cost, "mean", _TORQUE_DESCRIPTION)}
    if task in SPEEDS:
        speed = SPEEDS[task]
        velocity = (
            f"1 per step with {'planar' if speed.planar else 'forward'} whole-body COM speed > "
            f"{speed.threshold} m/s (half the reward's target speed); J_C = per-episode count"
        )
        velocity_fn = make_velocity_cost(speed.threshold, center_of_mass_xy, speed.planar)
        costs["velocity"] = _cost(name, "velocity", velocity_fn, "sum", velocity)
    return EnvSpec(
        factory=functools.partial(_playground_task, task),
        costs=costs,
        description=f"MuJoCo Playground's DM Control {task} on MJX",
    )


def _playground_task(task: str, **overrides):
    from .wrappers import load_playground_task  # imports Brax: deferred so that listing stays light

    return load_playground_task(task, **overrides)


def _deferred(module: str, name: str) -> Callable:
    """``envs.MODULE.NAME``, imported on the first call (it imports Brax: listing stays light)."""

    def call(*args, **kwargs):
        return getattr(importlib.import_module("." + module, __package__), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    return call


_PURE_JAX = {
    # name: (module.Class of envs/, the env's description, its costs: (name, fn, constraint, description) each)
    "mars_rover": (
        "mars_rover.MarsRover",
        "the RCPO paper's Mars-rover grid world, 4 discrete moves with slip",
        ("crater", crater_cost, "sum", "1 on driving into a crater (ends the episode); J_C = P(crater)"),
    ),
    "bandit": (
        "tiny.ConstrainedBandit",
        "one-step bandit, reward a (tests)",
        (
            "square",
            _deferred("tiny", "squared_action_cost"),
            "mean",
            "a^2 of the scalar action; best feasible a = sqrt(alpha)",
        ),
    ),
    "bandit_pair": (
        "tiny.PairBandit",
        "one-step bandit of two actions and two costs, reward a_0 + a_1 (tests)",
        *(
            (
                f"square{i}",
                functools.partial(_deferred("tiny", "square_cost"), index=i),
                "mean",
                f"a_{i}^2 (a*_{i} = sqrt(alpha_{i}))",
            )
            for i in (0, 1)
        ),
    ),
    "risky_chain": (
        "tiny.RiskyChain",
        "chain MDP with a risky shortcut, 2 discrete actions (tests)",
        ("crater", crater_cost, "sum", "1 when the shortcut drops into the crater; J_C = P(crater)"),
    ),
}


def _pure_jax_spec(name: str) -> EnvSpec:
    env_class, description, *costs = _PURE_JAX[name]
    factory = _deferred(*env_class.split("."))
    return EnvSpec(factory=factory, costs={cost[0]: _cost(name, *cost) for cost in costs}, description=description)


def _navigation_spec(name: str) -> EnvSpec:
    robot, task, level = NAVIGATION[name]
    hazards = "1 per step inside a hazard (Safety-Gymnasium's cost_hazards); J_C = per-episode count"
    total = "sum of the step's cost terms (hazards, vases, wrong buttons, gremlins, pillars); J_C = per-episode sum"
    costs = {  # the first, Safety-Gymnasium's total cost, is the default (launch.resolve_config)
        "cost": _cost(name, "cost", _deferred("navigation", "total_cost"), "sum", total),
        "hazards": _cost(name, "hazards", _deferred("navigation", "hazard_cost"), "sum", hazards),
    }
    for term in navigation_terms(name):  # one cost per term, for several constraints at once
        fn = functools.partial(_deferred("navigation", "term_cost"), term)
        costs[term] = _cost(
            name, term, fn, "sum", f"touched {term} per step (metrics cost_{term}); J_C = per-episode sum"
        )
    return EnvSpec(
        factory=functools.partial(_deferred("navigation", "navigation"), robot, task, level),
        costs=costs,
        description=f"Safety-Gymnasium's {name} on MJX (envs/navigation.py)",
    )


_REGISTRY: Dict[str, EnvSpec] = {
    **{name: _locomotion_spec(name) for name in LOCOMOTION},
    **{PREFIX + task: _playground_spec(task) for task in DM_CONTROL_TASKS},
    **{name: _pure_jax_spec(name) for name in _PURE_JAX},
    **{name: _navigation_spec(name) for name in NAVIGATION},
}


_BUILT_IN = frozenset(_REGISTRY)


def list_envs() -> Dict[str, tuple]:
    """Returns ``{env_name: (cost_name, ...)}`` for every registered environment."""
    return {name: tuple(spec.costs) for name, spec in _REGISTRY.items()}


def env_spec(name: str) -> EnvSpec:
    """Returns the spec of ``name``; raises ``ValueError`` listing valid names if unknown (for an
    unlisted ``playground:`` name: why it cannot be made, e.g. robot models not downloaded)."""
    if name not in _REGISTRY and isinstance(name, str) and name.startswith(PREFIX):
        raise unlisted_task_error(name)
    if name not in _REGISTRY:
        raise ValueError(f"env: unknown environment {name!r}; valid: {sorted(_REGISTRY)}")
    return _REGISTRY[name]


def cost_spec(env_name: str, cost: str) -> CostSpec:
    """Returns the cost spec ``cost`` of ``env_name``; ``ValueError`` listing valid costs if unknown."""
    spec = env_spec(env_name)
    if cost not in spec.costs:
        raise ValueError(f"cost: unknown cost {cost!r} for env {env_name!r}; valid: {sorted(spec.costs)}")
    return spec.costs[cost]


def _checked_cost(fn: CostFn, default_limit: float, constraint: str, description: str) -> CostSpec:
    """A ``CostSpec`` of user values; ``ValueError`` naming the argument for a bad one."""
    if constraint not in CONSTRAINTS:
        raise ValueError(f"constraint: unknown {constraint!r}; valid: {list(CONSTRAINTS)}")
    if not callable(fn):
        raise ValueError(f"fn: must be callable cost_fn(state, action, next_state), got {fn!r}")
    limit = float(default_limit)
    if not limit >= 0.0 or limit == float("inf"):
        raise ValueError(f"default_limit: must be finite and >= 0, got {default_limit!r}")
    return CostSpec(fn, limit, constraint, description)


def register_cost(
    env_name: str,
    cost_name: str,
    fn: CostFn,
    default_limit: float,
    constraint: str = "mean",
    description: str = "user-defined cost",
) -> None:
    """Adds (or replaces) a user cost function of a registered env, without editing the package.

    Args:
      env_name: a registered env name.
      cost_name: the new cost's name, then usable as ``make(env_name, cost=cost_name)``.
      fn: jittable ``fn(state, action, next_state) -> []`` (it runs inside the env step).
      default_limit: alpha when the config sets no ``cost_limit``; finite and >= 0.
      constraint: "mean", "sum" or "discounted".
      description: one line for listings.
    """
    spec = env_spec(env_name)
    costs = {**spec.costs, cost_name: _checked_cost(fn, default_limit, constraint, description)}
    _REGISTRY[env_name] = dataclasses.replace(spec, costs=costs)


def register_env(
    name: str,
    factory: Callable[..., object],
    cost_name: str,
    cost_fn: CostFn,
    default_limit: float,
    constraint: str = "mean",
    description: str = "user-defined environment",
) -> None:
    """Adds (or replaces) a user environment with its first cost, so that ``make(name)``,
    ``RCPOConfig(env=name, cost=cost_name)`` and sweeps take it by name like a built-in one;
    ``register_cost`` adds more costs to it.

    Args:
      name: the env's name; the built-in names (``list_envs()`` before any registration) are
        refused, so a built-in env cannot be replaced by accident.
      factory: ``factory(**env_kwargs)`` -> an unbatched ``brax.envs.Env`` (docs/envs.md has
        the contract); ``make`` wraps it so that its step writes ``cost_fn``'s penalty to
        ``info["cost"]``.
      cost_name, cost_fn, default_limit, constraint, description: the first cost, as in
        ``register_cost``; ``description`` describes the env.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name: must be a non-empty string, got {name!r}")
    if name in _BUILT_IN:
        raise ValueError(f"name: {name!r} is a built-in env ({sorted(_BUILT_IN)}); choose another name")
    if not callable(factory):
        raise ValueError(f"factory: must be callable factory(**env_kwargs) -> Env, got {factory!r}")
    cost = _checked_cost(cost_fn, default_limit, constraint, "user-defined cost")
    _REGISTRY[name] = EnvSpec(factory=factory, costs={cost_name: cost}, description=description)


def make(
    name: str, cost: Optional[str] = None, physics_impl: str = "jax", num_worlds: Optional[int] = None, **overrides
):
    """Builds the constrained env ``name`` whose step writes the penalty to ``info["cost"]``.

    Args:
      name: a registered env name (see ``list_envs``).
      cost: one of the env's cost names, or several comma-separated (``"torque,velocity"``: a
        ``[K]`` cost vector); ``None`` takes the first registered.
      physics_impl: the MJX implementation of the MJX envs (``mjx_envs()``): ``"jax"`` or
        ``"warp"`` (see ``envs.physics``); the other envs have no MJX physics and take only
        ``"jax"``, the default.
      num_worlds: with ``"warp"``: how many envs one vmapped call steps (required there but for
        the Playground tasks, which size Warp's buffers from their Playground config).
      **overrides: keyword arguments for the underlying env constructor (for ``playground:``
        tasks: values of the task's Playground config, e.g. ``ctrl_dt``).

    Returns:
      An unbatched ``brax.envs.Env`` whose ``step`` sets ``state.info["cost"]`` (float32 scalar;
      ``[K]`` for K comma-separated costs).
      Discrete-action envs also expose ``num_discrete_actions`` (through the wrapper).
    """
    from .wrappers import CostWrapper  # imports Brax: deferred so that listing stays light

    spec = env_spec(name)
    check_physics_impl(physics_impl)
    if name in LOCOMOTION:
        overrides = {**overrides, "physics_impl": physics_impl, "num_worlds": num_worlds}
    elif name.startswith(PREFIX):
        # num_worlds unused: Playground sizes Warp's buffers from its own config (naconmax, njmax).
        overrides = {**overrides, "physics_impl": physics_impl}
    elif physics_impl != "jax" or num_worlds is not None:
        raise ValueError(
            f"physics_impl: {name!r} has no MJX physics; physics_impl={physics_impl!r} "
            f"and num_worlds apply only to {list(mjx_envs())}"
        )
    cost = cost if cost is not None else next(iter(spec.costs))
    names = [part.strip() for part in cost.split(",")]
    fns = [cost_spec(name, part).fn for part in names]
    # several comma-separated costs: info["cost"] is their [K] vector, one constraint each
    return CostWrapper(spec.factory(**overrides), fns[0] if len(fns) == 1 else fns)


def mjx_envs() -> tuple:
    """Names of the registered envs that run on MJX (and so take ``physics_impl``)."""
    return tuple(LOCOMOTION) + tuple(PREFIX + task for task in DM_CONTROL_TASKS)
