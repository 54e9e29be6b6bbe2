"""Wrappers that turn a Brax env into a constrained env (one that writes ``info["cost"]``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

from .costs import COST_KEY, CostFn


class CostWrapper(Wrapper):
    """Writes ``cost_fn(state, action, next_state)`` into ``next_state.info["cost"]``.

    Works on unbatched envs (apply before vmapping). ``reset`` writes a cost of 0 so the state
    pytree has the same structure before and after a step. Other attributes of the wrapped env
    (e.g. ``num_discrete_actions``) are forwarded by Brax's ``Wrapper``.
    """

    def __init__(self, env: Env, cost_fn: CostFn):
        super().__init__(env)
        self.cost_fn = cost_fn

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return state.replace(info={**state.info, COST_KEY: jnp.zeros((), jnp.float32)})

    def step(self, state: State, action: jax.Array) -> State:
        next_state = self.env.step(state, action)
        cost = jnp.asarray(self.cost_fn(state, action, next_state), jnp.float32)
        # A new info dict: Brax envs pass the input state's dict through, and writing into it
        # would also change ``state.info``.
        return next_state.replace(info={**next_state.info, COST_KEY: cost})
