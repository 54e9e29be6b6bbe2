#!/usr/bin/env python
"""Lambda dynamics: the paper's Algorithm 1 (its update, one penalized critic) against the default.

For each task, trains ``--seeds`` seeds with each of the two multiplier updates
(``lambda_update`` "paper" with ``critic`` "penalized", at the rate the task's preset carried
for it, and the defaults), each group one vmapped sweep (``rcpo_jax.host.runner.run_sweep``), and reports per
group, averaged over seeds:

  violation_area   sum over iterations of max(0, J_C,k - alpha) x (env steps per iteration) / 1e6:
                   the area above alpha of the J_C curve, in J_C x million env steps;
  max_lambda       the largest multiplier reached (overshoot);
  final_reward     the episode reward averaged over the last 10% of iterations (``sweep.tail_mean``);
  final_cost, final_lambda  J_C and lambda over the same tail.

J_C,k is the estimate that drove lambda at iteration k (the logged ``constraint_estimate``), so
the area measures what the multiplier reacted to, not a separate evaluation.

Tasks (all run on a CPU in minutes):
  bandit       reward a, cost a^2, alpha 0.25: a* = 0.5, lambda* = 1 (the test suite's setting).
  mars_rover   the ``mars_rover_crater`` preset (P(crater) <= 0.05; lambda* = 0.63).

Usage: python -m experiments.lambda_dynamics [--tasks bandit,mars_rover] [--seeds 3]
       python -m experiments.lambda_dynamics --folders float32=DIR bfloat16=DIR2:rcpo_alpha0.12
       (the same figures for the RCPO members of sweep folders, e.g. the Ant `sweep` or `dtype`
       parts of bench/gpu_session.sh; J_C x the env steps of each logged iteration;
       LABEL=DIR1+DIR2 pools the members of several sweeps of one setting, e.g. seeds 0-2 and 3-5)
Writes lambda_dynamics.json and lambda_dynamics.png to --out (default docs/figures).
"""

from __future__ import annotations

import argparse
import io
import json
import pathlib
import tempfile
import time
from typing import Dict, Optional

import numpy as np


from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.presets import load_preset
from rcpo_jax.host.results import load_pooled_sweep, sweep_folders
from rcpo_jax.host.runner import run_sweep
from rcpo_jax.host.sweep import SweepSpec, tail_mean

REPO = pathlib.Path(__file__).resolve().parents[1]


# Task -> (preset, the paper update's settings: the lambda_lr its preset carried for it, as
# experiments/cmdp_suite.py's PAPER_RATES).
TASKS = {
    "bandit": (
        "bandit_square",
        dict(
            lambda_update="paper",
            critic="penalized",
            lambda_lr={"init": 0.02, "kind": "inverse_power", "tau": 300.0, "power": 1.0},
        ),
    ),
    "mars_rover": ("mars_rover_crater", dict(lambda_update="paper", critic="penalized", lambda_lr=0.09)),
}
GROUPS = ("paper", "default")


def summarize(cfg: RCPOConfig, metrics: Dict[str, np.ndarray]) -> Dict[str, object]:
    """Per-member figures from ``run_sweep``'s ``{name: [M, iterations]}`` metrics."""
    steps = np.broadcast_to(cfg.num_timesteps / cfg.num_iterations, metrics["constraint_estimate"].shape)
    return summarize_curves(
        cfg.resolved_cost_limit,
        metrics["constraint_estimate"],
        steps,
        metrics["lagrange_multiplier"],
        metrics["episode_reward"],
    )


def summarize_curves(
    alpha: float, estimate: np.ndarray, steps_per_iteration: np.ndarray, multiplier: np.ndarray, reward: np.ndarray
) -> Dict[str, object]:
    """Per-member figures and their mean/std over members from ``[M, K]`` curves: the J_C
    estimate that drove lambda, the env steps of each iteration, lambda and episode reward."""
    excess = np.nan_to_num(np.maximum(estimate - alpha, 0.0))
    per_member = dict(
        violation_area=(excess * steps_per_iteration).sum(axis=1) / 1e6,
        max_lambda=np.nanmax(multiplier, axis=1),
        final_lambda=[tail_mean(x) for x in multiplier],
        final_reward=[tail_mean(x) for x in reward],
        final_cost=[tail_mean(x) for x in estimate],
    )
    out: Dict[str, object] = {k: [float(x) for x in v] for k, v in per_member.items()}
    out.update({f"{k}_mean": float(np.mean(v)) for k, v in per_member.items()})
    out.update({f"{k}_std": float(np.std(v)) for k, v in per_member.items()})
    return out


def summarize_folder(folder, group: Optional[str] = None) -> Dict[str, object]:
    """The same figures for the RCPO members of a ``train.py`` sweep folder (e.g. the GPU
    session's ``sweep`` part), or for the members of ``group`` (RCPO or a
    fixed-lambda baseline, e.g. ``fixed_lambda0`` for the unconstrained reference); members are
    cut to the iterations all of them logged (a sweep stopped by a time limit). ``folder`` may
    be a list of folders (or ``"DIR+DIR..."``) of one setting over other seeds (e.g. seeds 0-2
    and 3-5 run as two sweeps): ``rcpo_jax.host.results.load_pooled_sweep`` pools their members and
    refuses differing settings or a repeated (group, seed)."""

    folders = sweep_folders(folder)
    _, members, logged = load_pooled_sweep(folders)
    chosen = [
        m for m in members if (m["kind"] == "rcpo" if group is None else m["group"] == group) and m["name"] in logged
    ]
    where = "+".join(str(f) for f in folders)
    if not chosen:
        raise ValueError(f"{where}: no logged {'RCPO member' if group is None else 'member in group ' + group}")
    alphas = {m["cost_limit"] for m in chosen}
    if len(alphas) != 1:
        raise ValueError(f"{where}: RCPO members at several alphas {sorted(alphas)}; pass a group")
    n = min(logged[m["name"]]["env_steps"].size for m in chosen)
    curve = lambda key: np.stack([logged[m["name"]][key][:n] for m in chosen])
    steps = np.diff(curve("env_steps"), axis=1, prepend=0.0)
    out = summarize_curves(
        alphas.pop(), curve("constraint_estimate"), steps, curve("lagrange_multiplier"), curve("episode_reward")
    )
    out.update(members=[m["name"] for m in chosen], iterations=n, env_steps=float(curve("env_steps")[:, -1].min()))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=",".join(TASKS), help=f"comma list of {list(TASKS)}")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", default=str(REPO / "docs" / "figures"))
    parser.add_argument(
        "--folders",
        nargs="+",
        metavar="LABEL=DIR[+DIR...][:GROUP]",
        help="instead of training: summarize the RCPO members of sweep folders "
        "(e.g. float32=DIR bfloat16=DIR2) and print / write "
        "lambda_dynamics_folders.json",
    )
    args = parser.parse_args(argv)
    if args.folders:
        return _summarize_folders(args.folders, pathlib.Path(args.out))
    tasks = [t for t in args.tasks.split(",") if t]
    for task in tasks:
        if task not in TASKS:
            parser.error(f"--tasks: unknown task {task!r}; choose from {list(TASKS)}")
    out_dir = pathlib.Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)

    import jax

    report: Dict[str, object] = dict(
        device=str(jax.devices()[0].device_kind),
        jax=jax.__version__,
        seeds=args.seeds,
        date=time.strftime("%Y-%m-%d"),
        tasks={},
    )
    curves: Dict[str, Dict[str, Dict[str, np.ndarray]]] = {}
    for task in tasks:
        preset, paper = TASKS[task]
        base = RCPOConfig(**load_preset(preset))
        report["tasks"][task] = dict(
            cost_limit=base.resolved_cost_limit, num_timesteps=base.num_timesteps, paper=paper, groups={}
        )
        curves[task] = {}
        for group, cfg in zip(GROUPS, (RCPOConfig(**{**load_preset(preset), **paper}), base)):
            start = time.perf_counter()
            with tempfile.TemporaryDirectory() as tmp:
                result = run_sweep(
                    cfg,
                    SweepSpec(num_seeds=args.seeds),
                    pathlib.Path(tmp),
                    log_every=50,
                    progress="none",
                    tensorboard=False,
                    plots=False,
                    checkpoints=False,
                    stream=io.StringIO(),
                )
            figures = summarize(cfg, result.metrics)
            figures["wall_s"] = time.perf_counter() - start
            report["tasks"][task]["groups"][group] = figures
            curves[task][group] = {
                k: result.metrics[k] for k in ("constraint_estimate", "lagrange_multiplier", "episode_reward")
            }
            print(
                f"{task:10s} {group:10s} {_figures_line(figures)} (alpha {cfg.resolved_cost_limit:g})"
                f"  [{figures['wall_s']:.0f} s]",
                flush=True,
            )
    (out_dir / "lambda_dynamics.json").write_text(json.dumps(report, indent=2) + "\n")
    plot(report, curves, out_dir / "lambda_dynamics.png")
    print(f"wrote {out_dir / 'lambda_dynamics.json'} and {out_dir / 'lambda_dynamics.png'}")
    return 0


def _figures_line(figures: Dict[str, object]) -> str:
    """One group's figures (``summarize_curves``' means and stds) as a line of text."""
    return (
        f"area {figures['violation_area_mean']:.4g} ± {figures['violation_area_std']:.2g}"
        f"  max lambda {figures['max_lambda_mean']:.3g}  final lambda {figures['final_lambda_mean']:.3g}"
        f"  final reward {figures['final_reward_mean']:.4g} ± {figures['final_reward_std']:.2g}"
        f"  final J_C {figures['final_cost_mean']:.4g}"
    )


def _summarize_folders(specs, out_dir: pathlib.Path) -> int:
    report = {}
    for spec in specs:
        label, _, where = spec.partition("=")
        folder, _, group = where.partition(":")
        if not label or not folder:
            raise SystemExit(f"--folders: expected LABEL=DIR[+DIR...][:GROUP], got {spec!r}")
        figures = summarize_folder(folder, group or None)
        report[label] = dict(folder=folder, group=group or None, **figures)
        print(
            f"{label:8s} {_figures_line(figures)}  ({len(figures['members'])} members,"
            f" {figures['env_steps'] / 1e6:.1f}M steps)",
            flush=True,
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "lambda_dynamics_folders.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out_dir / 'lambda_dynamics_folders.json'}")
    return 0


def plot(report, curves, path: pathlib.Path) -> None:
    """One row per task: J_C with the alpha line, lambda; mean over seeds, band = min..max."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(curves)
    fig, axes = plt.subplots(len(tasks), 2, figsize=(10, 3.2 * len(tasks)), squeeze=False)
    for row, task in enumerate(tasks):
        alpha = report["tasks"][task]["cost_limit"]
        for group, color in zip(GROUPS, ("tab:blue", "tab:orange")):
            m = curves[task][group]
            for col, values in enumerate((m["constraint_estimate"], m["lagrange_multiplier"])):
                ax = axes[row, col]
                x = np.arange(values.shape[1])
                ax.plot(x, np.nanmean(values, axis=0), color=color, label=group)
                ax.fill_between(x, np.nanmin(values, axis=0), np.nanmax(values, axis=0), color=color, alpha=0.2)
        axes[row, 0].axhline(alpha, color="k", ls="--", lw=1, label="alpha")
        axes[row, 0].set_title(f"{task}: J_C estimate")
        axes[row, 1].set_title(f"{task}: lambda")
        for ax in axes[row]:
            ax.set_xlabel("iteration")
            ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
