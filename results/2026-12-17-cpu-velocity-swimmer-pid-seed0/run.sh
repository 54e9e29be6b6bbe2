#!/usr/bin/env bash
# Swimmer velocity preset (Safety-Gymnasium limit 25, 1e7 steps), seed 0, staggered episode
# starts, with the PID Lagrangian on top of the preset's integral term (kp = kd = 0.01 per count
# of J_C, smoothing 0.9: a gap of 20 counts adds 0.2 to lambda, about the reward per step at the
# velocity threshold). The plain-update twin is ../2026-12-17-cpu-velocity-swimmer-staggered-seed0.
# A resumable single run on the 2-core CPU machine, 2048 envs. From the repo root:
#   bash results/2026-12-17-cpu-velocity-swimmer-pid-seed0/run.sh [OUT]
# (SEED=1 bash ... runs another seed, into runs/velocity_swimmer_cpu_pid_seed1 by default)
# then: python3 experiments/lambda_dynamics.py --folders plain=PLAIN_OUT pid=OUT
set -euo pipefail
seed=${SEED:-0}
out=${1:-runs/velocity_swimmer_cpu_pid_seed$seed}
if [ -d "$out/checkpoints" ]; then
  python3 train.py --resume "$out"
else
  python3 train.py --preset swimmer_velocity --seed "$seed" --pid-kp 0.01 --pid-kd 0.01 --pid-smoothing 0.9 \
    --plots false --tensorboard false --progress lines \
    --checkpoint-every 4 --keep-checkpoints 2 --log-every 2 --run-dir "$out"
fi
