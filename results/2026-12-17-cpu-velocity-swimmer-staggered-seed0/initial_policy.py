"""J_C of the swimmer velocity preset's initial policy (seed 0's init, sampled actions) on 128
fresh 1000-step episodes, to set beside the first iterations' rollout estimates (444, 233), which
see the physics of all envs bunched near the reset. From the repo root (about 1 min on 2 cores):
    python3 results/2026-12-17-cpu-velocity-swimmer-staggered-seed0/initial_policy.py
"""
import dataclasses
import json
import pathlib

import jax

from rcpo_jax.config import RCPOConfig
from rcpo_jax.evaluate import evaluate_policy
from rcpo_jax.policy import make_policy
from rcpo_jax.presets import load_preset
from rcpo_jax.train import make_trainer

cfg = RCPOConfig(**load_preset("swimmer_velocity"))
# The initial parameters depend on the key, not on num_envs; fewer envs keep the init cheap.
small = dataclasses.replace(cfg, num_envs=64, batch_size=64, num_minibatches=4)
state = make_trainer(small).init(jax.random.PRNGKey(cfg.seed))
result = evaluate_policy(small, make_policy(small, state, deterministic=False), 128, jax.random.PRNGKey(1))
summary = {k: result[k] for k in ("num_episodes", "reward_mean", "reward_std", "constraint_mean",
                                  "constraint_std", "violation_rate")}
print(json.dumps(summary, indent=1))
(pathlib.Path(__file__).parent / "eval_initial_policy.json").write_text(json.dumps(summary, indent=1) + "\n")
