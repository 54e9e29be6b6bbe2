#!/usr/bin/env python
"""Swimmer velocity, seed 0, on the CPU: the lockstep run (2026-12-16, before stagger_episodes)
beside the staggered one (2026-12-17). Per iteration: the rollout J_C estimate that drives lambda,
the J_C of the episodes that ended in it, and lambda. From the repo root:
  python results/2026-12-17-cpu-velocity-swimmer-staggered-seed0/plot.py
writes docs/results/velocity_swimmer_phases_cpu.png."""

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from rcpo_jax.logs import load_metrics  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
RUNS = {"lockstep (2026-12-16)": HERE.parent / "2026-12-16-cpu-velocity-swimmer-seed0",
        "staggered (2026-12-17)": HERE}
OUT = HERE.parents[1] / "docs" / "results" / "velocity_swimmer_phases_cpu.png"


fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True, sharey="row")
for col, (label, path) in enumerate(RUNS.items()):
    metrics = load_metrics(path)  # {name: [iterations]}, NaN where a value was not logged
    steps = metrics["env_steps"] / 1e6
    axes[0, col].plot(steps, metrics["episode_cost"], lw=1)
    axes[0, col].set_yscale("symlog", linthresh=10)
    axes[1, col].plot(steps, metrics["completed_episode_cost"], ".", ms=3)
    axes[2, col].plot(steps, metrics["lagrange_multiplier"])
    for row in (0, 1):
        axes[row, col].axhline(25, color="k", ls="--", lw=1)
    axes[0, col].set_title(label)
    axes[2, col].set_xlabel("env steps (M)")
axes[0, 0].set_ylabel("rollout J_C estimate")
axes[1, 0].set_ylabel("J_C of episodes ended")
axes[2, 0].set_ylabel("lambda")
fig.suptitle("MJX swimmer, velocity cost (limit 25), seed 0, 2048 envs, CPU")
fig.tight_layout()
OUT.parent.mkdir(parents=True, exist_ok=True)
fig.savefig(OUT, dpi=90)
print(f"wrote {OUT}")
