"""Constrained environments for rcpo-jax: each env's ``step`` writes the penalty c_t to
``state.info["cost"]``, computed on the device from the action and the physics state.

Importing this package (and listing envs) does not import Brax or build any model; the env
classes below that need Brax load on first attribute access.

Custom-env contract (see docs/envs.md):

* an unbatched ``brax.envs.Env``; ``step`` writes a float32 scalar to ``info["cost"]`` (a
  ``[K]`` vector for K constraints at once) and ``reset`` writes zeros there, so the state
  pytree keeps one structure;
* costs are jittable ``cost_fn(state, action, next_state) -> []``;
* discrete actions: the env has an int property ``num_discrete_actions`` (> 0), its ``step``
  takes an int32 scalar action index and ``action_size`` is 1.

MuJoCo Playground's DM Control tasks are registered as ``playground:TASK``; ``from_playground``
makes any Playground env instance a constrained env.

``build_env(cfg)`` builds an ``RCPOConfig``'s env by name (``envs.resolve``, for the core, which
takes a built env); ``envs.names`` checks a config's env and cost names for the core's config.
"""

import importlib

from . import quiet_mjx  # noqa: F401  first: MJX's import without its optional-backend lines
from .costs import (
    COST_KEY,
    CostFn,
    center_of_mass_xy,
    crater_cost,
    make_velocity_cost,
    root_slide_xy,
    step_speed,
    torque_cost,
    torso_xy,
    velocity_cost,
)
from .physics import PHYSICS_IMPLS
from .registry import (
    DEFAULT_LIMITS,
    CostSpec,
    EnvSpec,
    cost_spec,
    env_spec,
    list_envs,
    make,
    mjx_envs,
    register_cost,
    register_env,
)

_LAZY = {
    # resolve imports the core and Brax: a run's env by name, and the core's entry points with it
    "build_env": "rcpo_jax.envs.resolve",
    "CostWrapper": "rcpo_jax.envs.wrappers",
    "PlaygroundEnv": "rcpo_jax.envs.wrappers",
    "from_playground": "rcpo_jax.envs.wrappers",
    "is_playground_env": "rcpo_jax.envs.wrappers",
    "MarsRover": "rcpo_jax.envs.mars_rover",
    "ConstrainedBandit": "rcpo_jax.envs.tiny",
    "RiskyChain": "rcpo_jax.envs.tiny",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'rcpo_jax.envs' has no attribute {name!r}")


__all__ = [
    "COST_KEY",
    "ConstrainedBandit",
    "CostFn",
    "CostSpec",
    "CostWrapper",
    "DEFAULT_LIMITS",
    "EnvSpec",
    "MarsRover",
    "PHYSICS_IMPLS",
    "PlaygroundEnv",
    "RiskyChain",
    "build_env",
    "center_of_mass_xy",
    "crater_cost",
    "cost_spec",
    "env_spec",
    "from_playground",
    "is_playground_env",
    "list_envs",
    "make",
    "make_velocity_cost",
    "mjx_envs",
    "register_cost",
    "register_env",
    "root_slide_xy",
    "step_speed",
    "torque_cost",
    "torso_xy",
    "velocity_cost",
]
