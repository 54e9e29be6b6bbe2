"""Sweeps: whole training runs vmapped together in one compiled program; this module holds the
members, the fan-out hook and the results tables, and runs nothing.

Members = seeds x (RCPO at each cost limit alpha + reward-shaping baselines at each fixed
lambda + the field's Lagrangian baselines, ``--baselines ppo_lag,pid_lag``, at each alpha), the
comparison of the RCPO paper. One ``jax.vmap`` of ``trainer.init`` over the members' keys,
alphas, initial lambdas, ``learn_lambda`` flags and rule indices (``lagrange.MixedRule``, where
members run different multiplier rules) builds a batched state, which ``runner.run_sweep`` trains
with the one host loop (``runner.run_training`` over a ``[members]`` axis); ``SweepLogs`` fans
each chunk's rows out to every member's logs. A member is the single run with the same settings
(``train(PRNGKey(seed), alpha, lambda_init, learn_lambda)`` of the same config, a baseline's with
its ``lambda_update``), up to float reassociation under vmap.

The folder ``runner.run_sweep`` writes (``RUN_DIR``):

  config.json, sweep.json     the base config; the seeds, limits, fixed lambdas and member list
  checkpoints/                all members' stacked state (``checkpoints.CheckpointHook``), for ``--resume RUN_DIR``
  members/NAME/               per member: config.json (RCPOConfig of that member alone), member.json,
                              metrics.jsonl, metrics.csv, tensorboard/, checkpoints/ (its final
                              state: what rcpo-eval reads)
  results.csv, results.json   one row per member (the final evaluation's return, J_C and length,
                              then the training figures, lambda, status); groups.csv: their mean, std over seeds
  summary.json, plots/        timing and throughput; sweep.png, pareto.png, eval.png
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import jax
import numpy as np

from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.lagrange import LAMBDA_UPDATES, describe_reach
from rcpo_jax.host.cpu import trainer_deadlock_warning
from rcpo_jax.host.evals import (
    EVAL_J_C,
    EVAL_LENGTH,
    EVAL_RETURN,
    constraint_column,
    constraint_values,
    constraint_view,
    eval_metric_names,
    final_eval,
    is_evaluated,
    policy_name,
    to_python,
)
from rcpo_jax.host.hooks import Hook, Row, RunContext

MEMBERS_DIR = "members"
TAIL_FRACTION = 0.1
"""The ``train_*`` columns, and a run's training-estimate feasibility, average the last
``TAIL_FRACTION`` of the iterations (at least one)."""
COST_METRIC = "constraint_estimate"
"""The metric the training figures' J_C and feasibility are judged on: each iteration's J_C
estimate."""
# The sweep's progress row: across-member figures of the latest evaluation (``eval/`` names, so
# the progress display keeps them until the next one).
EVAL_FEASIBLE = "eval/feasible_members"
EVAL_RETURN_MIN = "eval/return_min"
EVAL_RETURN_MAX = "eval/return_max"


@dataclasses.dataclass(frozen=True)
class Member:
    """One run of a sweep: ``index`` on the vmapped axis, ``name`` of its folder under
    ``members/`` (``rcpo_alpha0.2_seed1``), ``kind`` ``"rcpo"`` (lambda learned),
    ``"fixed_lambda"`` (reward shaping, lambda held at ``lambda_init``) or a Lagrangian
    baseline's rule (``"ppo_lag"``, ``"pid_lag"``: lambda learned by that rule),
    ``PRNGKey(seed)`` its key, ``cost_limit`` alpha (for a fixed-lambda baseline only the
    reference its violations count against), ``lambda_update`` the multiplier rule it runs
    (``None``: the base config's)."""

    index: int
    name: str
    kind: str
    seed: int
    cost_limit: float
    lambda_init: float
    learn_lambda: bool
    lambda_update: Optional[str] = None

    @property
    def group(self) -> str:
        """The member's setting without the seed (what seeds are averaged over)."""
        return self.name.rsplit("_seed", 1)[0]

    @property
    def label(self) -> str:
        alpha = alpha_text(self.cost_limit, label=True)
        if self.kind == "rcpo":
            return f"RCPO alpha={alpha}"
        if self.kind == "fixed_lambda":
            return f"fixed lambda={self.lambda_init:g}"
        return f"{BASELINE_LABELS.get(self.kind, self.kind)} alpha={alpha}"

    def to_dict(self) -> Dict[str, Any]:
        return {**dataclasses.asdict(self), "group": self.group, "label": self.label}

    def config(self, cfg: RCPOConfig) -> RCPOConfig:
        """The base config with this member's seed, alpha, lambda_0, ``learn_lambda`` and rule."""
        return cfg.replace(
            seed=self.seed,
            cost_limit=self.cost_limit,
            lambda_init=self.lambda_init,
            learn_lambda=self.learn_lambda,
            lambda_update=self.lambda_update or cfg.lambda_update,
        )


def alpha_text(alpha, label: bool = False) -> str:
    """alpha as folder names show it: ``0.1``, or one per cost, ``0.1_0.05``; as a ``label``:
    ``0.1``, or ``(0.1, 0.05)``."""
    if not isinstance(alpha, tuple):
        return f"{alpha:g}"
    parts = [f"{a:g}" for a in alpha]
    return f"({', '.join(parts)})" if label else "_".join(parts)


BASELINE_LABELS = {"ppo_lag": "PPO-Lag", "pid_lag": "PID-Lag"}
"""How the results tables label a Lagrangian baseline (``SweepSpec.baselines``), by its rule."""


def sweep_rules(cfg: RCPOConfig, members: Sequence[Member]) -> Tuple[str, ...]:
    """The multiplier rules of ``members``, the base config's first (index 0): what
    ``rule_index`` indexes (``core.train.make_trainer``'s ``rules``)."""
    return tuple(dict.fromkeys([cfg.lambda_update] + [m.lambda_update or cfg.lambda_update for m in members]))


def init_members(trainer, cfg: RCPOConfig, members: Sequence[Member], rules: Sequence[str]):
    """``trainer.init`` of every member, vmapped: a ``TrainState`` of leading axis ``[M]`` from
    each member's seed, alpha (``[M]``, or ``[M, K]`` for several costs), lambda_0,
    ``learn_lambda`` and the index of its rule in ``rules`` (``sweep_rules``)."""
    import jax.numpy as jnp

    init = [(jnp.float32, "cost_limit"), (jnp.float32, "lambda_init"), (bool, "learn_lambda")]
    values = [jnp.asarray([getattr(m, name) for m in members], dtype) for dtype, name in init]
    values.append(jnp.asarray([rules.index(m.lambda_update or cfg.lambda_update) for m in members], jnp.int32))
    keys = jnp.stack([jax.random.PRNGKey(m.seed) for m in members])
    return jax.jit(jax.vmap(trainer.init))(keys, *values)


MAX_MEMBERS = 10_000
"""Most runs one sweep vmaps: each holds its own envs, networks and optimizer states on the device."""


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What to sweep over: ``num_seeds`` seeds ``cfg.seed, cfg.seed + 1, ...``; ``cost_limits``,
    the alphas of the RCPO members (several costs: a tuple of one per cost each; empty: the
    config's alpha only); ``fixed_lambdas``, the
    lambdas of the reward-shaping baselines (``learn_lambda=False``; empty: none); ``baselines``,
    the multiplier rules (``lambda_update`` names, e.g. ``("ppo_lag", "pid_lag")``) of the
    Lagrangian baselines run beside RCPO at every alpha and seed (empty: none)."""

    num_seeds: int = 1
    cost_limits: Tuple[float, ...] = ()
    fixed_lambdas: Tuple[float, ...] = ()
    baselines: Tuple[str, ...] = ()

    def __post_init__(self):
        # an alpha per member: a number, or (several costs) one per cost
        limits = tuple(
            tuple(float(v) for v in x) if isinstance(x, (tuple, list)) else float(x) for x in self.cost_limits
        )
        object.__setattr__(self, "cost_limits", limits)
        object.__setattr__(self, "fixed_lambdas", tuple(float(x) for x in self.fixed_lambdas))
        object.__setattr__(self, "baselines", tuple(str(x) for x in self.baselines))
        n = self.num_seeds
        if not (isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_MEMBERS):
            raise ValueError(f"num_seeds (--seeds): must be an integer in [1, {MAX_MEMBERS}], got {n!r}")
        alphas = max(1, len(self.cost_limits))
        runs = n * (alphas * (1 + len(self.baselines)) + len(self.fixed_lambdas))
        if runs > MAX_MEMBERS:
            raise ValueError(
                f"a sweep of {n} seeds x ({alphas} alphas x {1 + len(self.baselines)} rules + "
                f"{len(self.fixed_lambdas)} fixed lambdas) = {runs} runs; at most {MAX_MEMBERS} run in one sweep"
            )
        for name in self.baselines:
            if name not in LAMBDA_UPDATES:
                raise ValueError(f"baselines: every rule must be one of {', '.join(LAMBDA_UPDATES)}, got {name!r}")
        if len(set(self.baselines)) != len(self.baselines):
            raise ValueError(f"baselines: rules must be distinct, got {list(self.baselines)}")
        for name, what in (("cost_limits", "alpha"), ("fixed_lambdas", "lambda")):
            values = getattr(self, name)
            for value in values:
                parts = value if isinstance(value, tuple) else (value,)
                if not (parts and all(math.isfinite(v) and v >= 0 for v in parts)):
                    raise ValueError(f"{name}: every {what} must be finite and >= 0, got {value!r}")
            if len(set(values)) != len(values):
                raise ValueError(f"{name}: values must be distinct, got {list(values)}")

    def validate(self, cfg: RCPOConfig) -> None:
        """Checks that depend on the config, before anything compiles: a ValueError naming the
        flag and the allowed range."""
        if cfg.num_devices != 1:
            raise ValueError(
                f"num_devices: a sweep vmaps its runs on one device, so it must be 1, "
                f"got {cfg.num_devices} (run data-parallel training without "
                "--seeds/--cost-limits/--fixed-lambda)"
            )
        if cfg.physics_impl != "jax":
            raise ValueError(
                f"physics_impl: a sweep runs on 'jax' only, got {cfg.physics_impl!r} "
                "(it vmaps whole runs, and Warp's contact buffer would have to be "
                "sized for the envs of all of them)"
            )
        if cfg.seed + self.num_seeds > 2**32:
            raise ValueError(
                f"num_seeds (--seeds): seeds {cfg.seed} to {cfg.seed + self.num_seeds - 1} pass 2**32 - 1, "
                "the largest seed; lower --seed or --seeds"
            )
        k = cfg.num_constraints
        for alpha in self.cost_limits:
            if (len(alpha) if isinstance(alpha, tuple) else 1) != k or (k == 1) != (not isinstance(alpha, tuple)):
                raise ValueError(
                    f"cost_limits (--cost-limits): with {k} costs ({cfg.cost!r}) every alpha is {k} numbers "
                    f"joined by ':' (e.g. {':'.join(['0.1'] * k)}), one per cost, got {alpha!r}"
                )
        if self.cost_limits and not cfg.learn_lambda:
            raise ValueError(
                "cost_limits (--cost-limits): alphas of RCPO members, but learn_lambda "
                "is false, so the sweep has none (drop --cost-limits, or --no-learn-lambda)"
            )
        if self.baselines and not cfg.learn_lambda:
            raise ValueError(
                "baselines (--baselines): Lagrangian baselines learn lambda, but learn_lambda "
                "is false (drop --baselines, or --no-learn-lambda)"
            )
        if cfg.lambda_update in self.baselines:
            raise ValueError(
                f"baselines (--baselines): {cfg.lambda_update!r} is the RCPO members' own rule "
                "(--lambda-update); name only other rules"
            )
        for value in self.fixed_lambdas:
            if value > cfg.lambda_max:
                raise ValueError(
                    f"fixed_lambdas (--fixed-lambda): every lambda must be in [0, "
                    f"lambda_max={cfg.lambda_max:g}] (raise --lambda-max to allow "
                    f"more), got {value:g}"
                )

    def members(self, cfg: RCPOConfig) -> List[Member]:
        """Seed-major list of members: for each seed, RCPO at each alpha, then each fixed-lambda
        baseline, then each Lagrangian baseline at each alpha (``ppo_lag_seed0``; with several
        alphas ``ppo_lag_alpha0.1_seed0``).
        With ``cfg.learn_lambda`` false (a fixed-penalty run) there is no RCPO member: each seed
        runs the baselines, ``fixed_lambdas`` or else ``(cfg.lambda_init,)``."""
        self.validate(cfg)
        limits = (self.cost_limits or (cfg.resolved_cost_limit,)) if cfg.learn_lambda else ()
        baselines = self.fixed_lambdas or (() if cfg.learn_lambda else (cfg.lambda_init,))
        members: List[Member] = []
        for seed in range(cfg.seed, cfg.seed + self.num_seeds):
            for alpha in limits:
                name = f"rcpo_alpha{alpha_text(alpha)}_seed{seed}"
                members.append(Member(len(members), name, "rcpo", seed, alpha, cfg.lambda_init, True))
            for lam in baselines:
                name, alpha = f"fixed_lambda{lam:g}_seed{seed}", cfg.resolved_cost_limit
                members.append(Member(len(members), name, "fixed_lambda", seed, alpha, lam, False))
            for rule in self.baselines:
                for alpha in limits:
                    name = f"{rule}_alpha{alpha_text(alpha)}_seed{seed}" if len(limits) > 1 else f"{rule}_seed{seed}"
                    members.append(Member(len(members), name, rule, seed, alpha, cfg.lambda_init, True, rule))
        return members


def parse_float_list(text: str, name: str, tuples: bool = False) -> Tuple[float, ...]:
    """``"0.1,0.2,0.4"`` -> ``(0.1, 0.2, 0.4)``; with ``tuples`` an item of several numbers
    joined by ':' is their tuple (``"0.1:0.05,0.2:0.05"`` -> ``((0.1, 0.05), (0.2, 0.05))``: one
    alpha per cost); ValueError naming ``name`` for an empty list or a value that is not a number."""
    values = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        try:
            several = tuples and ":" in part
            values.append(tuple(float(v) for v in part.split(":")) if several else float(part))
        except ValueError:
            raise ValueError(f"{name}: expected comma-separated numbers, got {part!r}") from None
    if not values:
        raise ValueError(f"{name}: expected at least one number, got {text!r}")
    return tuple(values)


# ----------------------------------------------------------------------------- results
def tail_length(num_values: int, fraction: float = TAIL_FRACTION) -> int:
    """How many of ``num_values`` per-iteration values the final figures average:
    ``ceil(fraction * num_values)``, at least 1."""
    return max(1, int(math.ceil(fraction * num_values)))


def tail_mean(values: np.ndarray, fraction: float = TAIL_FRACTION) -> Optional[float]:
    """Mean of the finite entries among the last ``tail_length(N)`` of ``[N]`` values; ``None``
    if there are none."""
    values = np.asarray(values, np.float64)
    if values.size == 0:
        return None
    tail = values[-tail_length(values.size, fraction) :]
    tail = tail[np.isfinite(tail)]
    return float(tail.mean()) if tail.size else None


def last_evaluation(metrics: Dict[str, np.ndarray], costs: Sequence[str] = ("cost",)) -> Optional[Row]:
    """The last evaluated row of a member's ``{name: [N]}`` metrics (``evals.EVAL_METRICS``, per
    constraint for several ``costs``; ``iteration``, ``env_steps``; ``None`` where non-finite),
    or ``None`` if it has none."""
    lengths = metrics.get(EVAL_LENGTH)
    done = np.flatnonzero(np.isfinite(lengths)) if lengths is not None else []
    if not len(done):
        return None
    i = int(done[-1])
    row = {name: to_python(metrics[name][i]) for name in eval_metric_names(costs) if name in metrics}
    row["iteration"] = int(metrics["iteration"][i]) if "iteration" in metrics else i + 1  # a sweep starts at 1
    row["env_steps"] = int(metrics["env_steps"][i])
    return row


PER_CONSTRAINT_RESULTS = (
    "eval_J_C",
    "eval_J_C_over_alpha",
    "eval_violation_rate",
    "eval_feasible",
    "train_J_C",
    "train_feasible",
    "final_lambda",
)
"""The results columns that a sweep of several costs has once per constraint (``_<cost>``)."""


def member_result(
    member: Member, metrics: Dict[str, np.ndarray], failure: Optional[str], costs: Sequence[str] = ("cost",)
) -> Row:
    """One row of the results table from a member's ``{name: [N]}`` metrics: its final
    evaluation first (``eval_``; ``None`` without one), then the training figures (``train_``,
    means of the last ``TAIL_FRACTION`` of iterations), the final lambda and its status. With
    several ``costs`` the ``PER_CONSTRAINT_RESULTS`` are one column per constraint
    (``eval_J_C_torque``), ``eval_feasible`` and ``train_feasible`` where every constraint is."""
    if len(costs) > 1:
        return _member_result_per_constraint(member, metrics, failure, costs)
    last = last_evaluation(metrics)
    evaluation = final_eval(last, member.cost_limit, 0) if last is not None else {}
    reward = tail_mean(metrics["episode_reward"])
    cost = tail_mean(metrics[COST_METRIC])
    lam = metrics["lagrange_multiplier"]
    return {
        "member": member.name,
        "group": member.group,
        "label": member.label,
        "kind": member.kind,
        "seed": member.seed,
        "cost_limit": member.cost_limit,
        "lambda_init": member.lambda_init,
        "learn_lambda": member.learn_lambda,
        "eval_return": evaluation.get("return_mean"),
        "eval_return_std": evaluation.get("return_std"),
        "eval_J_C": evaluation.get("J_C"),
        "eval_J_C_over_alpha": evaluation.get("J_C_over_alpha"),
        "eval_episode_length": evaluation.get("episode_length"),
        "eval_violation_rate": evaluation.get("violation_rate"),
        "eval_feasible": evaluation.get("feasible"),
        "train_episode_reward": reward,
        "train_J_C": cost,
        "train_feasible": None if cost is None else bool(cost <= member.cost_limit),
        "final_lambda": float(lam[-1]) if lam.size and np.isfinite(lam[-1]) else None,
        "env_steps": int(metrics["env_steps"][-1]) if metrics["env_steps"].size else 0,
        "status": failure or "ok",
    }


def _member_result_per_constraint(member, metrics, failure, costs) -> Row:
    """``member_result`` of a sweep of several costs: each constraint's from its columns."""
    per = [
        member_result(dataclasses.replace(member, cost_limit=alpha), constraint_view(metrics, cost), failure)
        for cost, alpha in zip(costs, member.cost_limit)
    ]
    row = {**per[0], "cost_limit": list(member.cost_limit), "label": member.label}
    for name in PER_CONSTRAINT_RESULTS:
        del row[name]
        row.update({constraint_column(name, cost): one[name] for cost, one in zip(costs, per)})
    for name in ("eval_feasible", "train_feasible"):
        verdicts = [one[name] for one in per]
        row[name] = None if None in verdicts else all(verdicts)
    return row


# groups.csv's aggregates of a results column over the seeds with a value, in order: a "_std"
# name is the population standard deviation, any other the mean (of booleans: the fraction true).
_GROUP_STATS = (
    ("eval_return", ("eval_return_mean", "eval_return_std")),
    ("eval_J_C", ("eval_J_C_mean", "eval_J_C_std")),
    ("eval_J_C_over_alpha", ("eval_J_C_over_alpha_mean",)),
    ("eval_episode_length", ("eval_episode_length_mean",)),
    ("eval_feasible", ("eval_feasible_fraction",)),
    ("train_episode_reward", ("train_episode_reward_mean", "train_episode_reward_std")),
    ("train_J_C", ("train_J_C_mean", "train_J_C_std")),
    ("final_lambda", ("lambda_mean", "lambda_std")),
    ("train_feasible", ("train_feasible_fraction",)),
)


def group_results(results: Sequence[Row], costs: Sequence[str] = ("cost",)) -> List[Row]:
    """Results aggregated over seeds per setting: means and standard deviations (population,
    over the members with a value), and the fraction of seeds that ended feasible (by their
    final evaluation, and by the training estimate); several ``costs``: each constraint's
    columns too (``eval_J_C_torque_mean``)."""
    groups: Dict[str, List[Row]] = {}
    for row in results:
        groups.setdefault(row["group"], []).append(row)
    out = []
    for name, rows in groups.items():
        first = rows[0]
        row = {"group": name, **{k: first[k] for k in ("label", "kind", "cost_limit", "lambda_init")}}
        row["seeds"] = len(rows)
        for column, names in _group_stats(costs):
            known = [r[column] for r in rows if r[column] is not None]
            for stat in names:
                how = np.std if stat.endswith("_std") else np.mean
                row[stat] = float(how(known)) if known else None
        row["failed"] = sum(r["status"] != "ok" for r in rows)
        out.append(row)
    return out


def _group_stats(costs: Sequence[str]):
    """``_GROUP_STATS`` with a per-constraint column (several ``costs``) once per constraint."""
    if len(costs) == 1:
        return _GROUP_STATS
    stats = []
    for column, names in _GROUP_STATS:
        if column not in PER_CONSTRAINT_RESULTS or column in ("eval_feasible", "train_feasible"):
            stats.append((column, names))
        if column in PER_CONSTRAINT_RESULTS:
            for cost in costs:
                stats.append((constraint_column(column, cost), tuple(constraint_column(n, cost) for n in names)))
    return tuple(stats)


def format_table(rows: Sequence[Row], columns: Sequence[str]) -> str:
    """A fixed-width text table of ``rows`` (floats as ``.4g``, ``None`` as ``n/a``)."""

    def cell(value):
        if value is None:
            return "n/a"
        if isinstance(value, bool):
            return "yes" if value else "no"
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    cells = [[cell(row.get(c)) for c in columns] for row in rows]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in cells]
    return "\n".join(lines)


MEMBER_COLUMNS = tuple(
    "member seed cost_limit lambda_init eval_return eval_J_C eval_J_C_over_alpha eval_episode_length "
    "eval_feasible train_episode_reward train_J_C train_feasible final_lambda status".split()
)
"""The columns of the printed table of members: the final evaluation first."""
GROUP_COLUMNS = tuple(
    "label seeds eval_return_mean eval_return_std eval_J_C_mean eval_J_C_over_alpha_mean "
    "eval_episode_length_mean eval_feasible_fraction train_episode_reward_mean train_J_C_mean "
    "lambda_mean train_feasible_fraction failed".split()
)
"""The columns of the printed table of settings."""


def shown_columns(columns: Sequence[str], rows: Sequence[Row], costs: Sequence[str] = ("cost",)) -> List[str]:
    """``columns`` less the ``eval_`` ones no row has a value in (a sweep without evaluations);
    with several ``costs`` a column rows hold per constraint is shown once per constraint."""
    if len(costs) > 1 and rows:
        columns = [
            part for c in columns for part in ([c] if c in rows[0] else [constraint_column(c, cost) for cost in costs])
        ]
    return [c for c in columns if not c.startswith("eval_") or any(r.get(c) is not None for r in rows)]


def _write_csv(path: pathlib.Path, rows: Sequence[Row]) -> None:
    if not rows:
        path.write_text("")
        return
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows({k: ("" if v is None else v) for k, v in row.items()} for row in rows)


# ----------------------------------------------------------------------------- the fan-out
@dataclasses.dataclass
class SweepResult:
    """What ``runner.run_sweep`` returns: the members, the batched final ``TrainState`` (leaves
    ``[M, ...]``), ``{name: [M, num_iterations]}`` metrics (NaN where not available), the tables
    of ``results.json`` and ``groups.csv``, and ``summary.json``."""

    members: List[Member]
    state: Any
    metrics: Dict[str, np.ndarray]
    results: List[Row]
    groups: List[Row]
    summary: Dict[str, Any]


def write_sweep_files(cfg: RCPOConfig, spec: SweepSpec, members: Sequence[Member], run_dir: pathlib.Path) -> None:
    """The files a sweep writes before it trains: ``config.json``, ``sweep.json`` and each
    member's folder (``config.json``, ``member.json``, an empty ``metrics.jsonl``)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(cfg.to_json() + "\n")
    info = {**dataclasses.asdict(spec), "tail_fraction": TAIL_FRACTION, "members": [m.to_dict() for m in members]}
    (run_dir / "sweep.json").write_text(json.dumps(info, indent=2) + "\n")  # num_seeds, cost_limits, ... first
    for m in members:
        folder = run_dir / MEMBERS_DIR / m.name
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "config.json").write_text(m.config(cfg).to_json() + "\n")
        (folder / "member.json").write_text(json.dumps(m.to_dict(), indent=2) + "\n")
        (folder / "metrics.jsonl").write_text("")


def read_sweep_spec(run_dir: pathlib.Path) -> SweepSpec:
    """The ``SweepSpec`` a sweep folder's ``sweep.json`` records (to resume it)."""
    saved = json.loads((pathlib.Path(run_dir) / "sweep.json").read_text())
    # SweepSpec makes the JSON lists tuples (an alpha of several costs too)
    return SweepSpec(saved["num_seeds"], saved["cost_limits"], saved["fixed_lambdas"], saved.get("baselines", ()))


def sweep_header(members: Sequence[Member]):
    """The progress display's header of a sweep: ``(ctx, start_iteration) -> str``."""

    def header(ctx, start_iteration):
        cfg = ctx.cfg
        reach = (
            f"for an RCPO member, {describe_reach(cfg.multiplier_rule, cfg.num_iterations)}"
            if any(m.learn_lambda for m in members)
            else "every lambda fixed"
        )
        # the members are vmapped: one call steps all of their envs
        warning = trainer_deadlock_warning(ctx.trainer, members=len(members))
        return (
            f"RCPO sweep on {cfg.env}/{cfg.cost}: {len(members)} members vmapped in one jit, "
            f"{cfg.num_iterations} iterations x {cfg.env_steps_per_iteration} env steps each, "
            f"{cfg.num_envs} envs per member ({cfg.resolved_constraint} constraint), "
            f"{reach}, devices={jax.devices()}; compiling ..."
        ) + (f"\n{warning}" if warning else "")

    return header


def sweep_status(num_members: int):
    """The progress display's status of a sweep: ``(ctx, progress_row) -> str``."""

    def status(ctx, row):
        rate = row["steps_this_run"] / max(ctx.train_seconds, 1e-9)
        evaluated = (
            f"eval J_C <= alpha {int(row[EVAL_FEASIBLE])}/{num_members} | "
            f"eval return {row[EVAL_RETURN_MIN]:.4g}..{row[EVAL_RETURN_MAX]:.4g} | "
            if EVAL_FEASIBLE in row
            else ""
        )
        return (
            f"steps/member {int(row['env_steps']):>9d} | {rate:9.0f} steps/s (all) | {evaluated}"
            f"train J_C <= alpha {int(row['feasible'])}/{num_members} | "
            f"lambda {row['lambda_min']:.3g}..{row['lambda_max']:.3g}"
        )

    return status


_ROW_FIELDS = ("iteration", "steps_this_run", "wall_time")  # added to the metrics by the runner


class SweepLogs(Hook):
    """The hook that makes a run over a ``[members]`` axis a sweep: it fans each chunk's
    ``[M][chunk]`` rows out to every member's own hooks (``member_hooks()``, in
    ``members/NAME/``), shows one progress row across the members on the ``progress`` hooks, and
    at the end writes the results tables, each member's ``summary.json`` and (with
    ``save_checkpoints(state [M, ...], member contexts)``) its final state. After ``on_end``:
    ``state``, ``metrics`` (``{name: [M, N]}``), ``results`` and ``groups``."""

    def __init__(
        self,
        members: Sequence[Member],
        progress: Sequence[Hook],
        member_hooks: Callable[[], List[Hook]],
        save_checkpoints: Optional[Callable[[Any, List[RunContext]], None]] = None,
    ):
        self.members, self.progress = list(members), list(progress)
        self.member_hooks, self.save_checkpoints = member_hooks, save_checkpoints
        self.ctxs: List[RunContext] = []
        self.hooks: List[List[Hook]] = []
        self.rows: List[List[Row]] = []
        self.state, self.metrics = None, {}
        self.results: List[Row] = []
        self.groups: List[Row] = []

    def on_start(self, ctx, state):
        self.costs = ctx.cfg.costs  # several: each constraint's figures in its own columns
        self.ctxs = [
            RunContext(m.config(ctx.cfg), ctx.run_dir / MEMBERS_DIR / m.name, ctx.trainer) for m in self.members
        ]
        self.hooks = [self.member_hooks() for _ in self.members]
        # A resumed sweep's results cover every iteration: the rows logged before its checkpoint too.
        resumed = int(np.max(np.asarray(state.iteration))) > 0
        self.rows = [_logged_rows(c.run_dir / "metrics.jsonl") if resumed else [] for c in self.ctxs]
        self._each("on_start", ctx, state)

    def _each(self, method: str, ctx, arg) -> None:
        """``method(ctx, arg)`` of the progress hooks, then of every member's hooks in its own context."""
        for hook in self.progress:
            getattr(hook, method)(ctx, arg)
        for member_ctx, hooks in zip(self.ctxs, self.hooks):
            for hook in hooks:
                getattr(hook, method)(member_ctx, arg)

    def on_chunk(self, ctx, state, rows):
        last_rows = []
        for m, member_ctx, hooks, member_rows in zip(self.members, self.ctxs, self.hooks, rows):
            member_ctx.compile_seconds, member_ctx.train_seconds = ctx.compile_seconds, ctx.train_seconds
            member_ctx.eval_seconds = ctx.eval_seconds
            self.rows[m.index].extend(member_rows)
            for hook in hooks:
                hook.on_chunk(member_ctx, None, member_rows)
            last_rows.append(member_rows[-1])
        for hook in self.progress:  # state: donated to the next chunk already
            hook.on_chunk(ctx, None, [_progress_row(last_rows, self.members, self.costs)])

    def on_failure(self, ctx, error):
        self._each("on_failure", ctx, error)

    def on_end(self, ctx, state, summary):
        self.state = state
        # Every name any row holds: evaluated rows carry more than the others.
        names = [k for k in dict.fromkeys(k for rows in self.rows for row in rows for k in row) if k not in _ROW_FIELDS]
        self.metrics = {
            k: np.array([[np.nan if r.get(k) is None else r[k] for r in rows] for rows in self.rows], np.float64)
            for k in names
        }  # [M, N]
        self.results = [
            member_result(m, {k: v[m.index] for k, v in self.metrics.items()}, ctx.failures[m.index], self.costs)
            for m in self.members
        ]
        self.groups = group_results(self.results, self.costs)
        run_dir = ctx.run_dir
        (run_dir / "results.json").write_text(json.dumps(self.results, indent=2) + "\n")
        _write_csv(run_dir / "results.csv", self.results)
        _write_csv(run_dir / "groups.csv", self.groups)
        for hook in self.progress:
            hook.on_end(ctx, state, summary)
        if self.save_checkpoints is not None:
            self.save_checkpoints(state, self.ctxs)
        for m, member_ctx, hooks in zip(self.members, self.ctxs, self.hooks):
            last = last_evaluation({k: v[m.index] for k, v in self.metrics.items()}, self.costs)
            episodes, policy = member_ctx.cfg.num_eval_envs, policy_name(member_ctx.cfg.deterministic_eval)
            member_summary = {
                "final": {k: to_python(v[m.index, -1]) for k, v in self.metrics.items()},
                "final_eval": None if last is None else final_eval(last, m.cost_limit, episodes, policy, self.costs),
                "result": self.results[m.index],
                **summary,
            }
            (member_ctx.run_dir / "summary.json").write_text(json.dumps(member_summary, indent=2) + "\n")
            for hook in hooks:
                hook.on_end(member_ctx, None, member_summary)


def _logged_rows(path: pathlib.Path) -> List[Row]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _progress_row(last_rows: Sequence[Row], members: Sequence[Member], costs: Sequence[str] = ("cost",)) -> Row:
    """The row the sweep's progress display shows: shared counters plus across-member figures
    (several ``costs``: a member is feasible where every constraint is; lambda spans them all)."""

    def feasible(name: str) -> int:
        count = 0
        for r, m in zip(last_rows, members):
            values = constraint_values(r, name, costs)
            alphas = m.cost_limit if isinstance(m.cost_limit, tuple) else (m.cost_limit,)
            count += None not in values and all(v <= a for v, a in zip(values, alphas))
        return count

    def span(name: str, per_constraint: bool = False):
        values = [
            v for r in last_rows for v in (constraint_values(r, name, costs) if per_constraint else [r.get(name)])
        ]
        values = [v for v in values if v is not None]
        return (min(values), max(values)) if values else (float("nan"), float("nan"))

    first = last_rows[0]
    row = {k: first[k] for k in ("iteration", "env_steps")}
    row["steps_this_run"] = first["steps_this_run"] * len(members)
    row["feasible"] = feasible("constraint_estimate")
    row["lambda_min"], row["lambda_max"] = span("lagrange_multiplier", per_constraint=True)
    if is_evaluated(first):  # the members are evaluated together
        row[EVAL_FEASIBLE] = feasible(EVAL_J_C)
        row[EVAL_RETURN_MIN], row[EVAL_RETURN_MAX] = span(EVAL_RETURN)
    return row
