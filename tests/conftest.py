"""Test-wide setup: the suite runs on the CPU whatever the machine has."""

import os
import shutil
import tempfile

os.environ["JAX_PLATFORMS"] = "cpu"
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")

# One persistent XLA compilation cache for the whole run, made by the first process that loads
# this file (pytest, or xdist's controller) and inherited by its workers and by the CLI processes
# the tests start (but its jax.distributed pair, which it hangs: test_multidevice): many tests
# build the same tiny trainers, and a hit skips their compile. Set JAX_COMPILATION_CACHE_DIR
# yourself to keep one across runs.
_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="rcpo-jax-tests-xla-cache-")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

TINY_ANT = dict(env="ant", cost="torque", num_envs=4, unroll_length=4, batch_size=4, num_minibatches=2)
TINY_ANT.update(num_epochs=2, episode_length=6, num_timesteps=4 * 4 * 2 * 2, lambda_lr=1e-3)
TINY_ANT.update(policy_hidden_sizes=(16,), value_hidden_sizes=(16,))
"""The tiny MJX Ant run of the tests: torque cost, 4 envs, 4-step unrolls, 2 minibatches of 4
segments, 2 epochs, 6-step episodes, 2 iterations, 16-unit networks."""


def tiny_ant_config(**changes):
    """``TINY_ANT`` as an ``RCPOConfig``, with ``changes``."""
    from rcpo_jax import RCPOConfig

    return RCPOConfig(**{**TINY_ANT, **changes})


def train_iterations(cfg, after_step=None):
    """``(trainer, state, rows, step)``: ``cfg``'s trainer run for its ``num_iterations`` jitted
    ``train_step`` calls from ``init`` at key 0, ``rows`` the metrics of each (on the host);
    ``after_step(state)`` runs after each call."""
    import jax

    import rcpo_jax

    trainer = rcpo_jax.make_trainer(cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    step = jax.jit(trainer.train_step)
    rows = []
    for _ in range(cfg.num_iterations):
        state, metrics = step(state)
        rows.append(jax.device_get(metrics))
        if after_step is not None:
            after_step(state)
    return trainer, state, rows, step


def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (pyproject's addopts): one worker per usable core, at most 8, since each
    worker holds its own JAX and compiles with several threads."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(cores or 1, 8))


def pytest_unconfigure(config):
    """Removes the run's compilation cache where this process made it."""
    if _OWN_CACHE:
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
