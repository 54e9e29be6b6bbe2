"""bench/throughput.py's pure helpers (the GPU measurements themselves run only in bench/)."""

import importlib.util
import pathlib

import pytest

BENCH = pathlib.Path(__file__).resolve().parents[1] / "bench" / "throughput.py"


@pytest.fixture(scope="module")
def throughput():
    spec = importlib.util.spec_from_file_location("bench_throughput", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_time_breakdown_splits_a_step_into_rollout_and_sgd(throughput):
    # 4 epochs take 1.0 s, 1 epoch 0.4 s: an epoch is 0.2 s, so SGD 0.8 s and rollout + GAE 0.2 s;
    # 327,680 steps at a raw 1.6384M steps/s is 0.2 s of physics.
    results = [
        dict(name="rcpo-4096", status="ok", median_step_s=1.0, env_steps_per_call=327_680),
        dict(name="rcpo-4096-epochs1", status="ok", median_step_s=0.4, env_steps_per_call=327_680),
        dict(name="limit-4096", status="ok", steps_per_s=1_638_400.0),
    ]
    split = throughput.time_breakdown(results, 4096, num_epochs=4)
    assert split == pytest.approx(dict(step_s=1.0, sgd_s=0.8, rollout_and_gae_s=0.2, env_physics_s=0.2))


def test_time_breakdown_needs_both_rcpo_variants(throughput):
    results = [dict(name="rcpo-4096", status="ok", median_step_s=1.0, env_steps_per_call=1),
               dict(name="rcpo-4096-epochs1", status="skipped")]
    assert throughput.time_breakdown(results, 4096) is None


def test_breakdown_variant_passes_the_config_checks(throughput):
    # The one-epoch variant has 32 actor updates per iteration, so its lambda_lr must be below
    # 3e-4 x 32 for RCPOConfig's timescale check (the first GPU run failed there).
    from rcpo_jax import RCPOConfig

    args = throughput.argparse.Namespace(
        sizes="4096", parts="rcpo", train_envs=4096, ppo_batch_size=0, ppo_minibatches=0,
        cpu_test=False, limit_steps=500, iters=3, rcpo_iters=5, breakdown=True, triton_variant=True,
        ppo_steps=1, ppo_epochs=1, ppo_short_steps=1, ppo_short_epochs=1, eval_envs=1, eval_steps=1,
        no_policy_stats=True)
    for spec in throughput._plan(args):
        cfg = RCPOConfig(env="ant", cost="torque", num_envs=spec["num_envs"], batch_size=2048,
                         num_minibatches=32, **spec["overrides"])
        assert cfg.num_epochs in (1, 4)
