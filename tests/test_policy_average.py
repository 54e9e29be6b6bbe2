"""The deployed policy as the mean of the actor's last iterates (``policy_average_fraction``)."""

import jax
import numpy as np
import pytest

import rcpo_jax
from conftest import train_iterations
from tiny_bandit import config


def test_the_average_is_the_mean_of_the_last_iterates_and_the_deployed_policy_uses_it():
    cfg = config(8, policy_average_fraction=0.25)  # the last 2 of 8 iterations
    iterates = []

    def check(state):
        iterates.append(jax.device_get(state.learner.actor_params))
        if len(iterates) < cfg.num_iterations - 2:  # before the window the average is the last iterate
            for a, b in zip(jax.tree.leaves(state.learner.average_actor_params), jax.tree.leaves(iterates[-1])):
                np.testing.assert_array_equal(a, b)

    trainer, state, _, _ = train_iterations(cfg, check)
    expected = jax.tree.map(lambda *xs: np.mean(np.stack(xs), axis=0), *iterates[-2:])
    for a, b in zip(jax.tree.leaves(state.learner.average_actor_params), jax.tree.leaves(expected)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    obs = np.ones((1, 1), np.float32)
    deployed = rcpo_jax.make_policy(cfg, state)(obs)
    last = rcpo_jax.make_policy(cfg, state.learner.replace(average_actor_params=None))(obs)
    manual = trainer.networks.distribution.mode(
        trainer.networks.actor.apply(expected, rcpo_jax.core.rollout.normalize(obs, state.learner.normalizer, True))
    )
    np.testing.assert_allclose(deployed, manual, rtol=1e-5)
    assert not np.allclose(deployed, last)


def test_fraction_zero_keeps_no_average_and_deploys_the_last_iterate():
    cfg = config(3)
    state, _ = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    assert state.learner.average_actor_params is None
    assert state.learner.deployed_actor_params is state.learner.actor_params


@pytest.mark.parametrize("value", [-0.1, 1.0, float("nan")])
def test_fraction_out_of_range_names_the_field(value):
    with pytest.raises(ValueError, match="policy_average_fraction: must be"):
        config(1, policy_average_fraction=value)
