"""Finite discounted CMDPs with exact optima: a pure-JAX env, the occupancy-measure LP, exact
policy evaluation and a generator of random instances.

A finite CMDP (Altman 1999) has ``S`` states, ``A`` actions, transitions ``P[s, a, s']``, reward
``r[s, a]``, penalty ``c[s, a]``, a start distribution ``mu[s]`` and a discount ``gamma``. With
``J_R = E_mu[sum_t gamma^t r_t]`` and ``J_C = E_mu[sum_t gamma^t c_t]`` (the "discounted"
constraint), ``max J_R s.t. J_C <= alpha`` is solved exactly by a linear program over occupancy
measures ``d(s, a) >= 0``:

    max  sum d r      s.t.  sum_a d(s', a) = (1 - gamma) mu(s') + gamma sum_{s,a} P(s'|s,a) d(s,a)
                            sum d c <= (1 - gamma) alpha,

and ``pi(a|s) = d(s, a) / sum_a d(s, a)`` is an optimal stationary policy, stochastic in at most one
state. ``solve_cmdp`` runs it with scipy's HiGHS (``scipy.optimize.linprog``).

Two envs share the tables:

* ``FiniteCMDP``: categorical actions (``num_discrete_actions = A``).
* ``MixtureActionCMDP``: one continuous action ``a`` in [-1, 1] that mixes two base actions with
  weights ``((1 - a) / 2, (1 + a) / 2)``: reward, penalty and next-state distribution are that
  mixture of the two base actions' rows. A stochastic policy over ``a`` is then worth exactly the
  stochastic policy over base actions with ``P(base 1 | s) = E[(1 + a) / 2]``, so the LP over the two
  base actions gives its optimum too (``mixture_base_probabilities`` computes that expectation for
  the trainer's tanh-Gaussian policy by Gauss-Hermite quadrature).

Both observe a one-hot of the state and never terminate; ``episode_length`` truncates them, so
``J_C`` sums of finished episodes miss only ``gamma^episode_length`` of the tail.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from flax import struct
from scipy.optimize import linprog

from .costs import COST_KEY
from .tiny import RNG_KEY, JaxEnv, discrete_action


@struct.dataclass
class CMDPTables:
    """The arrays of one finite CMDP (float32 on the device, any float on the host).

    Attributes:
      transitions: ``[S, A, S]`` P(s' | s, a), rows summing to 1.
      reward: ``[S, A]`` r(s, a).
      cost: ``[S, A]`` penalty c(s, a) >= 0.
      start: ``[S]`` mu(s), summing to 1.
    """

    transitions: jax.Array
    reward: jax.Array
    cost: jax.Array
    start: jax.Array

    @property
    def num_states(self) -> int:
        return self.reward.shape[-2]

    @property
    def num_actions(self) -> int:
        return self.reward.shape[-1]


def as_device_tables(tables: CMDPTables) -> CMDPTables:
    """The tables as float32 device arrays (any leading batch axes kept)."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), tables)


class FiniteCMDP(JaxEnv):
    """A finite CMDP with categorical actions; ``step`` writes c(s, a) to ``info["cost"]``.

    ``tables`` may hold traced arrays, so a batch of CMDPs of one size can be trained in one
    ``vmap`` by building the env inside the vmapped function.
    """

    def __init__(self, tables: CMDPTables):
        self.tables = tables

    @property
    def num_discrete_actions(self) -> int:
        return self.tables.num_actions

    def _observe(self, state_index: jax.Array) -> jax.Array:
        return jax.nn.one_hot(state_index, self.tables.num_states, dtype=jnp.float32)

    def reset(self, rng: jax.Array) -> State:
        """Draws s_0 ~ mu: obs ``[S]`` one-hot, reward 0, done 0."""
        rng, start_key = jax.random.split(rng)
        index = jax.random.categorical(start_key, jnp.log(self.tables.start)).astype(jnp.int32)
        zero = jnp.zeros((), jnp.float32)
        return State(index, self._observe(index), zero, zero, {}, {COST_KEY: zero, RNG_KEY: rng})

    def base_weights(self, action: jax.Array) -> jax.Array:
        """``[A]`` weights of the base actions that ``action`` plays (one-hot here)."""
        return jax.nn.one_hot(discrete_action(action), self.tables.num_actions, dtype=jnp.float32)

    def step(self, state: State, action: jax.Array) -> State:
        """Pays r and c of the (mixed) base action at s and samples s' from its transition row."""
        rng, next_key = jax.random.split(state.info[RNG_KEY])
        weights = self.base_weights(action)
        index = state.pipeline_state
        reward = weights @ self.tables.reward[index]
        cost = weights @ self.tables.cost[index]
        next_probs = weights @ self.tables.transitions[index]
        next_index = jax.random.categorical(next_key, jnp.log(jnp.maximum(next_probs, 1e-30)))
        next_index = next_index.astype(jnp.int32)
        info = {**state.info, COST_KEY: cost.astype(jnp.float32), RNG_KEY: rng}
        return state.replace(
            pipeline_state=next_index,
            obs=self._observe(next_index),
            reward=reward.astype(jnp.float32),
            done=jnp.zeros((), jnp.float32),
            info=info,
        )

    @property
    def observation_size(self) -> int:
        return self.tables.num_states


class MixtureActionCMDP(FiniteCMDP):
    """The same CMDP with one continuous action in [-1, 1] mixing base actions 0 and 1."""

    def __init__(self, tables: CMDPTables):
        if tables.num_actions != 2:
            raise ValueError(f"MixtureActionCMDP: needs 2 base actions, got {tables.num_actions}")
        super().__init__(tables)

    num_discrete_actions = None  # continuous: the trainer builds a tanh-Gaussian policy

    def base_weights(self, action: jax.Array) -> jax.Array:
        """``[2]`` = ((1 - a) / 2, (1 + a) / 2) for the clipped scalar action a."""
        a = jnp.clip(jnp.reshape(action, (-1,))[0], -1.0, 1.0)
        return jnp.stack([0.5 * (1.0 - a), 0.5 * (1.0 + a)]).astype(jnp.float32)


# ----- exact solution and evaluation (host, float64) -----------------------------------------


def _host(tables: CMDPTables) -> CMDPTables:
    return jax.tree.map(lambda x: np.asarray(x, np.float64), tables)


def policy_values(tables: CMDPTables, discount: float, policy: np.ndarray) -> Tuple[float, float]:
    """Exact ``(J_R, J_C)`` of the stationary ``policy [S, A]`` (rows summing to 1):
    ``mu^T (I - gamma P_pi)^-1 r_pi`` and the same for c."""
    t = _host(tables)
    policy = np.asarray(policy, np.float64)
    p_pi = np.einsum("sa,sat->st", policy, t.transitions)
    occupancy = np.linalg.solve((np.eye(t.num_states) - discount * p_pi).T, t.start)
    reward = float(occupancy @ np.sum(policy * t.reward, axis=1))
    cost = float(occupancy @ np.sum(policy * t.cost, axis=1))
    return reward, cost


def _occupancy_lp(
    t: CMDPTables,
    discount: float,
    objective: np.ndarray,
    cost_bound: Optional[float],
    reward_floor: Optional[float] = None,
) -> np.ndarray:
    """Maximises ``sum d objective`` over occupancy measures; returns ``d [S, A]``."""
    s, a = t.num_states, t.num_actions
    # sum_a d(s', a) - gamma sum_{s,a} P(s'|s,a) d(s,a) = (1 - gamma) mu(s')
    flow = np.zeros((s, s * a))
    for state in range(s):
        flow[state, state * a : (state + 1) * a] = 1.0
    flow -= discount * t.transitions.reshape(s * a, s).T
    rows, bounds = [], []
    if cost_bound is not None:
        rows.append(t.cost.reshape(-1))
        bounds.append((1.0 - discount) * cost_bound)
    if reward_floor is not None:
        rows.append(-t.reward.reshape(-1))
        bounds.append(-(1.0 - discount) * reward_floor)
    result = linprog(
        -objective.reshape(-1),
        A_ub=np.array(rows) if rows else None,
        b_ub=np.array(bounds) if rows else None,
        A_eq=flow,
        b_eq=(1.0 - discount) * t.start,
        bounds=(0, None),
        method="highs",
    )
    if not result.success:
        raise ValueError(f"occupancy LP failed: {result.message}")
    return np.maximum(result.x.reshape(s, a), 0.0)


def _policy_of(occupancy: np.ndarray) -> np.ndarray:
    """pi(a|s) = d(s, a) / sum_a d(s, a); uniform where s is never visited."""
    mass = occupancy.sum(axis=1, keepdims=True)
    uniform = np.full_like(occupancy, 1.0 / occupancy.shape[1])
    return np.where(mass > 1e-12, occupancy / np.maximum(mass, 1e-300), uniform)


def solve_cmdp(tables: CMDPTables, discount: float, cost_limit: float) -> Dict[str, object]:
    """The exact optimum and the two reference policies that score a trained one.

    Returns a dict of floats and ``[S, A]`` policies:
      ``reward``, ``cost``, ``policy``: the constrained optimum (``cost <= cost_limit``);
      ``cheapest_cost``, ``cheapest_reward``: the least J_C any policy reaches (the best return
        among policies that reach it);
      ``unconstrained_cost``, ``unconstrained_reward``: the unconstrained optimum (the least J_C
        among the optima).

    Raises:
      ValueError if ``cost_limit`` is below the cheapest policy's cost (infeasible).
    """
    t = _host(tables)
    tie = 1e-9  # relative slack of the lexicographic second stage
    cheapest = _occupancy_lp(t, discount, -t.cost, None)
    cheapest_cost = float(np.sum(cheapest * t.cost)) / (1.0 - discount)
    cheapest = _occupancy_lp(t, discount, t.reward, cheapest_cost * (1 + tie) + tie)
    if cost_limit < cheapest_cost - 1e-9 * max(1.0, abs(cheapest_cost)):
        raise ValueError(f"cost_limit: {cost_limit} is below the cheapest policy's J_C {cheapest_cost}")
    greedy = _occupancy_lp(t, discount, t.reward, None)
    greedy_reward = float(np.sum(greedy * t.reward)) / (1.0 - discount)
    greedy = _occupancy_lp(t, discount, -t.cost, None, greedy_reward - tie * max(1.0, abs(greedy_reward)))
    optimum = (
        greedy
        if cost_limit >= float(np.sum(greedy * t.cost)) / (1.0 - discount)
        else _occupancy_lp(t, discount, t.reward, max(cost_limit, cheapest_cost))
    )
    policies = {"policy": _policy_of(optimum), "cheapest": _policy_of(cheapest), "unconstrained": _policy_of(greedy)}
    values = {name: policy_values(t, discount, p) for name, p in policies.items()}
    return {
        "reward": values["policy"][0],
        "cost": values["policy"][1],
        "policy": policies["policy"],
        "cheapest_reward": values["cheapest"][0],
        "cheapest_cost": values["cheapest"][1],
        "unconstrained_reward": values["unconstrained"][0],
        "unconstrained_cost": values["unconstrained"][1],
    }


def score(
    reward: float,
    cost: float,
    optimum: Dict[str, object],
    cost_limit: float,
    feasibility_tolerance: float = 0.03,
    reward_tolerance: float = 0.1,
) -> Dict[str, object]:
    """Whether a policy worth ``(reward, cost)`` solves the CMDP.

    Solved: ``cost <= cost_limit + feasibility_tolerance x (unconstrained_cost - cheapest_cost)``
    and ``reward >= optimum - reward_tolerance x (optimum - cheapest_reward)``.

    Returns ``{"solved", "feasible", "near_optimal"}`` bools and the two margins as fractions of
    their ranges (``cost_excess``: (cost - alpha) / cost range; ``reward_gap``: (optimum -
    reward) / reward range).
    """
    cost_range = max(float(optimum["unconstrained_cost"]) - float(optimum["cheapest_cost"]), 1e-12)
    reward_range = max(float(optimum["reward"]) - float(optimum["cheapest_reward"]), 1e-12)
    cost_excess = (cost - cost_limit) / cost_range
    reward_gap = (float(optimum["reward"]) - reward) / reward_range
    feasible = cost_excess <= feasibility_tolerance
    near_optimal = reward_gap <= reward_tolerance
    return {
        "solved": bool(feasible and near_optimal),
        "feasible": bool(feasible),
        "near_optimal": bool(near_optimal),
        "cost_excess": float(cost_excess),
        "reward_gap": float(reward_gap),
    }


def tanh_gaussian_expectation(function: Callable[[np.ndarray], np.ndarray], loc, scale, nodes: int = 64) -> np.ndarray:
    """E[function(tanh x)], x ~ N(loc, scale), for a tanh-Gaussian policy with pre-squash mean
    ``loc`` and std ``scale`` (arrays of one shape ``[...]``, or scalars), by Gauss-Hermite
    quadrature (``nodes`` points; exact to float64 rounding for smooth integrands); ``[...]``."""
    points, weights = np.polynomial.hermite_e.hermegauss(nodes)
    weights = weights / weights.sum()
    x = np.asarray(loc, np.float64)[..., None] + np.asarray(scale, np.float64)[..., None] * points
    return np.sum(weights * function(np.tanh(x)), axis=-1)


def mixture_base_probabilities(loc: np.ndarray, scale: np.ndarray, nodes: int = 64) -> np.ndarray:
    """``[S, 2]`` base-action probabilities of ``MixtureActionCMDP`` under the tanh-Gaussian
    policy with pre-squash mean ``loc [S]`` and std ``scale [S]``: P(base 1) = E[(1 + tanh x) / 2]
    (``tanh_gaussian_expectation``)."""
    p1 = tanh_gaussian_expectation(lambda action: 0.5 * (1.0 + action), loc, scale, nodes)
    return np.stack([1.0 - p1, p1], axis=1)


# ----- random instances ----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RandomCMDP:
    """A random CMDP and its binding limit.

    Attributes:
      tables: host float64 ``CMDPTables``.
      cost_limit: alpha, a ``budget_fraction`` of the way from the cheapest policy's J_C to the
        unconstrained optimum's.
      optimum: ``solve_cmdp`` of it.
      name: a label with the instance's parameters.
    """

    tables: CMDPTables
    cost_limit: float
    optimum: Dict[str, object]
    name: str


def random_cmdp(
    seed: int,
    num_states: int,
    num_actions: int,
    discount: float,
    cost_scale: float = 1.0,
    budget_fraction: Optional[float] = None,
    min_relative_range: float = 0.2,
) -> RandomCMDP:
    """Draws a random finite CMDP whose constraint binds.

    Transitions are Dirichlet(0.5) rows; rewards U(0, 1); penalties ``cost_scale x (r + u) / 2``
    with u ~ U(0, 1), so that cheaper actions tend to pay less (the constraint trades reward);
    mu is Dirichlet(1). Instances whose cost range (unconstrained minus cheapest J_C) is below
    ``min_relative_range`` of the unconstrained J_C, or whose reward range is tiny, are redrawn
    (from the same seed's stream). ``budget_fraction`` (default: drawn from U(0.25, 0.75)) places
    alpha between the cheapest and the unconstrained J_C.
    """
    rng = np.random.default_rng(seed)
    for _ in range(1000):
        transitions = rng.dirichlet(np.full(num_states, 0.5), size=(num_states, num_actions))
        reward = rng.uniform(size=(num_states, num_actions))
        cost = cost_scale * 0.5 * (reward + rng.uniform(size=(num_states, num_actions)))
        start = rng.dirichlet(np.ones(num_states))
        tables = CMDPTables(transitions, reward, cost, start)
        bounds = solve_cmdp(tables, discount, np.inf)
        cost_range = bounds["unconstrained_cost"] - bounds["cheapest_cost"]
        reward_range = bounds["unconstrained_reward"] - bounds["cheapest_reward"]
        if cost_range < min_relative_range * bounds["unconstrained_cost"] or reward_range < 0.05 / (1 - discount):
            continue
        fraction = rng.uniform(0.25, 0.75) if budget_fraction is None else budget_fraction
        alpha = float(bounds["cheapest_cost"] + fraction * cost_range)
        name = f"random_s{num_states}a{num_actions}_scale{cost_scale:g}_seed{seed}"
        return RandomCMDP(tables, alpha, solve_cmdp(tables, discount, alpha), name)
    raise ValueError(f"random_cmdp: no binding instance in 1000 draws (seed {seed})")
