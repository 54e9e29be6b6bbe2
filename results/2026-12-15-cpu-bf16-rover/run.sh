#!/usr/bin/env bash
# The bfloat16 critic's learning check on the Mars rover (known optimum: P(crater) <= 0.05,
# lambda* = 0.63): the mars_rover_crater preset (critic: one hidden layer of 32), 6 seeds in one
# jit per critic dtype. From the repo root, about 3 min on 2 CPU cores:
#   bash results/2026-12-15-cpu-bf16-rover/run.sh [OUT]
set -euo pipefail
out=${1:-runs/bf16_rover}
for dtype in float32 bfloat16; do
  python3 train.py --preset mars_rover_crater --seeds 6 --critic-dtype "$dtype" --plots false \
    --tensorboard false --progress lines --checkpoint-every 0 --log-every 10 --run-dir "$out/$dtype"
done
python3 experiments/lambda_dynamics.py --folders float32="$out/float32" bfloat16="$out/bfloat16" --out "$out"
# The committed copy keeps each member's metrics.jsonl gzipped (members/*/metrics.jsonl.gz), which
# rcpo_jax.logs.load_metrics reads as it is, so the summary above runs on the committed folders.
