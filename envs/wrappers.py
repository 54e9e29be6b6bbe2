"""Wrappers that turn a Brax env, or a MuJoCo Playground env, into a constrained env (one that
writes ``info["cost"]``)."""

from __future__ import annotations

import functools
from typing import Optional, Sequence, Union

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

from .costs import COST_KEY, CostFn, center_of_mass_xy, make_velocity_cost, torque_cost
from .playground import PREFIX, installed, require_installed


class CostWrapper(Wrapper):
    """Writes ``cost_fn(state, action, next_state)`` into ``next_state.info["cost"]``: a ``[]``
    float32 for one cost function, a ``[K]`` vector for a sequence of K (several constraints).

    Works on unbatched envs (apply before vmapping). ``reset`` writes a cost of 0 so the state
    pytree has the same structure before and after a step. Other attributes of the wrapped env
    (e.g. ``num_discrete_actions``) are forwarded by Brax's ``Wrapper``.
    """

    def __init__(self, env: Env, cost_fn: Union[CostFn, Sequence[CostFn]]):
        super().__init__(env)
        self.cost_fn = cost_fn if callable(cost_fn) else tuple(cost_fn)

    def _costs(self, state: State, action: jax.Array, next_state: State) -> jax.Array:
        if callable(self.cost_fn):
            return jnp.asarray(self.cost_fn(state, action, next_state), jnp.float32)
        return jnp.stack([jnp.asarray(fn(state, action, next_state), jnp.float32) for fn in self.cost_fn])

    @functools.cached_property
    def observation_size(self):
        """The observation's last-axis length (a pytree of shapes for dict observations), as
        Brax's ``PipelineEnv.observation_size`` gives it, but from a traced ``reset``: Brax's
        runs the MJX reset eagerly, op by op, which compiles hundreds of programs (Brax's
        wrappers above this one forward to it)."""
        obs = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs
        return obs.shape[-1] if hasattr(obs, "shape") else jax.tree.map(lambda x: x.shape, obs)

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        shape = () if callable(self.cost_fn) else (len(self.cost_fn),)
        return state.replace(info={**state.info, COST_KEY: jnp.zeros(shape, jnp.float32)})

    def step(self, state: State, action: jax.Array) -> State:
        next_state = self.env.step(state, action)
        cost = self._costs(state, action, next_state)
        # A new info dict: Brax envs pass the input state's dict through, and writing into it
        # would also change ``state.info``.
        return next_state.replace(info={**next_state.info, COST_KEY: cost})


# ----- MuJoCo Playground -----


class PlaygroundEnv(Env):
    """A Playground ``MjxEnv`` as an unbatched ``brax.envs.Env``.

    Playground's state carries ``data`` (an ``mjx.Data``) where Brax's carries ``pipeline_state``;
    this renames that one field, so Brax's vmap, episode and auto-reset wrappers (rcpo-jax's
    training stack), ``CostWrapper`` and the cost functions of ``envs.costs`` apply unchanged.
    Playground's ``wrap_for_brax_training`` is the same vmap, episode and auto-reset stack, but
    rcpo-jax puts its final-observation and non-finite wrappers between the episode and the
    auto-reset wrapper, so it builds Brax's.

    ``playground_env`` is the wrapped env; ``episode_length`` and ``action_repeat`` are its
    config's, which rcpo-jax's config must match (``envs.resolve.build_env`` checks them).
    """

    def __init__(self, env):
        from mujoco_playground._src import mjx_env  # heavy, and only once Playground is used

        self.playground_env = env
        self._state_class = mjx_env.State

    def reset(self, rng: jax.Array) -> State:
        return self._to_brax(self.playground_env.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        inner = self._state_class(state.pipeline_state, state.obs, state.reward, state.done, state.metrics, state.info)
        return self._to_brax(self.playground_env.step(inner, action))

    @staticmethod
    def _to_brax(state) -> State:
        return State(state.data, state.obs, state.reward, state.done, state.metrics, state.info)

    @functools.cached_property
    def observation_size(self):
        return self.playground_env.observation_size

    @property
    def action_size(self) -> int:
        return self.playground_env.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        """Seconds per env step (Playground's ``ctrl_dt``)."""
        return self.playground_env.dt

    @property
    def mj_model(self):
        return self.playground_env.mj_model

    @property
    def episode_length(self) -> Optional[int]:
        return _config_value(self.playground_env, "episode_length")

    @property
    def action_repeat(self) -> Optional[int]:
        return _config_value(self.playground_env, "action_repeat")


def _config_value(env, key: str) -> Optional[int]:
    config = getattr(env.unwrapped, "_config", None)
    return int(config[key]) if config is not None and key in config else None


def is_playground_env(env) -> bool:
    """Whether ``env`` is a Playground ``MjxEnv`` (or one of Playground's wrappers), not adapted yet."""
    if not installed():
        return False
    from mujoco_playground._src.mjx_env import MjxEnv

    return isinstance(env, MjxEnv)


def from_playground(
    env, cost: Union[str, CostFn] = "torque", velocity_threshold: Optional[float] = None, planar: bool = False
) -> Env:
    """A Playground env instance as a constrained rcpo-jax env.

    Args:
      env: an unbatched Playground ``MjxEnv`` (e.g. ``mujoco_playground.registry.load(name)``).
      cost: "torque" (mean_i |clip(a_i, -1, 1)| per step, ``costs.torque_cost``), "velocity"
        (1 per step with the whole-body centre of mass faster than ``velocity_threshold`` over
        the step: ``costs.make_velocity_cost`` with ``center_of_mass_xy``) or a jittable
        ``cost_fn(state, action, next_state) -> []`` of the adapted states (whose
        ``pipeline_state`` is the ``mjx.Data``).
      velocity_threshold: the speed limit in m/s, required for "velocity".
      planar: "velocity" on the horizontal speed ``|(vx, vy)|`` instead of the signed ``vx``.

    Returns:
      An unbatched ``brax.envs.Env`` whose ``step`` writes the cost to ``info["cost"]``: train it
      with ``make_train(cfg, env=...)`` and ``RCPOConfig(env="custom", cost_limit=..., constraint=...)``.
    """
    if not is_playground_env(env):
        raise ValueError(f"env: must be a MuJoCo Playground MjxEnv, got {type(env).__name__}")
    if callable(cost):
        fn = cost
    elif cost == "torque":
        fn = torque_cost
    elif cost == "velocity":
        if velocity_threshold is None or not float(velocity_threshold) > 0:
            raise ValueError(f"velocity_threshold: > 0 m/s, needed for cost='velocity'; got {velocity_threshold!r}")
        fn = make_velocity_cost(float(velocity_threshold), center_of_mass_xy, planar)
    else:
        raise ValueError(f"cost: {cost!r}; valid: 'torque', 'velocity' or a cost_fn(state, action, next_state)")
    return CostWrapper(PlaygroundEnv(env), fn)


def load_playground_task(task: str, physics_impl: str = "jax", **config_overrides) -> Env:
    """Playground's DM Control task ``task`` (``playground.DM_CONTROL_TASKS``) adapted by
    ``PlaygroundEnv``, on MJX's ``physics_impl`` ("jax", or Playground's own default "warp": the
    ``[warp]`` extra and a GPU), with ``config_overrides`` over its Playground config (``ctrl_dt``,
    ``sim_dt``, ...). The registry's factory of ``playground:TASK``; ``make`` adds the cost."""
    require_installed(PREFIX + task)
    from mujoco_playground._src import dm_control_suite

    return PlaygroundEnv(dm_control_suite.load(task, config_overrides={**config_overrides, "impl": physics_impl}))
