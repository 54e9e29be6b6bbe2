"""rcpo-jax: Reward Constrained Policy Optimization on the accelerator (JAX, Brax, MuJoCo MJX).

The device-side algorithm is in ``rcpo_jax.core``, the host side (the host loop, hooks, logs,
checkpoints, sweeps, commands) in ``rcpo_jax.host``; docs/architecture.md draws the layout.
"""

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.evaluate import evaluate_policy
from rcpo_jax.core.policy import make_policy
from rcpo_jax.core.schedules import Schedule, check_timescales
from rcpo_jax.core.train import Trainer, make_train, make_trainer
from rcpo_jax.core.types import TrainState, Transition
from rcpo_jax.host.checkpoints import load_policy, restore_latest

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
]
__version__ = "0.1.0"
