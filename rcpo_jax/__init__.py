"""rcpo-jax: Reward Constrained Policy Optimization on the accelerator (JAX, Brax, MuJoCo MJX)."""

from rcpo_jax.config import RCPOConfig
from rcpo_jax.policy import make_policy
from rcpo_jax.schedules import Schedule, check_timescales
from rcpo_jax.train import Trainer, make_train, make_trainer
from rcpo_jax.types import TrainState, Transition
from rcpo_jax.checkpoint import load_policy, restore_latest  # after train: imports the runner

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


def __getattr__(name: str):
    # evaluate_policy loads on first use: importing rcpo_jax.evaluate with the package would make
    # `python -m rcpo_jax.evaluate` warn that the module was imported before it ran as __main__.
    if name == "evaluate_policy":
        from rcpo_jax.evaluate import evaluate_policy

        return evaluate_policy
    raise AttributeError(f"module 'rcpo_jax' has no attribute {name!r}")
