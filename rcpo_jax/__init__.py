"""rcpo-jax: Reward Constrained Policy Optimization on the accelerator (JAX, Brax, MuJoCo MJX).

The device-side algorithm is in ``rcpo_jax.core``, the host side (the host loop, hooks, logs,
checkpoints, sweeps, commands) in ``rcpo_jax.host``, the constrained environments in
``rcpo_jax.envs``; docs/architecture.md draws the layout.
"""

import importlib.util as _importlib_util
import pathlib as _pathlib
import sys as _sys


def _load_checkout_envs() -> None:
    """``rcpo_jax.envs`` from a source checkout: there the envs are the repository's top-level
    ``envs/`` folder, which an installed wheel holds as ``rcpo_jax/envs``. Loaded under that one
    name, so a checkout on ``PYTHONPATH`` imports like an install, and a user's own ``envs``
    package can never stand in for it."""
    here = _pathlib.Path(__file__).resolve().parent
    folder = here.parent / "envs"
    if (here / "envs").is_dir() or __name__ + ".envs" in _sys.modules or not (folder / "__init__.py").is_file():
        return
    spec = _importlib_util.spec_from_file_location(
        __name__ + ".envs", folder / "__init__.py", submodule_search_locations=[str(folder)]
    )
    module = _importlib_util.module_from_spec(spec)
    _sys.modules[spec.name] = module
    spec.loader.exec_module(module)


_load_checkout_envs()  # before the imports below: the core reads the env registry

from rcpo_jax.core.config import RCPOConfig  # noqa: E402
from rcpo_jax.core.evaluate import evaluate_policy  # noqa: E402
from rcpo_jax.core.policy import make_policy  # noqa: E402
from rcpo_jax.core.schedules import Schedule, check_timescales  # noqa: E402
from rcpo_jax.core.train import Trainer, make_train, make_trainer  # noqa: E402
from rcpo_jax.core.types import TrainState, Transition  # noqa: E402
from rcpo_jax.host.brax_train import train  # noqa: E402
from rcpo_jax.host.checkpoints import load_policy, restore_latest  # noqa: E402

__all__ = [
    "RCPOConfig",
    "Schedule",
    "Trainer",
    "TrainState",
    "Transition",
    "check_timescales",
    "evaluate_policy",
    "load_policy",
    "make_policy",
    "make_train",
    "make_trainer",
    "restore_latest",
    "train",
]
__version__ = "1.0.0"
