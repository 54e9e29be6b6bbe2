"""Integration: RCPO on MJX Ant with the torque cost, a handful of envs and steps, on the CPU."""

import jax
import numpy as np
import pytest

from conftest import tiny_ant_config, train_iterations
import rcpo_jax

# MJX Ant compiles for about a minute on 2 CPU cores; CI keeps one MJX task unmarked (swimmer,
# tests/test_envs.py) and the tiny end-to-end training runs on the pure-JAX envs.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def ant_run():
    cfg = tiny_ant_config()
    return (cfg, *train_iterations(cfg))


def test_ant_train_steps_give_finite_metrics(ant_run):
    cfg, _, state, rows, step = ant_run
    assert len(rows) == 2
    for row in rows:
        for name in (
            "constraint_estimate",
            "lagrange_multiplier",
            "actor_loss",
            "critic_loss",
            "entropy",
            "step_reward",
            "step_cost",
        ):
            assert np.isfinite(row[name]), name
        # The torque penalty is mean |a| over actuators: in [0, 1].
        assert 0.0 < row["constraint_estimate"] <= 1.0
    # Episodes are 6 steps and each iteration runs 8 per env. The first, staggered episode of an
    # env whose counter started at k ends after 6 - k steps and does not count; its next ends a
    # full one by step 12 - k <= 12, so in 16 steps every env completes at least one.
    assert rows[0]["episodes_completed"] + rows[1]["episodes_completed"] >= 4
    assert np.isfinite(rows[1]["episode_reward"])
    # J_C > alpha at the start, so lambda rose from 0.
    assert rows[-1]["lagrange_multiplier"] > 0.0
    assert step._cache_size() == 1


def test_ant_policy_from_state(ant_run):
    cfg, trainer, state, _, _ = ant_run
    policy = jax.jit(rcpo_jax.make_policy(cfg, state))
    obs = state.envs.env_state.obs
    action = policy(obs)
    assert action.shape == (cfg.num_envs, 8)
    assert np.all(np.abs(np.asarray(action)) <= 1.0)
