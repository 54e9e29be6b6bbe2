"""Learning-rate schedules for the three RCPO timescales and the check that orders them.

A schedule is indexed by the RCPO iteration k (one rollout + one round of actor/critic SGD + one
lambda step), never by optimizer updates: the eta_i(k) of Tessler, Mankowitz & Mannor (2019) are
per-iteration step sizes. The
same formula is evaluated with NumPy on the host (for the ordering check, before anything
compiles) and with jax.numpy inside optax (for training); tests assert the two agree.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, Union

import jax.numpy as jnp
import numpy as np

SCHEDULE_KINDS = ("constant", "inverse_power")


@dataclasses.dataclass(frozen=True)
class Schedule:
    """eta(k) = init for "constant"; eta(k) = init / (1 + k / tau) ** power for "inverse_power".

    The inverse-power form meets the Robbins-Monro conditions (sum eta = inf, sum eta^2 < inf)
    for 0.5 < power <= 1; choosing a larger power for lambda than for the actor also gives
    eta1 / eta2 -> 0, Assumption 2.3 of Tessler, Mankowitz & Mannor (2019).
    """

    init: float
    kind: str = "constant"
    tau: float = 1.0
    power: float = 1.0

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "Schedule":
        """A schedule from its JSON form, e.g. ``{"kind": "inverse_power", "init": 3e-4, ...}``.

        Raises:
          ValueError listing unknown keys (and the valid ones) or naming a missing ``init``.
        """
        valid = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(values) - set(valid))
        if unknown:
            raise ValueError(f"unknown schedule key(s) {unknown}; valid: {valid}")
        if "init" not in values:
            raise ValueError(f"a schedule needs its initial rate 'init'; valid keys: {valid}")
        return cls(**values)

    def validate(self, field: str) -> None:
        """Raises ``ValueError`` naming ``field`` if a parameter is out of range."""
        if self.kind not in SCHEDULE_KINDS:
            raise ValueError(f"{field}.kind: {self.kind!r} is not one of {SCHEDULE_KINDS}")
        for name in ("init", "tau", "power"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{field}.{name}: must be a number, got {value!r}")
            if abs(value) > float(np.finfo(np.float64).max):  # an int beyond any float
                raise ValueError(f"{field}.{name}: must be finite, got {value!r}")
        if not (np.isfinite(self.init) and self.init > 0):
            raise ValueError(f"{field}: initial rate must be finite and > 0, got {self.init}")
        if self.kind == "inverse_power":
            if not (np.isfinite(self.tau) and self.tau > 0):
                raise ValueError(f"{field}.tau: must be finite and > 0, got {self.tau}")
            if not (np.isfinite(self.power) and 0 < self.power <= 10):
                raise ValueError(f"{field}.power: must be in (0, 10], got {self.power}")

    def numpy(self, k: np.ndarray) -> np.ndarray:
        """Host evaluation: ``k`` ``[N]`` iterations -> ``[N]`` float64 rates."""
        k = np.asarray(k, np.float64)
        if self.kind == "constant":
            return np.full_like(k, self.init)
        return self.init / (1.0 + k / self.tau) ** self.power

    def __call__(self, k):
        """Device evaluation: int/float ``k`` (any shape) -> float32 rates of the same shape."""
        k = jnp.asarray(k, jnp.float32)
        if self.kind == "constant":
            return jnp.full_like(k, self.init)
        return self.init / (1.0 + k / self.tau) ** self.power


LearningRate = Union[float, Schedule]


def as_schedule(rate: LearningRate) -> Schedule:
    """A float is a constant schedule; a ``Schedule`` is returned unchanged."""
    if isinstance(rate, Schedule):
        return rate
    return Schedule(init=float(rate))


def lambda_reach(lambda_lr: LearningRate, num_iterations: int) -> float:
    """The most lambda can rise over ``num_iterations`` plain-SGD steps per unit of sustained
    constraint gap: ``sum_k eta1(k)``, since lambda_K <= lambda_0 + sum_k eta1(k) max(0, J_C,k -
    alpha). If fixed-lambda runs show a task needs a larger lambda than reach x gap, RCPO cannot
    become feasible within that budget whatever its other settings (for the "paper" update; the
    "normalized" update's reach is in log mu: ``lagrange.describe_reach``)."""
    schedule = as_schedule(lambda_lr)
    return float(sum(np.sum(schedule.numpy(k)) for k in iteration_chunks(num_iterations)))


def per_update_schedule(rate: LearningRate, updates_per_iteration: int) -> Callable:
    """An optax schedule (optimizer-update count -> rate) that stays at eta(k) for all the
    ``updates_per_iteration`` optimizer updates of iteration k."""
    schedule = as_schedule(rate)
    return lambda count: schedule(count // updates_per_iteration)


def check_timescales(
    lambda_lr: LearningRate,
    actor_lr: LearningRate,
    critic_lr: LearningRate,
    num_iterations: int,
    sgd_updates_per_iteration: int,
) -> None:
    """Enforces eta1(k) < eta2(k) < eta3(k) for every iteration k of the run.

    The rates compared are per RCPO iteration: lambda takes one step per iteration, while actor and
    critic each take ``sgd_updates_per_iteration`` (epochs x minibatches) optimizer steps, so their
    per-iteration rates are ``lr(k) * sgd_updates_per_iteration``. (Comparing a single lambda step
    with a single minibatch step instead would make lambda move ``sgd_updates_per_iteration``
    times slower than the ordering requires: too slow to reach the constraint.)

    Raises:
      ValueError naming the rates and the first iteration k where the ordering fails.
    """
    for k in iteration_chunks(num_iterations):  # in chunks: O(1) memory however long the run
        _check_timescales_at(k, lambda_lr, actor_lr, critic_lr, sgd_updates_per_iteration)


def iteration_chunks(num_iterations: int, size: int = 1 << 20):
    """``np.arange(num_iterations)`` as consecutive ``[<= size]`` int64 pieces (memory O(size))."""
    for start in range(0, num_iterations, size):
        yield np.arange(start, min(start + size, num_iterations), dtype=np.int64)


def _check_timescales_at(k, lambda_lr, actor_lr, critic_lr, sgd_updates_per_iteration: int) -> None:
    """``check_timescales`` at the iterations ``k`` ``[N]``."""
    eta1 = as_schedule(lambda_lr).numpy(k)
    eta2 = as_schedule(actor_lr).numpy(k) * sgd_updates_per_iteration
    eta3 = as_schedule(critic_lr).numpy(k) * sgd_updates_per_iteration
    for slow, fast, slow_name, fast_name in (
        (eta1, eta2, "lambda_lr (eta1)", f"actor_lr x {sgd_updates_per_iteration} updates (eta2)"),
        (
            eta2,
            eta3,
            f"actor_lr x {sgd_updates_per_iteration} updates (eta2)",
            f"critic_lr x {sgd_updates_per_iteration} updates (eta3)",
        ),
    ):
        bad = np.nonzero(~(slow < fast))[0]
        if bad.size:
            i = int(bad[0])
            first = int(k[i])
            hint = ""
            if slow is eta1:  # the usual case: a config smaller than the defaults' 128 updates
                start = as_schedule(actor_lr).init * sgd_updates_per_iteration
                hint = (
                    f"; e.g. lambda_lr={0.5 * start:.3g}, half the actor's per-iteration rate "
                    "(on the actor's schedule if it decays)"
                )
            raise ValueError(
                "learning rates: the timescales must satisfy eta1(k) < eta2(k) < eta3(k) per "
                f"iteration, but at iteration k={first} {slow_name}={slow[i]:.6g} is not below "
                f"{fast_name}={fast[i]:.6g}{hint}"
            )
