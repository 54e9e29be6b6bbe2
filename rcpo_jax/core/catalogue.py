"""The catalogue of env and cost names the config consults, handed in from above.

``RCPOConfig`` checks ``env`` and ``cost`` when it is made and fills ``cost_limit`` and
``constraint`` from the registered cost's defaults (``resolved_cost_limit``,
``resolved_constraint``), but the names live in the envs layer, above the core. So the core
imports no env module: the package face (``rcpo_jax/__init__.py``), which runs before any
module of the package, installs a loader of ``rcpo_jax.envs.names`` here, and the config calls
it only when it needs a name looked up (the envs load then, not at ``import rcpo_jax``).
"""

from __future__ import annotations

from typing import Any, Callable, Optional

_loader: Optional[Callable[[], Any]] = None


def install(loader: Callable[[], Any]) -> None:
    """Sets the zero-argument ``loader`` of the catalogue: an object with
    ``check_env_and_cost(env, cost)`` (raises ``ValueError`` naming the field of an unknown
    name) and ``cost_spec(env, cost)`` (the registered cost: ``.default_limit``, ``.constraint``)."""
    global _loader
    _loader = loader


def catalogue() -> Any:
    """The installed catalogue; ``None`` where none is (the core's modules loaded without the
    package face): names go unchecked and a default needs an explicit value instead."""
    return None if _loader is None else _loader()
