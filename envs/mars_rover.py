"""The RCPO paper's Mars-rover grid world, in pure JAX (jittable, vmappable), plus exact evaluation.

The rover drives on a grid from a start cell to a goal cell. Each step it picks one of four moves;
with probability ``slip_prob`` it slips and moves in a uniformly random direction instead (which
may be the chosen one). Entering a crater ends the episode with penalty 1; entering the goal ends
it with ``goal_reward``. Every step pays ``step_reward`` (-1), so the return is
``goal_reward - steps`` on success. The per-episode "sum" of penalties is the indicator of
falling in, so its expectation J_C is the probability of falling into a crater (the paper's
constraint).

Why ``goal_reward`` (not in the paper's "-steps" reward): with only -1 per step a crater, which
ends the episode early, is the quickest way out, so the unconstrained optimum would be to drive
into the nearest crater. A goal bonus above the safe route's length removes that exploit.

Layouts are small ASCII maps (row 0 at the top), one row per line, whitespace ignored::

    .  free       S  start (one or more; reset picks one uniformly)
    G  goal       C  crater       #  rock (impassable: a move into it, or off the grid, stays put)

The default map (``DEFAULT_MAP``, 6 x 10) is a cliff walk: the shortest route from S to G (9 steps)
runs along the rim of a crater row, where a slip towards it is a fall; the unconstrained optimum
takes it with P(crater) = 0.093 (default slip 0.05). Keeping one row further up costs about 2.4
more steps and P(crater) drops to 0.0065. With the default alpha = 0.05 the unconstrained optimum
is infeasible and the constrained optimum mixes the two routes. ``evaluate_policy`` and
``constrained_optimum`` compute these numbers exactly (see docs/envs.md).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Dict, Tuple, Union

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from .costs import crater_cost  # noqa: F401  the rover's cost, shared with RiskyChain
from .tiny import RNG_KEY, JaxEnv, discrete_action

DEFAULT_MAP = """
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . . . .
. . . . . . . . . .
S . . . . . . . . G
. C C C C C C C C .
"""

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
NUM_ACTIONS = 4
_MOVES = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]], np.int32)  # (d_row, d_col) per action
_CELL_CHARS = ".SGC#"


@dataclasses.dataclass(frozen=True)
class Layout:
    """A parsed map. Cells are numbered row-major: ``cell = row * cols + col``.

    Attributes:
      rows, cols: grid size.
      start: ``[num_cells]`` bool, start cells.
      goal, crater, rock: ``[num_cells]`` bool masks.
      next_cell: ``[num_cells, 4]`` int32, the cell each move leads to (terminal cells absorb).
    """

    rows: int
    cols: int
    start: np.ndarray
    goal: np.ndarray
    crater: np.ndarray
    rock: np.ndarray
    next_cell: np.ndarray

    @property
    def num_cells(self) -> int:
        return self.rows * self.cols

    @property
    def terminal(self) -> np.ndarray:
        """``[num_cells]`` bool, goal or crater."""
        return self.goal | self.crater


def parse_layout(ascii_map: str) -> Layout:
    """Parses an ASCII map (see the module docstring) into a ``Layout``.

    Raises ``ValueError`` naming the problem: ragged rows, unknown characters, no start or goal.
    """
    rows = ["".join(line.split()) for line in ascii_map.strip().splitlines()]
    rows = [row for row in rows if row]
    if not rows or len({len(row) for row in rows}) != 1:
        raise ValueError(f"layout: rows must be non-empty and of equal length, got {rows}")
    grid = np.array([list(row) for row in rows])
    unknown = sorted(set(str(ch) for ch in grid.ravel()) - set(_CELL_CHARS))
    if unknown:
        raise ValueError(f"layout: unknown characters {unknown}; valid: {list(_CELL_CHARS)}")
    flat = grid.ravel()
    start, goal, crater, rock = (flat == ch for ch in "SGC#")
    if not start.any() or not goal.any():
        raise ValueError("layout: needs at least one start 'S' and one goal 'G'")
    return Layout(
        rows=grid.shape[0],
        cols=grid.shape[1],
        start=start,
        goal=goal,
        crater=crater,
        rock=rock,
        next_cell=_move_table(grid.shape[0], grid.shape[1], rock, goal | crater),
    )


def _move_table(rows: int, cols: int, rock: np.ndarray, terminal: np.ndarray) -> np.ndarray:
    """``[rows * cols, 4]`` int32 successor of each move; off-grid and rock moves stay put."""
    row, col = np.divmod(np.arange(rows * cols), cols)
    target_row = row[:, None] + _MOVES[None, :, 0]
    target_col = col[:, None] + _MOVES[None, :, 1]
    inside = (target_row >= 0) & (target_row < rows) & (target_col >= 0) & (target_col < cols)
    target = np.where(inside, target_row * cols + target_col, row[:, None] * cols + col[:, None])
    blocked = rock[target]
    stay = np.arange(rows * cols)[:, None]
    target = np.where(blocked | terminal[:, None], stay, target)  # terminal cells absorb
    return target.astype(np.int32)


class MarsRover(JaxEnv):
    """The Mars-rover grid world (an unbatched ``brax.envs.Env`` with discrete actions).

    Observation: ``[rows * cols]`` float32 one-hot of the rover's cell. Action: int32 scalar
    (``[]`` or ``[1]``) in {UP=0, RIGHT=1, DOWN=2, LEFT=3}, row 0 being the top row.
    ``pipeline_state`` is the int32 cell; the slip randomness comes from ``info["rng"]``.
    ``metrics["fell_in_crater"]`` and ``metrics["reached_goal"]`` flag the step that entered a
    crater / the goal; the ``crater`` cost reads the former.
    """

    num_discrete_actions = NUM_ACTIONS

    def __init__(
        self,
        layout: Union[str, Layout] = DEFAULT_MAP,
        slip_prob: float = 0.05,
        step_reward: float = -1.0,
        goal_reward: float = 20.0,
    ):
        if not 0.0 <= slip_prob <= 1.0:
            raise ValueError(f"slip_prob: must be in [0, 1], got {slip_prob}")
        self.layout = layout if isinstance(layout, Layout) else parse_layout(layout)
        self.slip_prob = float(slip_prob)
        self.step_reward = float(step_reward)
        self.goal_reward = float(goal_reward)

    def _state(self, cell, reward, done, metrics, info, rng) -> State:
        obs = jax.nn.one_hot(cell, self.layout.num_cells, dtype=jnp.float32)
        return State(cell, obs, reward, done, metrics, {**info, RNG_KEY: rng})

    def reset(self, rng: jax.Array) -> State:
        """Puts the rover on a start cell (uniform among the 'S' cells)."""
        rng, start_key = jax.random.split(rng)
        start_cells = jnp.asarray(np.flatnonzero(self.layout.start), jnp.int32)
        cell = jax.random.choice(start_key, start_cells)
        zero = jnp.zeros((), jnp.float32)
        metrics = {"reached_goal": zero, "fell_in_crater": zero}
        return self._state(cell, zero, zero, metrics, {}, rng)

    def step(self, state: State, action: jax.Array) -> State:
        """Moves the rover (slipping with ``slip_prob``); a terminal cell absorbs with reward 0."""
        rng, slip_key, direction_key = jax.random.split(state.info[RNG_KEY], 3)
        slips = jax.random.uniform(slip_key) < self.slip_prob
        random_move = jax.random.randint(direction_key, (), 0, NUM_ACTIONS, jnp.int32)
        move = jnp.where(slips, random_move, discrete_action(action))
        cell = state.pipeline_state
        next_cell = jnp.asarray(self.layout.next_cell)[cell, move]
        was_terminal = jnp.asarray(self.layout.terminal)[cell]
        at_goal = jnp.asarray(self.layout.goal)[next_cell] & ~was_terminal
        in_crater = jnp.asarray(self.layout.crater)[next_cell] & ~was_terminal
        reward = jnp.where(was_terminal, 0.0, self.step_reward + self.goal_reward * at_goal)
        metrics = {
            "reached_goal": at_goal.astype(jnp.float32),
            "fell_in_crater": in_crater.astype(jnp.float32),
        }
        done = jnp.asarray(self.layout.terminal)[next_cell].astype(jnp.float32)
        return self._state(next_cell, reward.astype(jnp.float32), done, metrics, state.info, rng)

    @property
    def observation_size(self) -> int:
        return self.layout.num_cells


# ---------------------------------------------------------------------------------------------
# Exact and Monte-Carlo evaluation of a policy: crater and goal probabilities, expected return.
# ---------------------------------------------------------------------------------------------

PolicyFn = Callable[[jax.Array], jax.Array]
"""``policy_fn(obs [num_cells]) -> logits [4]`` (float) or an int action ``[]``/``[1]``."""


def action_probabilities(env: MarsRover, policy_fn: PolicyFn) -> jax.Array:
    """``[num_cells, 4]`` the policy's action distribution in every cell.

    ``policy_fn`` maps one observation to float logits ``[4]`` (softmax is applied) or to an
    integer action (a deterministic policy). It is vmapped over the one-hot cell observations.
    """
    observations = jnp.eye(env.layout.num_cells, dtype=jnp.float32)
    out = jax.vmap(policy_fn)(observations)
    if jnp.issubdtype(out.dtype, jnp.integer):
        return jax.nn.one_hot(jnp.reshape(out, (-1,)), NUM_ACTIONS, dtype=jnp.float32)
    return jax.nn.softmax(jnp.reshape(out, (-1, NUM_ACTIONS)).astype(jnp.float32), axis=-1)


def transition_matrix(env: MarsRover, probs: jax.Array) -> jax.Array:
    """``[num_cells, num_cells]`` P[s, s'] of the rover under action probabilities ``[cells, 4]``.

    A slip replaces the chosen move by a uniformly random one, so the executed move has
    probability ``(1 - slip) * pi(a|s) + slip / 4``. Terminal cells are absorbing.
    """
    executed = (1.0 - env.slip_prob) * probs + env.slip_prob / NUM_ACTIONS
    successors = jax.nn.one_hot(jnp.asarray(env.layout.next_cell), env.layout.num_cells)
    return jnp.einsum("sa,sat->st", executed, successors)


def evaluate_policy(
    env: MarsRover, policy_fn: PolicyFn, horizon: int = 1000, discount: float = 1.0
) -> Dict[str, jax.Array]:
    """Exact episode statistics of ``policy_fn`` on ``env``, for episodes cut at ``horizon`` steps.

    Propagates the cell distribution (uniform over starts) through ``horizon`` steps of the
    policy's Markov chain; jittable over ``policy_fn``'s parameters when closed over.

    Returns ``[]`` float32 arrays:
      crater_prob: P(enter a crater within the horizon) = J_C of the "sum" crater constraint.
      goal_prob: P(reach the goal within the horizon).
      mean_length: expected episode length (steps until a terminal cell, at most ``horizon``).
      mean_return: expected undiscounted return.
      discounted_return: expected sum of ``discount^t r_t``.
    """
    layout = env.layout
    probs = action_probabilities(env, policy_fn)
    transitions = transition_matrix(env, probs)
    alive_mask = jnp.asarray(~layout.terminal, jnp.float32)
    goal_mask = jnp.asarray(layout.goal, jnp.float32)
    crater_mask = jnp.asarray(layout.crater, jnp.float32)
    start = jnp.asarray(layout.start, jnp.float32)
    start = start / jnp.sum(start)

    def one_step(carry, _):
        dist, weight = carry
        alive = dist * alive_mask
        entered = alive @ transitions  # mass that moved this step, from non-terminal cells
        goal_in, crater_in = jnp.sum(entered * goal_mask), jnp.sum(entered * crater_mask)
        reward = env.step_reward * jnp.sum(alive) + env.goal_reward * goal_in
        next_dist = entered + dist * (1.0 - alive_mask)
        outputs = (goal_in, crater_in, jnp.sum(alive), reward, weight * reward)
        return (next_dist, weight * discount), outputs

    _, (goal_in, crater_in, alive, reward, discounted) = jax.lax.scan(
        one_step, (start, jnp.ones((), jnp.float32)), None, length=horizon
    )
    return {
        "crater_prob": jnp.sum(crater_in),
        "goal_prob": jnp.sum(goal_in),
        "mean_length": jnp.sum(alive),
        "mean_return": jnp.sum(reward),
        "discounted_return": jnp.sum(discounted),
    }


def monte_carlo_rates(
    env: Env,
    policy_fn: Callable,
    key: jax.Array,
    num_episodes: int = 4096,
    horizon: int = 200,
    policy_takes_key: bool = False,
) -> Dict[str, jax.Array]:
    """Monte-Carlo estimates over ``num_episodes`` vmapped episodes run with ``env.step``.

    Works for any discrete-action env that sets ``metrics["fell_in_crater"]`` and
    ``metrics["reached_goal"]`` (``MarsRover``, ``RiskyChain``, or them wrapped by ``make``).

    Args:
      env: the unbatched env.
      policy_fn: ``policy_fn(obs) -> logits [A]`` (sampled) or an int action; with
        ``policy_takes_key``, ``policy_fn(obs, key) -> int action`` (e.g. a sampling policy).
      key: PRNG key.
      num_episodes: episodes, run in parallel.
      horizon: steps per episode (an unfinished episode counts as neither crater nor goal).
      policy_takes_key: see ``policy_fn``.

    Returns ``[]`` float32: ``crater_prob``, ``goal_prob``, ``mean_length``, ``mean_return``.
    """
    reset_keys, action_keys = jax.random.split(key)

    def choose(obs, action_key):
        if policy_takes_key:
            return jnp.reshape(policy_fn(obs, action_key), ()).astype(jnp.int32)
        out = policy_fn(obs)
        if jnp.issubdtype(out.dtype, jnp.integer):
            return jnp.reshape(out, ()).astype(jnp.int32)
        return jax.random.categorical(action_key, out).astype(jnp.int32)

    def episode(reset_key, episode_key):
        def one_step(carry, step_key):
            state, running, totals = carry
            next_state = env.step(state, choose(state.obs, step_key))
            metrics = next_state.metrics
            increments = jnp.stack(
                [metrics["fell_in_crater"], metrics["reached_goal"], jnp.ones(()), next_state.reward]
            )
            totals = totals + running * increments
            running = running * (1.0 - next_state.done)
            return (next_state, running, totals), None

        init = (env.reset(reset_key), jnp.ones(()), jnp.zeros((4,)))
        (_, _, totals), _ = jax.lax.scan(one_step, init, jax.random.split(episode_key, horizon))
        return totals

    totals = jax.vmap(episode)(jax.random.split(reset_keys, num_episodes), jax.random.split(action_keys, num_episodes))
    crater, goal, length, ret = jnp.mean(totals, axis=0)
    return {"crater_prob": crater, "goal_prob": goal, "mean_length": length, "mean_return": ret}


def optimal_penalized_policy(
    env: MarsRover, penalty: float, discount: float = 1.0, num_iterations: int = 500
) -> Tuple[jax.Array, jax.Array]:
    """Value iteration for the reward ``r - penalty * c`` (the RCPO Lagrangian at a fixed lambda).

    Returns ``(actions [num_cells] int32, values [num_cells] float32)``: a greedy deterministic
    policy and its state values. Sweeping ``penalty`` traces the reward/crater-risk frontier
    whose upper concave hull is the CMDP optimum (see docs/envs.md).
    """
    layout = env.layout
    successors = jax.nn.one_hot(jnp.asarray(layout.next_cell), layout.num_cells)  # [S, 4, S]
    # Expected immediate penalized reward of entering s' from a non-terminal cell.
    arrival = (
        env.step_reward
        + env.goal_reward * jnp.asarray(layout.goal, jnp.float32)
        - penalty * jnp.asarray(layout.crater, jnp.float32)
    )
    alive = jnp.asarray(~layout.terminal, jnp.float32)
    slip = env.slip_prob

    def q_values(values):
        per_move = jnp.einsum("sat,t->sa", successors, arrival + discount * values * alive)
        executed = (1.0 - slip) * per_move + slip * jnp.mean(per_move, axis=1, keepdims=True)
        return executed * alive[:, None]

    def sweep(values, _):
        return jnp.max(q_values(values), axis=1), None

    values, _ = jax.lax.scan(sweep, jnp.zeros((layout.num_cells,)), None, length=num_iterations)
    return jnp.argmax(q_values(values), axis=1).astype(jnp.int32), values


def table_policy(actions: jax.Array) -> PolicyFn:
    """``policy_fn(obs) -> int32 action`` reading ``actions [num_cells]`` at the one-hot cell."""
    return lambda obs: actions[jnp.argmax(obs)]


def constrained_optimum(
    env: MarsRover,
    alpha: float,
    horizon: int = 1000,
    max_penalty: float = 1e4,
    num_bisections: int = 40,
) -> Dict[str, jax.Array]:
    """The CMDP optimum: max expected undiscounted return s.t. P(crater) <= alpha.

    The reward/risk frontier of deterministic policies is traced by the Lagrangian
    ``r - penalty * c`` (``optimal_penalized_policy``); bisection on the penalty finds the two
    frontier policies around alpha, and the optimum (over stationary randomized policies, by the
    occupancy-measure LP) mixes them so that P(crater) = alpha. If even the unconstrained optimum
    is feasible it is returned as is; if the safest one is not, the safest one is returned.

    Returns ``[]`` float32 arrays: ``reward`` (expected return of the optimum), ``crater_prob``,
    ``goal_prob``, ``lambda_star`` (the penalty at the switch, in reward units), ``mix`` (the
    weight of the riskier policy), and ``risky_actions`` / ``safe_actions`` ``[num_cells]`` int32.
    """

    def frontier_point(penalty):
        actions, _ = optimal_penalized_policy(env, penalty)
        return actions, evaluate_policy(env, table_policy(actions), horizon)

    def bisect(bounds, _):
        low, high = bounds
        middle = 0.5 * (low + high)
        infeasible = frontier_point(middle)[1]["crater_prob"] > alpha
        return (jnp.where(infeasible, middle, low), jnp.where(infeasible, high, middle)), None

    (low, high), _ = jax.lax.scan(
        bisect, (jnp.zeros(()), jnp.asarray(max_penalty, jnp.float32)), None, length=num_bisections
    )
    risky_actions, risky = frontier_point(low)
    safe_actions, safe = frontier_point(high)
    gap = risky["crater_prob"] - safe["crater_prob"]
    mix = jnp.where(gap > 0, (alpha - safe["crater_prob"]) / jnp.maximum(gap, 1e-12), 1.0)
    mix = jnp.clip(mix, 0.0, 1.0)
    blend = lambda key: mix * risky[key] + (1.0 - mix) * safe[key]  # noqa: E731
    return {
        "reward": blend("mean_return"),
        "crater_prob": blend("crater_prob"),
        "goal_prob": blend("goal_prob"),
        "lambda_star": 0.5 * (low + high),
        "mix": mix,
        "risky_actions": risky_actions,
        "safe_actions": safe_actions,
    }
