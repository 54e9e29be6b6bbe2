"""Counts XLA fusions (on a GPU: kernel launches) per env step, a proxy for rollout overhead that
needs no GPU.

Compiles, for MJX Ant with the torque cost, (1) a ``lax.scan`` of env steps through Brax's own
training wrappers (``brax.envs.wrappers.training.wrap``, what the bench's limit steps), (2) the
same through ``rcpo_jax.core.rollout.wrap_for_training``, and (3) rcpo-jax's ``train_step``, and
prints the number of ``fusion`` calls in the largest computations of each (the scan body is
among them). Counts depend on the backend (default: this machine's; XLA:GPU also merges
independent small kernels horizontally, which XLA:CPU does not, so CPU counts are an upper bound
on GPU launches), so compare them only within one run.

Usage: ``python -m bench.fusions [--num-envs 64]``
"""

from __future__ import annotations

import argparse
import re
from typing import Dict, List


def fusions_per_computation(hlo_text: str) -> Dict[str, int]:
    """``{computation name: number of fusion calls in it}`` for an optimised HLO module's text."""
    counts: Dict[str, int] = {}
    current = None
    for line in hlo_text.split("\n"):
        header = re.match(r"^(?:ENTRY )?%?([\w.\-]+) ", line)
        if header and line.rstrip().endswith("{"):
            current = header.group(1)
            counts[current] = 0
        elif current is not None and " fusion(" in line:
            counts[current] += 1
    return counts


def largest(counts: Dict[str, int], n: int = 4) -> List[int]:
    """The ``n`` largest per-computation counts, largest first."""
    return sorted(counts.values(), reverse=True)[:n]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=20, help="scan length (does not change the counts)")
    args = parser.parse_args(argv)

    import jax

    import rcpo_jax
    from rcpo_jax.core.rollout import wrap_for_training

    from .brax_ppo import task_env
    from .throughput import random_action_scan

    num_envs = args.num_envs
    print(f"backend {jax.default_backend()}, jax {jax.__version__}, MJX Ant torque, {num_envs} envs")
    wrapped = {
        "brax wrap (the limit)": task_env("ant")[1],
        "rcpo wrap_for_training": task_env("ant", wrap=wrap_for_training)[1],
    }
    for label, env in wrapped.items():
        state = jax.eval_shape(lambda k, env=env: env.reset(jax.random.split(k, num_envs)), jax.random.PRNGKey(0))

        run = random_action_scan(env, num_envs, args.steps)
        text = jax.jit(run).lower(state, jax.random.PRNGKey(1)).compile().as_text()
        print(f"{label:32s} fusions in the largest computations: {largest(fusions_per_computation(text))}")

    cfg = rcpo_jax.RCPOConfig(
        env="ant",
        cost="torque",
        num_envs=num_envs,
        batch_size=num_envs // 2,
        unroll_length=5,
        num_minibatches=2,
        num_epochs=4,
        lambda_lr=1e-5,
        num_timesteps=10**6,
    )
    trainer = rcpo_jax.make_trainer(cfg)
    state = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    text = jax.jit(trainer.train_step).lower(state).compile().as_text()
    counts = fusions_per_computation(text)
    print(
        f"{'rcpo train_step':32s} fusions in the largest computations: {largest(counts)}; all: {sum(counts.values())}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
