"""The tiny bandit many tests train, as command-line flags and as a config: the one-step bandit
(reward a, cost a^2), 8 envs, 2 minibatches of 8 one-step segments, 2 epochs (16 env steps and
4 SGD steps per iteration), 8-unit networks, a constant lambda rate below the actor's; a few
seconds per run on a CPU."""

from rcpo_jax import RCPOConfig

STEPS_PER_ITERATION = 16
SIZES = (
    "--cost square --num-envs 8 --unroll-length 1 --batch-size 8 --num-minibatches 2 --num-epochs 2 "
    "--episode-length 1 --lambda-lr 0.001 --policy-hidden-sizes 8 --value-hidden-sizes 8"
).split()
"""Every flag but ``--env bandit``: the sizes and rates of the tiny run."""
BANDIT = ["--env", "bandit", *SIZES]
"""The tiny run's flags; add ``--num-timesteps`` (a multiple of ``STEPS_PER_ITERATION``)."""
QUIET = ["--quiet", "--no-plots", "--no-tensorboard"]
"""Run options of a test run: no progress lines, plots or event files."""


def config(iterations: int = 1, **changes) -> RCPOConfig:
    """The tiny run as an ``RCPOConfig`` of ``iterations`` iterations, with ``changes``."""
    return RCPOConfig(
        env="bandit",
        cost="square",
        num_envs=8,
        unroll_length=1,
        batch_size=8,
        num_minibatches=2,
        num_epochs=2,
        episode_length=1,
        num_timesteps=iterations * STEPS_PER_ITERATION,
        lambda_lr=1e-3,
        policy_hidden_sizes=(8,),
        value_hidden_sizes=(8,),
    ).replace(**changes)
