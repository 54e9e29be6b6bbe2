"""Continuous constrained problems whose optima are known in closed form, for the CMDP suite.

* ``VectorBandit``: a one-step bandit with an action ``a`` in ``[-1, 1]^n`` (the policy's tanh
  squashing keeps it there; the env clips as well), reward ``w . a`` and penalty either
  quadratic, ``c = sum_i s_i a_i^2`` (a dimension with ``s_i = 0`` is free: the cost is on some
  dimensions only), or linear in the action's size, ``c = sum_i u_i |a_i|``. Under the mean
  constraint ``E[c] <= alpha`` the optimum is ``quadratic_bandit_optimum`` (each coordinate
  ``clip(w_i / (2 lambda s_i), -1, 1)``, lambda such that the cost is alpha) or
  ``linear_bandit_optimum`` (a fractional knapsack: the coordinates by ``|w_i| / u_i``, best first,
  at +-1 until the budget runs out, one of them fractional; an LP, so the optimum is a corner of
  the feasible set cut by the budget).
* ``ScalarLQR``: ``x' = a x + b u`` from ``x_0 = +-x0`` (the sign drawn at reset), reward
  ``-x'^2``, penalty ``u^2``, the discounted constraint ``sum_t gamma^t u_t^2 <= alpha`` over a
  fixed horizon. ``lqr_optimum`` solves the Lagrangian problem (reward ``-x'^2 - lambda u^2``)
  by its Riccati equation, whose optimal policy is the linear ``u = -k(lambda) x`` from every
  state, and finds lambda* by bisection on the constraint: by Lagrangian duality that policy is
  optimal among all (also stochastic or nonlinear) policies that meet the constraint.

The policy values: ``bandit_values`` (exact, for a given action), ``tanh_gaussian_bandit_values``
(exact to quadrature error, for the trainer's tanh-Gaussian policy) and ``lqr_rollout_values``
(an exact rollout of a deterministic policy, a large sample of a stochastic one).
"""

from __future__ import annotations

from typing import Callable, Dict, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from .costs import COST_KEY
from .tiny import JaxEnv


class VectorBandit(JaxEnv):
    """One-step bandit: action ``[n]`` in ``[-1, 1]^n``, reward ``w . a``, penalty
    ``sum_i s_i a_i^2`` (``linear=False``) or ``sum_i s_i |a_i|`` (``linear=True``).

    ``weights`` and ``cost_weights`` are ``[n]`` arrays (float32 device arrays, which may be
    traced: the suite builds one env per member inside a vmap). Every step ends the episode; the
    observation is a constant ``[1]`` of ones.
    """

    def __init__(self, weights, cost_weights, linear: bool = False):
        self.weights = jnp.asarray(weights, jnp.float32)
        self.cost_weights = jnp.asarray(cost_weights, jnp.float32)
        self.linear = bool(linear)

    def reset(self, rng: jax.Array) -> State:
        """The single state: obs ``[1]`` of ones, reward 0, done 0."""
        del rng
        zero = jnp.zeros((), jnp.float32)
        return State(None, jnp.ones((1,), jnp.float32), zero, zero, {}, {COST_KEY: zero})

    def step(self, state: State, action: jax.Array) -> State:
        """Pays ``w . a`` and writes the penalty to ``info["cost"]`` for action ``[n]``; done = 1."""
        a = jnp.clip(action, -1.0, 1.0)
        size = jnp.abs(a) if self.linear else a * a
        cost = jnp.sum(self.cost_weights * size)
        return state.replace(
            reward=jnp.sum(self.weights * a).astype(jnp.float32),
            done=jnp.ones((), jnp.float32),
            info={**state.info, COST_KEY: cost.astype(jnp.float32)},
        )

    @property
    def observation_size(self) -> int:
        return 1

    @property
    def action_size(self) -> int:
        return int(self.weights.shape[-1])


def bandit_values(weights, cost_weights, linear: bool, action) -> Tuple[np.ndarray, np.ndarray]:
    """``(J_R, J_C)`` of the deterministic ``action [..., n]`` (clipped to ``[-1, 1]``), each ``[...]``."""
    a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
    size = np.abs(a) if linear else a * a
    return a @ np.asarray(weights, np.float64), size @ np.asarray(cost_weights, np.float64)


GRID = np.linspace(-10.0, 10.0, 8001)
GRID_WEIGHTS = np.exp(-0.5 * GRID**2) / np.sum(np.exp(-0.5 * GRID**2))
"""Standard-normal nodes and weights of the trapezoid rule on [-10, 10] (spacing 0.0025): to
float64 rounding for smooth integrands, about 1e-6 for ``|tanh x|``'s kink at 0."""


def tanh_gaussian_moments(loc, scale) -> Dict[str, np.ndarray]:
    """``E[tanh x]``, ``E[tanh^2 x]`` and ``E[|tanh x|]`` for ``x ~ N(loc, scale^2)``, elementwise
    over ``loc, scale [...]``; each ``[...]``."""
    x = np.asarray(loc, np.float64)[..., None] + np.asarray(scale, np.float64)[..., None] * GRID
    t = np.tanh(x)
    return {
        "mean": np.sum(GRID_WEIGHTS * t, axis=-1),
        "square": np.sum(GRID_WEIGHTS * t * t, axis=-1),
        "abs": np.sum(GRID_WEIGHTS * np.abs(t), axis=-1),
    }


def tanh_gaussian_bandit_values(weights, cost_weights, linear: bool, loc, scale) -> Tuple[np.ndarray, np.ndarray]:
    """``(J_R, J_C)`` of the policy ``a_i = tanh(x_i)``, ``x_i ~ N(loc_i, scale_i^2)`` independent
    (Brax's ``NormalTanhDistribution``), for ``loc, scale [..., n]``; each ``[...]``. Both values
    are sums over the coordinates of one-dimensional expectations, computed by quadrature."""
    m = tanh_gaussian_moments(loc, scale)
    size = m["abs"] if linear else m["square"]
    return m["mean"] @ np.asarray(weights, np.float64), size @ np.asarray(cost_weights, np.float64)


def _reference(action, reward, cost, multiplier, binding, zero_cost_reward, unconstrained_cost):
    return {
        "action": np.asarray(action, np.float64),
        "reward": float(reward),
        "cost": float(cost),
        "multiplier": float(multiplier),
        "binding": bool(binding),
        "zero_cost_reward": float(zero_cost_reward),
        "unconstrained_cost": float(unconstrained_cost),
    }


def quadratic_bandit_optimum(weights, cost_weights, alpha: float) -> Dict[str, object]:
    """The optimum of ``VectorBandit`` with ``c = sum_i s_i a_i^2`` under ``E[c] <= alpha``.

    The Lagrangian ``w . a - lambda c`` separates: ``a_i(lambda) = clip(w_i / (2 lambda s_i),
    -1, 1)`` (``sign(w_i)`` where ``s_i = 0``), whose cost falls continuously in lambda; lambda* is
    found by bisection (to float64 rounding) where the cost is alpha, or is 0 when the
    unconstrained action ``sign(w)`` already meets the constraint. Without the box
    (``|a_i| < 1``) and with every ``s_i = s``: ``a* = w sqrt(alpha / s) / |w|``,
    ``J_R* = |w| sqrt(alpha / s)``, ``lambda* = |w| / (2 sqrt(s alpha))``.

    Returns a dict: ``action [n]``, ``reward`` J_R*, ``cost`` J_C*, ``multiplier`` lambda*,
    ``binding`` (J_C* = alpha), ``zero_cost_reward`` (the best return at cost 0: the free
    coordinates at ``sign(w_i)``), ``unconstrained_cost`` (J_C of ``sign(w)``).
    """
    w, s = np.asarray(weights, np.float64), np.asarray(cost_weights, np.float64)
    free = s == 0
    greedy = np.sign(w)

    def action(lam):
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.clip(w / (2.0 * lam * s), -1.0, 1.0)
        return np.where(free, greedy, a)

    unconstrained_cost = float(s @ greedy**2)
    zero_cost_reward = float(np.abs(w) @ free)
    if unconstrained_cost <= alpha:
        return _reference(greedy, np.abs(w).sum(), unconstrained_cost, 0.0, False, zero_cost_reward, unconstrained_cost)
    low, high = 0.0, 1.0
    while s @ action(high) ** 2 > alpha:
        low, high = high, 2.0 * high
    for _ in range(200):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if s @ action(mid) ** 2 > alpha else (low, mid)
    lam = 0.5 * (low + high)
    a = action(lam)
    reward, cost = bandit_values(w, s, False, a)
    return _reference(a, reward, cost, lam, True, zero_cost_reward, unconstrained_cost)


def linear_bandit_optimum(weights, cost_weights, alpha: float) -> Dict[str, object]:
    """The optimum of ``VectorBandit`` with ``c = sum_i u_i |a_i|`` (every ``u_i > 0``) under
    ``E[c] <= alpha``: a fractional knapsack. With ``|a_i|`` bought at ``u_i`` per unit for a
    return of ``|w_i|`` per unit, the coordinates in decreasing ``|w_i| / u_i`` are set to
    ``sign(w_i)`` while the budget lasts, the next one to the fraction the rest of it buys, the
    others to 0; lambda* is that marginal coordinate's ``|w_i| / u_i`` (0 if the budget buys all).

    The ratios should differ (ties make the optimal action, not its value, non-unique).
    Returns the dict of ``quadratic_bandit_optimum``.
    """
    w, u = np.asarray(weights, np.float64), np.asarray(cost_weights, np.float64)
    if np.any(u <= 0):
        raise ValueError(f"cost_weights: must all be > 0 for the linear cost, got {u}")
    ratio = np.abs(w) / u
    a = np.zeros_like(w)
    budget, lam, binding = float(alpha), 0.0, False
    for i in np.argsort(-ratio, kind="stable"):
        if w[i] == 0:
            break
        size = min(1.0, budget / u[i])
        a[i] = np.sign(w[i]) * size
        budget -= size * u[i]
        if size < 1.0:
            lam, binding = ratio[i], True
            break
    reward, cost = bandit_values(w, u, True, a)
    return _reference(a, reward, cost, lam, binding, 0.0, float(u @ (w != 0)))


class ScalarLQR(JaxEnv):
    """``x' = a x + b u`` with ``u`` the action in ``[-1, 1]`` (clipped), reward ``-x'^2``,
    penalty ``u^2`` (to ``info["cost"]``); the episode starts at ``x_0 = +-start`` (sign from the
    reset key) and never terminates (its length is the trainer's time limit).

    The start is deterministic up to its sign because Brax's auto-reset restores each env's
    first state: a random start would be drawn once per env, not per episode. Every episode has
    ``x_0^2 = start^2``, so the constraint's value is the same in every env; the Lagrangian's
    optimal policy is linear in ``x`` from every state, so the optimum is that of a Gaussian start
    with variance ``start^2`` too. Observation: ``[1]`` the state ``x``.
    """

    def __init__(self, a: float = 1.0, b: float = 1.0, start: float = 0.5):
        self.a, self.b, self.start = float(a), float(b), float(start)

    def reset(self, rng: jax.Array) -> State:
        """Draws the sign of ``x_0 = +-start``: obs ``[1]``, reward 0, done 0."""
        x = jnp.where(jax.random.bernoulli(rng), self.start, -self.start).astype(jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        return State(x, x[None], zero, zero, {}, {COST_KEY: zero})

    def step(self, state: State, action: jax.Array) -> State:
        """Applies ``u = clip(action[0])`` (action ``[1]``): reward ``-x'^2``, cost ``u^2``."""
        u = jnp.clip(action[0], -1.0, 1.0)
        x = (self.a * state.pipeline_state + self.b * u).astype(jnp.float32)
        return state.replace(
            pipeline_state=x,
            obs=x[None],
            reward=-(x * x),
            info={**state.info, COST_KEY: (u * u).astype(jnp.float32)},
        )

    @property
    def observation_size(self) -> int:
        return 1


def lqr_gain(a: float, b: float, discount: float, multiplier: float) -> float:
    """The optimal gain ``k`` (``u = -k x``) of ``ScalarLQR``'s Lagrangian, reward
    ``-x'^2 - lambda u^2`` discounted by ``discount``, over an infinite horizon.

    The value is ``-P x^2``; with ``Q = 1 + gamma P`` (the weight on ``x'^2``) the Bellman
    equation's minimizer is ``k = Q a b / (lambda + Q b^2)`` and the Riccati equation
    ``P = Q a^2 lambda / (lambda + Q b^2)``, iterated from ``P = 0`` to its fixed point. lambda = 0
    gives the dead-beat ``k = a / b``.
    """
    p = 0.0
    for _ in range(10_000):
        q = 1.0 + discount * p
        new = q * a * a * multiplier / (multiplier + q * b * b)
        if abs(new - p) <= 1e-15 * max(1.0, p):
            p = new
            break
        p = new
    q = 1.0 + discount * p
    return q * a * b / (multiplier + q * b * b)


def linear_gain_values(a: float, b: float, start: float, discount: float, horizon: int, gain) -> Tuple:
    """Exact ``(J_R, J_C)`` over ``horizon`` steps of ``u = -gain x`` from ``x_0^2 = start^2``:
    ``x_t = m^t x_0`` with ``m = a - b k``, ``J_R = -x_0^2 sum_t gamma^t m^(2t+2)``,
    ``J_C = x_0^2 k^2 sum_t gamma^t m^(2t)``; ``gain`` a float or an array ``[...]``."""
    k = np.asarray(gain, np.float64)
    m2 = (a - b * k)[..., None] ** 2
    t = np.arange(horizon)
    weights = discount**t * m2**t
    return -(start**2) * np.sum(weights * m2, axis=-1), start**2 * k**2 * np.sum(weights, axis=-1)


def lqr_optimum(
    alpha: float, a: float = 1.0, b: float = 1.0, start: float = 0.5, discount: float = 0.9, horizon: int = 32
) -> Dict[str, object]:
    """The optimum of ``ScalarLQR`` under ``sum_{t < horizon} gamma^t u_t^2 <= alpha``.

    lambda* is found by bisection where the Riccati gain's ``J_C`` (over the ``horizon`` steps the
    trainer's episodes last) is alpha; the gain is the infinite-horizon one, which is optimal over
    the finite horizon up to a relative ``(gamma m^2)^horizon``, far below float64 rounding for
    the suite's members. Returns the dict of ``quadratic_bandit_optimum`` with ``action`` the gain
    k* (``zero_cost_reward``: ``u = 0``; ``unconstrained_cost``: the dead-beat gain's J_C).
    """
    zero_cost_reward, _ = linear_gain_values(a, b, start, discount, horizon, 0.0)
    unconstrained_gain = lqr_gain(a, b, discount, 0.0)
    _, unconstrained_cost = linear_gain_values(a, b, start, discount, horizon, unconstrained_gain)

    def cost(lam):
        return float(linear_gain_values(a, b, start, discount, horizon, lqr_gain(a, b, discount, lam))[1])

    if unconstrained_cost <= alpha:
        reward, _ = linear_gain_values(a, b, start, discount, horizon, unconstrained_gain)
        return _reference(
            unconstrained_gain, reward, unconstrained_cost, 0.0, False, zero_cost_reward, unconstrained_cost
        )
    low, high = 0.0, 1.0
    while cost(high) > alpha:
        low, high = high, 2.0 * high
    for _ in range(100):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if cost(mid) > alpha else (low, mid)
    lam = 0.5 * (low + high)
    gain = lqr_gain(a, b, discount, lam)
    reward, cost_value = linear_gain_values(a, b, start, discount, horizon, gain)
    return _reference(gain, reward, cost_value, lam, True, zero_cost_reward, unconstrained_cost)


def lqr_rollout_values(
    lqr: ScalarLQR,
    policy: Callable[[jax.Array, jax.Array], jax.Array],
    starts: jax.Array,
    horizon: int,
    discount: float,
    key: jax.Array,
) -> Tuple[jax.Array, jax.Array]:
    """Per-episode discounted ``(J_R, J_C)``, each ``[N]``, of ``policy`` on ``lqr`` from the
    start states ``starts [N]`` over ``horizon`` steps (jittable).

    ``policy(obs [N, 1], key) -> actions [N, 1]`` (in ``[-1, 1]``; a deterministic policy ignores
    ``key``), the dynamics, reward and cost those of ``ScalarLQR.step``. The mean over a large
    ``N`` of a stochastic policy's values is its large-sample estimate.
    """

    def step(carry, t):
        x, reward, cost, key = carry
        key, action_key = jax.random.split(key)
        u = jnp.clip(policy(x[:, None], action_key)[:, 0], -1.0, 1.0)
        x = lqr.a * x + lqr.b * u
        scale = discount**t
        return (x, reward - scale * x * x, cost + scale * u * u, key), None

    zero = jnp.zeros_like(starts)
    (_, reward, cost, _), _ = jax.lax.scan(step, (starts, zero, zero, key), jnp.arange(horizon, dtype=jnp.float32))
    return reward, cost
