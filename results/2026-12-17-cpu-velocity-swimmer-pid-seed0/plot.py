#!/usr/bin/env python
"""Swimmer velocity on the CPU: the plain multiplier update (seed 0, the 2026-12-17 staggered run)
beside the PID Lagrangian (kp = kd = 0.01, smoothing 0.9; seeds 0 and 1), all staggered. Per
iteration: the rollout J_C estimate that drives lambda (limit 25 dashed), the episode reward and
lambda. From the repo root:
  python results/2026-12-17-cpu-velocity-swimmer-pid-seed0/plot.py
writes docs/results/velocity_swimmer_pid_cpu.png."""

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from rcpo_jax.logs import load_metrics  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
RUNS = {"plain update, seed 0": HERE.parent / "2026-12-17-cpu-velocity-swimmer-staggered-seed0",
        "PID 0.01 / 0.01 / 0.9, seed 0": HERE,
        "PID 0.01 / 0.01 / 0.9, seed 1": HERE.parent / "2026-12-17-cpu-velocity-swimmer-pid-seed1"}
OUT = HERE.parents[1] / "docs" / "results" / "velocity_swimmer_pid_cpu.png"


fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
for label, path in RUNS.items():
    metrics = load_metrics(path)  # {name: [iterations]}, NaN where a value was not logged
    steps = metrics["env_steps"] / 1e6
    axes[0].plot(steps, metrics["episode_cost"], lw=1, label=label)
    axes[1].plot(steps, metrics["episode_reward"], lw=1, label=label)
    axes[2].plot(steps, metrics["lagrange_multiplier"], lw=1, label=label)
axes[0].axhline(25, color="k", ls="--", lw=1)
axes[0].set_yscale("symlog", linthresh=10)
axes[0].set_ylabel("rollout J_C estimate")
axes[1].set_ylabel("episode reward")
axes[2].set_ylabel("lambda")
axes[2].set_xlabel("env steps (M)")
axes[1].legend(loc="lower right")  # the J_C panel has no free corner
fig.suptitle("MJX swimmer, velocity cost (limit 25), 2048 envs, CPU, one run per line")
fig.tight_layout()
OUT.parent.mkdir(parents=True, exist_ok=True)
fig.savefig(OUT, dpi=90)
print(f"wrote {OUT}")
