"""Actor (PPO clipped surrogate) and critic losses against hand-computed NumPy values."""

import types

import jax.numpy as jnp
import numpy as np
import pytest

from rcpo_jax.core.losses import actor_loss, critic_loss
from rcpo_jax.core.networks import CategoricalDistribution


class Identity:
    """A 'network' whose output is its parameters, so the loss inputs are set by hand."""

    @staticmethod
    def apply(params, obs):
        del obs
        return params


def stub_networks():
    return types.SimpleNamespace(
        actor=Identity,
        critic=Identity,
        distribution=CategoricalDistribution(2),
        value=lambda params, obs: Identity.apply(params, obs)[..., 0],
    )


def log_softmax(x):
    return x - np.log(np.exp(x).sum(-1, keepdims=True))


def test_actor_loss_matches_hand_computation():
    logits = np.array([[0.0, 1.0], [2.0, 0.0], [0.5, 0.5]], np.float32)
    actions = np.array([1, 0, 1], np.int32)
    behaviour = np.array([-0.2, -0.5, -0.9], np.float32)
    advantages = np.array([1.0, -2.0, 0.5], np.float32)
    eps, entropy_cost = 0.2, 0.01
    loss, info = actor_loss(
        jnp.asarray(logits),
        stub_networks(),
        None,
        actions,
        behaviour,
        advantages,
        None,
        eps,
        entropy_cost,
        normalize_advantage=False,
    )
    log_p = log_softmax(logits.astype(np.float64))
    ratio = np.exp(log_p[np.arange(3), actions] - behaviour)
    surrogate = np.minimum(ratio * advantages, np.clip(ratio, 1 - eps, 1 + eps) * advantages)
    entropy = -(np.exp(log_p) * log_p).sum(-1).mean()
    assert float(loss) == pytest.approx(-surrogate.mean() - entropy_cost * entropy, rel=1e-5)
    assert float(info["entropy"]) == pytest.approx(entropy, rel=1e-5)
    assert float(info["clip_fraction"]) == pytest.approx(np.mean(np.abs(ratio - 1) > eps))


def test_advantage_normalisation():
    logits = jnp.zeros((4, 2))
    actions = jnp.array([0, 1, 0, 1], jnp.int32)
    behaviour = jnp.full((4,), np.log(0.5), jnp.float32)  # ratio 1 everywhere
    advantages = jnp.array([1.0, 2.0, 3.0, 4.0])
    loss, _ = actor_loss(
        logits, stub_networks(), None, actions, behaviour, advantages, None, 0.2, 0.0, normalize_advantage=True
    )
    assert abs(float(loss)) < 1e-6  # normalised advantages have mean 0


def test_critic_loss_is_half_mean_squared_error():
    values = jnp.array([[1.0], [2.0], [0.0]])
    targets = jnp.array([0.0, 4.0, 0.0])
    loss, info = critic_loss(values, stub_networks(), None, targets)
    assert float(loss) == pytest.approx(0.5 * (1 + 4 + 0) / 3)
    assert info == {}  # the loss itself is the critic's one diagnostic (critic_loss)
