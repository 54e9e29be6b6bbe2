"""Test-only envs of the fault suite (tests/test_faults.py), registered by name so the commands
take them like built-in ones, and the launcher the suite runs as a real process:

    python tests/fault_envs.py train|eval|plot ARGS...

registers the envs, then runs ``rcpo-train`` / ``rcpo-eval`` / ``rcpo-plot`` with ARGS. With
``FAULT_SIGNAL=SIGTERM`` (or another signal's name) in the environment, eval and plot send that
signal to themselves as their work starts (``evaluate_policy``, ``plot_any``): a real signal at a
known moment.
"""

import os
import signal
import sys

import jax.numpy as jnp

from rcpo_jax.envs import registry
from rcpo_jax.envs.tiny import ConstrainedBandit, squared_action_cost


def nan_cost(state, action, next_state):
    """a^2, but NaN for a positive action: an env bug on about half of the steps."""
    a = action[0]
    return jnp.where(a > 0, jnp.nan, a * a)


def inf_reward_bandit(**kwargs):
    """The bandit whose reward overflows float32 (1e39 becomes inf) for a negative action."""

    class InfRewardBandit(ConstrainedBandit):
        def step(self, state, action):
            state = super().step(state, action)
            return state.replace(reward=jnp.where(action[0] < 0, jnp.float32(1e39), state.reward))

    return InfRewardBandit(**kwargs)


def register() -> None:
    """Registers "nan_cost_bandit" (cost "nan") and "inf_reward_bandit" (cost "square")."""
    registry.register_env("nan_cost_bandit", ConstrainedBandit, "nan", nan_cost, 0.25)
    registry.register_env("inf_reward_bandit", inf_reward_bandit, "square", squared_action_cost, 0.25)


def main(argv) -> int:
    register()
    command, args = argv[0], argv[1:]
    if command == "train":
        from rcpo_jax.host.cli import main as run
    elif command == "eval":
        from rcpo_jax.host import evaluate as module

        run = module.main
        _signal_on_call(module, "evaluate_policy")
    else:
        from rcpo_jax.host import plots as module

        run = module.main
        _signal_on_call(module, "plot_any")
    return run(args, prog=f"rcpo-{command}")


def _signal_on_call(module, name: str) -> None:
    """``module.name`` sends ``FAULT_SIGNAL`` to this process before it runs (when that is set)."""
    signum = os.environ.get("FAULT_SIGNAL")
    if not signum:
        return
    work = getattr(module, name)

    def signalled(*args, **kwargs):
        os.kill(os.getpid(), signal.Signals[signum])
        return work(*args, **kwargs)

    setattr(module, name, signalled)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
