#!/usr/bin/env bash
# Swimmer velocity preset (Safety-Gymnasium limit 25, 1e7 steps), seed 0, as a single run so that it
# can be resumed across sessions on the 2-core CPU machine (sweeps cannot --resume), 2048 envs
# (below jaxlib's LAPACK split for swimmer, 4,879 envs per call: rcpo_jax/host.py). From the repo
# root (about 1,950 env steps/s alone on 2026-12-16's 2 cores, 1.5 h for 1e7 steps):
#   bash results/2026-12-16-cpu-velocity-swimmer-seed0/run.sh [OUT]
# This folder holds the metrics at the point the 2026-12-16 session stopped it (gzipped).
set -euo pipefail
out=${1:-runs/velocity_swimmer_cpu_seed0}
if [ -d "$out/checkpoints" ]; then
  python3 train.py --resume "$out"
else
  python3 train.py --preset swimmer_velocity --seed 0 --plots false --tensorboard false --progress lines \
    --checkpoint-every 4 --keep-checkpoints 2 --log-every 2 --run-dir "$out"
fi
# Superseded: this run predates stagger_episodes (its episodes are in lockstep, which biases its
# rollout J_C estimate: docs/results.md), and resuming it keeps it so. The staggered run of the same
# seed is results/2026-12-17-cpu-velocity-swimmer-staggered-seed0; new seeds go beside that
# one (velocity_table.py refuses to pool runs whose configs differ but for the seed).
