"""The multi-device cases of tests/test_multidevice.py, run in a process of its own.

JAX reads ``XLA_FLAGS`` once, at import, and the suite's conftest pins one CPU device, so the
test launches this script with ``--xla_force_host_platform_device_count=4``; it prints one JSON
object with what the test asserts on (``rcpo_jax`` from an install or the repository root on
``PYTHONPATH``, as the test runs it):

  PYTHONPATH=. python tests/multidevice_cases.py RUN_DIR [continuous,discrete]

(the equivalence cases to run, comma-separated; none given: both).
"""

import json
import os
import shutil
import sys
import tiny_bandit

os.environ["JAX_PLATFORMS"] = "cpu"
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=4")

import jax  # noqa: E402
import numpy as np  # noqa: E402

import rcpo_jax  # noqa: E402
from rcpo_jax import RCPOConfig
from rcpo_jax.core.types import state_field  # noqa: E402
from rcpo_jax.host import checkpoints, cli  # noqa: E402

NUM_DEVICES = 4
ITERATIONS = 3

# One update per iteration is the whole batch (num_minibatches = 1), so the mean of the devices'
# gradients is the global batch's gradient; the entropy estimate's noise is per device, hence 0.
# The paper's multiplier update: the normalized one reads the rollout's reward and cost spreads,
# reduced across devices in another order than on one device (equal only to float rounding).
SHARED = dict(num_envs=8, batch_size=8, num_minibatches=1, num_epochs=2, normalize_observations=True)
SHARED.update(policy_hidden_sizes=(8,), value_hidden_sizes=(8,), reward_scaling=1.0, entropy_cost=0.0)
SHARED.update(lambda_update="paper", lambda_lr=0.005, actor_lr=3e-3, critic_lr=1e-2)
BANDIT = dict(SHARED, env="bandit", cost="square", cost_limit=0.25, unroll_length=1, episode_length=1, discount=0.9)
BANDIT.update(num_timesteps=8 * ITERATIONS)
CHAIN = dict(SHARED, env="risky_chain", cost="crater", cost_limit=0.1, constraint_estimator="episodes")
CHAIN.update(unroll_length=4, episode_length=8, num_timesteps=32 * ITERATIONS, discount=0.97)
EQUIVALENCES = {"continuous": BANDIT, "discrete": CHAIN}
CLI_BANDIT = [
    *tiny_bandit.BANDIT,
    *tiny_bandit.QUIET,
    "--entropy-cost",
    "0.01",
    "--lambda-update",
    "paper",
    "--log-every",
    "2",
]
CLI_STEPS_PER_ITERATION = tiny_bandit.STEPS_PER_ITERATION


def max_difference(a, b) -> float:
    """Largest absolute difference over the float leaves of two trees (NaN == NaN)."""
    worst = 0.0
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        both_nan = np.isnan(x) & np.isnan(y)
        worst = max(worst, float(np.max(np.where(both_nan, 0.0, np.abs(x - y)), initial=0.0)))
    return worst


def train(cfg):
    trainer = rcpo_jax.make_trainer(cfg)
    state, metrics = jax.jit(trainer.train)(jax.random.PRNGKey(0))
    return state, metrics


def equivalence(values) -> dict:
    """The same global batch on 1 and on 4 devices: parameters, lambda, normaliser, env state
    and every metric after ``ITERATIONS`` iterations."""
    cfg = RCPOConfig(**values)
    single, single_metrics = train(cfg)
    sharded, sharded_metrics = train(cfg.replace(num_devices=NUM_DEVICES))
    return {
        "params": max_difference(
            (single.learner.actor_params, single.learner.critic_params),
            (sharded.learner.actor_params, sharded.learner.critic_params),
        ),
        "lambda": [float(single.multiplier.value), float(sharded.multiplier.value)],
        "normalizer": max_difference(single.learner.normalizer, sharded.learner.normalizer),
        "env_obs": max_difference(single.envs.env_state.obs, sharded.envs.env_state.obs),
        "metrics": {k: max_difference(single_metrics[k], sharded_metrics[k]) for k in single_metrics},
        "episodes": float(np.sum(single_metrics["episodes_completed"])),
        "env_spec": str(sharded.envs.env_state.obs.sharding.spec),
    }


def replicas_identical(state) -> dict:
    """For each replicated field: whether every device holds bitwise the same value."""
    out = {}
    for name in ("learner", "multiplier", "rng", "iteration"):
        same = True
        for leaf in jax.tree.leaves(state_field(state, name)):
            shards = [np.asarray(s.data) for s in leaf.addressable_shards]
            same &= len(shards) == NUM_DEVICES and all(np.array_equal(shards[0], s, equal_nan=True) for s in shards)
        out[name] = bool(same)
    return out


def replication() -> dict:
    """Several minibatches, an entropy bonus and gradient clipping: each device shuffles and
    draws its own noise, yet parameters and optimizer states stay identical everywhere."""
    cfg = RCPOConfig(
        **{
            **BANDIT,
            "num_minibatches": 2,
            "batch_size": 4,
            "entropy_cost": 0.01,
            "max_grad_norm": 1.0,
            "num_devices": NUM_DEVICES,
        }
    )
    state, metrics = train(cfg)
    return {
        "identical": replicas_identical(state),
        "finite": bool(
            all(
                np.all(np.isfinite(np.asarray(metrics[k])))
                for k in ("actor_loss", "critic_loss", "lagrange_multiplier")
            )
        ),
    }


def errors() -> dict:
    """The messages of the refused layouts."""
    out = {}
    for name, values in (
        ("too_many_devices", dict(BANDIT, num_devices=8)),
        ("num_envs", dict(BANDIT, num_envs=6, batch_size=6, num_timesteps=18, num_devices=NUM_DEVICES)),
    ):
        try:
            rcpo_jax.make_trainer(RCPOConfig(**values))
            out[name] = None
        except ValueError as error:
            out[name] = str(error)
    return out


def sharded_resume(run_dir: str) -> dict:
    """Through the CLI on 4 devices: 8 iterations straight, then a copy of that run cut back to
    its checkpoint at 4 and resumed to 8 (what a resume after a crash at 5 does)."""
    straight, half = os.path.join(run_dir, "straight"), os.path.join(run_dir, "half")
    flags = CLI_BANDIT + ["--num-devices", str(NUM_DEVICES), "--checkpoint-every", "2"]
    steps = ["--num-timesteps", str(8 * CLI_STEPS_PER_ITERATION)]
    assert cli.main(flags + steps + ["--run-dir", straight]) == 0
    assert checkpoints.list_checkpoints(straight) == [4, 6, 8]
    shutil.copytree(straight, half)
    for later in (6, 8):
        shutil.rmtree(os.path.join(checkpoints.checkpoint_dir(half), str(later)))
    assert cli.main(["--resume", half, "--quiet", "--no-plots", "--no-tensorboard"] + steps) == 0
    cfg, state = checkpoints.restore_latest(straight)
    _, resumed = checkpoints.restore_latest(half)
    bitwise = all(
        np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
        for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(resumed))
    )
    rows = lambda d: [
        {
            k: v
            for k, v in json.loads(line).items()  # noqa: E731
            if k not in ("wall_time", "steps_this_run")
        }
        for line in open(os.path.join(d, "metrics.jsonl"))
    ]
    _, policy = rcpo_jax.load_policy(straight)  # one device, whatever the run used
    action = np.asarray(jax.jit(policy)(np.ones((1, 1), np.float32)))
    return {
        "bitwise": bool(bitwise),
        "same_rows": rows(straight) == rows(half),
        "num_devices": cfg.num_devices,
        "restored_spec": str(state.envs.env_state.obs.sharding.spec),
        "restored_replicas": replicas_identical(state),
        "policy_action_finite": bool(np.all(np.isfinite(action))),
    }


def main(run_dir: str, equivalences) -> None:
    """Prints ``RESULT {json}``: every case, of the equivalences those named."""
    assert jax.device_count() == NUM_DEVICES, jax.devices()
    result = {
        **{case: equivalence(EQUIVALENCES[case]) for case in equivalences},
        "replication": replication(),
        "errors": errors(),
        "resume": sharded_resume(run_dir),
    }
    print("RESULT " + json.dumps(result))


if __name__ == "__main__":
    cases = tuple(filter(None, sys.argv[2].split(","))) if len(sys.argv) > 2 else tuple(EQUIVALENCES)
    main(sys.argv[1], cases)
