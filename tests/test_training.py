"""End-to-end RCPO on the one-step constrained bandit (reward a, penalty a^2), whose optimum is
known: maximise E[a] s.t. E[a^2] <= alpha gives a* = sqrt(alpha) and lambda* = 1 / (2 sqrt(alpha))."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rcpo_jax
from rcpo_jax.envs import finite_cmdp
from rcpo_jax import RCPOConfig
from rcpo_jax.core.presets import load_preset

ALPHA = 0.25


def bandit_config(cost_limit=ALPHA, iterations=1500, **changes):
    """The ``bandit_square`` preset at ``iterations`` iterations of 64 x 4 steps."""
    values = dict(load_preset("bandit_square"), cost_limit=cost_limit, num_timesteps=64 * 4 * iterations)
    values.update(changes)
    return RCPOConfig(**values)


def greedy_action(cfg, state):
    return float(rcpo_jax.make_policy(cfg, state)(jnp.ones((1, 1)))[0, 0])


SEEDS = 16


@pytest.fixture(scope="module")
def seeds_run():
    """The ``bandit_square`` preset on ``SEEDS`` seeds in one jit."""
    cfg = bandit_config()
    train = jax.jit(jax.vmap(rcpo_jax.make_train(cfg)))
    states, metrics = train(jax.random.split(jax.random.PRNGKey(0), SEEDS))
    return cfg, states, metrics


def exact_bandit_cost(cfg, state) -> float:
    """J_C = E[a^2] of the final tanh-Gaussian policy, evaluated exactly (no sampling)."""
    trainer = rcpo_jax.make_trainer(cfg)
    dist = trainer.networks.distribution.create_dist(
        trainer.networks.actor.apply(state.learner.actor_params, jnp.ones((1, 1)))
    )
    return float(finite_cmdp.tanh_gaussian_expectation(np.square, float(dist.loc[0, 0]), float(dist.scale[0, 0])))


def seed_outcomes(cfg, states, metrics):
    """Per seed of a vmapped run (``states`` and ``metrics`` with a leading ``[S]`` axis): lambda's
    mean over the last 10% of iterations, the final policy's exact J_C / alpha and its greedy
    action, each an ``[S]`` array."""
    tail = max(1, cfg.num_iterations // 10)
    lambda_tails = np.mean(np.asarray(metrics["lagrange_multiplier"])[:, -tail:], axis=1)
    seeds = range(len(lambda_tails))
    finals = [jax.tree.map(lambda x: x[seed], states) for seed in seeds]
    relative_costs = np.array([exact_bandit_cost(cfg, state) / ALPHA for state in finals])
    return lambda_tails, relative_costs, np.array([greedy_action(cfg, state) for state in finals])


def test_rcpo_converges_to_the_constrained_optimum_over_seeds(seeds_run):
    """Judged over 16 seeds, not on one trajectory (whose last lambda moves with float
    reassociation from machine to machine), with bounds outside the spread measured over these
    seeds (docs/results.md, "The bandit over 16 seeds"). The count of seeds on the limit asks 10
    of 16: nearer the measured share it flaked under a float reordering, and a stuck or absent
    lambda leaves no seed there."""
    cfg, states, metrics = seeds_run
    lambda_tails, relative_costs, actions = seed_outcomes(cfg, states, metrics)
    assert abs(np.mean(lambda_tails) - 1.0) < 0.15, f"lambda tails {lambda_tails}, expected about lambda* = 1"
    assert 0.85 <= np.median(relative_costs) <= 1.15, f"J_C / alpha {relative_costs}"
    on_limit = np.sum(np.abs(relative_costs - 1.0) <= 0.15)
    assert on_limit >= 10, f"{on_limit} of {SEEDS} seeds within 15% of alpha: {relative_costs}"
    assert abs(np.median(actions) - np.sqrt(ALPHA)) < 0.05, f"greedy actions {actions}, a* = 0.5"


def test_without_the_constraint_the_policy_goes_past_the_feasible_optimum():
    """A limit the policy never reaches: lambda returns to 0 (the PID integral from 0 has no
    floor above it) and the policy takes the unconstrained optimum."""
    cfg = bandit_config(cost_limit=10.0, iterations=600)
    state, metrics = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    assert greedy_action(cfg, state) > 0.9
    assert float(metrics["lagrange_multiplier"][-1]) == 0.0
    assert float(metrics["constraint_estimate"][-1]) > ALPHA


def test_zero_cost_limit_stays_finite():
    cfg = bandit_config(cost_limit=0.0, iterations=50, lambda_max=5.0)
    state, metrics = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    for name, values in metrics.items():
        if name != "episode_cost":
            assert np.all(np.isfinite(values)), name
    assert 0 < float(metrics["lagrange_multiplier"][-1]) <= 5.0


def test_same_seed_gives_identical_metrics_and_vmap_member_matches_single_run():
    short = bandit_config(iterations=40)
    train = jax.jit(rcpo_jax.make_train(short))
    first_state, first = train(jax.random.PRNGKey(3))
    _, second = train(jax.random.PRNGKey(3))
    for name in first:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)
    _, other = train(jax.random.PRNGKey(4))
    assert not np.array_equal(first["constraint_estimate"], other["constraint_estimate"])
    # A member of a vmapped run is the single run with that key (up to float reassociation,
    # which the closed loop of policy and lambda amplifies over the iterations: compared over
    # the first 16 of 40).
    keys = jnp.stack([jax.random.PRNGKey(3), jax.random.PRNGKey(4)])
    _, batched = jax.jit(jax.vmap(rcpo_jax.make_train(short)))(keys)
    np.testing.assert_allclose(
        batched["lagrange_multiplier"][0, :16], first["lagrange_multiplier"][:16], rtol=2e-3, atol=1e-5
    )


def test_train_step_traces_once():
    cfg = bandit_config(iterations=10)
    trainer = rcpo_jax.make_trainer(cfg)
    traces = []

    def counted(state):
        traces.append(1)
        return trainer.train_step(state)

    step = jax.jit(counted)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    for _ in range(3):
        state, _ = step(state)
    assert len(traces) == 1


def test_trainer_collect_is_the_rollout_train_step_runs():
    """``Trainer.collect`` (timed alone by the bench) with the rollout key ``train_step`` draws
    gives ``[U, T, B]`` transitions whose mean reward is the step's ``step_reward``."""
    cfg = bandit_config(iterations=10)
    trainer = rcpo_jax.make_trainer(cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    rollout_key = jax.random.split(state.rng, 4)[1]
    carry, data = jax.jit(trainer.collect)(state, rollout_key)
    _, metrics = jax.jit(trainer.train_step)(state)
    assert data.reward.shape == (cfg.unrolls_per_iteration, cfg.unroll_length, cfg.num_envs)
    assert data.reward.size == cfg.env_steps_per_iteration
    np.testing.assert_allclose(float(jnp.mean(data.reward)), float(metrics["step_reward"]), rtol=1e-6)


def test_one_value_pass_gives_every_successor_value_on_real_rollouts():
    """``successor_values`` (what ``train_step`` feeds GAE) on the trainer's own rollouts of an
    env with 2-step time limits (several truncations per env per iteration, terminations from
    the crater): V(obs[t + 1]) is V(next_obs[t]) wherever step t did not end its episode, and
    the gathered truncated steps' values are V of their final observations."""
    from rcpo_jax.core.gae import max_truncations_per_env, successor_values

    cfg = RCPOConfig(
        env="risky_chain",
        cost="crater",
        cost_limit=0.1,
        constraint_estimator="episodes",
        num_envs=8,
        unroll_length=3,
        batch_size=8,
        num_minibatches=4,
        num_epochs=1,
        episode_length=2,
        num_timesteps=96,
        lambda_lr=1e-4,
    )
    trainer = rcpo_jax.make_trainer(cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    _, data = jax.jit(trainer.collect)(state, jax.random.PRNGKey(1))
    steps = cfg.unrolls_per_iteration * cfg.unroll_length
    as_steps = lambda x: np.asarray(x).reshape((steps,) + x.shape[2:])  # noqa: E731
    obs, next_obs, term, trunc = map(as_steps, (data.obs, data.next_obs, data.termination, data.truncation))
    assert trunc[:-1].sum(axis=0).max() >= 2 and term.sum() > 0  # both paths are exercised
    value_of = lambda x: jnp.sum(jnp.sin(x * jnp.arange(1.0, x.shape[-1] + 1.0)), axis=-1)  # noqa: E731
    _, next_values = successor_values(
        value_of, obs, next_obs, trunc, max_truncations_per_env(steps, cfg.episode_length)
    )
    expected = np.asarray(value_of(next_obs))
    np.testing.assert_allclose(np.asarray(next_values)[term == 0], expected[term == 0], rtol=1e-6)


def test_flat_optimizer_state_gives_the_same_training():
    """``flat_optimizer_state`` (one Adam moment vector per network, ``optax.flatten``) changes
    the layout of the optimizer state, not the updates: two iterations (32 minibatch steps) with
    global-norm clipping end at the same parameters as the per-array optimizer, to float
    rounding (the global norm sums in another order; over tens of iterations RL amplifies such
    differences, so a longer run is not a test of the layout)."""
    cfg = bandit_config(iterations=2, max_grad_norm=0.5)
    per_array, per_array_metrics = jax.jit(rcpo_jax.make_train(cfg.replace(flat_optimizer_state=False)))(
        jax.random.PRNGKey(3)
    )
    flat, flat_metrics = jax.jit(rcpo_jax.make_train(cfg.replace(flat_optimizer_state=True)))(jax.random.PRNGKey(3))
    # The flat state holds each moment as one vector of all the network's parameters.
    assert len(jax.tree.leaves(flat.learner.actor_opt_state)) < len(jax.tree.leaves(per_array.learner.actor_opt_state))
    for name in ("actor_params", "critic_params"):
        for a, b in zip(
            jax.tree.leaves(getattr(per_array.learner, name)), jax.tree.leaves(getattr(flat.learner, name))
        ):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(flat_metrics["actor_loss"], per_array_metrics["actor_loss"], rtol=1e-4, atol=1e-6)


def test_metrics_have_one_row_per_iteration(seeds_run):
    cfg, _, metrics = seeds_run
    for name in ("episode_reward", "constraint_estimate", "lagrange_multiplier", "env_steps"):
        assert metrics[name].shape == (SEEDS, cfg.num_iterations), name
    np.testing.assert_array_equal(
        metrics["env_steps"][0], cfg.env_steps_per_iteration * np.arange(1, cfg.num_iterations + 1)
    )


def test_theta_projection_bounds_the_actor_norm():
    cfg = bandit_config(iterations=30, theta_max=2.0)
    _, metrics = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    assert np.all(metrics["actor_param_norm"] <= 2.0 + 1e-4)


def test_lambda_stays_within_its_reach(seeds_run):
    """The bound the run header prints (``lagrange.describe_reach``) for the PID update from 0:
    the integral u rises by at most sum_k eta1(k) v_k^+ <= sum_k eta1(k) (v <= 1), and the P and D
    terms scale mu by at most exp(kp + 2 kd), so lambda <= kappa m (exp(sum_k eta1(k)) - 1) exp(kp + 2 kd)."""
    from rcpo_jax.core.schedules import lambda_reach

    cfg, states, metrics = seeds_run
    rule = cfg.multiplier_rule
    rates = np.asarray(metrics["lambda_lr"][0])
    reach = lambda_reach(rule.lambda_lr, cfg.num_iterations)
    np.testing.assert_allclose(np.sum(rates), reach, rtol=1e-4)
    for seed in range(SEEDS):
        kappa = float(states.multiplier.kappa[seed])
        lam = np.asarray(metrics["lagrange_multiplier"][seed])
        gain = np.exp(rule.kp + 2 * rule.kd)
        bound = kappa * rule.scale * np.expm1(np.cumsum(rates)) * gain
        assert np.all(lam <= bound * (1 + 1e-5))
        assert lam.max() <= kappa * rule.scale * np.expm1(reach) * gain * (1 + 1e-5)


@pytest.mark.slow
def test_bfloat16_critic_converges_to_the_same_optimum():
    """Mixed precision keeps the result: with the critic computing in bfloat16, RCPO still ends
    at lambda* = 1, J_C <= alpha and a* = 0.5 on the bandit, averaged over 4 seeds (single
    bandit seeds scatter as much in float32: J_C 0.12-0.29 over 6 seeds)."""
    cfg = bandit_config(critic_dtype="bfloat16")
    states, metrics = jax.jit(jax.vmap(rcpo_jax.make_train(cfg)))(jax.random.split(jax.random.PRNGKey(0), 4))
    tail = cfg.num_iterations // 5
    lam = float(np.mean(metrics["lagrange_multiplier"][:, -1]))
    assert 0.8 < lam < 1.25, f"mean lambda {lam}, expected about lambda* = 1"
    constraint = float(np.mean(metrics["constraint_estimate"][:, -tail:]))
    assert constraint <= ALPHA + 0.03, f"mean J_C {constraint} > alpha {ALPHA} + 0.03"
    actions = [greedy_action(cfg, jax.tree.map(lambda x: x[seed], states)) for seed in range(4)]
    assert abs(np.mean(actions) - np.sqrt(ALPHA)) < 0.15, f"greedy actions {actions}, a* = 0.5"


BASELINE_SEEDS = 8


@pytest.mark.slow
@pytest.mark.parametrize("update", ["ppo_lag", "pid_lag"])
def test_the_lagrangian_baselines_converge_to_the_constrained_optimum_over_seeds(update):
    """OmniSafe's PPO-Lag and Stooke et al.'s PID-Lag (raw cost units, so lambda* = 1 as for the
    paper's update) on the bandit preset, over 8 seeds, with eta1 decaying as the actor's rate
    (power 0.6: with the preset's power 1 PID-Lag's integral, wound up in the first iterations,
    unwinds too slowly and the policy ends over-safe). The bounds lie outside the spread measured
    over these seeds on two hosts (docs/results.md): PPO-Lag's Adam lambda spreads the final costs
    so widely that the count near the limit moves with a CPU's float rounding, while a stuck or
    absent lambda leaves no seed there."""
    lambda_lr = {"kind": "inverse_power", "init": 0.024, "tau": 300.0, "power": 0.6}
    cfg = bandit_config(lambda_update=update, lambda_lr=lambda_lr)
    seeds = jax.random.split(jax.random.PRNGKey(0), BASELINE_SEEDS)
    states, metrics = jax.jit(jax.vmap(rcpo_jax.make_train(cfg)))(seeds)
    lambda_tails, relative_costs, actions = seed_outcomes(cfg, states, metrics)
    assert abs(np.median(lambda_tails) - 1.0) < 0.15, f"lambda tails {lambda_tails}, expected about lambda* = 1"
    assert 0.85 <= np.median(relative_costs) <= 1.15, f"J_C / alpha {relative_costs}"
    on_limit = np.sum(np.abs(relative_costs - 1.0) <= 0.2)
    assert on_limit >= 3, f"{on_limit} of {BASELINE_SEEDS} seeds within 20% of alpha: {relative_costs}"
    assert abs(np.median(actions) - np.sqrt(ALPHA)) < 0.05, f"greedy actions {actions}, a* = 0.5"
