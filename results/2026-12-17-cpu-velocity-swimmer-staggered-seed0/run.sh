#!/usr/bin/env bash
# Swimmer velocity preset (Safety-Gymnasium limit 25, 1e7 steps), seed 0, with staggered episode
# starts (stagger_episodes, the default since 2026-12-16), as a resumable single run on the 2-core
# CPU machine, 2048 envs (below jaxlib's LAPACK split for swimmer: rcpo_jax/host.py). From the repo root:
#   bash results/2026-12-17-cpu-velocity-swimmer-staggered-seed0/run.sh [OUT]
# (SEED=1 bash ... runs another seed, into runs/velocity_swimmer_cpu_staggered_seed1 by default)
# then: python3 experiments/velocity_table.py OUT --out /tmp/vt
set -euo pipefail
seed=${SEED:-0}
out=${1:-runs/velocity_swimmer_cpu_staggered_seed$seed}
if [ -d "$out/checkpoints" ]; then
  python3 train.py --resume "$out"
else
  python3 train.py --preset swimmer_velocity --seed "$seed" --plots false --tensorboard false --progress lines \
    --checkpoint-every 4 --keep-checkpoints 2 --log-every 2 --run-dir "$out"
fi
