"""The registry as the config reads it: whether ``RCPOConfig.env`` and ``cost`` name a
registered env and cost, and that cost's defaults. ``rcpo_jax.core.catalogue`` hands these to
the core's config (the core imports no env module). Light: listing names builds no env."""

from __future__ import annotations

from rcpo_jax.core.config import CUSTOM_ENV

from .playground import PREFIX
from .registry import cost_spec, env_spec, list_envs  # cost_spec: the registered cost's defaults

__all__ = ["check_env_and_cost", "cost_spec"]


def check_env_and_cost(env: str, cost: str) -> None:
    """Raises ``ValueError`` (``"env: must be one of [...], got ..."``, or ``cost``'s) unless
    ``env`` is a registered env and ``cost`` one of its costs. An unlisted ``playground:`` name
    raises why it cannot be made (robot models not downloaded, Playground missing, no such task)."""
    valid = list_envs()
    if env not in valid and isinstance(env, str) and env.startswith(PREFIX):
        env_spec(env)
    if env not in valid:
        raise ValueError(f"env: must be one of {sorted(valid) + [CUSTOM_ENV]}, got {env!r}")
    if cost not in valid[env]:
        raise ValueError(f"cost: must be one of {list(valid[env])} for env {env!r}, got {cost!r}")
