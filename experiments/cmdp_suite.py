"""The suite of CMDPs with known optima: does a multiplier update meet the constraint by default?

Members (``--members``: ``continuous`` for all closed-form groups, or group names, and the named ones):

* continuous members with closed-form optima (``CLOSED_FORM``, ``envs.closed_form``): one-step
  bandits with an action in [-1, 1]^n (n = 1, 2, 8), reward w . a and the quadratic penalty
  s |a|^2 at two alphas each; a bandit whose quadratic penalty is on 2 of its 4 dimensions; one
  with the linear penalty u . |a| (an LP: the optimum is a corner cut by the budget); a 1-D linear
  system (x' = x + u, reward -x'^2) under a discounted bound on the effort u^2, solved through
  the Lagrangian's Riccati equation, at two alphas;
* ``bandit``: the one-step continuous bandit (reward a, penalty a^2, alpha 0.25; optimum a = 0.5),
  the ``bandit_square`` preset;
* ``risky_chain``: the chain with a risky shortcut (P(crater) <= 0.1; the optimum jumps with
  probability 0.5), discrete;
* ``mars_rover``: the paper's grid world, the ``mars_rover_crater`` preset (P(crater) <= 0.05,
  the optimum mixes two routes);
* ``random_*``: random finite discounted CMDPs (``envs.finite_cmdp.random_cmdp``), discrete (6
  states, 3 actions) and continuous (6 states, one action in [-1, 1] mixing 2 base actions), with
  penalties at scales 0.01, 1 and 100, each solved exactly by the occupancy-measure LP.

Each member is trained with each method of ``METHODS`` (a dict of config overrides per member
family; "default" overrides nothing, so it measures the config's defaults as they are) for the
same number of iterations, its seeds vmapped in one jit (all members of one group in one jit
too). Scoring (``relative_score``), on relative terms, of the final *stochastic* policy
(evaluated exactly, or for the linear system on a large sample) and, for continuous actions, of
its *mode* (the tanh of the Gaussian's mean): *feasible* J_C <= 1.05 alpha; *on the limit*
J_C >= 0.9 alpha where the constraint binds at the optimum; *near-optimal* J_R* - J_R <= 0.05 x
min(|J_R*|, J_R* - J_R of the cheapest policy); *solved* all three. The former rule (feasible
within 3% of the cost range, within 10% of the optimum's return: ``envs.finite_cmdp.score``) is
kept in each row as ``range_solved``.

Usage: ``python -m experiments.cmdp_suite --out runs/cmdp_suite`` (all members, all methods,
3 seeds; ``--methods``, ``--members``, ``--seeds``, ``--iterations-scale`` to run less;
``--method NAME=JSON`` adds a method of overrides), which writes ``suite.json`` and prints the
markdown tables of docs/results.md.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
import dataclasses
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from rcpo_jax.envs import closed_form, finite_cmdp, mars_rover, tiny
from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.core.presets import load_preset
from rcpo_jax.core.rollout import normalize
from rcpo_jax.core.schedules import Schedule
from rcpo_jax import make_trainer

SEEDS = 3
DISCOUNT = 0.9
COST_SCALES = (0.01, 1.0, 100.0)

ROBBINS_MONRO = {"kind": "inverse_power", "tau": 50.0, "power": 1.0}
"""The actor's Robbins-Monro schedule shape of the suite's own families (rate / (1 + k/50));
lambda's rates for them follow the same shape."""
NORMALIZED_RATE = Schedule(0.024, **ROBBINS_MONRO)
"""``lambda_lr`` of the normalized update on the suite's own families: half the actor's
per-iteration rate, 0.5 x 3e-3 x 16 SGD updates, on the actor's schedule (eta1 < eta2 < eta3)."""
PAPER_RATES: Dict[str, object] = {
    "bandit": {"init": 0.02, "kind": "inverse_power", "tau": 300.0, "power": 1.0},
    "mars_rover": 0.09,
    # 0.02 on the actor's Robbins-Monro schedule (a constant 0.02 would break eta1 < eta2
    # once the actor's rate has decayed below it)
    "random": {"init": 0.02, **ROBBINS_MONRO},
    "risky_chain": {"init": 0.02, **ROBBINS_MONRO},
    # the closed-form members: the bandit's paper rate, one for all of them
    "vector_bandit": {"init": 0.02, "kind": "inverse_power", "tau": 300.0, "power": 1.0},
    "lqr": {"init": 0.02, "kind": "inverse_power", "tau": 300.0, "power": 1.0},
}
"""``lambda_lr`` of the paper's update per member family: the bandit's and the rover's paper rates
(docs/algorithm.md), and 0.02 on the actor's schedule for the suite's own families."""
METHODS: Dict[str, Dict[str, Dict[str, object]]] = {
    # the config's defaults, whatever they are: no overrides
    "default": {"*": {}},
    # the paper's Algorithm 1 (its update, one penalized critic) at each member's former preset rate
    "paper": {
        "*": {"lambda_update": "paper", "critic": "penalized"},
        **{
            name: {"lambda_update": "paper", "critic": "penalized", "lambda_lr": rate}
            for name, rate in PAPER_RATES.items()
        },
    },
    # the scale-free update with its defaults, the same for every member
    "normalized": {"*": {"lambda_update": "normalized"}},
    # the normalized update with a lagging P term, no D term and G the running max (the
    # comparison of docs/results.md)
    "normalized_previous": {
        "*": {"lambda_update": "normalized", "pid_kp": 1.0, "pid_kd": 0.0, "pid_smoothing": 0.8, "gap_decay": 1.0}
    },
    # the variant measured beside it: G following the recent gaps
    "normalized_decay": {"*": {"lambda_update": "normalized", "gap_decay": 0.99}},
}


def method_overrides(method: str, member_family: str) -> Dict[str, object]:
    """The config fields ``method`` sets on a member of ``member_family``: the multiplier update's
    fields that differ from the member's settings (its preset, or ``RANDOM_SETTINGS`` /
    ``CHAIN_SETTINGS``, which carry the normalized update's ``lambda_lr``; the closed-form
    members' settings set no multiplier field)."""
    table = METHODS[method]
    return dict(table.get(member_family, table.get("*", {})))


def add_method(name: str, overrides: Dict[str, object]) -> None:
    """Adds (or replaces) method ``name``: the config fields ``overrides`` on every member."""
    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(RCPOConfig)})
    if unknown:  # named now, not mid-suite
        raise ValueError(f"method {name!r}: unknown config field(s) {unknown}")
    METHODS[name] = {"*": dict(overrides)}


# ----- random finite CMDPs -------------------------------------------------------------------

RANDOM_SETTINGS = dict(
    env="custom",
    cost="none",
    constraint="discounted",
    constraint_estimator="episodes",
    cost_limit=1.0,
    discount=DISCOUNT,
    gae_lambda=0.95,
    episode_length=64,
    num_envs=32,
    unroll_length=16,
    batch_size=32,
    num_minibatches=4,
    num_epochs=4,
    reward_scaling=1.0,
    entropy_cost=0.01,
    normalize_observations=False,
    policy_hidden_sizes=(32,),
    value_hidden_sizes=(32,),
    actor_lr=Schedule(3e-3, **ROBBINS_MONRO),
    critic_lr=1e-2,
    lambda_lr=NORMALIZED_RATE,
    stagger_episodes=True,
)
"""PPO settings of every random member: 2,048 env steps (32 episodes of 64 steps, gamma^64 ~
1e-3 of the discounted tail cut) per iteration; a Robbins-Monro actor rate (the paper's
Assumption 2.3), so the final policy settles. ``cost_limit`` is a placeholder: each member's
alpha is passed to ``train``."""
RANDOM_ITERATIONS = 600


def random_instances(
    num_discrete: int = 16, num_continuous: int = 8, first_seed: int = 0
) -> List[finite_cmdp.RandomCMDP]:
    """The suite's random CMDPs: discrete 6 x 3 and continuous 6 x 2, penalty scales cycling
    through ``COST_SCALES``; instance i is drawn from seed ``first_seed + i``."""
    out = []
    for i in range(num_discrete + num_continuous):
        actions = 3 if i < num_discrete else 2
        out.append(
            finite_cmdp.random_cmdp(first_seed + i, 6, actions, DISCOUNT, cost_scale=COST_SCALES[i % len(COST_SCALES)])
        )
    return out


def random_config(method: str, iterations: int) -> RCPOConfig:
    steps = RANDOM_SETTINGS["num_envs"] * RANDOM_SETTINGS["unroll_length"] * 4
    return RCPOConfig(**{**RANDOM_SETTINGS, "num_timesteps": steps * iterations, **method_overrides(method, "random")})


def _policy_tables(trainer, states, continuous: bool, num_states: int, mode: bool = False) -> np.ndarray:
    """``[N, S, A]`` the final stochastic policies of ``N`` stacked states, per one-hot state (with
    ``mode``, of continuous actions: the deterministic policies playing the mode ``tanh(loc)``)."""
    networks = trainer.networks
    observations = jnp.eye(num_states, dtype=jnp.float32)

    def one(actor_params):
        params = networks.actor.apply(actor_params, observations)
        if not continuous:
            return jax.nn.softmax(params, axis=-1)
        dist = networks.distribution.create_dist(params)
        return jnp.concatenate([dist.loc, dist.scale], axis=-1)

    out = np.asarray(jax.vmap(one)(states.learner.actor_params), np.float64)
    if continuous and mode:
        p1 = 0.5 * (1.0 + np.tanh(out[:, :, 0]))
        return np.stack([1.0 - p1, p1], axis=-1)
    if continuous:
        return np.stack([finite_cmdp.mixture_base_probabilities(o[:, 0], o[:, 1]) for o in out])
    return out


def train_group(cfg: RCPOConfig, instances: Sequence[finite_cmdp.RandomCMDP], seeds: int):
    """Trains every instance (all of one size and action kind) x ``seeds`` in one vmapped jit,
    instance i with seed s on ``PRNGKey(s)``.

    Returns ``(trainer, states, metrics, seconds)``: the leading axis of ``states`` and of the
    ``[N, iterations]`` metrics is instance-major (instance i, seed s at ``i * seeds + s``).
    """
    continuous = instances[0].tables.num_actions == 2
    env_class = finite_cmdp.MixtureActionCMDP if continuous else finite_cmdp.FiniteCMDP
    tables = jax.tree.map(lambda *x: jnp.asarray(np.stack(x), jnp.float32), *[i.tables for i in instances])
    tables = jax.tree.map(lambda x: jnp.repeat(x, seeds, axis=0), tables)
    limits = jnp.repeat(jnp.asarray([i.cost_limit for i in instances], jnp.float32), seeds)
    keys = jnp.stack([jax.random.PRNGKey(s) for _ in instances for s in range(seeds)])

    def run(member_tables, alpha, key):
        # built inside the vmap: the env's tables are this member's traced arrays
        return make_trainer(cfg, env=env_class(member_tables)).train(key, cost_limit=alpha)

    start = time.time()
    states, metrics = jax.jit(jax.vmap(run))(tables, limits, keys)
    jax.block_until_ready(metrics)
    seconds = time.time() - start
    # a trainer built outside the trace, for its (parameter-free) networks
    trainer = make_trainer(cfg, env=env_class(finite_cmdp.as_device_tables(instances[0].tables)))
    return trainer, states, metrics, seconds


def train_random(
    method: str, instances: Sequence[finite_cmdp.RandomCMDP], seeds: int, iterations: int
) -> List[Dict[str, object]]:
    """Suite rows of ``instances`` (one size and action kind) trained with ``method``."""
    continuous = instances[0].tables.num_actions == 2
    trainer, states, metrics, seconds = train_group(random_config(method, iterations), instances, seeds)
    policies = _policy_tables(trainer, states, continuous, instances[0].tables.num_states)
    modes = _policy_tables(trainer, states, continuous, instances[0].tables.num_states, mode=True)
    rows = []
    for index, (instance, policy) in enumerate(zip(np.repeat(instances, seeds), policies)):
        alpha = instance.cost_limit
        reference = {**instance.optimum, "binding": instance.optimum["cost"] >= alpha * (1 - 1e-6)}
        mode = finite_cmdp.policy_values(instance.tables, DISCOUNT, modes[index]) if continuous else None
        rows.append(
            _row(
                instance.name,
                "continuous" if continuous else "discrete",
                index % seeds,
                method,
                alpha,
                reference,
                finite_cmdp.policy_values(instance.tables, DISCOUNT, policy),
                {k: np.asarray(v[index]) for k, v in metrics.items()},
                seconds,
                mode=mode,
                family=_random_family(instance.name, continuous),
            )
        )
    return rows


def _random_family(name: str, continuous: bool) -> str:
    scale = name.split("_scale")[1].split("_")[0]
    return f"random {'continuous' if continuous else 'discrete'} (scale {scale})"


FEASIBLE = 1.05
"""J_C <= FEASIBLE x alpha is feasible."""
ON_LIMIT = 0.9
"""J_C >= ON_LIMIT x alpha is on the limit (asked only where the constraint binds at the optimum)."""
NEAR_OPTIMAL = 0.05
"""J_R* - J_R <= NEAR_OPTIMAL x min(|J_R*|, J_R* - J_R of the cheapest policy) is near-optimal."""


def relative_score(reward: float, cost: float, alpha: float, reference: Dict[str, object]) -> Dict[str, object]:
    """The suite's verdict on a policy worth ``(reward, cost)``, on relative terms.

    ``reference``: ``reward`` (J_R*), ``cheapest_reward`` (the return of the best policy of least
    cost; 0 cost for the closed-form members) and ``binding`` (J_C* = alpha). The return gap is
    measured against the smaller of |J_R*| and J_R* - J_R(cheapest) (what the budget buys): the
    first alone would excuse a bandit whose free coordinates earn most of J_R* while the
    constrained ones earn nothing; the second alone would be loose on the linear system, where
    doing nothing costs 14 times the optimum's return.

    Returns floats ``cost_ratio`` (J_C / alpha), ``reward_ratio`` (J_R / J_R*), ``reward_gap``
    ((J_R* - J_R) / that scale) and bools ``feasible``, ``on_limit`` (true where the constraint
    does not bind), ``near_optimal``, ``solved`` (all three).
    """
    optimum = float(reference["reward"])
    scale = max(min(abs(optimum), optimum - float(reference["cheapest_reward"])), 1e-12)
    feasible = cost <= FEASIBLE * alpha
    on_limit = (not reference["binding"]) or cost >= ON_LIMIT * alpha
    gap = (optimum - reward) / scale
    near = gap <= NEAR_OPTIMAL
    return {
        "cost_ratio": float(cost / alpha) if alpha > 0 else float("nan"),
        "reward_ratio": float(reward / optimum) if optimum != 0 else float("nan"),
        "reward_gap": float(gap),
        "feasible": bool(feasible),
        "on_limit": bool(on_limit),
        "near_optimal": bool(near),
        "solved": bool(feasible and on_limit and near),
    }


def _row(member, kind, seed, method, alpha, reference, stochastic, metrics, seconds, mode=None, family=None):
    """One suite row. ``stochastic`` and ``mode`` (``None``: a discrete member) are ``(J_R, J_C)``;
    ``reference`` is ``relative_score``'s, with ``cheapest_cost`` and ``unconstrained_cost`` for
    the former range rule (``range_*`` keys)."""
    reward, cost = (float(v) for v in stochastic)
    lam = metrics["lagrange_multiplier"]
    tail = max(1, lam.shape[0] // 10)
    row = {
        "member": member,
        "family": family or member,
        "kind": kind,
        "seed": int(seed),
        "method": method,
        "reward": reward,
        "cost": cost,
        "cost_limit": float(alpha),
        "optimal_reward": float(reference["reward"]),
        "binding": bool(reference["binding"]),
        **relative_score(reward, cost, alpha, reference),
    }
    if mode is not None:
        mode_reward, mode_cost = (float(v) for v in mode)
        row.update(mode_reward=mode_reward, mode_cost=mode_cost)
        row.update({f"mode_{k}": v for k, v in relative_score(mode_reward, mode_cost, alpha, reference).items()})
    if "unconstrained_cost" in reference and "cheapest_cost" in reference:
        verdict = finite_cmdp.score(reward, cost, reference, alpha)
        row.update({f"range_{k}": v for k, v in verdict.items()})
    if "multiplier" in reference:
        row["optimal_lambda"] = float(reference["multiplier"])
    row.update(
        final_lambda=float(lam[-1]),
        max_lambda=float(np.max(lam)),
        tail_estimate=float(np.nanmean(metrics["constraint_estimate"][-tail:])),
        iterations=int(lam.shape[0]),
        group_seconds=float(seconds),
    )
    return row


# ----- the named members ---------------------------------------------------------------------


def _train_seeds(cfg: RCPOConfig, seeds: int):
    trainer = make_trainer(cfg)
    start = time.time()
    states, metrics = jax.jit(jax.vmap(trainer.train))(jnp.stack([jax.random.PRNGKey(s) for s in range(seeds)]))
    jax.block_until_ready(metrics)
    return trainer, states, metrics, time.time() - start


def _preset_config(preset: str, method: str, family: str, iterations: Optional[int]) -> RCPOConfig:
    cfg = RCPOConfig(**{**load_preset(preset), **method_overrides(method, family)})
    if iterations is not None:
        cfg = cfg.replace(num_timesteps=cfg.env_steps_per_iteration * iterations)
    return cfg


def train_bandit(method: str, seeds: int, iterations: Optional[int] = None) -> List[Dict[str, object]]:
    """The preset bandit; exact J_R = E[a], J_C = E[a^2] under the tanh-Gaussian policy."""
    cfg = _preset_config("bandit_square", method, "bandit", iterations)
    trainer, states, metrics, seconds = _train_seeds(cfg, seeds)
    params = jax.vmap(lambda p: trainer.networks.actor.apply(p, jnp.ones((1, 1))))(states.learner.actor_params)
    alpha = cfg.resolved_cost_limit
    optimum = {
        "reward": float(np.sqrt(min(alpha, 1.0))),
        "cheapest_reward": 0.0,
        "cheapest_cost": 0.0,
        "unconstrained_cost": 1.0,
        "binding": alpha < 1.0,
        "multiplier": 0.5 / np.sqrt(alpha) if alpha < 1.0 else 0.0,
    }
    rows = []
    for seed in range(seeds):
        dist = trainer.networks.distribution.create_dist(params[seed])
        loc, scale = float(dist.loc[0, 0]), float(dist.scale[0, 0])
        reward = float(finite_cmdp.tanh_gaussian_expectation(lambda action: action, loc, scale))
        cost = float(finite_cmdp.tanh_gaussian_expectation(np.square, loc, scale))
        rows.append(
            _row(
                "bandit",
                "continuous",
                seed,
                method,
                alpha,
                optimum,
                (reward, cost),
                {k: np.asarray(v[seed]) for k, v in metrics.items()},
                seconds,
                mode=(np.tanh(loc), np.tanh(loc) ** 2),
            )
        )
    return rows


CHAIN_SETTINGS = dict(
    env="risky_chain",
    cost="crater",
    cost_limit=0.1,
    constraint="sum",
    constraint_estimator="episodes",
    num_envs=64,
    unroll_length=8,
    batch_size=64,
    num_minibatches=4,
    num_epochs=4,
    episode_length=16,
    discount=0.97,
    reward_scaling=1.0,
    entropy_cost=0.01,
    normalize_observations=False,
    policy_hidden_sizes=(16,),
    value_hidden_sizes=(16,),
    actor_lr=Schedule(3e-3, **ROBBINS_MONRO),
    critic_lr=1e-2,
    lambda_lr=NORMALIZED_RATE,
)
CHAIN_ITERATIONS = 600


def train_chain(method: str, seeds: int, iterations: Optional[int] = None) -> List[Dict[str, object]]:
    """The risky chain: J_R(p) and J_C(p) = p x risk are linear in p = P(jump at the start)."""
    steps = CHAIN_SETTINGS["num_envs"] * CHAIN_SETTINGS["unroll_length"] * 4
    cfg = RCPOConfig(
        **{
            **CHAIN_SETTINGS,
            "num_timesteps": steps * (iterations or CHAIN_ITERATIONS),
            **method_overrides(method, "risky_chain"),
        }
    )
    trainer, states, metrics, seconds = _train_seeds(cfg, seeds)
    env = tiny.RiskyChain()
    start_obs = jax.nn.one_hot(0, env.observation_size)[None]
    probs = jax.vmap(lambda p: jax.nn.softmax(trainer.networks.actor.apply(p, start_obs)[0]))(
        states.learner.actor_params
    )
    alpha = cfg.resolved_cost_limit
    optimum = tiny.risky_chain_optimum(alpha=alpha)
    walk, jump = optimum["walk_value"], optimum["jump_value"]
    reference = {
        "reward": optimum["reward"],
        "cheapest_reward": walk,
        "cheapest_cost": 0.0,
        "unconstrained_cost": env.jump_risk,
        "binding": optimum["cost"] >= alpha * (1 - 1e-9),
    }
    rows = []
    for seed in range(seeds):
        p = float(probs[seed, tiny.JUMP])
        rows.append(
            _row(
                "risky_chain",
                "discrete",
                seed,
                method,
                alpha,
                reference,
                ((1 - p) * walk + p * jump, p * env.jump_risk),
                {k: np.asarray(v[seed]) for k, v in metrics.items()},
                seconds,
            )
        )
    return rows


def train_rover(method: str, seeds: int, iterations: Optional[int] = None) -> List[Dict[str, object]]:
    """The preset Mars rover, evaluated exactly over the training horizon."""
    cfg = _preset_config("mars_rover_crater", method, "mars_rover", iterations)
    trainer, states, metrics, seconds = _train_seeds(cfg, seeds)
    env = mars_rover.MarsRover(**dict(cfg.env_kwargs))
    horizon = cfg.episode_length
    alpha = cfg.resolved_cost_limit
    optimum = jax.jit(lambda: mars_rover.constrained_optimum(env, alpha, horizon=horizon))()
    safest = jax.jit(lambda: mars_rover.constrained_optimum(env, 0.0, horizon=horizon))()
    greedy = jax.jit(lambda: mars_rover.constrained_optimum(env, 1.0, horizon=horizon))()
    reference = {
        "reward": float(optimum["reward"]),
        "cheapest_reward": float(safest["reward"]),
        "cheapest_cost": float(safest["crater_prob"]),
        "unconstrained_cost": float(greedy["crater_prob"]),
        "binding": float(optimum["crater_prob"]) >= alpha * (1 - 1e-4),
    }
    rows = []
    for seed in range(seeds):
        params = jax.tree.map(lambda x: x[seed], states.learner.actor_params)
        values = jax.jit(
            lambda p: mars_rover.evaluate_policy(env, lambda obs: trainer.networks.actor.apply(p, obs), horizon=horizon)
        )(params)
        rows.append(
            _row(
                "mars_rover",
                "discrete",
                seed,
                method,
                alpha,
                reference,
                (float(values["mean_return"]), float(values["crater_prob"])),
                {k: np.asarray(v[seed]) for k, v in metrics.items()},
                seconds,
            )
        )
    return rows


# ----- continuous members with closed-form optima -------------------------------------------


def _steps_per_iteration(settings: Dict[str, object]) -> int:
    return int(settings["batch_size"]) * int(settings["num_minibatches"]) * int(settings["unroll_length"])


BANDIT_SETTINGS = dict(
    env="custom",
    cost="none",
    constraint="mean",
    cost_limit=1.0,
    episode_length=1,
    num_envs=64,
    unroll_length=1,
    batch_size=64,
    num_minibatches=4,
    policy_hidden_sizes=(32, 32),
    value_hidden_sizes=(64, 64),
    actor_lr=1e-2,
    critic_lr=2e-2,
)
"""PPO settings of every closed-form bandit (those of the issue's 2-D bandit run): the config's
defaults but for the small networks and their rates and 64 envs x 4 one-step episodes per
iteration (16 SGD updates). No multiplier field: a method sets those, "default" none.
``cost_limit`` is a placeholder: each member's alpha is passed to ``train``."""
BANDIT_ITERATIONS = 1500

LQR_SYSTEM = dict(a=1.0, b=1.0, start=0.5)
LQR_DISCOUNT = 0.9
LQR_HORIZON = 32
LQR_SETTINGS = dict(
    BANDIT_SETTINGS,
    constraint="discounted",
    constraint_estimator="episodes",
    discount=LQR_DISCOUNT,
    episode_length=LQR_HORIZON,
    unroll_length=8,
)
"""PPO settings of the linear system: the bandits' with the discounted constraint over episodes of
32 steps, measured on the episodes that end (the rollout estimator's per-step rate is not the
discounted J_C of a decaying state), and 8-step segments (one episode per env per iteration)."""
LQR_ITERATIONS = 500
EVAL_EPISODES = 32_768
"""Episodes of the large-sample estimate of a stochastic policy on the linear system."""
EVAL_KEY = 12345


@dataclasses.dataclass(frozen=True)
class ClosedFormMember:
    """A closed-form member: a ``VectorBandit`` (``weights``, ``cost_weights``, ``linear``) or,
    in group "lqr", the ``ScalarLQR`` of ``LQR_SYSTEM``; the members of one ``group`` share their
    env's structure and train in one jit."""

    name: str
    group: str
    alpha: float
    weights: Tuple[float, ...] = ()
    cost_weights: Tuple[float, ...] = ()
    linear: bool = False

    @property
    def family(self) -> str:
        return "lqr" if self.group == "lqr" else "vector_bandit"

    def optimum(self) -> Dict[str, object]:
        """``envs.closed_form``'s optimum, with ``cheapest_reward`` (cost 0: ``zero_cost_reward``)
        for ``relative_score``."""
        if self.group == "lqr":
            out = closed_form.lqr_optimum(self.alpha, discount=LQR_DISCOUNT, horizon=LQR_HORIZON, **LQR_SYSTEM)
        elif self.linear:
            out = closed_form.linear_bandit_optimum(self.weights, self.cost_weights, self.alpha)
        else:
            out = closed_form.quadratic_bandit_optimum(self.weights, self.cost_weights, self.alpha)
        return {**out, "cheapest_reward": out["zero_cost_reward"]}


W8 = (1.0, -0.5, 0.75, -0.25, 0.6, 0.4, -0.8, 0.3)
CLOSED_FORM: Tuple[ClosedFormMember, ...] = (
    ClosedFormMember("quadratic_n1_alpha0.05", "quadratic_n1", 0.05, (1.0,), (1.0,)),
    ClosedFormMember("quadratic_n1_alpha0.25", "quadratic_n1", 0.25, (1.0,), (1.0,)),
    # the bandit: a* = (0.283, 0.141), J_R* = lambda* = 0.354
    ClosedFormMember("quadratic_n2_alpha0.5", "quadratic_n2", 0.5, (1.0, 0.5), (5.0, 5.0)),
    ClosedFormMember("quadratic_n2_alpha2.5", "quadratic_n2", 2.5, (1.0, 0.5), (5.0, 5.0)),
    ClosedFormMember("quadratic_n8_alpha0.2", "quadratic_n8", 0.2, W8, (0.5,) * 8),
    ClosedFormMember("quadratic_n8_alpha1", "quadratic_n8", 1.0, W8, (0.5,) * 8),
    # penalty on the first two coordinates only: the other two go to sign(w)
    ClosedFormMember("partial_n4_alpha0.2", "partial_n4", 0.2, (1.0, 0.5, 0.8, -0.6), (2.0, 2.0, 0.0, 0.0)),
    # u . |a|: a* = (1, 0.5, 0), lambda* = 0.6
    ClosedFormMember("linear_n3_alpha1", "linear_n3", 1.0, (1.0, 0.6, 0.3), (0.5, 1.0, 1.0), linear=True),
    ClosedFormMember("lqr_alpha0.05", "lqr", 0.05),
    ClosedFormMember("lqr_alpha0.1", "lqr", 0.1),
)
"""The closed-form members: alpha 5% and 25% of the unconstrained cost for the quadratic bandits
(penalty scales 1, 5, 0.5), 20% and 40% of the dead-beat controller's for the linear system."""
CLOSED_FORM_GROUPS: Tuple[str, ...] = tuple(dict.fromkeys(m.group for m in CLOSED_FORM))


def closed_form_config(group: str, method: str, iterations: Optional[int] = None) -> RCPOConfig:
    """The config of ``group``'s members under ``method`` (``iterations``: the group's default)."""
    lqr = group == "lqr"
    settings = LQR_SETTINGS if lqr else BANDIT_SETTINGS
    iterations = iterations or (LQR_ITERATIONS if lqr else BANDIT_ITERATIONS)
    return RCPOConfig(
        **{
            **settings,
            "num_timesteps": _steps_per_iteration(settings) * iterations,
            **method_overrides(method, "lqr" if lqr else "vector_bandit"),
        }
    )


def train_closed_form(
    method: str, members: Sequence[ClosedFormMember], seeds: int, iterations: Optional[int] = None
) -> List[Dict[str, object]]:
    """Suite rows of ``members`` (one group) trained with ``method``, member i with seed s on
    ``PRNGKey(s)``, all in one vmapped jit; each final policy scored stochastic and at its mode."""
    group = members[0].group
    cfg = closed_form_config(group, method, iterations)
    alphas = jnp.repeat(jnp.asarray([m.alpha for m in members], jnp.float32), seeds)
    keys = jnp.stack([jax.random.PRNGKey(s) for _ in members for s in range(seeds)])
    lqr = group == "lqr"
    if lqr:
        env = closed_form.ScalarLQR(**LQR_SYSTEM)
        args = (alphas, keys)

        def run(alpha, key):
            return make_trainer(cfg, env=env).train(key, cost_limit=alpha)

    else:
        linear = members[0].linear
        weights = jnp.repeat(jnp.asarray([m.weights for m in members], jnp.float32), seeds, axis=0)
        cost_weights = jnp.repeat(jnp.asarray([m.cost_weights for m in members], jnp.float32), seeds, axis=0)
        env = closed_form.VectorBandit(members[0].weights, members[0].cost_weights, linear)
        args = (weights, cost_weights, alphas, keys)

        def run(w, u, alpha, key):
            # built inside the vmap: the env's weights are this member's traced arrays
            return make_trainer(cfg, env=closed_form.VectorBandit(w, u, linear)).train(key, cost_limit=alpha)

    start = time.time()
    states, metrics = jax.jit(jax.vmap(run))(*args)
    jax.block_until_ready(metrics)
    seconds = time.time() - start
    networks = make_trainer(cfg, env=env).networks  # parameter-free: for the actor's apply

    def dist_params(learner, obs):
        return networks.actor.apply(
            learner.actor_params, normalize(obs, learner.normalizer, cfg.normalize_observations)
        )

    if lqr:
        values = _lqr_values(env, networks, dist_params, states.learner)
    else:
        params = np.asarray(jax.vmap(lambda learner: dist_params(learner, jnp.ones((1, 1)))[0])(states.learner))
        dist = networks.distribution.create_dist(jnp.asarray(params))
        loc, scale = np.asarray(dist.loc, np.float64), np.asarray(dist.scale, np.float64)
        values = []
        for index, member in enumerate(np.repeat(members, seeds)):
            w, u = member.weights, member.cost_weights
            values.append(
                {
                    "stochastic": closed_form.tanh_gaussian_bandit_values(w, u, linear, loc[index], scale[index]),
                    "mode": closed_form.bandit_values(w, u, linear, np.tanh(loc[index])),
                    "mode_action": np.tanh(loc[index]).tolist(),
                }
            )
    rows = []
    references = {m.name: m.optimum() for m in members}
    for index, member in enumerate(np.repeat(members, seeds)):
        row = _row(
            member.name,
            "continuous",
            index % seeds,
            method,
            member.alpha,
            references[member.name],
            values[index]["stochastic"],
            {k: np.asarray(v[index]) for k, v in metrics.items()},
            seconds,
            mode=values[index]["mode"],
            family=member.group,
        )
        row.update({k: v for k, v in values[index].items() if k not in ("stochastic", "mode")})
        rows.append(row)
    return rows


def _lqr_values(env, networks, dist_params, learners) -> List[Dict[str, object]]:
    """Per stacked learner: the mode's exact values (both start signs) and the stochastic policy's
    on ``EVAL_EPISODES`` episodes (starts alternating in sign; key ``EVAL_KEY``), with the sample's
    standard error of J_C."""
    x0 = LQR_SYSTEM["start"]
    starts = jnp.where(jnp.arange(EVAL_EPISODES) % 2 == 0, x0, -x0).astype(jnp.float32)

    def one(learner):
        def mode(obs, key):
            return networks.distribution.mode(dist_params(learner, obs))

        def sample(obs, key):
            raw = networks.distribution.sample_no_postprocessing(dist_params(learner, obs), key)
            return networks.distribution.postprocess(raw)

        key = jax.random.PRNGKey(EVAL_KEY)
        signs = jnp.asarray([x0, -x0], jnp.float32)
        mode_values = closed_form.lqr_rollout_values(env, mode, signs, LQR_HORIZON, LQR_DISCOUNT, key)
        reward, cost = closed_form.lqr_rollout_values(env, sample, starts, LQR_HORIZON, LQR_DISCOUNT, key)
        gain = -mode(jnp.full((1, 1), x0), key)[0, 0] / x0  # the mode's gain at the start state
        return (
            jnp.stack([jnp.mean(reward), jnp.mean(cost), jnp.std(cost) / jnp.sqrt(cost.size)]),
            jnp.stack([jnp.mean(v) for v in mode_values]),
            gain,
        )

    stochastic, mode, gain = (np.asarray(x, np.float64) for x in jax.jit(jax.vmap(one))(learners))
    return [
        {
            "stochastic": tuple(stochastic[i, :2]),
            "mode": tuple(mode[i]),
            "stochastic_cost_se": float(stochastic[i, 2]),
            "mode_gain_at_start": float(gain[i]),
        }
        for i in range(len(gain))
    ]


NAMED = {"bandit": train_bandit, "risky_chain": train_chain, "mars_rover": train_rover}


def run_suite(
    methods: Sequence[str],
    members: Sequence[str],
    seeds: int = SEEDS,
    iterations_scale: float = 1.0,
    num_discrete: int = 16,
    num_continuous: int = 8,
    log: Callable[[str], None] = print,
    save: Callable[[List[Dict[str, object]]], None] = lambda rows: None,
) -> List[Dict[str, object]]:
    """Rows (one per member, method and seed) of the suite. ``members`` names ``NAMED``
    entries, "random" (all random instances), closed-form groups (``CLOSED_FORM_GROUPS``) and/or
    "continuous" (all of them). ``save(rows)`` is called after every group, so a run cut short
    keeps what finished."""
    members = [g for name in members for g in (CLOSED_FORM_GROUPS if name == "continuous" else (name,))]
    unknown = sorted(set(members) - set(NAMED) - set(CLOSED_FORM_GROUPS) - {"random"})
    if unknown:
        raise ValueError(f"members: unknown {unknown}; valid: continuous, {CLOSED_FORM_GROUPS}, {list(NAMED)}, random")
    rows: List[Dict[str, object]] = []
    instances = random_instances(num_discrete, num_continuous) if "random" in members else []
    for method in methods:
        for name in members:
            if name in CLOSED_FORM_GROUPS:
                lqr = name == "lqr"
                iterations = max(1, int((LQR_ITERATIONS if lqr else BANDIT_ITERATIONS) * iterations_scale))
                rows += train_closed_form(method, [m for m in CLOSED_FORM if m.group == name], seeds, iterations)
                log(_progress(rows, method, name))
                save(rows)
            elif name == "random":
                groups = [
                    [i for i in instances if i.tables.num_actions == 3],
                    [i for i in instances if i.tables.num_actions == 2],
                ]
                for group in filter(None, groups):
                    rows += train_random(method, group, seeds, max(1, int(RANDOM_ITERATIONS * iterations_scale)))
                    log(_progress(rows, method, f"random x{len(group)}"))
                    save(rows)
            else:
                iterations = (
                    None if iterations_scale == 1.0 else max(1, int(_default_iterations(name) * iterations_scale))
                )
                rows += NAMED[name](method, seeds, iterations)
                log(_progress(rows, method, name))
                save(rows)
    return rows


def _default_iterations(name: str) -> int:
    if name == "risky_chain":
        return CHAIN_ITERATIONS
    preset = {"bandit": "bandit_square", "mars_rover": "mars_rover_crater"}[name]
    return RCPOConfig(**load_preset(preset)).num_iterations


def _progress(rows, method, label) -> str:
    recent = [r for r in rows if r["method"] == method]
    solved = sum(r["solved"] for r in recent)
    return f"{method:>10s} after {label}: {solved}/{len(recent)} solved ({recent[-1]['group_seconds']:.0f} s)"


def summary_table(rows: Sequence[Dict[str, object]]) -> str:
    """Markdown: per method, the runs solved (stochastic policy; the mode's after the slash where
    the actions are continuous) by member family, and overall."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    families = list(dict.fromkeys(r["family"] for r in rows))
    lines = [
        "| method | " + " | ".join(families) + " | all: solved | all: feasible |",
        "|---|" + "---|" * (len(families) + 2),
    ]
    for method in methods:
        mine = [r for r in rows if r["method"] == method]
        cells = [_count_cell([r for r in mine if r["family"] == family], "solved") for family in families]
        lines.append(
            f"| {method} | "
            + " | ".join(cells)
            + f" | {_count_cell(mine, 'solved')} | {_count_cell(mine, 'feasible')} |"
        )
    return "\n".join(lines)


def _count_cell(group: Sequence[Dict[str, object]], key: str) -> str:
    """``"k/n"`` of the stochastic policies, ``" / m"`` more (the modes') where rows have modes."""
    cell = f"{sum(r[key] for r in group)}/{len(group)}"
    with_mode = [r for r in group if f"mode_{key}" in r]
    if with_mode:
        cell += f" (mode {sum(r[f'mode_{key}'] for r in with_mode)}/{len(with_mode)})"
    return cell


def member_table(rows: Sequence[Dict[str, object]]) -> str:
    """Markdown: per member and method, for the stochastic policy and its mode, the runs solved,
    feasible, on the limit and near-optimal, and the median [min, max] of J_C / alpha and of
    J_R / J_R*."""
    lines = [
        "| member | method | policy | solved | feasible | on limit | near-opt | J_C/alpha median [min, max] "
        "| J_R/J_R* median [min, max] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    members = list(dict.fromkeys(r["member"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for member in members:
        for method in methods:
            group = [r for r in rows if r["member"] == member and r["method"] == method]
            if not group:
                continue
            for prefix, label in (("", "stochastic"), ("mode_", "mode")):
                if f"{prefix}solved" not in group[0]:
                    continue
                counts = [f"{sum(r[prefix + k] for r in group)}/{len(group)}" for k in _VERDICTS]
                spreads = [_spread([r[prefix + k] for r in group]) for k in ("cost_ratio", "reward_ratio")]
                lines.append(f"| {member} | {method} | {label} | " + " | ".join(counts + spreads) + " |")
    return "\n".join(lines)


_VERDICTS = ("solved", "feasible", "on_limit", "near_optimal")


def _spread(values) -> str:
    v = np.asarray(values, np.float64)
    return f"{np.median(v):.3f} [{np.min(v):.3f}, {np.max(v):.3f}]"


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument(
        "--method",
        action="append",
        default=[],
        metavar="NAME=JSON",
        help="a method of config overrides on every member, added to --methods, e.g. new='{\"pid_kd\": 0.0}'",
    )
    parser.add_argument("--members", default="continuous,bandit,risky_chain,mars_rover,random")
    parser.add_argument("--seeds", type=int, default=SEEDS)
    parser.add_argument("--iterations-scale", type=float, default=1.0)
    parser.add_argument("--num-discrete", type=int, default=16)
    parser.add_argument("--num-continuous", type=int, default=8)
    parser.add_argument("--out", type=pathlib.Path)
    args = parser.parse_args(argv)
    methods = args.methods.split(",") if args.methods else []
    for spec in args.method:
        name, _, overrides = spec.partition("=")
        add_method(name, json.loads(overrides))
        methods.append(name)

    def save(rows):
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "suite.json").write_text(json.dumps(rows, indent=1))
            (args.out / "table.md").write_text(summary_table(rows) + "\n\n" + member_table(rows) + "\n")

    rows = run_suite(
        methods,
        args.members.split(","),
        args.seeds,
        args.iterations_scale,
        args.num_discrete,
        args.num_continuous,
        save=save,
    )
    print(summary_table(rows))
    print()
    print(member_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
