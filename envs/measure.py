"""Per-task statistics of a policy on the MJX locomotion tasks: average torque, velocity-cost
rate, speed, episode length. Used to choose the torque alphas (docs/envs.md); run a trained
policy through ``rollout_statistics`` to re-base them.

    python -m envs.measure [task ...]      # random tanh-Gaussian (std 1) and zero-action policies
"""

from __future__ import annotations

import json
import sys
from typing import Callable, Dict

import jax
import jax.numpy as jnp

from .costs import step_speed
from .locomotion import LOCOMOTION
from .registry import cost_spec, make

PolicyFn = Callable[[jax.Array, jax.Array], jax.Array]
"""``policy_fn(obs [obs_size], key) -> action [action_size]``."""


def tanh_gaussian_policy(action_size: int, std: float) -> PolicyFn:
    """``policy_fn`` sampling ``tanh(std * N(0, I))`` whatever the observation."""
    return lambda obs, key: jnp.tanh(std * jax.random.normal(key, (action_size,)))


def zero_policy(action_size: int) -> PolicyFn:
    """``policy_fn`` commanding zero torque."""
    return lambda obs, key: jnp.zeros((action_size,))


def rollout_statistics(
    name: str, policy_fn: PolicyFn, key: jax.Array, num_envs: int = 8, num_steps: int = 1000
) -> Dict[str, jax.Array]:
    """Runs ``num_envs`` episodes of ``num_steps`` (each stops at its first termination).

    Returns ``[]`` float32 arrays: ``torque`` (J_C of the torque cost: the average over all
    alive steps), ``velocity_cost_per_1000`` (velocity-cost steps per 1000 alive steps, averaged
    over episodes), ``mean_speed`` (of the velocity cost's measure), ``mean_length``,
    ``mean_return``.
    """
    env = make(name, cost="torque")
    velocity_fn = cost_spec(name, "velocity").fn
    task = LOCOMOTION[name]

    def episode(episode_key):
        reset_key, action_key = jax.random.split(episode_key)

        def one_step(carry, step_key):
            state, alive = carry
            action = policy_fn(state.obs, step_key)
            next_state = env.step(state, action)
            speed = step_speed(state, next_state, task.position_fn, task.planar)
            velocity_cost = velocity_fn(state, action, next_state)
            out = jnp.stack([jnp.ones(()), next_state.info["cost"], velocity_cost, speed, next_state.reward])
            return (next_state, alive * (1.0 - next_state.done)), alive * out

        init = (env.reset(reset_key), jnp.ones(()))
        _, outs = jax.lax.scan(one_step, init, jax.random.split(action_key, num_steps))
        return jnp.sum(outs, axis=0)

    totals = jax.vmap(episode)(jax.random.split(key, num_envs))
    steps, torque, velocity, speed, reward = totals.T
    return {
        "torque": jnp.sum(torque) / jnp.sum(steps),
        "velocity_cost_per_1000": 1000.0 * jnp.mean(velocity / steps),
        "mean_speed": jnp.sum(speed) / jnp.sum(steps),
        "mean_length": jnp.mean(steps),
        "mean_return": jnp.mean(reward),
    }


def main(names) -> None:
    for name in names or list(LOCOMOTION):
        action_size = make(name).action_size
        for label, policy in (
            ("tanh_gaussian_std1", tanh_gaussian_policy(action_size, 1.0)),
            ("zero", zero_policy(action_size)),
        ):
            stats = jax.jit(lambda key: rollout_statistics(name, policy, key))(jax.random.PRNGKey(1))
            row = {"env": name, "policy": label, **{k: float(v) for k, v in stats.items()}}
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
