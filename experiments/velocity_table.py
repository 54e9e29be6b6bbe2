#!/usr/bin/env python
"""Issue 7's Safety-Gymnasium velocity table: RCPO's final reward and cost per task beside the
published PyTorch numbers, with the wall-clock time each sweep took here.

Each input folder is one ``train.py --preset TASK_velocity --seeds N`` sweep (what
``bench/gpu_session.sh OUT velocity:TASK`` runs and archives as ``velocity_TASK.tgz``; plain
``velocity`` is Ant's), or a single run of the preset (``--resume`` continues those, not
sweeps), ``DIR+DIR`` pooling seeds. Folders are read as ``experiments/torque_figure3.py`` reads
them (so a sweep cut by its time limit reports what it logged). Per task and RCPO group:

  reward, cost  mean ± std over seeds of the last 10% of iterations (``sweep.tail_mean``); the
                cost is J_C, the episode's summed velocity cost (limit 25 per 1000 steps);
  feasible      mean cost <= limit + 2 standard errors over seeds;
  env steps     per member, as far as the slowest member logged;
  wall s        the sweep's elapsed time at its last logged iteration (its members train in one
                jit, so this is the time for all seeds together, compile included).

A run whose config predates ``stagger_episodes`` (or turned it off) ran with every env's episode
in lockstep: in a task that never terminates its rollout J_C estimate spikes once per episode, so
a 10% tail can miss the spike (docs/results.md). Its row says so (``lockstep_episodes``) and the
table marks its cost "(lockstep)".

The published figures are OmniSafe's benchmark table at 1e7 steps, cost limit 25 (PyTorch,
MuJoCo proper, CPU envs; ``../shared/reference/anchors.md``). Brax/MJX models differ from
Gymnasium's (rewards, masses, reset noise), so they are a reference point, not a like-for-like
target.

Usage: python -m experiments.velocity_table DIR [DIR...] [--out docs/results] [--name velocity]
Prints a Markdown table and writes NAME.json.
"""

from __future__ import annotations

import json
import pathlib
import sys
from typing import Dict, List, Optional

from . import torque_figure3 as figure3


# OmniSafe benchmark, 1e7 steps, cost limit 25: (reward, cost) per algorithm (anchors.md).
PUBLISHED = {
    "ant": {"RCPO": (3140, 12.3), "PPO-Lag": (3262, 12.1), "CPO": (3099, 14.1)},
    "halfcheetah": {"RCPO": (2441, 9.0), "PPO-Lag": (2946, 3.4), "CPO": (2786, 4.7)},
    "hopper": {"RCPO": (1429, 11.1), "PPO-Lag": (962, 14.0), "CPO": (1714, 13.4)},
    "humanoid": {"RCPO": (6287, 19.5), "PPO-Lag": (6624, 5.9), "CPO": (6465, 0.2)},
    "walker2d": {"RCPO": (3064, 3.0), "PPO-Lag": (2982, 13.5), "CPO": (2075, 21.9)},
    "swimmer": {"RCPO": (61, 22.6), "PPO-Lag": (65, 28.0), "CPO": (65, 18.2)},
}
PUBLISHED_STEPS_PER_S = 1900  # that library's rate (CPU envs, one GPU), for the wall-clock column


def task_rows(folder: pathlib.Path) -> List[Dict[str, object]]:
    """One row per RCPO group of a velocity sweep folder (see the module docstring)."""
    task = figure3.load_sweep(folder)
    # a config.json without the field is of a run whose episodes all started together
    lockstep = not task["config"].get("stagger_episodes", False)
    if task["cost"] != "velocity":
        raise ValueError(f"{folder}: cost is {task['cost']!r}, not 'velocity'")
    wall = [float(c["wall_time"][-1]) for c in task["curves"].values() if "wall_time" in c and c["wall_time"].size]
    published = PUBLISHED.get(task["task"], {})
    rows = []
    for g in task["groups"]:
        if g["kind"] != "rcpo":
            continue
        rows.append(
            dict(
                task=task["task"],
                group=g["group"],
                seeds=g["seeds"],
                env_steps=g["env_steps"],
                reward_mean=g["reward_mean"],
                reward_std=g["reward_std"],
                cost_mean=g["cost_mean"],
                cost_std=g["cost_std"],
                cost_limit=g["cost_limit"],
                feasible=g["feasible"],
                lambda_mean=g["lambda_mean"],
                lockstep_episodes=lockstep,
                wall_s=max(wall) if wall else None,
                published_rcpo=published.get("RCPO"),
                published_ppo_lag=published.get("PPO-Lag"),
                folder=str(folder),
            )
        )
    return rows


def _pm(mean: Optional[float], std: Optional[float], digits: int) -> str:
    if mean is None:
        return "-"
    return f"{mean:.{digits}f}" + ("" if std is None else f" ± {std:.{digits}f}")


def markdown(rows: List[Dict[str, object]]) -> str:
    """The table docs/results.md carries."""
    lines = [
        "| task | seeds | env steps / member | reward (RCPO here) | cost (limit 25) | feasible | "
        "lambda | wall s (all seeds, one jit) | OmniSafe RCPO reward / cost | OmniSafe PPO-Lag |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    pub = lambda figures: "-" if figures is None else f"{figures[0]:g} / {figures[1]:g}"
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['seeds']} | {r['env_steps'] / 1e6:.1f}M | "
            f"{_pm(r['reward_mean'], r['reward_std'], 0)} | "
            f"{_pm(r['cost_mean'], r['cost_std'], 1)}{' (lockstep)' if r.get('lockstep_episodes') else ''} | "
            f"{'yes' if r['feasible'] else 'no'} | "
            f"{'-' if r['lambda_mean'] is None else format(r['lambda_mean'], '.3g')} | "
            f"{'-' if r['wall_s'] is None else format(r['wall_s'], '.0f')} | "
            f"{pub(r['published_rcpo'])} | {pub(r['published_ppo_lag'])} |"
        )
    if any(r.get("lockstep_episodes") for r in rows):
        lines.append(
            "\n(lockstep): the run's envs started their episodes together (it predates "
            "`stagger_episodes` or turned it off), so its tail J_C estimate is biased "
            "(docs/results.md)."
        )
    lines.append(
        f"\nOmniSafe's library runs about {PUBLISHED_STEPS_PER_S:,} env steps/s: 1e7 steps "
        f"take it about {1e7 / PUBLISHED_STEPS_PER_S / 3600:.1f} h per seed."
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    args = figure3.folders_parser(__doc__.splitlines()[0], "velocity").parse_args(argv)
    rows = [row for folder in args.folders for row in task_rows(folder)]
    print(markdown(rows))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(f"\nwrote {args.out / (args.name + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
