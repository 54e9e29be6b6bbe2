"""The two places GAE can be computed (``advantage_refresh``) agree where they must: with one
minibatch and one epoch both read the critics before their update, so one iteration's update is
the same function of the same data (the losses are means, blind to the order of the rows)."""

import jax
import numpy as np
import pytest

from rcpo_jax import RCPOConfig, make_trainer


def chain_config(**changes) -> RCPOConfig:
    """The risky chain with segments that hold terminations (the goal, the crater) and, with an
    episode limit of 5 steps inside 4-step unrolls, truncations too."""
    return RCPOConfig(
        env="risky_chain",
        cost="crater",
        num_envs=8,
        unroll_length=4,
        batch_size=16,
        num_minibatches=1,
        num_epochs=1,
        episode_length=5,
        num_timesteps=8 * 4 * 2 * 3,
        discount=0.9,
        normalize_observations=False,
        policy_hidden_sizes=(8,),
        value_hidden_sizes=(8,),
        lambda_lr=1e-4,
        num_evals=0,
    ).replace(**changes)


@pytest.mark.parametrize("critic", ["separate", pytest.param("penalized", marks=pytest.mark.slow)])
def test_minibatch_and_iteration_refresh_agree_on_one_minibatch_and_one_epoch(critic):
    results = {}
    for refresh in ("minibatch", "iteration"):
        trainer = make_trainer(chain_config(critic=critic, advantage_refresh=refresh))
        state = trainer.init(jax.random.PRNGKey(0), lambda_init=0.7, learn_lambda=False)
        step = jax.jit(trainer.train_step)
        for _ in range(3):
            state, metrics = step(state)
        results[refresh] = (state.learner, metrics)
    (fresh, fresh_metrics), (once, once_metrics) = results["minibatch"], results["iteration"]
    for a, b in zip(
        jax.tree.leaves((fresh.actor_params, fresh.critic_params)),
        jax.tree.leaves((once.actor_params, once.critic_params)),
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=2e-6)
    assert float(fresh_metrics["critic_loss"]) == pytest.approx(float(once_metrics["critic_loss"]), rel=1e-4)
    assert ("cost_critic_loss" in fresh_metrics) == (critic == "separate")


def test_more_minibatches_differ_between_the_two():
    """Over several minibatch steps the fresh GAE reads critics that have moved: not the same."""
    learners = []
    for refresh in ("minibatch", "iteration"):
        trainer = make_trainer(chain_config(advantage_refresh=refresh, num_minibatches=4, batch_size=4, num_epochs=2))
        state, _ = jax.jit(trainer.train_step)(trainer.init(jax.random.PRNGKey(0)))
        learners.append(state.learner.critic_params)
    difference = max(
        float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in zip(*map(jax.tree.leaves, learners))
    )
    assert difference > 1e-6
