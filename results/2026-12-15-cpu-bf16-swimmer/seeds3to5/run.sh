#!/usr/bin/env bash
# Seeds 3-5 of the bfloat16-critic check on MJX swimmer: the settings of run.sh in the folder above
# (the PID comparison's plain group), per-array Adam as those runs had, one 3-member jit per dtype.
set -euo pipefail
out=${1:-runs/bf16_swimmer_seeds3to5}
for dtype in float32 bfloat16; do
  python3 train.py --preset swimmer_torque --num-envs 128 --batch-size 64 --num-minibatches 8 --num-epochs 4 \
    --unroll-length 10 --lambda-lr 0.005 --num-timesteps 1198080 --seed 3 --seeds 3 --plots false \
    --tensorboard false --progress lines --checkpoint-every 0 --log-every 4 --critic-dtype "$dtype" \
    --flat-optimizer-state false --run-dir "$out/$dtype"
done
# then: python3 experiments/lambda_dynamics.py --folders float32="$out/float32" bfloat16="$out/bfloat16" --out "$out"
# (about 15 min on 2 CPU cores). The committed copy keeps members/*/metrics.jsonl gzipped, which
# rcpo_jax.logs.load_metrics reads as it is.
# The 6-seed figures of docs/benchmarks.md (seeds 0-2 from the folders above, pooled), written as
# ../comparison_6seeds.json:
#   python3 experiments/lambda_dynamics.py --folders \
#     float32=results/2026-12-15-cpu-pid-swimmer/plain+results/2026-12-15-cpu-bf16-swimmer/seeds3to5/float32 \
#     bfloat16=results/2026-12-15-cpu-bf16-swimmer/f32_output+results/2026-12-15-cpu-bf16-swimmer/seeds3to5/bfloat16
