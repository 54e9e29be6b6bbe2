"""Schedules (NumPy vs optax under jit, step by step) and the eta1 < eta2 < eta3 check."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rcpo_jax.core.schedules import Schedule, check_timescales, lambda_reach, per_update_schedule


@pytest.mark.parametrize(
    "schedule",
    [
        Schedule(3e-4),
        Schedule(1e-2, kind="inverse_power", tau=10.0, power=0.6),
        Schedule(5e-3, kind="inverse_power", tau=3.0, power=1.0),
    ],
)
def test_host_and_device_evaluations_agree_under_jit(schedule):
    device = jax.jit(schedule)
    k = np.arange(200)
    np.testing.assert_allclose(np.asarray(jax.vmap(device)(k)), schedule.numpy(k), rtol=1e-6)


def test_inverse_power_values():
    schedule = Schedule(1.0, kind="inverse_power", tau=2.0, power=1.0)
    np.testing.assert_allclose(schedule.numpy(np.array([0, 2, 6])), [1.0, 0.5, 0.25])


def test_optimizer_schedule_counts_iterations_not_updates():
    """With 4 optimizer updates per iteration, updates 0..3 use eta(0), 4..7 eta(1), ..."""
    schedule = Schedule(1.0, kind="inverse_power", tau=1.0, power=1.0)
    per_update = per_update_schedule(schedule, 4)
    optimizer = optax.sgd(per_update)
    param = jnp.float32(0.0)
    state = optimizer.init(param)
    update = jax.jit(lambda s: optimizer.update(jnp.float32(-1.0), s, param))
    steps = []
    for _ in range(12):
        delta, state = update(state)
        steps.append(float(delta))
    np.testing.assert_allclose(steps, np.repeat([1.0, 0.5, 1 / 3], 4), rtol=1e-6)


def test_valid_ordering_is_accepted():
    check_timescales(0.01, 3e-4, 1e-3, num_iterations=100, sgd_updates_per_iteration=128)
    check_timescales(
        Schedule(0.01, kind="inverse_power", tau=10.0, power=0.9),
        Schedule(3e-4, kind="inverse_power", tau=10.0, power=0.6),
        Schedule(1e-3, kind="inverse_power", tau=10.0, power=0.55),
        num_iterations=10_000,
        sgd_updates_per_iteration=128,
    )


def test_lambda_not_slower_than_actor_is_rejected():
    with pytest.raises(ValueError, match=r"k=0 lambda_lr \(eta1\)"):
        check_timescales(0.05, 3e-4, 1e-3, num_iterations=10, sgd_updates_per_iteration=128)


def test_actor_not_slower_than_critic_is_rejected():
    with pytest.raises(ValueError, match=r"k=0 actor_lr.*critic_lr"):
        check_timescales(1e-3, 1e-3, 1e-3, num_iterations=10, sgd_updates_per_iteration=128)


def test_rates_that_cross_later_name_the_first_bad_iteration():
    """Constant lambda rate vs a decaying actor rate: 0.01 < 0.0384 / (1 + k/10) until k = 29."""
    actor = Schedule(3e-4, kind="inverse_power", tau=10.0, power=1.0)
    expected_k = int(np.argmax(~(0.01 < 3e-4 * 128 / (1 + np.arange(100) / 10))))
    assert expected_k == 29
    with pytest.raises(ValueError, match=rf"k={expected_k} lambda_lr"):
        check_timescales(0.01, actor, 1.0, num_iterations=100, sgd_updates_per_iteration=128)
    # A run that ends before the crossing is valid.
    check_timescales(0.01, actor, 1.0, num_iterations=expected_k, sgd_updates_per_iteration=128)


def test_bad_schedule_parameters_name_the_field():
    with pytest.raises(ValueError, match="actor_lr.kind"):
        Schedule(1e-3, kind="cosine").validate("actor_lr")
    with pytest.raises(ValueError, match="lambda_lr.tau"):
        Schedule(1e-3, kind="inverse_power", tau=0.0).validate("lambda_lr")
    with pytest.raises(ValueError, match="critic_lr"):
        Schedule(-1.0).validate("critic_lr")


def test_lambda_reach_is_the_sum_of_the_lambda_rates():
    assert lambda_reach(0.06, 61) == pytest.approx(0.06 * 61)
    schedule = Schedule(1.0, kind="inverse_power", tau=1.0, power=1.0)  # 1 / (1 + k)
    assert lambda_reach(schedule, 4) == pytest.approx(1 + 1 / 2 + 1 / 3 + 1 / 4)
