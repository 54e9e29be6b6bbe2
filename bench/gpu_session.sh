#!/usr/bin/env bash
# Device-call driver: runs the named parts in order, each under its own time limit so a slow part
# cannot starve the rest, and copies what they wrote into OUTDIR (the device tool returns at most
# 8 files). Parts:
#   (RCPO beside the fixed-lambda grid and Brax's PPO, every policy evaluated alike: bench/compare.py)
#   preset   the Ant torque preset (RCPO, 50M steps) beside the same run with lambda fixed at 0:
#            does J_C reach alpha; the unconstrained policy's torque
#   bench    bench/throughput.py: env limit, Brax PPO and rcpo-jax at 1024/4096/16384 envs
#   profile  bench/profile_step.py: one traced train_step at 4096 envs, kernel time by named
#            scope (PROFILE_ARGS adds flags, e.g. "--override critic_dtype=\"bfloat16\"")
#   dtype    the bfloat16 critic's learning check at GPU scale: Ant torque at a binding alpha
#            (0.12), RCPO, 3 seeds per critic dtype (float32, bfloat16) in one jit each,
#            DTYPE_STEPS env steps per member (default 2e7), each run under DTYPE_S (105 s)
#   sweep    Ant torque: RCPO alpha 0.12, 0.25 vs fixed lambda 0 (unconstrained), 0.3, 1, 3; 3 seeds
#   velocity Ant velocity (Safety-Gymnasium, limit 25, 1e7 steps): RCPO, 3 seeds, one jit
#   velocity:TASK  the same for another task's TASK_velocity preset
#   torque:TASK  the paper's Figure 3 for one task (ant, halfcheetah, hopper, walker2d, humanoid,
#            swimmer): RCPO at the task's alpha vs fixed lambda 0 (unconstrained PPO) and three
#            lambdas from "ignores" to "over-penalised", 3 seeds, one jit. TORQUE_S (or
#            TORQUE_S_TASK) limits it, TORQUE_STEPS sets env steps per member (default 1e7),
#            TORQUE_ARGS adds flags to every task. Tasks other than Ant run at batch_size 256 (half
#            their presets': twice the iterations, so lambda can move twice as far)
# Usage (device machine, wheels installed): bash bench/gpu_session.sh OUTDIR PART [PART...]
# Per-part limits come from PRESET_S, BENCH_S, SWEEP_S, VELOCITY_S (seconds).
set -uo pipefail
out=${1:?output folder}; shift
work=/tmp/gpu_session
mkdir -p "$work"
export PYTHONUNBUFFERED=1
flags=(--no-plots --no-tensorboard --progress lines --checkpoint-every 0)
log="$out/log.txt"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$log"
python3 -c "import jax, brax, mujoco; print('jax', jax.__version__, jax.devices(), 'brax', brax.__version__, 'mujoco', mujoco.__version__)" 2>&1 | grep -v -i warp | tee -a "$log" || exit 1
quiet() { grep --line-buffered -v -i "warp\|warn"; }
# train_part NAME SECONDS TRAIN_FLAGS...: one train.py run (or sweep) into $work/NAME under its own
# time limit, then its folder (no checkpoints or event files: too large to come back) as NAME.tgz.
train_part() {
  local name=$1 limit=$2; shift 2
  timeout "$limit" python3 train.py --run-dir "$work/$name" "${flags[@]}" "$@" 2>&1 | quiet | tee -a "$log"
  (cd "$work/$name" && tar czf "$out/$name.tgz" --exclude tensorboard --exclude checkpoints .) 2>/dev/null
}
small=(--num-envs "${SWEEP_ENVS:-1024}" --num-timesteps "${SWEEP_STEPS:-20000000}" --log-every 4)
for part in "$@"; do
  echo "=== $part $(date +%T)" | tee -a "$log"
  case $part in
    preset)
      # The preset (RCPO, alpha 0.25) and the same run unconstrained (fixed lambda 0), one jit.
      train_part preset "${PRESET_S:-270}" --preset ant_torque --fixed-lambda 0 --log-every 8 ;;
    bench)
      budget=${BENCH_S:-290}
      # BENCH_ARGS replaces the default selection (e.g. one size when device time is short).
      read -r -a bench_args <<< "${BENCH_ARGS:---ppo-steps 5242880 --ppo-epochs 4 --limit-steps 500 --breakdown --triton-variant}"
      # Straight into OUTDIR: throughput.py rewrites throughput.json after every variant, so a
      # call cut by the device budget still returns the variants that finished.
      OUT="$out" timeout "$budget" python3 -m bench.throughput "${bench_args[@]}" \
        --budget-s $((budget - 15)) 2>&1 | quiet | tee "$out/bench_log.txt" ;;
    profile)
      read -r -a profile_args <<< "${PROFILE_ARGS:-}"
      OUT="$out" timeout "${PROFILE_S:-150}" python3 -m bench.profile_step "${profile_args[@]}" 2>&1 \
        | quiet | tee "$out/profile_log.txt" ;;
    dtype)
      for dtype in float32 bfloat16; do
        train_part "dtype_$dtype" "${DTYPE_S:-105}" --preset ant_torque --seeds 3 --cost-limit 0.12 \
          --num-timesteps "${DTYPE_STEPS:-20000000}" --log-every 4 --critic-dtype "$dtype"
      done ;;
    sweep)
      train_part sweep "${SWEEP_S:-300}" --preset ant_torque "${small[@]}" --seeds 3 \
        --cost-limits 0.12,0.25 --fixed-lambda 0,0.3,1,3 ;;
    velocity|velocity:*)
      task=${part#velocity}; task=${task#:}   # plain "velocity" is Ant's, archived as velocity.tgz
      train_part "${part/:/_}" "${VELOCITY_S:-200}" --preset "${task:-ant}_velocity" --seeds 3 --log-every 2 ;;
    torque:*)
      task=${part#torque:}
      # Fixed-lambda grids scale with the task's reward per step (penalty lambda x torque ~ 0.5).
      case $task in
        # Ant at the 10M budget: half the preset's batch, 122 lambda updates (as ant_velocity).
        ant) extra=(--cost-limit 0.12 --fixed-lambda 0,0.3,1,3 --batch-size 1024 --num-minibatches 16 --lambda-lr 0.018) ;;
        swimmer) extra=(--fixed-lambda 0,0.02,0.08,0.3) ;;
        humanoid) extra=(--fixed-lambda 0,1,4,16 --num-envs 512) ;;
        *) extra=(--fixed-lambda 0,0.5,2,8) ;;
      esac
      # Half the presets' batch (as the velocity presets): 122 iterations in 1e7 steps, so an
      # RCPO member's lambda can reach 7.3 x (J_C - alpha) instead of 3.7 (lambda_reach).
      [ "$task" = ant ] || extra+=(--batch-size 256)
      limit_var="TORQUE_S_$task"   # a per-task limit (TORQUE_S_humanoid=300) beats TORQUE_S
      train_part "torque_$task" "${!limit_var:-${TORQUE_S:-540}}" --preset "${task}_torque" --num-envs 1024 \
        --num-timesteps "${TORQUE_STEPS:-10000000}" --log-every 2 --seeds 3 "${extra[@]}" \
        ${TORQUE_ARGS:-} ;;   # TORQUE_ARGS: more flags for every task (e.g. a smaller batch)
    *) echo "unknown part $part" | tee -a "$log" ;;
  esac
done
ls -la "$out"
