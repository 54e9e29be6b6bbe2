#!/usr/bin/env bash
# The bfloat16-critic learning check on MJX swimmer (docs/benchmarks.md): the plain-update RCPO
# group of results/2026-12-15-cpu-pid-swimmer (same settings, seeds, 3-member jit) with
# --critic-dtype bfloat16. all_bf16/ ran an earlier version whose output layer also computed in
# bfloat16 (commit 9f544d7); f32_output/ the current one (hidden layers bfloat16, output float32).
# From the repo root (about 9 min on 2 CPU cores):
#   bash results/2026-12-15-cpu-bf16-swimmer/run.sh [OUT]
set -euo pipefail
out=${1:-runs/bf16_swimmer}
python3 train.py --preset swimmer_torque --num-envs 128 --batch-size 64 --num-minibatches 8 --num-epochs 4 \
  --unroll-length 10 --lambda-lr 0.005 --num-timesteps 1198080 --seeds 3 --plots false \
  --tensorboard false --progress lines --checkpoint-every 0 --log-every 4 --critic-dtype bfloat16 --run-dir "$out/bf16"
python3 experiments/lambda_dynamics.py --folders float32=results/2026-12-15-cpu-pid-swimmer/plain \
  all_bf16=results/2026-12-15-cpu-bf16-swimmer/all_bf16 bfloat16="$out/bf16" --out "$out"
