"""Staggered episode starts (``stagger_episodes``): without them every env resets together and, in
an env that never terminates, each iteration's rollout sees the same window of the episode, so the
"rollout" J_C estimate swings with the episode's phase (what the swimmer velocity run showed)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

import rcpo_jax
from rcpo_jax import RCPOConfig
from rcpo_jax.core.gae import steps_per_episode
from rcpo_jax.core.rollout import COST_KEY
from rcpo_jax.envs.tiny import JaxEnv

EPISODE_LENGTH = 10


class PhaseClock(JaxEnv):
    """Never terminates; reward 1 every step and cost 1 on an episode's first step only, so a full
    episode has J_C ("sum") = 1 and reward = its length, and a per-step cost rate depends on which
    part of the episode a rollout sees. ``pipeline_state`` is the int32 step within the episode
    (the auto-reset restores it to 0)."""

    def reset(self, rng: jax.Array) -> State:
        del rng
        zero = jnp.zeros((), jnp.float32)
        return State(jnp.zeros((), jnp.int32), jnp.zeros((1,), jnp.float32), zero, zero, {}, {COST_KEY: zero})

    def step(self, state: State, action: jax.Array) -> State:
        del action
        first = (state.pipeline_state == 0).astype(jnp.float32)
        phase = state.pipeline_state + 1
        return state.replace(
            pipeline_state=phase,
            obs=jnp.full((1,), phase / EPISODE_LENGTH, jnp.float32),
            reward=jnp.ones((), jnp.float32),
            info={**state.info, COST_KEY: first},
        )

    @property
    def observation_size(self) -> int:
        return 1


def clock_config(stagger: bool, iterations: int = 12, **changes) -> RCPOConfig:
    """256 envs, 2 steps each per iteration (a fifth of an episode): lambda held at 0."""
    values = dict(
        env="custom",
        cost="first_step",
        cost_limit=1.0,
        constraint="sum",
        constraint_estimator="rollout",
        learn_lambda=False,
        stagger_episodes=stagger,
        num_envs=256,
        unroll_length=2,
        batch_size=64,
        num_minibatches=4,
        num_epochs=1,
        episode_length=EPISODE_LENGTH,
        num_timesteps=256 * 2 * iterations,
        policy_hidden_sizes=(4,),
        value_hidden_sizes=(4,),
        lambda_lr=1e-5,
    )
    values.update(changes)
    return RCPOConfig(**values)


def run(cfg):
    trainer = rcpo_jax.make_trainer(cfg, env=PhaseClock())
    first = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    _, metrics = jax.jit(trainer.train)(jax.random.PRNGKey(0))
    return first, jax.tree.map(np.asarray, metrics)


@pytest.mark.parametrize("action_repeat", [1, 3])
def test_staggered_counters_cover_the_time_limit_in_action_repeats(action_repeat):
    cfg = clock_config(True, action_repeat=action_repeat, num_timesteps=256 * 2 * 3 * 4)
    steps = np.asarray(
        rcpo_jax.make_trainer(cfg, env=PhaseClock()).init(jax.random.PRNGKey(3)).envs.env_state.info["steps"]
    )
    allowed = action_repeat * np.arange(steps_per_episode(EPISODE_LENGTH, action_repeat))
    assert set(np.unique(steps)) == set(allowed)  # 256 draws reach every phase
    unstaggered = rcpo_jax.make_trainer(cfg.replace(stagger_episodes=False), env=PhaseClock())
    assert not np.any(np.asarray(unstaggered.init(jax.random.PRNGKey(3)).envs.env_state.info["steps"]))


def test_lockstep_rollout_estimate_swings_with_the_phase_and_staggered_does_not():
    """J_C = 1 exactly. In lockstep the iterations see steps 0-1, 2-3, ... of every episode at
    once: the estimate is 5 in one iteration out of five and 0 in the others, for good.
    Staggered, the physics still starts together (iteration 0 sees every env's first step), but
    from the first time limit on (step 10, iteration 5) every iteration sees all phases: 1 within
    sampling noise (sd ~0.13 at 256 envs)."""
    _, lockstep = run(clock_config(False))
    np.testing.assert_allclose(lockstep["constraint_estimate"], [5.0, 0, 0, 0, 0] * 2 + [5.0, 0])
    _, staggered = run(clock_config(True))
    cost = staggered["constraint_estimate"]
    assert cost[0] >= 5.0  # all first steps, and the second starts of envs whose counter began at 9
    assert np.all(np.abs(cost[5:] - 1.0) < 0.5), cost
    assert abs(cost[5:].mean() - 1.0) < 0.15  # lockstep's mean over whole periods is 1 too


def test_episodes_started_part_way_are_not_samples_of_the_constraint_or_reward():
    """The first episode of an env whose counter started at k > 0 ends by truncation after
    L - k steps: it is left out, so every counted episode has J_C 1 and reward L, and the count is
    that of the full episodes the counters imply."""
    iterations = 12
    first, metrics = run(clock_config(True, iterations=iterations))
    counted = metrics["episodes_completed"] > 0
    # the first 8 steps end partial episodes only; full ones end from step 10 (iteration 4) on
    assert not counted[:4].any() and counted[4:].all()
    np.testing.assert_allclose(metrics["episode_cost"][counted], 1.0)
    np.testing.assert_allclose(metrics["episode_reward"][counted], float(EPISODE_LENGTH))
    offsets = np.asarray(first.envs.env_state.info["steps"]).astype(int)
    first_end = np.where(offsets == 0, EPISODE_LENGTH, EPISODE_LENGTH - offsets)  # partial unless 0
    total_steps = 2 * iterations
    full = np.where(total_steps >= first_end, (total_steps - first_end) // EPISODE_LENGTH, 0)
    full += (offsets == 0) & (total_steps >= EPISODE_LENGTH)
    assert metrics["episodes_completed"].sum() == full.sum()
    assert ((offsets > 0) & (first_end <= total_steps)).sum() > 100  # partial ones ended, uncounted


def test_the_episodes_estimator_waits_for_full_episodes():
    """With the "episodes" estimator lambda moves only on full episodes' J_C (1 here): at
    alpha 0.5 every update raises it by eta1 * 0.5; partial episodes (J_C 0 or 1 from part of an
    episode) would pull it down or leave the sign to chance."""
    cfg = clock_config(
        True, constraint_estimator="episodes", learn_lambda=True, cost_limit=0.5, lambda_update="paper", lambda_lr=1e-3
    )
    _, metrics = run(cfg)
    lam = metrics["lagrange_multiplier"]
    updates = np.cumsum(metrics["episodes_completed"] > 0)
    np.testing.assert_allclose(lam, 1e-3 * 0.5 * updates, rtol=1e-5, atol=1e-8)


def test_staggering_is_on_by_default_and_takes_only_a_bool():
    assert RCPOConfig().stagger_episodes is True
    with pytest.raises(ValueError, match="stagger_episodes: must be a bool"):
        clock_config(1)
