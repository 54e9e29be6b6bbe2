"""The Lagrangian side of RCPO (Tessler, Mankowitz & Mannor 2019): the penalized reward, the
Lagrangian advantage of separate reward and cost critics, the J_C estimate, lambda's update and
the projections Gamma_lambda and Gamma_theta.

The multiplier updates (``RCPOConfig.lambda_update``) are one ``MultiplierRule`` subclass each,
behind ``init`` (a fresh ``types.MultiplierState``) and ``step`` (the next one), listed in ``RULES``:

* "pid" (``PIDRule``, the default): a PID Lagrangian (Stooke, Achiam & Abbeel 2020) in
  scale-free units, lambda = kappa x mu, from lambda_init (0), moving up and down at the same
  relative speed.
* "paper" (``PaperRule``): Algorithm 1 line 10 exactly, lambda <- Gamma_lambda[lambda + eta1(k)
  (J_C - alpha)] (SGD on lambda; Gamma_lambda clips to [0, lambda_max]).
* "normalized" (``NormalizedRule``): the former default, mu in log space from mu_0.
* "ppo_lag" (``PPOLagRule``): OmniSafe's PPO-Lag (Ji et al., OmniSafe, JMLR 2024), Adam on lambda.
* "pid_lag" (``PIDLagRule``): Stooke, Achiam & Abbeel (2020) Algorithm 2, raw units.

A sweep whose members run different rules steps them through one ``MixedRule`` (``mixed_rule``),
which switches on each member's ``MultiplierState.rule_index``.

kappa, lambda's unit, is the ratio of the per-step reward and cost spreads of the first rollout
that has a cost spread: multiplying the cost and alpha by s multiplies kappa by 1 / s and leaves
mu's trajectory unchanged (docs/algorithm.md).
"""

from __future__ import annotations

import dataclasses
import functools
from types import MappingProxyType
from typing import ClassVar, Mapping, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rcpo_jax.core.schedules import LearningRate, as_schedule, lambda_reach
from rcpo_jax.core.types import MultiplierState

GAP_FLOOR = 0.25
"""The PID rule's gap scale G is at least this fraction of alpha: a violation of a quarter of the
limit counts in full, a smaller one less, so noise around the limit is not amplified to full
steps when no large gap was ever seen."""
MIN_RELATIVE_MULTIPLIER = 1e-3
"""The normalized update's floor on mu = lambda / kappa: log mu cannot run off to -inf while the
constraint is slack, so lambda can rise again within a few iterations once it binds."""


def penalized_reward(reward: jax.Array, cost: jax.Array, lagrange_multiplier: jax.Array) -> jax.Array:
    """r_hat = r - lambda * c (Definition 2.3 of the paper); any shape, broadcast against ``[]``
    lambda. K costs (``cost [..., K]`` beside ``reward [...]``, lambda ``[K]``): r - sum_i lambda_i c_i."""
    if cost.ndim > reward.ndim:
        return reward - jnp.sum(lagrange_multiplier * cost, axis=-1)
    return reward - lagrange_multiplier * cost


def rollout_constraint_estimate(costs: jax.Array, constraint: str, episode_length: int, discount: float) -> jax.Array:
    """Monte-Carlo J_C from every transition of a rollout (estimator "rollout").

    The batch mean of c over all ``[..., T, B]`` collected steps estimates the per-step penalty
    under the current policy's state distribution. For "mean" that is J_C itself (the per-episode
    average penalty, exact for fixed-length episodes); for "sum" it is scaled by the episode
    length and for "discounted" by sum_{t<L} gamma^t, i.e. J_C of a full-length episode at the
    observed per-step rate (an over-estimate when episodes terminate early, so lambda errs on the
    safe side).

    Returns:
      ``[]`` float32 estimate.
    """
    rate = jnp.mean(costs)
    if constraint == "mean":
        return rate
    if constraint == "sum":
        return rate * episode_length
    return rate * (1.0 - discount**episode_length) / (1.0 - discount)


def episode_constraint_value(
    cost_sum: jax.Array, discounted_cost_sum: jax.Array, length: jax.Array, constraint: str
) -> jax.Array:
    """J_C of finished episodes from their running sums (``[B]`` each) -> ``[B]``."""
    if constraint == "mean":
        return cost_sum / jnp.maximum(length, 1.0)
    if constraint == "sum":
        return cost_sum
    return discounted_cost_sum


def episode_constraint_values(
    cost_sum: jax.Array, discounted_cost_sum: jax.Array, length: jax.Array, constraints
) -> jax.Array:
    """``episode_constraint_value`` of one kind (a str: ``[B]`` sums -> ``[B]``) or of K kinds (a
    tuple: ``[B, K]`` sums, ``[B]`` lengths -> ``[B, K]``, each cost's J_C by its own kind)."""
    if isinstance(constraints, str):
        return episode_constraint_value(cost_sum, discounted_cost_sum, length, constraints)
    return jnp.stack(
        [
            episode_constraint_value(cost_sum[..., i], discounted_cost_sum[..., i], length, kind)
            for i, kind in enumerate(constraints)
        ],
        axis=-1,
    )


def rollout_constraint_estimates(costs: jax.Array, constraints, episode_length: int, discount: float) -> jax.Array:
    """``rollout_constraint_estimate`` of one kind (a str: ``[]``) or of K kinds (a tuple: costs
    ``[..., K]`` -> ``[K]``, each by its own kind)."""
    if isinstance(constraints, str):
        return rollout_constraint_estimate(costs, constraints, episode_length, discount)
    return jnp.stack(
        [
            rollout_constraint_estimate(costs[..., i], kind, episode_length, discount)
            for i, kind in enumerate(constraints)
        ]
    )


def lagrange_gradient(constraint_estimate: jax.Array, cost_limit: float) -> jax.Array:
    """grad_lambda L(lambda, theta) = -(J_C - alpha) (the paper's eq. 7); ``[]``."""
    return -(constraint_estimate - cost_limit)


def make_lagrange_optimizer(lambda_lr) -> optax.GradientTransformation:
    """Plain SGD on lambda, so eta1 keeps its meaning (Adam would move lambda by ~lr whatever the
    violation). ``lambda_lr`` is a float or an optax schedule over lambda steps (= iterations)."""
    return optax.sgd(lambda_lr)


def update_lagrange_multiplier(
    lagrange_multiplier: jax.Array,
    opt_state: optax.OptState,
    optimizer: optax.GradientTransformation,
    constraint_estimate: jax.Array,
    cost_limit: float,
    lambda_max: float,
    has_estimate: jax.Array,
) -> Tuple[jax.Array, optax.OptState]:
    """lambda <- Gamma_lambda[lambda + eta1(k) (J_C - alpha)] (Algorithm 1 line 10, eq. 5).

    Gamma_lambda clips to [0, lambda_max]. Where ``has_estimate`` is false (no Monte-Carlo sample
    of J_C this iteration) the gradient is zero; the optimizer still counts the iteration so
    eta1(k) stays indexed by k.

    Returns:
      ``(new lambda [], new optimizer state)``.
    """
    gradient = jnp.where(has_estimate, lagrange_gradient(constraint_estimate, cost_limit), 0.0)
    updates, opt_state = optimizer.update(gradient, opt_state, lagrange_multiplier)
    new_multiplier = jnp.clip(optax.apply_updates(lagrange_multiplier, updates), 0.0, lambda_max)
    return new_multiplier, opt_state


def normalized_violation(
    constraint_estimate: jax.Array, cost_limit: jax.Array, gap_scale: jax.Array, decay: float = 1.0
) -> Tuple[jax.Array, jax.Array]:
    """v = (J_C - alpha) / G in [-1, 1], with G_k = max(|J_C,k - alpha|, decay x G_{k-1}) (the
    largest gap so far for decay 1): scale-free (J_C, alpha and G scale together) and, unlike a
    gap relative to alpha, as large for a limit a few percent below the unconstrained cost as for
    one far below it. A decay below 1 lets G shrink to the recent gaps after the first transient.

    Args:
      constraint_estimate, cost_limit: ``[]`` J_C estimate and alpha.
      gap_scale: ``[]`` G before this iteration (0 before any).
      decay: the factor on the previous G.

    Returns:
      ``(v [], G [])``; v is 0 while every gap so far is 0.
    """
    gap = constraint_estimate - cost_limit
    gap_scale = jnp.maximum(decay * gap_scale, jnp.abs(gap))
    return jnp.where(gap_scale > 0, gap / jnp.where(gap_scale > 0, gap_scale, 1.0), 0.0), gap_scale


def rollout_spread(values: jax.Array, parallel=None) -> jax.Array:
    """Standard deviation of every element of ``values`` (``[U, T, B]`` per-step rewards or
    costs), over the global batch when ``parallel`` (a ``DataParallel``) is sharded; ``[]``."""
    mean = jnp.mean(values)
    square = jnp.mean(jnp.square(values))
    if parallel is not None:
        mean, square = parallel.mean(mean), parallel.mean(square)
    return jnp.sqrt(jnp.maximum(square - mean * mean, 0.0))


def kappa_from_spreads(reward_spread: jax.Array, cost_spread: jax.Array) -> jax.Array:
    """kappa = reward spread / cost spread (per step): lambda's unit in the normalized update,
    reward per unit of cost. A constant reward counts as spread 1. NaN while the cost has no
    spread (nothing yet says what a unit of cost is worth); ``[]``."""
    reward_unit = jnp.where(reward_spread > 0, reward_spread, 1.0)
    return jnp.where(cost_spread > 0, reward_unit / jnp.where(cost_spread > 0, cost_spread, 1.0), jnp.nan)


@dataclasses.dataclass(frozen=True)
class MultiplierRule:
    """One multiplier update behind one interface: ``init`` makes a fresh ``MultiplierState``,
    ``step`` takes one and returns the next (static: fixed for a compiled trainer). A new rule is
    one new subclass registered in ``RULES``; ``RCPOConfig.multiplier_rule`` builds the configured one.

    Attributes:
      lambda_lr: eta1(k), a float or ``Schedule`` over iterations, in the rule's units.
      lambda_max: Gamma_lambda's bound (in the rule's units: lambda, or mu = lambda / kappa).
    """

    lambda_lr: LearningRate
    lambda_max: float

    name: ClassVar[str] = ""
    config_fields: ClassVar[Mapping[str, str]] = MappingProxyType({})
    """The rule's own settings: attribute -> the ``RCPOConfig`` field it is read from."""
    reads_spreads: ClassVar[bool] = False
    """Whether ``step`` reads the rollout's reward and cost spreads (to set kappa)."""

    def init(
        self, lambda_init: jax.Array, cost_limit: jax.Array, learn_lambda: jax.Array, rule_index=None
    ) -> MultiplierState:
        """A fresh state: lambda = ``lambda_init`` (``[]`` float32), alpha = ``cost_limit``
        (``[]``), ``learn_lambda`` (``[]`` bool; false holds lambda at ``lambda_init``),
        ``rule_index`` (``[]`` int32, default 0: read by ``MixedRule`` only). Every field of every
        rule is there, so that states of different rules have one structure."""
        return MultiplierState(
            value=lambda_init,
            integral=self.initial_integral(lambda_init),
            smoothed=jnp.full((), jnp.nan, jnp.float32),
            kappa=jnp.full((), jnp.nan, jnp.float32),
            gap_scale=jnp.zeros((), jnp.float32),
            opt_state=make_lagrange_optimizer(as_schedule(self.lambda_lr)).init(lambda_init),
            adam_state=optax.scale_by_adam().init(lambda_init),
            smoothed_cost=jnp.zeros((), jnp.float32),
            cost_limit=cost_limit,
            learn_lambda=learn_lambda,
            rule_index=jnp.asarray(0 if rule_index is None else rule_index, jnp.int32),
        )

    def initial_integral(self, lambda_init: jax.Array) -> jax.Array:
        """The integral term of a fresh state (``[]``)."""
        raise NotImplementedError

    def step(
        self,
        previous: MultiplierState,
        constraint_estimate: jax.Array,
        has_estimate: jax.Array,
        iteration: jax.Array,
        reward_spread: jax.Array,
        cost_spread: jax.Array,
    ) -> MultiplierState:
        """The state after iteration k = ``iteration`` (``[]`` int32, the index of eta1(k)),
        from the iteration's ``[]`` J_C estimate; where ``has_estimate`` or
        ``previous.learn_lambda`` is false lambda does not move. ``reward_spread`` and
        ``cost_spread`` (``[]``) are the rollout's per-step spreads (read where
        ``reads_spreads``)."""
        raise NotImplementedError

    def unit(self, kappa: jax.Array) -> jax.Array:
        """lambda's unit u (``[]``): reward per unit of cost that lambda = u weighs as equal."""
        return jnp.ones_like(kappa)

    def unit_of(self, previous: MultiplierState, reward_spread: jax.Array, cost_spread: jax.Array) -> jax.Array:
        """lambda's unit of this iteration for the state ``previous``: ``unit`` of kappa as
        ``step`` sets it from the rollout's spreads (``[]``)."""
        return self.unit(known_kappa(previous, reward_spread, cost_spread))

    def describe_reach(self, num_iterations: int) -> str:
        """How far lambda can move in ``num_iterations``, for a run's header."""
        raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class PaperRule(MultiplierRule):
    """Algorithm 1 line 10 of the paper exactly: lambda <- Gamma_lambda[lambda + eta1(k) (J_C -
    alpha)], plain SGD on lambda, Gamma_lambda = clip to [0, lambda_max]; ``lambda_lr`` is lambda per
    unit of J_C - alpha."""

    name: ClassVar[str] = "paper"

    def initial_integral(self, lambda_init):
        return lambda_init + 0.0  # its own buffer, so the state can be donated

    def step(self, previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread):
        multiplier, opt_state = update_lagrange_multiplier(
            previous.integral,
            previous.opt_state,
            make_lagrange_optimizer(as_schedule(self.lambda_lr)),
            constraint_estimate,
            previous.cost_limit,
            self.lambda_max,
            has_estimate & previous.learn_lambda,
        )
        return previous.replace(value=multiplier, integral=multiplier, opt_state=opt_state)

    def describe_reach(self, num_iterations):
        return f"lambda can rise by at most {lambda_reach(self.lambda_lr, num_iterations):.3g} x (J_C - alpha)"


def known_kappa(previous: MultiplierState, reward_spread: jax.Array, cost_spread: jax.Array) -> jax.Array:
    """kappa once set, else the one of this rollout's spreads (NaN while the cost has none)."""
    return jnp.where(jnp.isnan(previous.kappa), kappa_from_spreads(reward_spread, cost_spread), previous.kappa)


def _smoothed_violation(previous: MultiplierState, violation: jax.Array, smoothing: float):
    """``(this iteration's moving average v~_k, the previous one v~_{k-1})`` of the violation
    (``[]`` each; the first estimate starts the average)."""
    last = jnp.where(jnp.isnan(previous.smoothed), violation, previous.smoothed)
    return smoothing * last + (1.0 - smoothing) * violation, last


@dataclasses.dataclass(frozen=True)
class KappaRule(MultiplierRule):
    """A scale-free rule: lambda = kappa x mu, lambda's unit kappa set once, from the first
    rollout with a cost spread, for every member (the cost critic learns in its units), with
    P and D terms on a moving average of the violation.

    Attributes:
      kp, kd: proportional and derivative gains (per unit of violation).
      smoothing: the moving-average factor of the violation, in [0, 1).
    """

    kp: float = 1.0
    kd: float = 1.0
    smoothing: float = 0.5

    config_fields: ClassVar[Mapping[str, str]] = MappingProxyType(
        {"kp": "pid_kp", "kd": "pid_kd", "smoothing": "pid_smoothing"}
    )
    reads_spreads: ClassVar[bool] = True

    def unit(self, kappa):
        return jnp.where(jnp.isnan(kappa) | (kappa <= 0), 1.0, kappa)

    @staticmethod
    def next_state(previous: MultiplierState, learning, kappa, value, integral, smoothed, gap_scale) -> MultiplierState:
        """``previous`` with this step's values where it ``learning`` and kappa is known, else as
        it was (a fixed-lambda member, or no cost spread yet); kappa once known in either case."""
        move = learning & ~jnp.isnan(kappa)
        keep = lambda new, old: jnp.where(move, new, old)  # noqa: E731
        return previous.replace(
            value=keep(value, previous.value),
            integral=keep(integral, previous.integral),
            smoothed=keep(smoothed, previous.smoothed),
            kappa=kappa,
            gap_scale=keep(gap_scale, previous.gap_scale),
        )


@dataclasses.dataclass(frozen=True)
class PIDRule(KappaRule):
    """The default: a PID Lagrangian (Stooke, Achiam & Abbeel 2020) in units that do not depend
    on the cost's or the reward's scale, whose integral starts at lambda_init (0 by default, as
    Algorithm 1 of the paper) and moves up and down at the same relative speed.

    * kappa, lambda's unit: reward spread / cost spread of the first rollout with a cost spread;
      lambda = kappa x mu.
    * The violation v = clip((J_C - alpha) / G, -1, 1) with G the largest |J_C - alpha| so far but
      at most alpha: a gap as large as the largest seen moves lambda at full speed, and since
      G <= alpha a policy with no cost (v = -1) is pulled back as fast as one at twice the limit
      (v = +1) is pushed: an over-safe run recovers as fast as an infeasible one is corrected.
    * The integral u_I <- clip(u_I + eta1(k) v, 0, u_max), mu_I = m (exp(u_I) - 1): near 0
      (mu_I < m) it moves by about m x eta1 per unit of v, above m by a factor exp(eta1);
      u_max = log(1 + lambda_max / m).
    * mu = min(mu_I exp(kp v~ + kd max(0, v~_k - v~_{k-1})), lambda_max), v~ a moving average of v
      (factor ``smoothing``): the P and D terms scale the integral's multiplier (as in log space),
      so they damp its cycle without kicking lambda up from 0.

    Multiplying the cost and alpha by s multiplies kappa by 1 / s and leaves v and mu unchanged.

    Attributes:
      scale: m, in mu units: where mu's steps turn from additive to multiplicative.
    """

    scale: float = 1.0

    name: ClassVar[str] = "pid"
    config_fields: ClassVar[Mapping[str, str]] = MappingProxyType(
        {**KappaRule.config_fields, "scale": "multiplier_scale"}
    )

    def initial_integral(self, lambda_init):
        # u_I is set from lambda_init once kappa is known (``step``); 0 until then
        return jnp.zeros_like(lambda_init)

    def step(self, previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread):
        learning = has_estimate & previous.learn_lambda
        alpha = previous.cost_limit
        kappa = known_kappa(previous, reward_spread, cost_spread)
        gap = constraint_estimate - alpha
        # G: the largest gap so far, at most alpha (so that neither direction outpaces the other)
        scale = jnp.maximum(previous.gap_scale, jnp.abs(gap))
        scale = jnp.where(alpha > 0, jnp.clip(scale, GAP_FLOOR * alpha, alpha), scale)
        violation = jnp.where(scale > 0, jnp.clip(gap / jnp.where(scale > 0, scale, 1.0), -1.0, 1.0), 0.0)
        smoothed, last = _smoothed_violation(previous, violation, self.smoothing)
        u_max = float(np.log1p(self.lambda_max / self.scale))
        # lambda_init (held until kappa is known) is where the integral starts
        start = jnp.where(
            jnp.isnan(previous.kappa), jnp.log1p(previous.value / (kappa * self.scale)), previous.integral
        )
        integral = jnp.clip(start + as_schedule(self.lambda_lr)(iteration) * violation, 0.0, u_max)
        # the P and D terms scale the integral's mu by a factor: from lambda 0 they cannot kick it
        factor = jnp.exp(self.kp * smoothed + self.kd * jnp.maximum(0.0, smoothed - last))
        mu = jnp.minimum(self.scale * jnp.expm1(integral) * factor, self.lambda_max)
        return self.next_state(previous, learning, kappa, kappa * mu, integral, smoothed, scale)

    def describe_reach(self, num_iterations):
        reach = lambda_reach(self.lambda_lr, num_iterations)
        mu = self.scale * float(np.expm1(min(reach, 700.0)))
        return (
            f"lambda = kappa x mu from 0; the integral mu_I = {self.scale:g} (exp(u) - 1) reaches at most {mu:.3g} "
            f"(u by sum eta1 = {reach:.3g}), times exp(kp + 2 kd) = {np.exp(self.kp + 2 * self.kd):.3g} at most"
        )


@dataclasses.dataclass(frozen=True)
class NormalizedRule(KappaRule):
    """The former default: lambda = kappa x mu with mu in log space from mu_0 = ``initial``,
    log mu_I <- log mu_I + eta1(k) v, v = (J_C - alpha) / G, G_k = max(|J_C,k - alpha|, decay x
    G_{k-1}), and mu = mu_I exp(kp v~ + kd max(0, v~_k - v~_{k-1})), floored at
    ``MIN_RELATIVE_MULTIPLIER`` x mu_0."""

    initial: float = 1.0
    gap_decay: float = 0.999

    name: ClassVar[str] = "normalized"
    config_fields: ClassVar[Mapping[str, str]] = MappingProxyType(
        {**KappaRule.config_fields, "initial": "multiplier_init", "gap_decay": "gap_decay"}
    )

    def initial_integral(self, lambda_init):
        return jnp.log(jnp.asarray(self.initial, jnp.float32)) + 0.0 * lambda_init

    def step(self, previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread):
        learning = has_estimate & previous.learn_lambda
        kappa = known_kappa(previous, reward_spread, cost_spread)
        violation, gap_scale = normalized_violation(
            constraint_estimate, previous.cost_limit, previous.gap_scale, self.gap_decay
        )
        smoothed, last = _smoothed_violation(previous, violation, self.smoothing)
        log_floor = jnp.log(MIN_RELATIVE_MULTIPLIER * self.initial)
        log_ceiling = jnp.log(self.lambda_max)
        integral = jnp.clip(
            previous.integral + as_schedule(self.lambda_lr)(iteration) * violation, log_floor, log_ceiling
        )
        log_mu = jnp.clip(
            integral + self.kp * smoothed + self.kd * jnp.maximum(0.0, smoothed - last), log_floor, log_ceiling
        )
        # until kappa is known lambda stays at lambda_init and the integral does not wind up
        return self.next_state(previous, learning, kappa, kappa * jnp.exp(log_mu), integral, smoothed, gap_scale)

    def describe_reach(self, num_iterations):
        reach = lambda_reach(self.lambda_lr, num_iterations)
        factor = float(np.exp(min(reach, 700.0)))
        return (
            f"lambda = kappa x mu, mu from {self.initial:g} can grow by a factor of at most "
            f"{factor:.3g} (exp of sum eta1 = {reach:.3g})"
        )


@dataclasses.dataclass(frozen=True)
class PPOLagRule(MultiplierRule):
    """OmniSafe's PPO-Lag ("OmniSafe: An Infrastructure for Accelerating Safe Reinforcement
    Learning Research", Ji et al., OmniSafe, JMLR 2024; ``omnisafe.common.lagrange.Lagrange``): lambda
    learned by Adam (``optax.scale_by_adam``'s defaults, torch's: betas 0.9, 0.999, eps 1e-8) at
    rate eta1(k) = ``lambda_lr`` on the loss -lambda (J_C - alpha), then projected onto [0,
    lambda_max]; from lambda_init. J_C is the estimate every rule gets (OmniSafe's mean EpCost of
    the epoch). Raw cost units (u = 1), so lambda compares with the paper's. Where there is no
    estimate (or lambda is held) nothing moves, the Adam moments neither."""

    name: ClassVar[str] = "ppo_lag"

    def initial_integral(self, lambda_init):
        return jnp.zeros_like(lambda_init)

    def step(self, previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread):
        learning = has_estimate & previous.learn_lambda
        gradient = lagrange_gradient(constraint_estimate, previous.cost_limit)  # d/dlambda of -lambda (J_C - alpha)
        direction, adam_state = optax.scale_by_adam().update(gradient, previous.adam_state)
        rate = as_schedule(self.lambda_lr)(iteration)
        multiplier = jnp.clip(previous.value - rate * direction, 0.0, self.lambda_max)
        keep = lambda new, old: jnp.where(learning, new, old)  # noqa: E731
        return previous.replace(
            value=keep(multiplier, previous.value),
            adam_state=jax.tree.map(keep, adam_state, previous.adam_state),
        )

    def describe_reach(self, num_iterations):
        reach = lambda_reach(self.lambda_lr, num_iterations)
        return f"Adam moves lambda by about eta1 per iteration: at most ~{reach:.3g}"


@dataclasses.dataclass(frozen=True)
class PIDLagRule(MultiplierRule):
    """The PID Lagrangian of Stooke, Achiam & Abbeel (2020, "Responsive Safety in Reinforcement
    Learning by PID Lagrangian Methods", ICML; Algorithm 2) in raw cost units (u = 1), with the
    moving averages of their code for the P and D terms:

      e = J_C - alpha,   I <- max(0, I + e),   e~ <- s e~ + (1 - s) e,
      J~_k = s J~_{k-1} + (1 - s) J_C,   D = max(0, J~_k - J~_{k-1}),
      lambda = min(max(0, Kp e~ + Ki I + Kd D), lambda_max),

    s = ``pid_smoothing`` (0: Algorithm 2 as printed), e~ and J~ from 0 as in their code.
    Mapping: Ki = ``lambda_lr`` (eta1(k)), Kp = ``pid_kp``, Kd = ``pid_kd``. The state's
    ``integral`` holds Ki I (their code's ``pid_i``; the same for a constant Ki, and with a
    schedule eta1(k) weighs the k-th error), starting at lambda_init (0 in Algorithm 2), so the
    integral is where lambda starts; ``smoothed`` holds e~, ``smoothed_cost`` J~."""

    kp: float = 1.0
    kd: float = 1.0
    smoothing: float = 0.5

    name: ClassVar[str] = "pid_lag"
    config_fields: ClassVar[Mapping[str, str]] = MappingProxyType(
        {"kp": "pid_kp", "kd": "pid_kd", "smoothing": "pid_smoothing"}
    )

    def initial_integral(self, lambda_init):
        return lambda_init + 0.0  # its own buffer, so the state can be donated

    def init(self, lambda_init, cost_limit, learn_lambda, rule_index=None):
        state = super().init(lambda_init, cost_limit, learn_lambda, rule_index)
        return state.replace(smoothed=jnp.zeros((), jnp.float32))

    def step(self, previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread):
        learning = has_estimate & previous.learn_lambda
        error = constraint_estimate - previous.cost_limit
        integral = jnp.maximum(0.0, previous.integral + as_schedule(self.lambda_lr)(iteration) * error)
        s = self.smoothing
        smoothed = s * previous.smoothed + (1.0 - s) * error
        smoothed_cost = s * previous.smoothed_cost + (1.0 - s) * constraint_estimate
        derivative = jnp.maximum(0.0, smoothed_cost - previous.smoothed_cost)
        multiplier = jnp.clip(self.kp * smoothed + integral + self.kd * derivative, 0.0, self.lambda_max)
        keep = lambda new, old: jnp.where(learning, new, old)  # noqa: E731
        return previous.replace(
            value=keep(multiplier, previous.value),
            integral=keep(integral, previous.integral),
            smoothed=keep(smoothed, previous.smoothed),
            smoothed_cost=keep(smoothed_cost, previous.smoothed_cost),
        )

    def describe_reach(self, num_iterations):
        reach = lambda_reach(self.lambda_lr, num_iterations)
        return f"the integral Ki I can rise by at most {reach:.3g} x (J_C - alpha), plus Kp e~ + Kd D"


@dataclasses.dataclass(frozen=True)
class MixedRule(MultiplierRule):
    """Several rules in one vmapped program (a sweep with ``--baselines``): each member's
    ``MultiplierState.rule_index`` picks its rule of ``rules``; ``jax.lax.switch`` over them (under
    vmap every branch is computed and the member's selected: scalar ops). ``lambda_lr`` and
    ``lambda_max`` are the first rule's (unread)."""

    rules: Tuple[MultiplierRule, ...] = ()

    name: ClassVar[str] = "mixed"

    @property
    def reads_spreads(self) -> bool:  # type: ignore[override]
        return any(rule.reads_spreads for rule in self.rules)

    def init(self, lambda_init, cost_limit, learn_lambda, rule_index=None):
        index = jnp.asarray(0 if rule_index is None else rule_index, jnp.int32)
        branches = [functools.partial(rule.init, rule_index=index) for rule in self.rules]
        return jax.lax.switch(index, branches, lambda_init, cost_limit, learn_lambda)

    def step(self, previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread):
        branches = [rule.step for rule in self.rules]
        args = (previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread)
        return jax.lax.switch(previous.rule_index, branches, *args)

    def unit_of(self, previous, reward_spread, cost_spread):
        branches = [rule.unit_of for rule in self.rules]
        return jax.lax.switch(previous.rule_index, branches, previous, reward_spread, cost_spread)

    def describe_reach(self, num_iterations):
        return "; ".join(f"{rule.name}: {rule.describe_reach(num_iterations)}" for rule in self.rules)


def constraint_axes(axis=0) -> MultiplierState:
    """The ``vmap`` axes of a ``MultiplierState`` of K constraints: ``axis`` for every field but
    ``learn_lambda`` and ``rule_index``, which the K multipliers of a member share (``None``)."""
    shared = {"learn_lambda", "rule_index"}
    return MultiplierState(**{f.name: None if f.name in shared else axis for f in dataclasses.fields(MultiplierState)})


@dataclasses.dataclass(frozen=True)
class PerConstraint(MultiplierRule):
    """K constraints at once, one multiplier each: ``rule`` (any rule, a ``MixedRule`` too)
    vmapped over a leading ``[K]`` axis of the state, of the J_C estimates and of the cost
    spreads; each constraint's alpha_i, lambda_i and the rule's own terms (integral, kappa_i,
    gap scale, Adam moments) are its own, ``learn_lambda`` and ``rule_index`` are shared.
    ``lambda_lr`` and ``lambda_max`` are ``rule``'s (unread)."""

    rule: Optional[MultiplierRule] = None

    name: ClassVar[str] = "per_constraint"

    @property
    def reads_spreads(self) -> bool:  # type: ignore[override]
        return self.rule.reads_spreads

    def init(self, lambda_init, cost_limit, learn_lambda, rule_index=None):
        """``lambda_init`` ``[]`` or ``[K]``, ``cost_limit`` ``[K]``: a state of ``[K]`` fields."""
        lambda_init = jnp.broadcast_to(lambda_init, cost_limit.shape)
        one = lambda lam, alpha: self.rule.init(lam, alpha, learn_lambda, rule_index)  # noqa: E731
        return jax.vmap(one, out_axes=constraint_axes())(lambda_init, cost_limit)

    def step(self, previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread):
        """``constraint_estimate`` and ``cost_spread`` ``[K]``; ``has_estimate``, ``iteration``,
        ``reward_spread`` ``[]``."""
        axes = constraint_axes()
        return jax.vmap(self.rule.step, in_axes=(axes, 0, None, None, None, 0), out_axes=axes)(
            previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread
        )

    def unit(self, kappa):
        return jax.vmap(self.rule.unit)(kappa)

    def unit_of(self, previous, reward_spread, cost_spread):
        """``[K]`` each constraint's lambda unit."""
        return jax.vmap(self.rule.unit_of, in_axes=(constraint_axes(), None, 0))(previous, reward_spread, cost_spread)

    def describe_reach(self, num_iterations):
        return f"each constraint's {self.rule.describe_reach(num_iterations)}"


def per_constraint(rule: MultiplierRule, num_constraints: int) -> MultiplierRule:
    """The rule of K = ``num_constraints`` constraints: ``rule`` itself for one (``[]`` state, the
    single-constraint program unchanged), else ``PerConstraint`` (``[K]`` state)."""
    if num_constraints == 1:
        return rule
    return PerConstraint(lambda_lr=rule.lambda_lr, lambda_max=rule.lambda_max, rule=rule)


def mixed_rule(rules) -> MultiplierRule:
    """The rule of a trainer whose members run ``rules`` (by ``rule_index``): the one rule
    itself (no dispatch: a single run's program as cheap as ever), else a ``MixedRule``."""
    rules = tuple(rules)
    if len(rules) == 1:
        return rules[0]
    return MixedRule(lambda_lr=rules[0].lambda_lr, lambda_max=rules[0].lambda_max, rules=rules)


RULES = {rule.name: rule for rule in (PIDRule, PaperRule, NormalizedRule, PPOLagRule, PIDLagRule)}
"""The multiplier updates by ``RCPOConfig.lambda_update`` name."""
LAMBDA_UPDATES = tuple(RULES)


def describe_reach(rule: MultiplierRule, num_iterations: int) -> str:
    """``rule.describe_reach``: how far lambda can move in ``num_iterations``."""
    return rule.describe_reach(num_iterations)


def lambda_unit(rule: MultiplierRule, kappa: jax.Array) -> jax.Array:
    """``rule.unit``: lambda's unit u, ``kappa`` (``[]``) once known for the scale-free rules,
    else 1; ``[]``."""
    return rule.unit(kappa)


def lagrangian_advantage(
    reward_advantage: jax.Array, unit_cost_advantage: jax.Array, lagrange_multiplier: jax.Array, unit: jax.Array
) -> jax.Array:
    """(A_R - lambda A_C) / (1 + lambda / u): the actor's advantage from a reward and a cost
    critic (Lagrangian PPO: Stooke, Achiam & Abbeel 2020; OmniSafe's PPO-Lag), u lambda's unit
    (``MultiplierRule.unit``). The cost critic learns u c, in reward units, so its advantage is
    u A_C. The Lagrangian's advantage at lambda, divided by a positive factor so that it stays a
    convex combination of A_R and -u A_C, as large as those whatever lambda grows to. K cost
    critics: (A_R - sum_i lambda_i A_Ci) / (1 + sum_i lambda_i / u_i), a convex combination of
    A_R and the -u_i A_Ci.

    Args:
      reward_advantage: A_R, any shape ``[...]``.
      unit_cost_advantage: u A_C, ``[...]``; or K of them, ``[..., K]``.
      lagrange_multiplier, unit: lambda and u (> 0), ``[]``; or ``[K]`` beside K cost critics.
    """
    mu = lagrange_multiplier / unit
    if unit_cost_advantage.ndim > reward_advantage.ndim:
        return (reward_advantage - jnp.sum(mu * unit_cost_advantage, axis=-1)) / (1.0 + jnp.sum(mu))
    return (reward_advantage - mu * unit_cost_advantage) / (1.0 + mu)


def init_multiplier(
    rule: MultiplierRule, lambda_init: jax.Array, cost_limit: jax.Array, learn_lambda: jax.Array, rule_index=None
) -> MultiplierState:
    """``rule.init``: a fresh ``MultiplierState``."""
    return rule.init(lambda_init, cost_limit, learn_lambda, rule_index)


def multiplier_spreads(
    rule: MultiplierRule, reward: jax.Array, cost: jax.Array, parallel=None
) -> Tuple[jax.Array, jax.Array]:
    """``(reward spread [], cost spread [])`` of the rollout's ``[U, T, B]`` rewards and costs
    for a rule that ``reads_spreads`` (zeros otherwise); over the global batch when ``parallel``
    (a ``DataParallel``) is sharded. K costs (``[U, T, B, K]``, a ``PerConstraint`` rule): the
    cost spread is each one's, ``[K]``."""
    vector = isinstance(rule, PerConstraint)
    if not rule.reads_spreads:
        return jnp.zeros(()), jnp.zeros(cost.shape[-1:] if vector else ())
    if vector:
        return rollout_spread(reward, parallel), jax.vmap(lambda c: rollout_spread(c, parallel), in_axes=-1)(cost)
    return rollout_spread(reward, parallel), rollout_spread(cost, parallel)


def multiplier_step(
    rule: MultiplierRule,
    previous: MultiplierState,
    constraint_estimate: jax.Array,
    has_estimate: jax.Array,
    iteration: jax.Array,
    reward_spread: jax.Array,
    cost_spread: jax.Array,
) -> MultiplierState:
    """``rule.step``: lambda_{k+1} from lambda_k and the iteration's Monte-Carlo J_C estimate
    (``[]`` each; see ``MultiplierRule.step``)."""
    return rule.step(previous, constraint_estimate, has_estimate, iteration, reward_spread, cost_spread)


def project_actor_params(actor_params, theta_max: Optional[float]):
    """Gamma_theta: projects the actor parameters onto the L2 ball of radius ``theta_max``
    (a compact convex set, as the paper's convergence proof assumes); identity for ``None``."""
    if theta_max is None:
        return actor_params
    norm = optax.tree.norm(actor_params)
    scale = jnp.minimum(1.0, theta_max / jnp.maximum(norm, 1e-12))
    return jax.tree.map(lambda p: p * scale, actor_params)
