"""Actor (PPO clipped surrogate) and critic losses against hand-computed NumPy values."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rcpo_jax.core.losses import actor_loss, critic_loss, value_loss
from rcpo_jax.core.networks import CategoricalDistribution, make_actor_critic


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


def test_value_loss_is_half_mean_squared_error_per_critic_summed():
    values = jnp.array([[1.0, 0.5], [2.0, 0.0], [0.0, 1.0]])  # [N, K]: a reward and a cost critic
    targets = jnp.array([[0.0, 0.0], [4.0, 1.0], [0.0, 1.0]])
    loss, info = value_loss(values, targets)
    reward_term, cost_term = 0.5 * (1 + 4 + 0) / 3, 0.5 * (0.25 + 1 + 0) / 3
    assert float(loss) == pytest.approx(reward_term + cost_term)
    assert float(info["critic_loss"]) == pytest.approx(reward_term)
    assert float(info["cost_critic_loss"]) == pytest.approx(cost_term)
    one_loss, one_info = value_loss(values[:, :1], targets[:, :1])  # one (penalized) critic
    assert float(one_loss) == pytest.approx(reward_term) and set(one_info) == {"critic_loss"}


def test_each_critic_gets_only_its_own_term_gradient():
    """The critics' parameters are separate: the cost critic's error moves only the cost critic."""
    networks = make_actor_critic(2, None, (8,), (8,), num_critics=2)
    params = networks.init_critics(jax.random.PRNGKey(0), jnp.zeros((1, 3)))
    obs = jax.random.normal(jax.random.PRNGKey(1), (16, 3))
    values = networks.values(params, obs)
    targets = values.at[:, 1].add(1.0)  # only the cost critic is off
    grads = jax.grad(lambda p: critic_loss(p, networks, obs, targets)[0])(params)
    reward_norm = sum(float(jnp.sum(jnp.abs(g[0]))) for g in jax.tree.leaves(grads))
    cost_norm = sum(float(jnp.sum(jnp.abs(g[1]))) for g in jax.tree.leaves(grads))
    assert reward_norm == 0.0 and cost_norm > 0.0
