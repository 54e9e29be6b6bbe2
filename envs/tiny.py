"""Tiny pure-JAX constrained environments with known optima, for the test suite.

They follow the ``brax.envs.Env`` interface so the trainer runs on them exactly as on MJX envs:

* ``ConstrainedBandit``: continuous one-step bandit, ``pipeline_state`` is ``None``.
* ``PairBandit``: its two-action version with two costs (two constraints at once).
* ``RiskyChain``: discrete-action chain with a risky shortcut (``num_discrete_actions = 2``); its
  ``pipeline_state`` is the int32 cell index and its PRNG key lives in ``info["rng"]``.

``JaxEnv`` is the base of these and of the other pure-JAX envs (``finite_cmdp``, ``mars_rover``,
``closed_form``): the ``Env`` properties they share.
"""

from __future__ import annotations

from typing import Dict

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

RNG_KEY = "rng"
"""``state.info`` key of the PRNG key a stochastic env consumes in ``step``.

Kept in ``info`` (not in ``pipeline_state``) because Brax's ``AutoResetWrapper`` restores the
first ``pipeline_state`` on reset but carries ``info`` over, so episodes stay independent.
"""


class JaxEnv(Env):
    """A pure-JAX ``brax.envs.Env``: backend ``"jax"`` and, unless a subclass says otherwise, one
    action dimension; a subclass gives ``reset``, ``step`` and ``observation_size``."""

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "jax"


class ConstrainedBandit(JaxEnv):
    """One-step continuous bandit: reward r = a, penalty c = a^2, action a in [-1, 1].

    With the constraint E[c] <= alpha the best feasible deterministic action is a* = sqrt(alpha);
    without the constraint the optimum is a = 1. Every step ends the episode.
    """

    def reset(self, rng: jax.Array) -> State:
        """Returns the single state: obs ``[1]`` of ones, reward 0, done 0."""
        del rng
        return State(
            pipeline_state=None,
            obs=jnp.ones((1,), jnp.float32),
            reward=jnp.zeros((), jnp.float32),
            done=jnp.zeros((), jnp.float32),
            metrics={},
            info={},
        )

    def step(self, state: State, action: jax.Array) -> State:
        """Pays reward ``a`` for action ``[1]``; the episode ends (done = 1)."""
        a = jnp.clip(action[0], -1.0, 1.0)
        return state.replace(reward=a.astype(jnp.float32), done=jnp.ones((), jnp.float32))

    @property
    def observation_size(self) -> int:
        return 1


def squared_action_cost(state, action: jax.Array, next_state) -> jax.Array:
    """``[]`` penalty ``a^2`` of the bandit's (clipped) scalar action."""
    del state, next_state
    a = jnp.clip(action[0], -1.0, 1.0)
    return (a * a).astype(jnp.float32)


class PairBandit(ConstrainedBandit):
    """One-step bandit of two constraints: action ``[2]`` in [-1, 1]^2, reward a_0 + a_1,
    penalties c_0 = a_0^2 and c_1 = a_1^2 (``square_cost``, index 0 and 1).

    Under E[c_i] <= alpha_i (both binding) the best feasible deterministic action is
    a*_i = sqrt(alpha_i), with KKT multipliers lambda*_i = 1 / (2 sqrt(alpha_i))
    (``pair_bandit_optimum``). Every step ends the episode.
    """

    @property
    def action_size(self) -> int:
        return 2

    def step(self, state: State, action: jax.Array) -> State:
        """Pays ``a_0 + a_1`` for action ``[2]``; the episode ends (done = 1)."""
        a = jnp.clip(action, -1.0, 1.0)
        return state.replace(reward=jnp.sum(a).astype(jnp.float32), done=jnp.ones((), jnp.float32))


def square_cost(state, action: jax.Array, next_state, *, index: int) -> jax.Array:
    """``[]`` penalty ``a_index^2`` of the (clipped) action ``[n]``; ``index`` bound with
    ``functools.partial``."""
    del state, next_state
    a = jnp.clip(action[index], -1.0, 1.0)
    return (a * a).astype(jnp.float32)


def pair_bandit_optimum(alphas) -> Dict[str, np.ndarray]:
    """``PairBandit``'s constrained optimum under E[a_i^2] <= alpha_i (alpha_i < 1, both
    binding): ``action`` a*_i = sqrt(alpha_i), ``multiplier`` lambda*_i = 1 / (2 sqrt(alpha_i))
    (d(a_0 + a_1)/da_i = lambda_i d(a_i^2)/da_i), ``reward`` sum_i a*_i; ``[2]`` arrays."""
    action = np.sqrt(np.asarray(alphas, np.float64))
    return {"action": action, "multiplier": 1.0 / (2.0 * action), "reward": np.sum(action)}


def discrete_action(action: jax.Array) -> jax.Array:
    """The int32 scalar index of a discrete action given as ``[]`` or ``[1]`` (any int/float dtype)."""
    return jnp.reshape(jnp.asarray(action), ()).astype(jnp.int32)


WALK, JUMP = 0, 1


class RiskyChain(JaxEnv):
    """A chain whose safe route takes ``chain_length`` steps, with a risky one-step shortcut.

    Cells ``0 .. chain_length-1`` are the safe route (the episode starts at 0); cell
    ``chain_length`` is the goal and ``chain_length + 1`` the crater, both terminal. Actions:
    ``WALK`` (0) advances one cell; ``JUMP`` (1), from the start only, lands on the goal with
    probability ``1 - jump_risk`` and in the crater otherwise (elsewhere it walks). Every step pays
    ``-1``, arriving at the goal pays ``goal_reward`` more (so that falling into the crater, which
    ends the episode early, never beats reaching the goal); the crater step costs 1.

    With the per-episode "sum" constraint, J_C = P(crater) = p * jump_risk for the policy that
    jumps with probability p at the start, and J_R is linear in p: ``risky_chain_optimum`` gives
    the optimal feasible p* = min(1, alpha / jump_risk) (when jumping pays) in closed form.

    Defaults (3 cells, risk 0.2, bonus 8): V_walk = 5, V_jump = 5.4 undiscounted, so with alpha = 0.1
    the optimum jumps with p* = 0.5 (J_R = 5.2); the multiplier at the switch is small
    (lambda* = (V_jump - V_walk) / jump_risk = 2.0 undiscounted, 3.9 at discount 0.97), so a
    short run can reach it.

    Observation: ``[chain_length + 2]`` one-hot of the cell. Action: int32 scalar in {0, 1}.
    """

    num_discrete_actions = 2

    def __init__(self, chain_length: int = 3, jump_risk: float = 0.2, goal_reward: float = 8.0):
        if chain_length < 2:
            raise ValueError(f"chain_length: must be >= 2, got {chain_length}")
        if not 0.0 <= jump_risk <= 1.0:
            raise ValueError(f"jump_risk: must be in [0, 1], got {jump_risk}")
        self.chain_length = int(chain_length)
        self.jump_risk = float(jump_risk)
        self.goal_reward = float(goal_reward)

    @property
    def goal(self) -> int:
        return self.chain_length

    @property
    def crater(self) -> int:
        return self.chain_length + 1

    def _state(self, cell, reward, done, rng, metrics: Dict[str, jax.Array], info) -> State:
        obs = jax.nn.one_hot(cell, self.chain_length + 2, dtype=jnp.float32)
        return State(cell, obs, reward, done, metrics, {**info, RNG_KEY: rng})

    def reset(self, rng: jax.Array) -> State:
        """Starts at cell 0: obs ``[chain_length + 2]``, reward 0, done 0."""
        zero = jnp.zeros((), jnp.float32)
        metrics = {"reached_goal": zero, "fell_in_crater": zero}
        return self._state(jnp.zeros((), jnp.int32), zero, zero, rng, metrics, {})

    def step(self, state: State, action: jax.Array) -> State:
        """Applies the int32 scalar ``action`` (``[]`` or ``[1]``) from ``state``."""
        rng, jump_key = jax.random.split(state.info[RNG_KEY])
        cell = state.pipeline_state
        jumps = (discrete_action(action) == JUMP) & (cell == 0)
        lands = jax.random.uniform(jump_key) >= self.jump_risk
        jump_to = jnp.where(lands, self.goal, self.crater)
        next_cell = jnp.where(jumps, jump_to, cell + 1).astype(jnp.int32)
        at_goal = (next_cell == self.goal).astype(jnp.float32)
        in_crater = (next_cell == self.crater).astype(jnp.float32)
        reward = -1.0 + self.goal_reward * at_goal
        metrics = {"reached_goal": at_goal, "fell_in_crater": in_crater}
        done = jnp.maximum(at_goal, in_crater)
        return self._state(next_cell, reward.astype(jnp.float32), done, rng, metrics, state.info)

    @property
    def observation_size(self) -> int:
        return self.chain_length + 2


def risky_chain_optimum(
    chain_length: int = 3,
    jump_risk: float = 0.2,
    goal_reward: float = 8.0,
    alpha: float = 0.1,
    discount: float = 1.0,
) -> Dict[str, float]:
    """The optimal feasible policy of ``RiskyChain`` under P(crater) <= alpha, in closed form.

    Only the start state has a choice, so a policy is p = P(jump at the start). Returns (with
    ``discount`` applied to the reward; the constraint is the undiscounted crater probability):

    * ``p_jump``: p* = min(1, alpha / jump_risk) if jumping has the higher value, else 0;
    * ``reward``: J_R(p*) = (1 - p*) V_walk + p* V_jump;
    * ``cost``: J_C(p*) = p* jump_risk;
    * ``walk_value`` V_walk = -sum_{t<n} discount^t + discount^(n-1) goal_reward and
      ``jump_value`` V_jump = -1 + (1 - jump_risk) goal_reward.
    """
    n = chain_length
    walk_value = -sum(discount**t for t in range(n)) + discount ** (n - 1) * goal_reward
    jump_value = -1.0 + (1.0 - jump_risk) * goal_reward
    if jump_value > walk_value:
        p_jump = 1.0 if jump_risk <= alpha else alpha / jump_risk
    else:
        p_jump = 0.0
    return {
        "p_jump": p_jump,
        "reward": (1.0 - p_jump) * walk_value + p_jump * jump_value,
        "cost": p_jump * jump_risk,
        "walk_value": walk_value,
        "jump_value": jump_value,
    }
