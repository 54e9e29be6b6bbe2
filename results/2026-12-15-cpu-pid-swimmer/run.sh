#!/usr/bin/env bash
# The CPU plain-vs-PID comparison on MJX swimmer (docs/results.md). From the repo root:
#   bash results/2026-12-15-cpu-pid-swimmer/run.sh [OUT]   (about 25 min on 2 CPU cores)
set -euo pipefail
out=${1:-runs/pid_swimmer}
common=(--preset swimmer_torque --num-envs 128 --batch-size 64 --num-minibatches 8 --num-epochs 4
        --unroll-length 10 --lambda-lr 0.005 --num-timesteps 1198080 --seeds 3 --plots false
        --tensorboard false --progress lines --checkpoint-every 0 --log-every 4)
python3 train.py "${common[@]}" --run-dir "$out/plain"
python3 train.py "${common[@]}" --pid-kp 0.3 --pid-kd 0.3 --pid-smoothing 0.9 --run-dir "$out/pid"
python3 train.py "${common[@]}" --learn-lambda false --lambda-init 0 --run-dir "$out/fixed0"
python3 experiments/lambda_dynamics.py --folders plain="$out/plain" pid="$out/pid" \
  lambda0="$out/fixed0:fixed_lambda0" --out "$out"
