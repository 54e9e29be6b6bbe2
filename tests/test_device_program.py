"""Issue 6's "no host round-trips inside a train step, buffer donation": checked on the program
itself (not timed), for the bandit and for MJX Ant, so a stray ``jax.debug.print``, callback or
non-donated chunk state is caught on a CPU before it costs GPU time."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rcpo_jax
from rcpo_jax import RCPOConfig
from rcpo_jax.host import runner
from rcpo_jax.core.presets import load_preset

# Primitives that leave the device mid-program (host callbacks, infeed/outfeed) or print.
HOST_PRIMITIVES = {"pure_callback", "io_callback", "debug_callback", "callback", "infeed", "outfeed", "debug_print"}


def primitives(jaxpr) -> set:
    """Every primitive name in a closed jaxpr, including those inside scans, conds, pjit calls."""
    found = set()
    for eqn in jaxpr.eqns:
        found.add(eqn.primitive.name)
        for param in eqn.params.values():
            for sub in param if isinstance(param, (list, tuple)) else (param,):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None and hasattr(inner, "eqns"):
                    found |= primitives(inner)
                elif hasattr(sub, "eqns"):
                    found |= primitives(sub)
    return found


def test_the_walker_sees_a_callback_inside_a_scan():
    def f(x):
        def body(c, _):
            jax.debug.print("c={c}", c=c)
            return c + 1, None

        return jax.lax.scan(body, x, None, length=2)[0]

    assert primitives(jax.make_jaxpr(f)(jnp.zeros(())).jaxpr) & HOST_PRIMITIVES


def _check_chunk(cfg: RCPOConfig):
    trainer = rcpo_jax.make_trainer(cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    chunk_jaxpr = jax.make_jaxpr(lambda s: jax.lax.scan(lambda c, _: trainer.train_step(c), s, None, length=2))(state)
    found = primitives(chunk_jaxpr.jaxpr)
    assert "scan" in found
    assert not found & HOST_PRIMITIVES, found & HOST_PRIMITIVES
    compiled, _ = runner.compile_chunk(trainer.train_step, state, 2)
    hlo = compiled.as_text().lower()
    assert "outfeed" not in hlo and "infeed" not in hlo and "callback" not in hlo
    # Donation: the chunk reuses the state's buffers (what the CLI and bench run).
    leaves = jax.tree_util.tree_leaves(state)
    new_state, metrics = compiled(state)
    jax.block_until_ready(new_state)
    assert all(leaf.is_deleted() for leaf in leaves if isinstance(leaf, jax.Array) and leaf.size)
    # step_reward: episode_reward is NaN until an episode has ended (not within 2 Ant iterations).
    assert np.isfinite(np.asarray(metrics["step_reward"])).all()


def test_bandit_chunk_is_one_device_program_with_donated_state():
    values = dict(load_preset("bandit_square"), num_timesteps=64 * 4 * 4)
    _check_chunk(RCPOConfig(**values))


@pytest.mark.slow
def test_ant_chunk_is_one_device_program_with_donated_state():
    values = dict(
        load_preset("ant_torque"),
        num_envs=4,
        batch_size=4,
        num_minibatches=2,
        unroll_length=5,
        num_timesteps=4 * 5 * 2 * 4,
        lambda_lr=0.001,
    )
    _check_chunk(RCPOConfig(**values))
