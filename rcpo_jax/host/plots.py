"""PNG plots of RCPO runs and sweeps against env steps, into ``RUN_DIR/plots/`` (the table of
docs/results-tools.md says what each shows). ``plot_run``: ``training.png`` (the four ``PANELS``
in one figure), each panel alone (``reward.png``, ``constraint.png``, ``lambda.png``,
``steps_per_second.png``) and ``eval.png`` when the run evaluated; ``plot_sweep`` (a folder of
``rcpo_jax.host.sweep``): ``sweep.png``, ``pareto.png`` and ``eval.png``. Command: ``rcpo-plot
RUN_DIR [RUN_DIR ...]`` (or ``python -m rcpo_jax.host.plots``) detects which kind each folder is.

Figures are ``matplotlib.figure.Figure`` (Agg, never pyplot): importing this module changes no
global matplotlib state, and needs no display (notebooks and headless CI alike).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
from typing import Dict, List, Mapping, Optional, Sequence, TextIO, Tuple

import numpy as np
import tyro
from typing_extensions import Annotated

from rcpo_jax.host.evals import EVAL_J_C, EVAL_LENGTH, EVAL_RETURN, constraint_column, constraint_view
from rcpo_jax.host.flags import Command, value
from rcpo_jax.host.hooks import Hook, run_command
from rcpo_jax.host.sweep import PER_CONSTRAINT_RESULTS
from rcpo_jax.host.results import MetricsUnreadable, NoMetricsYet, is_sweep, load_metrics, load_sweep

PLOTS_DIR = "plots"
Metrics = Mapping[str, np.ndarray]
PANELS = ("reward", "constraint", "lambda", "steps_per_second")
EVAL_PANELS = ("eval_reward", "eval_constraint")
"""The evaluations' panels (``eval.png``): their mean return, their J_C with the alpha line."""
# Each panel's title, y label and (for a plain curve) the metric it draws.
_PANEL = {
    "reward": ("Episode reward", "mean episode reward", "episode_reward"),
    "constraint": ("Constraint J_C vs alpha", "J_C", "constraint_estimate"),
    "lambda": ("Lagrange multiplier", "lambda (Lagrange multiplier)", "lagrange_multiplier"),
    "steps_per_second": ("Throughput", "env steps / s", None),
    "eval_reward": ("Evaluation: return", "eval return", EVAL_RETURN),
    "eval_constraint": ("Evaluation: J_C vs alpha", "eval J_C", EVAL_J_C),
}


def _figure(rows: int = 1, cols: int = 1, size: Tuple[float, float] = (6.0, 4.0)):
    from matplotlib.figure import Figure  # heavy: matplotlib loads when a figure is drawn

    fig = Figure(figsize=(size[0] * cols, size[1] * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, list(axes.ravel())


def _finite(x: np.ndarray, y) -> Tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, np.float64)
    keep = np.isfinite(x) & np.isfinite(y)
    return x[keep], y[keep]


def steps_per_second(
    env_steps: np.ndarray, wall_time: np.ndarray, steps_this_run: Optional[np.ndarray] = None
) -> Tuple[np.ndarray, np.ndarray]:
    """``(env_steps [K], rate [K])``: env steps/s at the K chunk ends of ``[N]`` per-iteration
    ``env_steps``, ``wall_time`` and ``steps_this_run`` (default ``env_steps``).

    Rows of one chunk share their ``wall_time`` (seconds of training since the start of this
    process's run, compile excluded), so the rate is taken between chunk ends. ``wall_time``
    restarts at 0 when a run is resumed; the first chunk of each segment uses the steps of that
    segment over its own time."""
    env_steps = np.asarray(env_steps, np.float64)
    wall_time = np.asarray(wall_time, np.float64)
    run_steps = env_steps if steps_this_run is None else np.asarray(steps_this_run, np.float64)
    if env_steps.size == 0:
        return env_steps, env_steps
    ends = np.flatnonzero(np.append(wall_time[1:] != wall_time[:-1], True))
    steps, rates = [], []
    prev_wall, prev_steps = 0.0, 0.0
    for i in ends:
        if wall_time[i] < prev_wall or run_steps[i] < prev_steps:  # a resumed segment starts
            prev_wall, prev_steps = 0.0, 0.0
        dt = wall_time[i] - prev_wall
        if dt > 0:
            steps.append(env_steps[i])
            rates.append((run_steps[i] - prev_steps) / dt)
        prev_wall, prev_steps = wall_time[i], run_steps[i]
    return np.array(steps), np.array(rates)


def draw_panel(
    ax,
    panel: str,
    metrics: Metrics,
    label: Optional[str] = None,
    color=None,
    alpha_line: bool = True,
    line_alpha: float = 1.0,
) -> None:
    """Draws one ``PANELS`` or ``EVAL_PANELS`` entry of one run's ``metrics`` (``{name: [N]}``)
    on ``ax``; the evaluation panels mark the evaluated iterations only."""
    if panel not in _PANEL:
        raise ValueError(f"panel: must be one of {PANELS + EVAL_PANELS}, got {panel!r}")
    x = np.asarray(metrics["env_steps"], np.float64)
    style = dict(label=label, color=color, alpha=line_alpha, linewidth=1.3)
    _, ylabel, name = _PANEL[panel]
    if panel == "steps_per_second":
        ax.plot(*steps_per_second(x, metrics["wall_time"], metrics.get("steps_this_run")), marker=".", **style)
        ax.set_ylim(bottom=0)
    elif panel in EVAL_PANELS:  # the evaluated iterations only
        evaluated = np.isfinite(np.asarray(metrics.get(EVAL_LENGTH, np.full(x.shape, np.nan)), np.float64))
        y = np.asarray(metrics.get(name, np.full(x.shape, np.nan)), np.float64)
        ax.plot(*_finite(x[evaluated], y[evaluated]), marker="o", markersize=3, **style)
    elif panel == "constraint":
        ax.plot(*_finite(x, metrics[name]), **{**style, "label": label or "constraint_estimate (drives lambda)"})
        if label is None and "episode_cost" in metrics:  # one run: its completed episodes too
            ax.plot(
                *_finite(x, metrics["episode_cost"]),
                **dict(marker=".", linestyle="none", markersize=3, color="gray", alpha=0.7),
                label="episode_cost (completed episodes)",
            )
    else:
        ax.plot(*_finite(x, metrics[name]), **style)
    if panel in ("constraint", "eval_constraint") and alpha_line and "cost_limit" in metrics:
        # the dashed alpha line, labelled with alpha unless the curve has a label of its own
        limit = np.asarray(metrics["cost_limit"], np.float64)
        ax.plot(
            x,
            limit,
            **dict(linestyle="--", color="crimson" if color is None else color, linewidth=1.0),
            alpha=0.8 * line_alpha,
            label=None if label else f"alpha = {np.nanmax(limit):g}",
        )
    ax.set_ylabel(ylabel)
    ax.set_xlabel("env steps")
    ax.grid(alpha=0.3)


def has_evaluations(metrics: Metrics) -> bool:
    """Whether ``metrics`` hold an evaluation (``eval/`` values at some iteration)."""
    return EVAL_LENGTH in metrics and bool(np.isfinite(np.asarray(metrics[EVAL_LENGTH], np.float64)).any())


def plot_evaluations(member_metrics: Sequence[Tuple[Metrics, Optional[str], object, bool]], title: str):
    """The evaluations' two panels (``EVAL_PANELS``) of one run or of a sweep's members:
    ``(metrics, label, colour, alpha line)`` each. Returns a ``matplotlib.figure.Figure``."""
    fig, axes = _figure(1, 2)
    for metrics, label, color, alpha_line in member_metrics:
        for ax, panel in zip(axes, EVAL_PANELS):
            draw_panel(ax, panel, metrics, label=label, color=color, alpha_line=alpha_line, line_alpha=0.8)
    for ax, panel in zip(axes, EVAL_PANELS):
        ax.set_title(_PANEL[panel][0])
    axes[0 if any(label for _, label, _, _ in member_metrics) else 1].legend(loc="best", fontsize="x-small")
    fig.suptitle(title)
    return fig


def plot_training(metrics: Metrics, title: str = "RCPO"):
    """The four panels of one run in one 2 x 2 ``matplotlib.figure.Figure``, of ``{name: [N]}``
    metrics with ``env_steps``, ``episode_reward``, ``constraint_estimate``, ``cost_limit``,
    ``lagrange_multiplier`` (as ``train`` returns them), optionally ``episode_cost`` and
    ``wall_time`` (without it the throughput panel is left out)."""
    panels = [p for p in PANELS if p != "steps_per_second" or "wall_time" in metrics]
    fig, axes = _figure(2, 2)
    for ax, panel in zip(axes, panels):
        draw_panel(ax, panel, metrics)
        ax.set_title(_PANEL[panel][0])
    for ax in axes[len(panels) :]:
        ax.set_visible(False)
    axes[1].legend(loc="best", fontsize="small")
    fig.suptitle(title)
    return fig


def _run_config(run_dir: pathlib.Path) -> Tuple[str, List[str]]:
    """The figures' title of the run in ``run_dir`` and its cost names (its config's ``cost``, comma-separated)."""
    config = run_dir / "config.json"
    if not config.exists():
        return f"RCPO ({run_dir.name})", [""]
    cfg = json.loads(config.read_text())
    title = f"RCPO {cfg.get('env')}/{cfg.get('cost')} ({run_dir.name})"
    return title, [part.strip() for part in str(cfg.get("cost", "")).split(",")]


def plot_run(run_dir: pathlib.Path, out_dir: Optional[pathlib.Path] = None) -> List[pathlib.Path]:
    """Writes the PNGs (module docstring) of a folder with ``metrics.jsonl`` (or ``metrics.csv``)
    into ``out_dir`` (default ``run_dir/plots``) and returns their paths; a run of several costs
    gets them once per constraint, named ``..._<cost>.png``."""
    run_dir = pathlib.Path(run_dir)
    metrics = load_metrics(run_dir)
    out_dir = pathlib.Path(out_dir) if out_dir else run_dir / PLOTS_DIR
    out_dir.mkdir(parents=True, exist_ok=True)
    title, costs = _run_config(run_dir)
    if len(costs) > 1:
        return [
            path
            for cost in costs
            for path in _plot_metrics(constraint_view(metrics, cost), out_dir, f"{title}: {cost}", f"_{cost}")
        ]
    return _plot_metrics(metrics, out_dir, title)


def _plot_metrics(metrics: Metrics, out_dir: pathlib.Path, title: str, suffix: str = "") -> List[pathlib.Path]:
    """``plot_run``'s PNGs of one constraint's ``metrics``, their names ending in ``suffix``."""
    paths = [out_dir / f"training{suffix}.png"]
    plot_training(metrics, title).savefig(paths[0], dpi=110)
    for panel in PANELS:
        fig, (ax,) = _figure()
        draw_panel(ax, panel, metrics)
        ax.set_title(f"{_PANEL[panel][0]}: {title}", fontsize="medium")
        if panel == "constraint":
            ax.legend(loc="best", fontsize="small")
        path = out_dir / f"{panel}{suffix}.png"
        fig.savefig(path, dpi=110)
        paths.append(path)
    if has_evaluations(metrics):
        paths.append(out_dir / f"eval{suffix}.png")
        plot_evaluations([(metrics, None, None, True)], title).savefig(paths[-1], dpi=110)
    return paths


# ----------------------------------------------------------------------------- sweeps
def pareto_mask(reward: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """``[M]`` bool: members no other member dominates (reward >= and J_C <= theirs, one
    strictly); members with a non-finite reward or cost are never on the front."""
    reward, cost = np.asarray(reward, np.float64), np.asarray(cost, np.float64)
    ok = np.isfinite(reward) & np.isfinite(cost)
    mask = ok.copy()
    for i in np.flatnonzero(ok):
        better = ok & (reward >= reward[i]) & (cost <= cost[i]) & ((reward > reward[i]) | (cost < cost[i]))
        mask[i] = not better.any()
    return mask


def _curves(members: Sequence[Mapping], member_metrics: Mapping[str, Metrics], evaluated: bool = False):
    """``(metrics, label, colour, alpha line)`` of each member with metrics (``evaluated``: with
    evaluations): a colour per setting, its label on its first member only, an alpha line for
    RCPO members only (a baseline's alpha is only its reference)."""
    colors = _group_colors([m["group"] for m in members])
    curves, labelled = [], set()
    for m in members:
        if m["name"] in member_metrics and (not evaluated or has_evaluations(member_metrics[m["name"]])):
            label = None if m["group"] in labelled else m["label"]
            curves.append((member_metrics[m["name"]], label, colors[m["group"]], m["kind"] == "rcpo"))
            labelled.add(m["group"])
    return curves


def _group_colors(groups: Sequence[str]) -> Dict[str, tuple]:
    """One colour per setting: RCPO limits from viridis, fixed-lambda baselines from a grey-red map."""
    from matplotlib import colormaps  # heavy: matplotlib loads when a figure is drawn

    rcpo = [g for g in dict.fromkeys(groups) if g.startswith("rcpo")]
    fixed = [g for g in dict.fromkeys(groups) if not g.startswith("rcpo")]
    colors = {}
    for names, cmap in ((rcpo, colormaps["viridis"]), (fixed, colormaps["autumn"])):
        for i, name in enumerate(names):
            colors[name] = cmap(0.15 + 0.7 * i / max(len(names) - 1, 1))
    return colors


def plot_sweep_training(members: Sequence[Mapping], member_metrics: Mapping[str, Metrics], title: str = "RCPO sweep"):
    """All members' reward, J_C (with every alpha) and lambda curves in one figure, a colour
    per setting (seeds share it), plus the sweep's throughput from the first member's clock."""
    fig, axes = _figure(2, 2)
    for metrics, label, color, alpha_line in _curves(members, member_metrics):
        for ax, panel in zip(axes[:3], PANELS[:3]):
            draw_panel(ax, panel, metrics, label=label, color=color, line_alpha=0.75, alpha_line=alpha_line)
    for ax, panel in zip(axes[:3], PANELS[:3]):
        ax.set_title(_PANEL[panel][0])
    axes[0].legend(loc="best", fontsize="x-small")
    first = next(iter(member_metrics.values()), None)
    if first is not None and "wall_time" in first:
        x = np.asarray(first["env_steps"], np.float64)
        steps, rate = steps_per_second(x, first["wall_time"], first.get("steps_this_run"))
        axes[3].plot(steps, rate * len(member_metrics), marker=".", color="k")
        axes[3].set_ylabel("env steps / s, all members")
        axes[3].set_xlabel("env steps per member")
        axes[3].set_ylim(bottom=0)
        axes[3].grid(alpha=0.3)
        axes[3].set_title(_PANEL["steps_per_second"][0])
    else:
        axes[3].set_visible(False)
    fig.suptitle(title)
    return fig


def _result_column(results: Sequence[Mapping], name: str) -> np.ndarray:
    """``[M]`` floats of a results column (NaN for ``None``); a sweep folder written before the
    evaluations were added names the training figures ``final_reward``, ``final_cost``."""
    old = {"train_episode_reward": "final_reward", "train_J_C": "final_cost"}.get(name)
    values = [r.get(name, r.get(old)) for r in results]
    return np.array([np.nan if v is None else v for v in values], float)


def plot_pareto(results: Sequence[Mapping], title: str = "Final reward vs constraint"):
    """Final return vs final J_C, one point per member (``results`` rows of
    ``rcpo_jax.host.sweep``): the final evaluation's where every member has one, else the
    training figures (the last 10% of iterations); the axes say which.

    RCPO members are circles coloured by alpha with alpha drawn as a dashed vertical line in the
    same colour; fixed-lambda baselines are squares; the non-dominated members are joined.
    """
    fig, (ax,) = _figure(size=(7.0, 5.0))
    colors = _group_colors([r["group"] for r in results])
    evaluated = bool(results) and all(r.get("eval_J_C") is not None for r in results)
    basis = "eval" if evaluated else "training"
    reward = _result_column(results, "eval_return" if evaluated else "train_episode_reward")
    cost = _result_column(results, "eval_J_C" if evaluated else "train_J_C")
    labelled = set()
    for r, y, x in zip(results, reward, cost):
        group = r["group"]
        marker = "o" if r["kind"] == "rcpo" else "s"
        style = dict(color=colors[group], marker=marker, s=40, edgecolor="k", linewidth=0.5, zorder=3)
        ax.scatter([x], [y], label=None if group in labelled else r["label"], **style)
        labelled.add(group)
    for alpha in sorted({r["cost_limit"] for r in results if r["kind"] == "rcpo"}):
        group = next(r["group"] for r in results if r["kind"] == "rcpo" and r["cost_limit"] == alpha)
        ax.axvline(alpha, color=colors[group], linestyle="--", linewidth=1.0, alpha=0.8)
    front = pareto_mask(reward, cost)
    if front.any():
        order = np.argsort(cost[front])
        style = dict(color="0.4", linewidth=1.0, drawstyle="steps-post", zorder=2, label="non-dominated")
        ax.plot(cost[front][order], reward[front][order], **style)
    ax.set_xlabel(f"final {basis} J_C (dashed: alpha)")
    ax.set_ylabel("final eval return" if evaluated else "final training episode reward")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="x-small")
    ax.set_title(title)
    return fig


def plot_sweep(sweep_dir: pathlib.Path, out_dir: Optional[pathlib.Path] = None) -> List[pathlib.Path]:
    """Writes ``sweep.png``, ``pareto.png`` and, where the members were evaluated, ``eval.png``
    for a sweep folder; returns their paths."""
    sweep_dir = pathlib.Path(sweep_dir)
    members, results, member_metrics = load_sweep(sweep_dir)
    out_dir = pathlib.Path(out_dir) if out_dir else sweep_dir / PLOTS_DIR
    out_dir.mkdir(parents=True, exist_ok=True)
    title, costs = _run_config(sweep_dir)
    if len(costs) == 1:
        return _plot_sweep(members, results, member_metrics, out_dir, title)
    paths = []
    for i, cost in enumerate(costs):  # one constraint's view each: its J_C, lambda and alpha
        view = {name: constraint_view(metrics, cost) for name, metrics in member_metrics.items()}
        rows = [_constraint_result(r, cost, i) for r in results]
        paths += _plot_sweep(members, rows, view, out_dir, f"{title}: {cost}", f"_{cost}")
    return paths


def _constraint_result(row: Mapping, cost: str, index: int) -> Dict:
    """A results row of a sweep of several costs as if ``cost`` (the ``index``-th) were its one
    constraint: its columns ``name_<cost>`` under ``name``, its alpha as ``cost_limit``."""
    view = dict(constraint_view(row, cost))
    view.update({name: row.get(constraint_column(name, cost)) for name in PER_CONSTRAINT_RESULTS})
    view["cost_limit"] = row["cost_limit"][index]
    return view


def _plot_sweep(members, results, member_metrics, out_dir: pathlib.Path, title: str, suffix: str = ""):
    """``plot_sweep``'s PNGs of one constraint, their names ending in ``suffix``."""
    paths = [out_dir / f"sweep{suffix}.png"]
    plot_sweep_training(members, member_metrics, title).savefig(paths[0], dpi=110)
    if results:
        paths.append(out_dir / f"pareto{suffix}.png")
        plot_pareto(results, f"Final reward vs constraint: {title}").savefig(paths[1], dpi=110)
    curves = _curves(members, member_metrics, evaluated=True)
    if curves:
        paths.append(out_dir / f"eval{suffix}.png")
        plot_evaluations(curves, f"Evaluations: {title}").savefig(paths[-1], dpi=110)
    return paths


def plot_any(run_dir: pathlib.Path, out_dir: Optional[pathlib.Path] = None) -> List[pathlib.Path]:
    """``plot_sweep`` or ``plot_run``, whichever the folder is."""
    return (plot_sweep if is_sweep(run_dir) else plot_run)(run_dir, out_dir)


class PlotOnEnd(Hook):
    """Writes the run's PNGs when it ends (a plotting error is reported, never raised: the
    training result is already saved)."""

    def __init__(self, stream: Optional[TextIO] = None):
        self.stream = stream

    def on_end(self, ctx, state, summary):
        out = sys.stdout if self.stream is None else self.stream
        try:
            paths = plot_run(ctx.run_dir)
        except Exception as error:  # noqa: BLE001 - plotting must not fail a finished run
            print(f"plots: not written ({type(error).__name__}: {error})", file=out, flush=True)
            return
        print(f"plots: {paths[0].parent}/ ({', '.join(p.name for p in paths)})", file=out, flush=True)


@dataclasses.dataclass(frozen=True)
class PlotFlags:
    run_dirs: Annotated[Tuple[pathlib.Path, ...], tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
    """run or sweep folders written by rcpo-train"""
    out: Annotated[Optional[pathlib.Path], value(pathlib.Path, "DIR")] = None
    """output folder, only with a single RUN_DIR; none: RUN_DIR/plots"""


def build_parser(prog: str = "rcpo-plot") -> Command:
    """The flags of ``rcpo-plot`` (also ``python -m rcpo_jax.host.plots``)."""
    return Command(
        PlotFlags,
        prog,
        "Write PNG plots of RCPO run or sweep folders (into RUN_DIR/plots/).",
        "examples:\n  rcpo-plot runs/bandit\n  rcpo-plot runs/sweep_a runs/sweep_b\n"
        "  rcpo-plot runs/bandit --out figures/bandit",
    )


def main(argv: Optional[List[str]] = None, prog: str = "rcpo-plot") -> int:
    """``rcpo-plot``: returns the exit status (0; 1 for an unreadable metrics log or a folder it
    cannot write; 2 for bad flags or a folder without metrics; 130 / 143 / 129 on SIGINT /
    SIGTERM / SIGHUP), each failure one line on stderr."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if not args.run_dirs:
        parser.error("the following arguments are required: RUN_DIR")
    if args.out and len(args.run_dirs) > 1:
        parser.error("--out: allowed with one RUN_DIR only")
    return run_command(parser.prog, lambda: _plot_each(args, parser))


def _plot_each(args: PlotFlags, parser: Command) -> int:
    for run_dir in args.run_dirs:
        try:
            paths = plot_any(run_dir, args.out)
        except (FileNotFoundError, NoMetricsYet) as error:
            parser.error(str(error))
        except MetricsUnreadable as error:
            print(f"{parser.prog}: error: {error}", file=sys.stderr)
            return 1
        for path in paths:
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(prog="python -m rcpo_jax.host.plots"))
