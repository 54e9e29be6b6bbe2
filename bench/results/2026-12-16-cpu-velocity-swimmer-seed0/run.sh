#!/usr/bin/env bash
# Swimmer velocity preset (Safety-Gymnasium limit 25, 1e7 steps), seed 0, as a single run so that it
# can be resumed across sessions on the 2-core CPU machine (sweeps cannot --resume), 2048 envs
# (below jaxlib's LAPACK split for swimmer, 4,879 envs per call: rcpo_jax/host.py). From the repo
# root (about 1,950 env steps/s alone on 2026-12-16's 2 cores, 1.5 h for 1e7 steps):
#   bash bench/results/2026-12-16-cpu-velocity-swimmer-seed0/run.sh [OUT]
# This folder holds the metrics at the point the 2026-12-16 session stopped it (gzipped).
set -euo pipefail
out=${1:-runs/velocity_swimmer_cpu_seed0}
if [ -d "$out/checkpoints" ]; then
  python3 train.py --resume "$out"
else
  python3 train.py --preset swimmer_velocity --seed 0 --plots false --tensorboard false --progress lines \
    --checkpoint-every 4 --keep-checkpoints 2 --log-every 2 --run-dir "$out"
fi
# Seeds 1 and 2 the same way (--seed 1 / --seed 2, other folders), then pooled:
#   python3 experiments/velocity_table.py "$out"+runs/velocity_swimmer_cpu_seed1+runs/velocity_swimmer_cpu_seed2
# Its "final" cost is the last 10% of iterations' rollout estimate, which the lockstep episodes
# bias (docs/results.md): read the completed episodes' J_C (completed_episode_cost) beside it.
