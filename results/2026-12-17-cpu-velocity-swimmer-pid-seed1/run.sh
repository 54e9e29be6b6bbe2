#!/usr/bin/env bash
# Swimmer velocity preset with the PID Lagrangian (kp = kd = 0.01, smoothing 0.9), seed 1: the
# seed 0 archive's command with SEED=1. Resumable (it was stopped at its iteration-24 checkpoint
# once and resumed). From the repo root:
#   bash results/2026-12-17-cpu-velocity-swimmer-pid-seed1/run.sh [OUT]
# then: python -m rcpo_jax.evaluate OUT --episodes 128 --seed 0 [--stochastic] --out OUT/eval_....json
SEED=1 exec bash "$(dirname "$0")/../2026-12-17-cpu-velocity-swimmer-pid-seed0/run.sh" "$@"
