cd /work/main
common="--preset swimmer_torque --num-envs 128 --batch-size 64 --num-minibatches 8 --num-epochs 4 --unroll-length 10 --lambda-lr 0.005 --num-timesteps 1198080 --seeds 3 --plots false --tensorboard false --progress lines --checkpoint-every 0 --log-every 4"
python3 train.py $common --run-dir /tmp/pidswim/plain > /tmp/pidswim/plain.log 2>&1
python3 train.py $common --pid-kp 0.3 --pid-kd 0.3 --pid-smoothing 0.9 --run-dir /tmp/pidswim/pid > /tmp/pidswim/pid.log 2>&1
echo done > /tmp/pidswim/finished
