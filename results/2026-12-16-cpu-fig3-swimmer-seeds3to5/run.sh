#!/usr/bin/env bash
# Seeds 3-5 of the CPU Figure 3 sweep on MJX swimmer (docs/results.md): the settings of
# results/2026-12-15-cpu-fig3-swimmer/run.sh (per-array Adam, as that sweep ran before flat
# Adam became the default), RCPO beside the two fixed lambdas that ended feasible there (0.08,
# 0.3), one vmapped jit of 9 members. From the repo root (1 h 33 min on today's 2 CPU cores,
# mujoco-mjx 4.1.0):
#   bash results/2026-12-16-cpu-fig3-swimmer-seeds3to5/run.sh [OUT]
set -euo pipefail
out=${1:-runs/fig3_swimmer_seeds3to5}
python3 train.py --preset swimmer_torque --num-envs 128 --batch-size 64 --num-minibatches 8 --num-epochs 4 \
  --unroll-length 10 --lambda-lr 0.005 --num-timesteps 1198080 --seed 3 --seeds 3 --fixed-lambda 0.08,0.3 \
  --flat-optimizer-state false --plots false --tensorboard false --progress lines --checkpoint-every 0 \
  --log-every 4 --run-dir "$out"
# Pooled with seeds 0-2 into the 6-seed table (docs/results/torque_figure3_swimmer_cpu_6seeds.*);
# the committed members' metrics are gzipped, which load_metrics reads as they are:
python3 experiments/torque_figure3.py results/2026-12-15-cpu-fig3-swimmer+"$out" --out "$out" \
  --name torque_figure3_swimmer_cpu_6seeds
