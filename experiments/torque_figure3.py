#!/usr/bin/env python
"""The paper's Figure 3 from sweep folders: RCPO vs fixed-lambda reward shaping under the torque
constraint, per task (issue 7).

Each input folder is one ``train.py --seeds N --fixed-lambda ...`` sweep of one task (what
``bench/gpu_session.sh OUT torque:TASK`` runs on the GPU and archives as ``torque_TASK.tgz``).
The folders are read with ``rcpo_jax.host.results.load_sweep`` (``sweep.json`` and each member's
metrics), not ``results.json``, so a sweep stopped by its time limit still reports the iterations
it logged (its ``env_steps`` column says how far it got).

Per group (a setting, averaged over its seeds): final reward, final J_C (both
``sweep.tail_mean``: the last 10% of iterations) and final lambda, as ``group_results`` computes
them, plus:

  feasible      mean final J_C <= alpha + 2 x its standard error over seeds ("within noise");
  best_feasible_fixed  the fixed-lambda group (lambda > 0) with the highest mean reward among the
                feasible ones; RCPO succeeds if it is feasible and its mean reward is at least that
                group's mean reward minus 2 standard errors of the difference.
  outcome       "clear" when that holds without the noise allowances too (mean J_C <= alpha and
                mean reward >= the best feasible fixed lambda's), "within noise" when it holds
                only with them, or when RCPO's reward is unknown (no episode ended); with 3
                seeds and one diverged seed the allowances are wide, so read ``seeds_feasible``
                beside it. "fails" otherwise.

Usage: python -m experiments.torque_figure3 DIR [DIR...] [--out docs/figures] [--name torque_figure3]
(``DIR+DIR`` for one task pools sweeps of the same settings over other seeds, ``load_sweep``;
a single run's folder counts as a one-member sweep, so resumable runs pool too.)
Writes NAME.json (every group and member row) and NAME.png (rows: reward, J_C with the alpha
line, lambda; one column per task; mean over seeds, shaded min-max).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
from typing import Dict, List, Optional

import numpy as np


from rcpo_jax.host.results import load_pooled_sweep, sweep_folders
from rcpo_jax.host.sweep import Member, group_results, member_result

REPO = pathlib.Path(__file__).resolve().parents[1]

# The training figures of ``group_results`` (the last 10% of iterations) under this figure's names.
TRAINING_NAMES = {
    "train_episode_reward_mean": "reward_mean",
    "train_episode_reward_std": "reward_std",
    "train_J_C_mean": "cost_mean",
    "train_J_C_std": "cost_std",
    "train_feasible_fraction": "feasible_fraction",
}
# The curves ``member_result`` and the plot read; a member that logged nothing gets them empty.
NO_ROWS = {name: np.zeros(0) for name in ("episode_reward", "constraint_estimate", "lagrange_multiplier", "env_steps")}


def load_sweep(folder) -> Dict[str, object]:
    """One task's sweep: its config, members with their metrics and result rows, and groups.

    ``folder`` may be ``"DIR+DIR..."`` (or a list of folders): sweeps of the same settings over
    other seeds, pooled into one task by ``rcpo_jax.host.results.load_pooled_sweep`` (their configs
    must agree except for the seed, and no (group, seed) may appear twice)."""
    folders = sweep_folders(folder)
    config, entries, logged = load_pooled_sweep(folders)
    if not config:
        raise ValueError(f"{'+'.join(map(str, folders))}: no config.json (the task, cost and alpha are read from it)")
    fields = set(Member.__dataclass_fields__)
    members = [Member(**{k: v for k, v in entry.items() if k in fields}) for entry in entries]
    curves = {m.name: logged.get(m.name, NO_ROWS) for m in members}
    rows = [member_result(m, curves[m.name], None if m.name in logged else "no iterations logged") for m in members]
    groups = [{**g, **{ours: g[name] for name, ours in TRAINING_NAMES.items()}} for g in group_results(rows)]
    for group in groups:
        of_group = [r for r in rows if r["group"] == group["group"]]
        n = sum(r["train_J_C"] is not None for r in of_group)
        sem = group["cost_std"] / math.sqrt(n) if n and group["cost_std"] is not None else 0.0
        group["cost_sem"] = sem
        group["reward_sem"] = group["reward_std"] / math.sqrt(n) if n and group["reward_std"] is not None else None
        group["feasible"] = (
            None if group["cost_mean"] is None else bool(group["cost_mean"] <= group["cost_limit"] + 2 * sem)
        )
        group["env_steps"] = min(r["env_steps"] for r in of_group)
    return dict(
        task=config["env"],
        cost=config["cost"],
        alpha=config["cost_limit"],
        config=config,
        members=members,
        rows=rows,
        groups=groups,
        curves=curves,
        folder="+".join(str(f) for f in folders),
    )


def verdict(groups: List[Dict[str, object]]) -> Dict[str, object]:
    """Issue 7's success test for one task (see the module docstring)."""
    rcpo = [g for g in groups if g["kind"] == "rcpo"]
    fixed = [
        g
        for g in groups
        if g["kind"] == "fixed_lambda" and g["lambda_init"] > 0 and g["feasible"] and g["reward_mean"] is not None
    ]
    best = max(fixed, key=lambda g: g["reward_mean"], default=None)
    out = {
        "best_feasible_fixed": best["group"] if best else None,
        "best_feasible_fixed_reward": best["reward_mean"] if best else None,
    }
    for g in rcpo:
        if best is None or g["reward_mean"] is None:
            beats = None
        else:
            slack = 2 * math.hypot(g["reward_sem"] or 0.0, best["reward_sem"] or 0.0)
            beats = bool(g["reward_mean"] >= best["reward_mean"] - slack)
        success = bool(g["feasible"] and beats is not False)
        # "clear": the same test without the allowances (an unknown reward is never clear)
        clear = (
            g["cost_mean"] is not None
            and g["cost_mean"] <= g["cost_limit"]
            and (best is None or beats is True and g["reward_mean"] >= best["reward_mean"])
        )
        seeds_feasible = round(g["feasible_fraction"] * g["seeds"]) if g["feasible_fraction"] is not None else None
        out[g["group"]] = {
            "feasible": g["feasible"],
            "reward_at_least_best_feasible_fixed": beats,
            "success": success,
            "outcome": ("clear" if clear else "within noise") if success else "fails",
            "seeds_feasible": f"{seeds_feasible}/{g['seeds']}",
        }
    return out


def plot(tasks: List[Dict[str, object]], path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, len(tasks), figsize=(3.6 * len(tasks), 8.5), squeeze=False)
    for col, task in enumerate(tasks):
        by_group: Dict[str, List[str]] = {}
        for m in task["members"]:
            by_group.setdefault(m.group, []).append(m.name)
        for g_index, (group, names) in enumerate(by_group.items()):
            n = min(task["curves"][name]["env_steps"].size for name in names)
            if n == 0:
                continue
            steps = task["curves"][names[0]]["env_steps"][:n] / 1e6
            label = task["groups"][[g["group"] for g in task["groups"]].index(group)]["label"]
            style = dict(color=f"C{g_index}", lw=2.2 if group.startswith("rcpo") else 1.2)
            for row, key in enumerate(("episode_reward", "constraint_estimate", "lagrange_multiplier")):
                values = np.stack([task["curves"][name][key][:n] for name in names])
                ax = axes[row, col]
                ax.plot(steps, values.mean(0), label=label if row == 0 else None, **style)
                ax.fill_between(steps, values.min(0), values.max(0), color=style["color"], alpha=0.15)
        axes[1, col].axhline(task["alpha"], color="k", ls="--", lw=1, label="alpha")
        axes[0, col].set_title(f"{task['task']} ({task['cost']}, alpha {task['alpha']:g})")
        axes[2, col].set_yscale("symlog", linthresh=0.1)
        axes[2, col].set_xlabel("env steps (M)")
    for row, name in enumerate(("episode reward", "J_C", "lambda")):
        axes[row, 0].set_ylabel(name)
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fmt(value: Optional[float], digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def folders_parser(description: str, default_name: str) -> argparse.ArgumentParser:
    """The command line of the scripts that read sweep folders: ``DIR [DIR...] [--out DIR]
    [--name NAME]`` (outputs go to ``OUT/NAME.*``)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument(
        "folders",
        nargs="+",
        metavar="DIR[+DIR...]",
        help="one sweep folder per task; DIR+DIR pools sweeps of other seeds",
    )
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "docs" / "figures")
    parser.add_argument("--name", default=default_name)
    return parser


def main(argv=None) -> int:
    args = folders_parser(__doc__.splitlines()[0], "torque_figure3").parse_args(argv)
    tasks = [load_sweep(folder) for folder in args.folders]
    args.out.mkdir(parents=True, exist_ok=True)
    report = []
    for task in tasks:
        task["verdict"] = verdict(task["groups"])
        print(f"\n{task['task']} / {task['cost']} (alpha {task['alpha']:g}), {task['folder']}")
        print(f"{'group':<22}{'seeds':>6}{'env steps':>12}{'reward':>18}{'J_C':>18}{'lambda':>10}{'feasible':>10}")
        for g in task["groups"]:
            print(
                f"{g['group']:<22}{g['seeds']:>6}{g['env_steps']:>12}"
                f"{_fmt(g['reward_mean'], 4) + ' +- ' + _fmt(g['reward_std'], 2):>18}"
                f"{_fmt(g['cost_mean']) + ' +- ' + _fmt(g['cost_std'], 2):>18}"
                f"{_fmt(g['lambda_mean']):>10}{str(g['feasible']):>10}"
            )
        print("verdict:", json.dumps(task["verdict"]))
        report.append({k: task[k] for k in ("task", "cost", "alpha", "config", "rows", "groups", "verdict", "folder")})
    (args.out / f"{args.name}.json").write_text(json.dumps(report, indent=2) + "\n")
    plot(tasks, args.out / f"{args.name}.png")
    print(f"\nwrote {args.out / (args.name + '.json')} and {args.out / (args.name + '.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
