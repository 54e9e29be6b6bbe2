"""The lambda update, its projection, the J_C estimators and Gamma_theta, by hand-computed values."""

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rcpo_jax.core.lagrange import (
    MIN_RELATIVE_MULTIPLIER,
    RULES,
    MixedRule,
    NormalizedRule,
    PaperRule,
    PIDLagRule,
    PIDRule,
    PPOLagRule,
    mixed_rule,
    lagrangian_advantage,
    episode_constraint_value,
    init_multiplier,
    lambda_unit,
    multiplier_step,
    normalized_violation,
    kappa_from_spreads,
    rollout_spread,
    lagrange_gradient,
    make_lagrange_optimizer,
    penalized_reward,
    project_actor_params,
    rollout_constraint_estimate,
    update_lagrange_multiplier,
)
from rcpo_jax.core.schedules import Schedule


def make_rule(
    update, lambda_lr=0.02, lambda_max=100.0, kp=0.0, kd=0.0, smoothing=0.0, initial=1.0, gap_decay=1.0, scale=0.1
):
    """The ``update`` rule (a ``MultiplierRule`` subclass) with the tests' usual settings."""
    if update == "paper":
        return PaperRule(lambda_lr=lambda_lr, lambda_max=lambda_max)
    if update == "ppo_lag":
        return PPOLagRule(lambda_lr=lambda_lr, lambda_max=lambda_max)
    if update == "pid_lag":
        return PIDLagRule(lambda_lr=lambda_lr, lambda_max=lambda_max, kp=kp, kd=kd, smoothing=smoothing)
    if update == "pid":
        return PIDRule(lambda_lr=lambda_lr, lambda_max=lambda_max, kp=kp, kd=kd, smoothing=smoothing, scale=scale)
    return NormalizedRule(
        lambda_lr=lambda_lr,
        lambda_max=lambda_max,
        kp=kp,
        kd=kd,
        smoothing=smoothing,
        initial=initial,
        gap_decay=gap_decay,
    )


def step(multiplier, estimate, alpha, lr=0.1, lambda_max=10.0, has_estimate=True):
    optimizer = make_lagrange_optimizer(lr)
    multiplier = jnp.float32(multiplier)
    new, _ = update_lagrange_multiplier(
        multiplier,
        optimizer.init(multiplier),
        optimizer,
        jnp.float32(estimate),
        alpha,
        lambda_max,
        jnp.asarray(has_estimate),
    )
    return float(new)


def test_lambda_rises_when_constraint_violated():
    assert step(1.0, estimate=0.5, alpha=0.25) == pytest.approx(1.0 + 0.1 * 0.25)


def test_lambda_falls_when_constraint_satisfied():
    assert step(1.0, estimate=0.05, alpha=0.25) == pytest.approx(1.0 - 0.1 * 0.20)


def test_lambda_is_projected_onto_zero_lambda_max():
    assert step(0.01, estimate=0.0, alpha=0.25) == 0.0
    assert step(9.99, estimate=5.0, alpha=0.25) == 10.0


def test_no_estimate_leaves_lambda_unchanged():
    assert step(1.0, estimate=5.0, alpha=0.25, has_estimate=False) == pytest.approx(1.0)


def test_zero_cost_limit_is_finite():
    values = [step(0.0, estimate=e, alpha=0.0) for e in (0.0, 0.3, 1e-9)]
    assert all(np.isfinite(values))
    assert values[1] == pytest.approx(0.03)
    assert float(lagrange_gradient(jnp.float32(0.0), 0.0)) == 0.0


def test_gradient_is_seed_equation_7():
    assert float(lagrange_gradient(jnp.float32(0.7), 0.25)) == pytest.approx(-0.45)


def test_penalized_reward():
    np.testing.assert_allclose(
        penalized_reward(jnp.array([1.0, 2.0]), jnp.array([0.5, 1.0]), jnp.float32(2.0)), [0.0, 0.0]
    )


def test_lambda_unit_is_kappa_for_the_scale_free_rules_and_one_for_paper():
    for rule in (make_rule("normalized"), make_rule("pid")):
        assert float(lambda_unit(rule, jnp.float32(2.5))) == 2.5
        assert float(lambda_unit(rule, jnp.float32(np.nan))) == 1.0  # kappa not known yet
    for update in ("paper", "ppo_lag", "pid_lag"):  # raw cost units
        assert float(lambda_unit(make_rule(update), jnp.float32(2.5))) == 1.0


def test_lagrangian_advantage_matches_numpy_and_stays_between_a_r_and_minus_u_a_c():
    rng = np.random.default_rng(2)
    reward_adv, cost_adv = rng.normal(size=40).astype(np.float32), rng.normal(size=40).astype(np.float32)
    for lam, unit in [(0.0, 2.0), (0.5, 2.0), (30.0, 0.1)]:
        # the cost critic learns u c: its advantage is u A_C
        got = np.asarray(
            lagrangian_advantage(
                jnp.asarray(reward_adv), jnp.asarray(unit * cost_adv), jnp.float32(lam), jnp.float32(unit)
            )
        )
        want = (reward_adv.astype(np.float64) - lam * cost_adv) / (1.0 + lam / unit)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        low, high = np.minimum(reward_adv, -unit * cost_adv), np.maximum(reward_adv, -unit * cost_adv)
        assert np.all(got >= low - 1e-5) and np.all(got <= high + 1e-5)


def test_every_rule_is_registered_by_its_name():
    assert set(RULES) == {"pid", "paper", "normalized", "ppo_lag", "pid_lag"} and all(RULES[n].name == n for n in RULES)


def test_rollout_estimates():
    costs = jnp.array([[0.0, 1.0], [0.5, 0.5]])  # per-step mean 0.5
    assert float(rollout_constraint_estimate(costs, "mean", 100, 0.9)) == pytest.approx(0.5)
    assert float(rollout_constraint_estimate(costs, "sum", 100, 0.9)) == pytest.approx(50.0)
    expected = 0.5 * (1 - 0.9**100) / (1 - 0.9)
    assert float(rollout_constraint_estimate(costs, "discounted", 100, 0.9)) == pytest.approx(expected, rel=1e-5)


def test_episode_constraint_values():
    cost_sum, discounted, length = jnp.array([3.0]), jnp.array([2.5]), jnp.array([6.0])
    assert float(episode_constraint_value(cost_sum, discounted, length, "mean")[0]) == 0.5
    assert float(episode_constraint_value(cost_sum, discounted, length, "sum")[0]) == 3.0
    assert float(episode_constraint_value(cost_sum, discounted, length, "discounted")[0]) == 2.5


def test_actor_projection_onto_l2_ball():
    params = {"a": jnp.array([3.0, 0.0]), "b": jnp.array([[4.0]])}  # norm 5
    projected = project_actor_params(params, 1.0)
    assert float(optax.tree.norm(projected)) == pytest.approx(1.0)
    np.testing.assert_allclose(projected["a"], [0.6, 0.0], rtol=1e-6)
    inside = project_actor_params(params, 10.0)
    np.testing.assert_allclose(inside["b"], params["b"])
    assert project_actor_params(params, None) is params


def test_lambda_schedule_counts_iterations():
    """With a schedule, the k-th lambda step uses eta1(k)."""
    schedule = lambda count: 0.1 / (1.0 + count)
    optimizer = make_lagrange_optimizer(schedule)
    multiplier = jnp.float32(0.0)
    state = optimizer.init(multiplier)
    for k in range(3):
        multiplier, state = update_lagrange_multiplier(
            multiplier, state, optimizer, jnp.float32(1.25), 0.25, 100.0, jnp.asarray(True)
        )
    assert float(multiplier) == pytest.approx(0.1 * (1 + 1 / 2 + 1 / 3), rel=1e-6)


# ----- the normalized (scale-free) update, against a NumPy reference ---------------------------


def test_normalized_violation_is_scale_free_and_bounded():
    estimates = [0.5, 0.3, 0.05, 0.9]
    for scale in (0.01, 1.0, 100.0):
        gap_scale, values = jnp.float32(0.0), []
        for estimate in estimates:
            v, gap_scale = normalized_violation(jnp.float32(estimate * scale), jnp.float32(0.25 * scale), gap_scale)
            values.append(float(v))
        # G: 0.25, 0.25, 0.25, 0.65
        np.testing.assert_allclose(values, [1.0, 0.05 / 0.25, -0.2 / 0.25, 1.0], rtol=1e-5)
        assert float(gap_scale) == pytest.approx(0.65 * scale, rel=1e-5)
    # with a decay, G shrinks towards the recent gaps: 0.25, then max(0.05, 0.125) = 0.125
    v, g = normalized_violation(jnp.float32(0.5), jnp.float32(0.25), jnp.float32(0.0), 0.5)
    v, g = normalized_violation(jnp.float32(0.3), jnp.float32(0.25), g, 0.5)
    assert (float(v), float(g)) == pytest.approx((0.4, 0.125), rel=1e-5)
    v, g = normalized_violation(jnp.float32(0.25), jnp.float32(0.25), jnp.float32(0.0))
    assert (float(v), float(g)) == (0.0, 0.0)


def test_rollout_spread_and_penalty_unit():
    rewards = jnp.array([[1.0, 3.0], [1.0, 3.0]])
    assert float(rollout_spread(rewards)) == pytest.approx(1.0)
    assert float(kappa_from_spreads(jnp.float32(1.0), jnp.float32(0.25))) == pytest.approx(4.0)
    assert float(kappa_from_spreads(jnp.float32(0.0), jnp.float32(0.5))) == pytest.approx(2.0)  # constant reward
    assert np.isnan(float(kappa_from_spreads(jnp.float32(1.0), jnp.float32(0.0))))  # no cost spread yet


def reference_normalized(estimates, alpha, spreads, rate, kp, kd, smoothing, initial, lambda_max, decay):
    """NumPy transcription of the normalized update's docstring, float64."""
    scale, integral, smoothed, gap_scale = np.nan, np.log(initial), np.nan, 0.0
    lambdas = []
    for k, (estimate, (reward_spread, cost_spread)) in enumerate(zip(estimates, spreads)):
        if np.isnan(scale) and cost_spread > 0:
            scale = (reward_spread if reward_spread > 0 else 1.0) / cost_spread
        if np.isnan(scale):
            lambdas.append(0.0)
            continue
        gap_scale = max(decay * gap_scale, abs(estimate - alpha))
        v = (estimate - alpha) / gap_scale if gap_scale > 0 else 0.0
        last = v if np.isnan(smoothed) else smoothed
        smoothed = smoothing * last + (1 - smoothing) * v
        low, high = np.log(MIN_RELATIVE_MULTIPLIER * initial), np.log(lambda_max)
        integral = np.clip(integral + rate(k) * v, low, high)
        log_mu = np.clip(integral + kp * smoothed + kd * max(0.0, smoothed - last), low, high)
        lambdas.append(scale * np.exp(log_mu))
    return np.array(lambdas)


def run_rule(rule, estimates, alpha, spreads, learning=None, lambda_init=0.0):
    """``[K]`` lambdas and the last state of ``rule`` stepped from ``lambda_init`` over the
    estimates (learning where ``learning[k]``, default always)."""
    state = init_multiplier(rule, jnp.float32(lambda_init), jnp.float32(alpha), jnp.asarray(True))
    step = jax.jit(lambda *args: multiplier_step(rule, *args))
    lambdas = []
    for k, (estimate, (reward_spread, cost_spread)) in enumerate(zip(estimates, spreads)):
        flag = True if learning is None else learning[k]
        state = step(
            state,
            jnp.float32(estimate),
            jnp.asarray(flag),
            jnp.int32(k),
            jnp.float32(reward_spread),
            jnp.float32(cost_spread),
        )
        lambdas.append(float(state.value))
    return np.array(lambdas), state


def test_normalized_update_matches_numpy_reference():
    rng = np.random.default_rng(0)
    estimates = np.concatenate([rng.uniform(0.3, 0.9, 20), rng.uniform(0.0, 0.2, 20), [0.25] * 5])
    spreads = [(0.0, 0.0), (0.4, 0.0)] + [(0.5, 0.2)] + [(7.0, 9.0)] * 42  # kappa set at k = 2
    schedule = Schedule(init=0.3, kind="inverse_power", tau=10.0, power=1.0)
    for decay in (1.0, 0.9):
        rule = make_rule(
            "normalized",
            lambda_lr=schedule,
            lambda_max=20.0,
            kp=1.5,
            kd=2.0,
            smoothing=0.7,
            initial=0.5,
            gap_decay=decay,
        )
        got, state = run_rule(rule, estimates, 0.25, spreads)
        want = reference_normalized(estimates, 0.25, spreads, schedule.numpy, 1.5, 2.0, 0.7, 0.5, 20.0, decay)
        np.testing.assert_allclose(got, want, rtol=2e-5)
    assert got[0] == got[1] == 0.0 and got[2] > 0  # nothing moves until kappa is known
    assert float(state.kappa) == pytest.approx(2.5)  # the first spreads, not the later ones


def test_normalized_update_floor_ceiling_and_frozen_steps():
    rule = make_rule("normalized", lambda_lr=5.0, lambda_max=8.0, initial=1.0)
    spreads = [(1.0, 0.5)] * 6
    high, _ = run_rule(rule, [10.0] * 6, 0.25, spreads)  # v = 1: 5 per step in log mu
    assert high[-1] == pytest.approx(2.0 * 8.0, rel=1e-5)  # kappa x lambda_max
    low, _ = run_rule(rule, [0.0] * 6, 0.25, spreads)
    assert low[-1] == pytest.approx(2.0 * MIN_RELATIVE_MULTIPLIER, rel=1e-5)
    frozen, state = run_rule(rule, [10.0] * 3, 0.25, spreads, learning=[True, False, False])
    assert frozen[1] == frozen[2] == frozen[0]
    assert float(state.integral) == pytest.approx(np.log(8.0), rel=1e-5)  # the integral is capped too


def test_paper_rule_is_the_plain_update_bit_for_bit():
    """The "paper" rule is Algorithm 1 line 10 exactly: the PID gains, which only the
    normalized update reads, change nothing."""
    rule = make_rule("paper", lambda_lr=0.1, lambda_max=10.0, kp=0.5, kd=0.3, smoothing=0.9)
    estimates = [0.5, 0.7, 0.2, 0.1, 0.9]
    got, state = run_rule(rule, estimates, 0.25, [(1.0, 1.0)] * 5, learning=[True, True, False, True, True])
    optimizer = make_lagrange_optimizer(0.1)
    multiplier = jnp.float32(0.0)
    opt_state = optimizer.init(multiplier)
    want = []
    for estimate, learning in zip(estimates, [True, True, False, True, True]):
        multiplier, opt_state = update_lagrange_multiplier(
            multiplier, opt_state, optimizer, jnp.float32(estimate), jnp.float32(0.25), 10.0, jnp.asarray(learning)
        )
        want.append(float(multiplier))
    assert got.tolist() == want
    assert float(state.integral) == want[-1] and np.isnan(float(state.smoothed))


def test_a_fixed_lambda_state_does_not_move_under_any_rule():
    for rule in (
        make_rule("paper", lambda_lr=0.1),
        make_rule("normalized", lambda_lr=0.5),
        make_rule("pid", lambda_lr=0.5, kp=1.0),
        make_rule("ppo_lag", lambda_lr=0.1),
        make_rule("pid_lag", lambda_lr=0.5, kp=1.0, kd=1.0, smoothing=0.5),
    ):
        state = init_multiplier(rule, jnp.float32(0.7), jnp.float32(0.25), jnp.asarray(False))
        for k in range(3):
            state = multiplier_step(
                rule, state, jnp.float32(0.9), jnp.asarray(True), jnp.int32(k), jnp.float32(1.0), jnp.float32(0.5)
            )
        assert float(state.value) == pytest.approx(0.7), rule.name


# ----- the PID Lagrangian from lambda_init (the default), against a NumPy reference --------------


def reference_pid(estimates, alpha, spreads, rate, kp, kd, smoothing, scale, lambda_max, lambda_init=0.0):
    """NumPy transcription of ``PIDRule``'s docstring, float64."""
    kappa, integral, smoothed, relative_to = np.nan, None, np.nan, 0.0
    u_max = np.log1p(lambda_max / scale)
    lambdas = []
    for k, (estimate, (reward_spread, cost_spread)) in enumerate(zip(estimates, spreads)):
        if np.isnan(kappa) and cost_spread > 0:
            kappa = (reward_spread if reward_spread > 0 else 1.0) / cost_spread
            integral = np.log1p(lambda_init / (kappa * scale))
        if np.isnan(kappa):
            lambdas.append(lambda_init)
            continue
        relative_to = max(relative_to, abs(estimate - alpha))
        if alpha > 0:
            relative_to = min(max(relative_to, 0.25 * alpha), alpha)
        v = float(np.clip((estimate - alpha) / relative_to, -1, 1)) if relative_to > 0 else 0.0
        last = v if np.isnan(smoothed) else smoothed
        smoothed = smoothing * last + (1 - smoothing) * v
        integral = np.clip(integral + rate(k) * v, 0.0, u_max)
        mu = min(scale * np.expm1(integral) * np.exp(kp * smoothed + kd * max(0.0, smoothed - last)), lambda_max)
        lambdas.append(kappa * mu)
    return np.array(lambdas)


def test_pid_update_matches_numpy_reference():
    rng = np.random.default_rng(3)
    estimates = np.concatenate([rng.uniform(0.3, 0.9, 20), rng.uniform(0.0, 0.2, 20), [0.25] * 5])
    spreads = [(0.0, 0.0), (0.4, 0.0)] + [(0.5, 0.2)] + [(7.0, 9.0)] * 42  # kappa set at k = 2
    schedule = Schedule(init=0.3, kind="inverse_power", tau=10.0, power=1.0)
    for alpha, lambda_init in ((0.25, 0.0), (0.25, 0.8), (0.0, 0.0)):
        rule = make_rule("pid", lambda_lr=schedule, lambda_max=20.0, kp=1.5, kd=2.0, smoothing=0.7, scale=0.2)
        got, state = run_rule(rule, estimates, alpha, spreads, lambda_init=lambda_init)
        want = reference_pid(estimates, alpha, spreads, schedule.numpy, 1.5, 2.0, 0.7, 0.2, 20.0, lambda_init)
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-7)
        assert got[0] == got[1] == np.float32(lambda_init)  # held until kappa is known
    assert float(state.kappa) == pytest.approx(2.5)  # the first spreads, not the later ones


def test_pid_starts_at_zero_and_moves_up_and_down_at_the_same_relative_speed():
    """From lambda_init 0 the integral alone (no P, D) rises at twice the limit exactly as fast as
    it falls at no cost, once above the scale m; its log follows eta1 x v."""
    rule = make_rule("pid", lambda_lr=0.5, lambda_max=1e4, scale=0.1)
    spreads = [(1.0, 1.0)] * 12
    up, _ = run_rule(rule, [0.5] * 12, 0.25, spreads)  # J_C = 2 alpha: v = +1
    assert up[0] == pytest.approx(0.1 * np.expm1(0.5), rel=1e-5)  # from 0, not from a multiple of kappa
    top = float(up[-1])
    state = rule.init(jnp.float32(top), jnp.float32(0.25), jnp.asarray(True))
    down = []
    for k in range(12):  # no cost: v = -1
        state = multiplier_step(
            rule, state, jnp.float32(0.0), jnp.asarray(True), jnp.int32(k), jnp.float32(1.0), jnp.float32(1.0)
        )
        down.append(float(state.value))
    np.testing.assert_allclose(np.log1p(np.array(up) / 0.1), 0.5 * np.arange(1, 13), rtol=1e-5)
    np.testing.assert_allclose(
        np.log1p(np.array(down) / 0.1), np.log1p(top / 0.1) - 0.5 * np.arange(1, 13), rtol=1e-4, atol=1e-5
    )
    assert down[-1] == 0.0  # back to 0, not to a floor


def test_pid_violation_is_relative_to_the_largest_gap_within_a_quarter_of_alpha_and_alpha():
    """v = clip(gap / G, -1, 1), G = the largest |gap| so far clipped to [alpha / 4, alpha]: a
    mild violation (the largest gap 0.3 alpha) moves lambda at full speed, a tiny one (0.05 alpha,
    under the floor) at a fifth of it, and after a large one (3 alpha) no cost still counts as
    v = -1, as fast down as up."""
    rule = make_rule("pid", lambda_lr=1.0, scale=0.1)
    spreads = [(1.0, 1.0)] * 3
    mild, _ = run_rule(rule, [0.26, 0.26, 0.26], 0.2, spreads)  # gap 0.06 = G
    np.testing.assert_allclose(np.log1p(mild / 0.1), [1.0, 2.0, 3.0], rtol=1e-5)
    tiny, _ = run_rule(rule, [0.21, 0.21], 0.2, spreads)  # gap 0.01, G = 0.05
    np.testing.assert_allclose(np.log1p(tiny / 0.1), [0.2, 0.4], rtol=1e-4)
    state = rule.init(jnp.float32(0.0), jnp.float32(0.2), jnp.asarray(True))
    for k, estimate in enumerate([0.8, 0.8, 0.0]):  # gap 3 alpha (v = 1, G = alpha), then no cost
        state = multiplier_step(
            rule, state, jnp.float32(estimate), jnp.asarray(True), jnp.int32(k), *map(jnp.float32, (1.0, 1.0))
        )
    assert float(state.gap_scale) == pytest.approx(0.2)  # capped at alpha
    assert float(state.integral) == pytest.approx(1.0, rel=1e-5)  # +1, +1, then -1


def test_pid_violation_is_scale_free():
    """Multiplying the cost and alpha by s leaves mu (lambda / kappa) unchanged: lambda x s
    follows one trajectory."""
    rule = make_rule("pid", lambda_lr=0.3, kp=1.0, kd=1.0, smoothing=0.5)
    rng = np.random.default_rng(4)
    estimates = rng.uniform(0.0, 0.8, 30)
    trajectories = []
    for s in (0.01, 1.0, 100.0):
        got, _ = run_rule(rule, estimates * s, 0.25 * s, [(2.0, 0.5 * s)] * 30)
        trajectories.append(got * s)
    np.testing.assert_allclose(trajectories[0], trajectories[1], rtol=1e-4)
    np.testing.assert_allclose(trajectories[2], trajectories[1], rtol=1e-4)


@pytest.mark.parametrize("update", sorted(RULES))
def test_each_rule_is_built_from_its_own_config_fields(update):
    """``RCPOConfig.multiplier_rule`` is the named rule with lambda_lr, lambda_max and exactly the
    settings the rule declares in ``config_fields`` (a new rule is one new unit)."""
    from rcpo_jax.core.config import RCPOConfig

    rule_class = RULES[update]
    fields = {field.name for field in dataclasses.fields(RCPOConfig)}
    assert set(rule_class.config_fields.values()) <= fields
    cfg = RCPOConfig(env="bandit", cost="square", lambda_update=update, lambda_lr=0.01, lambda_max=7.0, pid_kp=0.3)
    rule = cfg.multiplier_rule
    assert type(rule) is rule_class and rule.lambda_lr == 0.01 and rule.lambda_max == 7.0
    for attribute, name in rule_class.config_fields.items():
        assert getattr(rule, attribute) == float(getattr(cfg, name))


# ----- the field's Lagrangian baselines: OmniSafe's PPO-Lag and Stooke et al.'s PID-Lag ------------

ESTIMATES = [0.9, 0.7, 0.1, 0.05, 0.3, 0.35, 0.0, 0.6]  # J_C around alpha = 0.25: violated, then slack
NO_SPREADS = [(0.0, 0.0)] * len(ESTIMATES)


def reference_ppo_lag(estimates, alpha, lr, lambda_max, lambda_init=0.0, b1=0.9, b2=0.999, eps=1e-8):
    """torch.optim.Adam on the loss -lambda (J_C - alpha), then lambda clamped to [0, lambda_max]
    (OmniSafe's ``Lagrange.update_lagrange_multiplier``), in float64."""
    lam, m, v, out = lambda_init, 0.0, 0.0, []
    for k, estimate in enumerate(estimates, start=1):
        grad = -(estimate - alpha)
        m, v = b1 * m + (1 - b1) * grad, b2 * v + (1 - b2) * grad**2
        lam -= lr * (m / (1 - b1**k)) / (np.sqrt(v / (1 - b2**k)) + eps)
        lam = min(max(lam, 0.0), lambda_max)
        out.append(lam)
    return np.array(out)


def test_ppo_lag_is_adam_on_lambda_projected_onto_zero_lambda_max():
    got, _ = run_rule(
        make_rule("ppo_lag", lambda_lr=0.05, lambda_max=0.12), ESTIMATES, 0.25, NO_SPREADS, lambda_init=0.02
    )
    want = reference_ppo_lag(ESTIMATES, 0.25, 0.05, 0.12, lambda_init=0.02)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    # by hand: Adam's first step is lr x sign(grad) (m / sqrt(v) = 1 after bias correction): + lr
    assert got[0] == pytest.approx(0.07, abs=1e-6)
    assert got.max() == pytest.approx(0.12) and got.min() >= 0.0  # Gamma_lambda's upper end is reached


def test_ppo_lag_holds_lambda_and_its_adam_moments_without_an_estimate():
    rule = make_rule("ppo_lag", lambda_lr=0.05)
    got, state = run_rule(rule, [0.9, 0.9, 0.9], 0.25, NO_SPREADS[:3], learning=[True, False, True])
    want = reference_ppo_lag([0.9, 0.9], 0.25, 0.05, 100.0)
    np.testing.assert_allclose(got, [want[0], want[0], want[1]], rtol=1e-5, atol=1e-6)
    assert int(state.adam_state.count) == 2


def reference_pid_lag(estimates, alpha, ki, kp, kd, smoothing, lambda_max, lambda_init=0.0):
    """Stooke, Achiam & Abbeel (2020) Algorithm 2 with their code's moving averages (from 0), in
    float64: I <- max(0, I + e), lambda = clip(Kp e~ + Ki I + Kd max(0, J~_k - J~_{k-1}), 0, lambda_max)."""
    integral, smoothed, cost, out = lambda_init / ki, 0.0, 0.0, []
    for estimate in estimates:
        error = estimate - alpha
        integral = max(0.0, integral + error)
        smoothed = smoothing * smoothed + (1 - smoothing) * error
        previous, cost = cost, smoothing * cost + (1 - smoothing) * estimate
        out.append(min(max(kp * smoothed + ki * integral + kd * max(0.0, cost - previous), 0.0), lambda_max))
    return np.array(out)


def test_pid_lag_is_algorithm_2_of_stooke_et_al():
    # smoothing 0: Algorithm 2 as printed; by hand for J_C = 0.9, 0.7 (alpha 0.25, Ki 0.1, Kp 1, Kd 2):
    # e = 0.65: I = 0.65, D = 0.9 (from J_prev = 0): lambda = 0.65 + 0.065 + 1.8 = 2.515;
    # e = 0.45: I = 1.1, D = 0 (J falls): lambda = 0.45 + 0.11 = 0.56
    rule = make_rule("pid_lag", lambda_lr=0.1, kp=1.0, kd=2.0, smoothing=0.0)
    got, _ = run_rule(rule, ESTIMATES, 0.25, NO_SPREADS)
    assert got[:2] == pytest.approx([2.515, 0.56], abs=1e-6)
    np.testing.assert_allclose(got, reference_pid_lag(ESTIMATES, 0.25, 0.1, 1.0, 2.0, 0.0, 100.0), rtol=1e-5, atol=1e-6)
    for smoothing, lambda_max, lambda_init in ((0.5, 100.0, 0.0), (0.8, 0.6, 0.3)):
        rule = make_rule("pid_lag", lambda_lr=0.2, kp=0.5, kd=1.0, smoothing=smoothing, lambda_max=lambda_max)
        got, state = run_rule(rule, ESTIMATES, 0.25, NO_SPREADS, lambda_init=lambda_init)
        want = reference_pid_lag(ESTIMATES, 0.25, 0.2, 0.5, 1.0, smoothing, lambda_max, lambda_init)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        assert np.isnan(float(state.kappa)) and float(state.integral) >= 0.0


def test_a_mixed_rule_steps_each_member_by_its_own_rule():
    """Members of different rules in one vmapped state (a sweep with --baselines): each one's
    lambdas are those of its rule alone, and a single rule needs no dispatch."""
    rules = (
        make_rule("pid", lambda_lr=0.5, kp=0.5, kd=0.5),
        make_rule("ppo_lag", lambda_lr=0.05),
        make_rule("pid_lag"),
    )
    assert mixed_rule(rules[:1]) is rules[0]
    mixed = mixed_rule(rules)
    assert isinstance(mixed, MixedRule) and mixed.reads_spreads
    spreads = [(1.0, 0.5)] * len(ESTIMATES)
    state = jax.vmap(lambda i: init_multiplier(mixed, jnp.float32(0.1), jnp.float32(0.25), jnp.asarray(True), i))(
        jnp.arange(3)
    )
    step = jax.jit(jax.vmap(lambda s, e, k, r, c: multiplier_step(mixed, s, e, jnp.asarray(True), k, r, c)))
    unit = jax.vmap(lambda s: mixed.unit_of(s, jnp.float32(1.0), jnp.float32(0.5)))
    lambdas = []
    for k, (estimate, (reward_spread, cost_spread)) in enumerate(zip(ESTIMATES, spreads)):
        full = lambda x: jnp.full((3,), x)  # noqa: E731
        state = step(
            state,
            full(jnp.float32(estimate)),
            full(jnp.int32(k)),
            full(jnp.float32(reward_spread)),
            full(jnp.float32(cost_spread)),
        )
        lambdas.append(np.asarray(state.value))
    lambdas = np.array(lambdas)
    for i, rule in enumerate(rules):
        alone, _ = run_rule(rule, ESTIMATES, 0.25, spreads, lambda_init=0.1)
        np.testing.assert_allclose(lambdas[:, i], alone, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(unit(state)), [2.0, 1.0, 1.0])  # kappa for "pid" only


def reference_paper(estimates, alpha, lr, lambda_max, lambda_init=0.0):
    """Algorithm 1 line 10 in float64: lambda <- clip(lambda + lr (J_C - alpha), 0, lambda_max)."""
    lam, out = lambda_init, []
    for estimate in estimates:
        lam = min(max(lam + lr * (estimate - alpha), 0.0), lambda_max)
        out.append(lam)
    return np.array(out)


PER_CONSTRAINT_REFERENCES = {
    "paper": lambda e, a, s: reference_paper(e, a, 0.02, 100.0),
    "pid": lambda e, a, s: reference_pid(e, a, s, lambda k: 0.3, 1.5, 2.0, 0.7, 0.2, 20.0),
    "normalized": lambda e, a, s: reference_normalized(e, a, s, lambda k: 0.3, 1.5, 2.0, 0.7, 0.5, 20.0, 0.9),
    "ppo_lag": lambda e, a, s: reference_ppo_lag(e, a, 0.05, 100.0),
    "pid_lag": lambda e, a, s: reference_pid_lag(e, a, 0.2, 0.5, 1.0, 0.5, 100.0),
}
PER_CONSTRAINT_SETTINGS = {
    "paper": {},
    "pid": dict(lambda_lr=0.3, lambda_max=20.0, kp=1.5, kd=2.0, smoothing=0.7, scale=0.2),
    "normalized": dict(lambda_lr=0.3, lambda_max=20.0, kp=1.5, kd=2.0, smoothing=0.7, initial=0.5, gap_decay=0.9),
    "ppo_lag": dict(lambda_lr=0.05),
    "pid_lag": dict(lambda_lr=0.2, kp=0.5, kd=1.0, smoothing=0.5),
}


@pytest.mark.parametrize("update", sorted(PER_CONSTRAINT_REFERENCES))
def test_per_constraint_rule_steps_each_constraint_as_its_numpy_reference(update):
    """K = 2 constraints, each with its own alpha, J_C estimates and cost spread (so its own
    kappa): lambda_i follows the rule's NumPy reference of constraint i alone."""
    from rcpo_jax.core.lagrange import PerConstraint, per_constraint

    rng = np.random.default_rng(5)
    alphas = np.array([0.25, 4.0])
    estimates = np.stack([rng.uniform(0.0, 0.6, 30), rng.uniform(1.0, 8.0, 30)], axis=1)  # [k, K]
    reward_spread, cost_spreads = 0.5, np.array([0.2, 2.0])
    rule = make_rule(update, **PER_CONSTRAINT_SETTINGS[update])
    assert per_constraint(rule, 1) is rule
    vector = per_constraint(rule, 2)
    assert isinstance(vector, PerConstraint) and vector.reads_spreads == rule.reads_spreads
    state = init_multiplier(vector, jnp.float32(0.0), jnp.asarray(alphas, jnp.float32), jnp.asarray(True))
    assert state.value.shape == (2,) and state.learn_lambda.shape == state.rule_index.shape == ()
    step = jax.jit(lambda *args: multiplier_step(vector, *args))
    lambdas = []
    for k, estimate in enumerate(estimates):
        state = step(
            state,
            jnp.asarray(estimate, jnp.float32),
            jnp.asarray(True),
            jnp.int32(k),
            jnp.float32(reward_spread),
            jnp.asarray(cost_spreads, jnp.float32),
        )
        lambdas.append(np.asarray(state.value))
    lambdas = np.array(lambdas)
    for i in range(2):
        spreads = [(reward_spread, cost_spreads[i])] * len(estimates)
        want = PER_CONSTRAINT_REFERENCES[update](estimates[:, i], alphas[i], spreads)
        np.testing.assert_allclose(lambdas[:, i], want, rtol=2e-5, atol=1e-6, err_msg=f"constraint {i}")
    units = np.asarray(vector.unit_of(state, jnp.float32(reward_spread), jnp.asarray(cost_spreads, jnp.float32)))
    np.testing.assert_allclose(units, reward_spread / cost_spreads if rule.reads_spreads else [1.0, 1.0], rtol=1e-6)


def test_per_constraint_mixed_rule_and_held_lambdas():
    """A sweep's ``MixedRule`` under ``PerConstraint``: each member's K lambdas by its rule;
    a member with learn_lambda off holds all K."""
    from rcpo_jax.core.lagrange import per_constraint

    rules = (make_rule("paper"), make_rule("ppo_lag", lambda_lr=0.05))
    vector = per_constraint(mixed_rule(rules), 2)
    alphas = jnp.asarray([0.25, 0.5], jnp.float32)
    init = lambda i, learn: init_multiplier(vector, jnp.float32(0.1), alphas, jnp.asarray(learn), i)  # noqa: E731
    state = jax.vmap(init)(jnp.arange(3) % 2, jnp.asarray([True, True, False]))
    step = jax.jit(
        jax.vmap(lambda s: multiplier_step(vector, s, jnp.asarray([0.9, 0.1]), jnp.asarray(True), 0, 1.0, jnp.ones(2)))
    )
    values = np.asarray(step(state).value)
    np.testing.assert_allclose(values[0], [0.1 + 0.02 * 0.65, 0.1 - 0.02 * 0.4], rtol=1e-6)
    np.testing.assert_allclose(values[1], [0.15, 0.05], rtol=1e-5)  # Adam's first step: lr x sign
    np.testing.assert_allclose(values[2], [0.1, 0.1])


def test_lagrangian_advantage_of_several_cost_critics_matches_numpy_and_one_of_them_the_single_one():
    """K cost critics ``[..., K]``: (A_R - sum_i mu_i u_i A_Ci) / (1 + sum_i mu_i); with K = 1 the single critic's."""
    rng = np.random.default_rng(2)
    a_r, a_c = rng.normal(size=(5,)), rng.normal(size=(5, 2))
    lam, unit = np.array([0.5, 3.0]), np.array([2.0, 0.5])
    got = lagrangian_advantage(jnp.asarray(a_r), jnp.asarray(a_c), jnp.asarray(lam), jnp.asarray(unit))
    mu = lam / unit
    np.testing.assert_allclose(np.asarray(got), (a_r - a_c @ mu) / (1 + mu.sum()), rtol=1e-5)
    one = lagrangian_advantage(jnp.asarray(a_r), jnp.asarray(a_c[:, :1]), jnp.asarray(lam[:1]), jnp.asarray(unit[:1]))
    np.testing.assert_allclose(one, lagrangian_advantage(a_r, a_c[:, 0], lam[0], unit[0]), rtol=1e-6)


def test_constraint_estimates_of_several_kinds():
    """Each of K costs by its own kind: the rollout estimate and the finished episodes' J_C."""
    from rcpo_jax.core.lagrange import episode_constraint_values, rollout_constraint_estimates

    costs = jnp.asarray(np.random.default_rng(1).uniform(size=(3, 4, 2)), jnp.float32)
    kinds = ("mean", "sum")
    got = rollout_constraint_estimates(costs, kinds, 10, 0.9)
    want = [rollout_constraint_estimate(costs[..., i], kind, 10, 0.9) for i, kind in enumerate(kinds)]
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6)
    sums, discounted, length = jnp.asarray([[3.0, 6.0]]), jnp.asarray([[2.5, 1.0]]), jnp.asarray([6.0])
    np.testing.assert_allclose(
        episode_constraint_values(sums, discounted, length, ("mean", "discounted")), [[0.5, 1.0]]
    )
