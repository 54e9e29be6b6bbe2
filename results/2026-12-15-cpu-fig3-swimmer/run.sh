#!/usr/bin/env bash
# The CPU Figure 3 sweep on MJX swimmer (docs/results.md): RCPO at alpha 0.25 beside fixed
# lambda 0, 0.02, 0.08, 0.3, 3 seeds each, one vmapped jit of 15 members, the small settings of
# the CPU PID comparison (results/2026-12-15-cpu-pid-swimmer). From the repo root:
#   bash results/2026-12-15-cpu-fig3-swimmer/run.sh [OUT]   (about 58 min on 2 CPU cores)
set -euo pipefail
out=${1:-runs/fig3_swimmer}
python3 train.py --preset swimmer_torque --num-envs 128 --batch-size 64 --num-minibatches 8 --num-epochs 4 \
  --unroll-length 10 --lambda-lr 0.005 --num-timesteps 1198080 --seeds 3 --fixed-lambda 0,0.02,0.08,0.3 \
  --plots false --tensorboard false --progress lines --checkpoint-every 0 --log-every 4 --run-dir "$out"
python3 experiments/torque_figure3.py "$out" --out "$out" --name torque_figure3_swimmer_cpu
