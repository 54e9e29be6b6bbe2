"""Evaluation in the host loop: the policy of the training state (its mode, or samples where
``cfg.deterministic_eval`` is off) on fresh
full-length episodes after each iteration of ``cfg.eval_iterations`` (``runner.run_training``),
the figures Brax (``eval/episode_reward``) and OmniSafe (EpRet, EpCost, EpLen) report a run by.

The evaluations of one run or a sweep's members (vmapped) take a key stream fixed by the seed
and the iteration (``eval_key``), so a resumed run evaluates as the uninterrupted one did.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

import jax
import numpy as np

from rcpo_jax.core import parallel
from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.evaluate import episode_metrics
from rcpo_jax.core.train import PER_CONSTRAINT_METRICS
from rcpo_jax.envs.resolve import make_learner_evaluator  # the config's env built by name where none is given
from rcpo_jax.host.hooks import Row

EVAL_PREFIX = "eval/"
EVAL_RETURN = "eval/episode_reward"
EVAL_J_C = "eval/J_C"
EVAL_LENGTH = "eval/episode_length"
EVAL_METRICS = (
    EVAL_RETURN,
    "eval/episode_reward_std",
    "eval/episode_cost",
    EVAL_LENGTH,
    "eval/avg_episode_length",
    "eval/std_episode_length",
    EVAL_J_C,
    "eval/J_C_std",
    "eval/violation_rate",
)
"""What an evaluation adds to its iteration's row: ``core.evaluate.episode_metrics``'s keys."""
PER_CONSTRAINT_EVAL_METRICS = ("eval/episode_cost", EVAL_J_C, "eval/J_C_std", "eval/violation_rate")
"""The evaluation metrics that are ``[K]``, one per constraint, in a run of K > 1 costs."""
EVAL_STREAM = 0x6576616C
"""``fold_in`` tag that keeps the evaluation keys apart from the training keys of the same seed."""


def is_evaluated(row: Mapping[str, Any]) -> bool:
    """Whether ``row`` holds an evaluation (its episode length: never ``None`` when it does)."""
    return row.get(EVAL_LENGTH) is not None


def eval_key(seed: int, iteration: int) -> np.ndarray:
    """The PRNG key (``[2]`` uint32) of the evaluation after ``iteration`` of the run ``seed``:
    the same in a resumed run, and apart from the training keys."""
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), EVAL_STREAM), iteration)
    return np.asarray(key)


def to_python(value) -> Optional[float]:
    """``value`` as a Python float, ``None`` where it is not finite (how rows hold metrics)."""
    value = float(value)
    return value if math.isfinite(value) else None


def constraint_column(name: str, cost: str) -> str:
    """The row column of metric ``name``'s value for constraint ``cost`` in a run of K > 1 costs
    (``constraint_estimate_torque``, ``eval/J_C_velocity``)."""
    return f"{name}_{cost}"


def row_values(values: Mapping[str, Any], costs: Sequence[str]) -> Row:
    """``{name: float or None}`` of one row's values: a ``[]`` value as it is, a ``[K]`` one
    (one per constraint, K = ``len(costs)`` > 1) as K columns ``constraint_column(name, cost)``."""
    row = {}
    for name, value in values.items():
        value = np.asarray(value)
        if value.ndim:
            row.update({constraint_column(name, cost): to_python(v) for cost, v in zip(costs, value)})
        else:
            row[name] = to_python(value)
    return row


def constraint_values(row: Mapping[str, Any], name: str, costs: Sequence[str]) -> List[Any]:
    """``[K]`` metric ``name``'s values in ``row``, one per cost (``[row[name]]`` for one cost)."""
    if len(costs) == 1:
        return [row.get(name)]
    return [row.get(constraint_column(name, cost)) for cost in costs]


_CONSTRAINT_COLUMNS = (*PER_CONSTRAINT_METRICS, *PER_CONSTRAINT_EVAL_METRICS)
"""The metrics of a run of K > 1 costs that are one column per constraint (``evals.constraint_column``)."""


def constraint_view(metrics: Mapping[str, Any], cost: str) -> Mapping[str, Any]:
    """``metrics`` of a run of several costs as if ``cost`` were its one constraint: each
    per-constraint column ``name_<cost>`` under its metric's own ``name``."""
    view = dict(metrics)
    for name in _CONSTRAINT_COLUMNS:
        if constraint_column(name, cost) in metrics:
            view[name] = metrics[constraint_column(name, cost)]
    return view


def eval_metric_names(costs: Sequence[str]) -> tuple:
    """The columns an evaluation adds to a row of a run of ``costs``: ``EVAL_METRICS``, the
    per-constraint ones once per cost when there are several."""
    if len(costs) == 1:
        return EVAL_METRICS
    split = lambda name: [constraint_column(name, c) for c in costs] if name in PER_CONSTRAINT_EVAL_METRICS else [name]  # noqa: E731
    return tuple(column for name in EVAL_METRICS for column in split(name))


class StateEvaluator:
    """The jitted evaluation of a ``TrainState``'s deployed policy on ``num_episodes`` episodes.

    ``program``: jitted ``(learner, cost_limit [], key [2]) -> {EVAL_METRICS name: []}``, over a
    leading ``[M]`` axis of all three when ``members`` (a sweep's state); ``seeds``: the run's
    seed, or each member's, whose ``eval_key`` stream each evaluation takes. ``dispatch`` starts
    an evaluation without waiting for it (the state may be donated to the next chunk right
    after), ``fetch`` waits for its values.
    """

    def __init__(
        self, program: Callable, seeds: Sequence[int], num_episodes: int, members: bool = False, costs=("cost",)
    ):
        if not seeds or (not members and len(seeds) != 1):
            raise ValueError(f"seeds: one per member (or the run's one), got {list(seeds)!r}")
        self.program, self.seeds, self.num_episodes, self.members = program, tuple(seeds), num_episodes, members
        self.costs = tuple(costs)  # K > 1: the per-constraint metrics are [K], a column each
        self.compiled = None

    def _args(self, state, iteration: int):
        keys = [eval_key(seed, iteration) for seed in self.seeds]
        return state.learner, state.multiplier.cost_limit, np.stack(keys) if self.members else keys[0]

    def compile(self, state) -> float:
        """Compiles the program for ``state``'s shapes (once); returns the seconds it took."""
        if self.compiled is not None:
            return 0.0
        start = time.perf_counter()
        self.compiled = self.program.lower(*self._args(state, 0)).compile()
        return time.perf_counter() - start

    def dispatch(self, state, iteration: int) -> Dict[str, jax.Array]:
        self.compile(state)
        return self.compiled(*self._args(state, iteration))

    def fetch(self, pending: Mapping[str, jax.Array]) -> List[Row]:
        """One ``{name: float or None}`` per member (one for a single run)."""
        values = {name: np.asarray(parallel.host_value(value)) for name, value in pending.items()}
        count = len(self.seeds)
        if len(self.costs) > 1:  # [M, K] or [K] per-constraint values
            per_member = {name: v if self.members else v[None] for name, v in values.items()}
            return [row_values({name: v[i] for name, v in per_member.items()}, self.costs) for i in range(count)]
        return [{name: to_python(np.reshape(v, (count,))[i]) for name, v in values.items()} for i in range(count)]


def make_state_evaluator(
    cfg: RCPOConfig,
    env=None,
    seeds: Optional[Sequence[int]] = None,
    members: bool = False,
    mesh=None,
) -> StateEvaluator:
    """The ``StateEvaluator`` of ``cfg``: ``cfg.num_eval_envs`` episodes of the policy's mode
    (``cfg.deterministic_eval``, as Brax's; else samples), each from its own reset
    until done or ``cfg.episode_length``, on ``env`` (default: built from ``cfg``); with
    ``members``, a sweep's ``[M]`` members at once (vmapped), ``seeds`` each one's (default
    ``(cfg.seed,)``); on a data-parallel ``mesh`` the values come back replicated on it.

    Raises:
      ValueError for a custom env (``cfg.env == "custom"``) without ``env``.
    """
    if env is None and cfg.env == "custom":
        raise ValueError("env: evaluations of a custom env need the env (pass env=..., or num_evals=0)")
    run = make_learner_evaluator(cfg, cfg.num_eval_envs, env, cfg.deterministic_eval)

    def evaluate(learner, cost_limit, key):
        return episode_metrics(run(learner, key), cost_limit)

    program = jax.vmap(evaluate) if members else evaluate
    jitted = jax.jit(program) if mesh is None else jax.jit(program, out_shardings=parallel.replicated(mesh))
    return StateEvaluator(jitted, (cfg.seed,) if seeds is None else seeds, cfg.num_eval_envs, members, cfg.costs)


def policy_name(deterministic: bool) -> str:
    """The policy evaluated, by name: "deterministic" (the mode) or "stochastic" (samples)."""
    return "deterministic" if deterministic else "stochastic"


def final_eval(
    row: Mapping[str, Any], cost_limit, num_episodes: int, policy: str = "deterministic", costs: Sequence[str] = ()
) -> Optional[Dict[str, Any]]:
    """``summary.json``'s ``final_eval`` of an evaluated ``row`` (``None`` if it holds none): the
    return's mean and standard deviation, the summed cost per episode (EpCost), J_C against
    alpha and its ratio, feasibility (eval J_C <= alpha), the episode length, the violation rate
    (episodes whose own J_C exceeds alpha), with OmniSafe's EpRet, EpCost, EpLen beside. With
    K > 1 ``costs`` (``cost_limit`` their K alphas): those of each constraint under
    ``constraints`` (by cost name), feasible where every one is."""
    if not is_evaluated(row):
        return None
    if len(costs) > 1:
        return _final_eval_per_constraint(row, cost_limit, num_episodes, policy, costs)
    j_c = row.get(EVAL_J_C)
    return {
        "iteration": int(row["iteration"]),
        "env_steps": int(row["env_steps"]),
        "num_episodes": num_episodes,
        "policy": policy,
        "return_mean": row.get(EVAL_RETURN),
        "return_std": row.get("eval/episode_reward_std"),
        "episode_cost": row.get("eval/episode_cost"),
        "J_C": j_c,
        "J_C_std": row.get("eval/J_C_std"),
        "cost_limit": cost_limit,
        "J_C_over_alpha": None if j_c is None or cost_limit <= 0 else j_c / cost_limit,
        "feasible": None if j_c is None else bool(j_c <= cost_limit),
        "episode_length": row.get(EVAL_LENGTH),
        "episode_length_std": row.get("eval/std_episode_length"),
        "violation_rate": row.get("eval/violation_rate"),
        "EpRet": row.get(EVAL_RETURN),
        "EpCost": row.get("eval/episode_cost"),
        "EpLen": row.get(EVAL_LENGTH),
    }


def _final_eval_per_constraint(row, cost_limits, num_episodes, policy, costs) -> Dict[str, Any]:
    """``final_eval`` of a run of K > 1 ``costs``: each constraint's from its columns."""
    per = {
        cost: final_eval(
            {**row, **{name: row.get(constraint_column(name, cost)) for name in PER_CONSTRAINT_EVAL_METRICS}},
            alpha,
            num_episodes,
            policy,
        )
        for cost, alpha in zip(costs, cost_limits)
    }
    shared = next(iter(per.values()))
    own = ("episode_cost", "J_C", "J_C_std", "cost_limit", "J_C_over_alpha", "feasible", "violation_rate", "EpCost")
    feasible = [one["feasible"] for one in per.values()]
    return {
        **{k: v for k, v in shared.items() if k not in own},
        "cost_limit": list(cost_limits),
        "feasible": None if None in feasible else all(feasible),
        "constraints": {cost: {k: one[k] for k in own} for cost, one in per.items()},
    }
