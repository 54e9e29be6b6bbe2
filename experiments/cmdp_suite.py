"""The suite of CMDPs with known optima: does a multiplier update meet the constraint by default?

Members (``suite_members``):

* ``bandit``: the one-step continuous bandit (reward a, penalty a^2, alpha 0.25; optimum a = 0.5),
  the ``bandit_square`` preset;
* ``risky_chain``: the chain with a risky shortcut (P(crater) <= 0.1; the optimum jumps with
  probability 0.5), discrete;
* ``mars_rover``: the paper's grid world, the ``mars_rover_crater`` preset (P(crater) <= 0.05,
  the optimum mixes two routes);
* ``random_*``: random finite discounted CMDPs (``envs.finite_cmdp.random_cmdp``), discrete (6
  states, 3 actions) and continuous (6 states, one action in [-1, 1] mixing 2 base actions), with
  penalties at scales 0.01, 1 and 100, each solved exactly by the occupancy-measure LP.

Each member is trained with each multiplier update of ``METHODS`` for the same number of
iterations, 3 seeds vmapped in one jit (all random members of one action kind in one jit too),
and the final *stochastic* policy is evaluated exactly (no sampling): solved means feasible within
3% of the cost range and within 10% of the optimum's return, both relative to the cheapest
policy (``envs.finite_cmdp.score``).

Usage: ``python experiments/cmdp_suite.py --out runs/cmdp_suite`` (all members, all methods,
3 seeds; ``--methods``, ``--members``, ``--seeds``, ``--iterations-scale`` to run less), which
writes ``suite.json`` and prints the markdown table of docs/results.md.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(REPO))

from rcpo_jax.envs import finite_cmdp, mars_rover, tiny  # noqa: E402
from rcpo_jax.core.config import RCPOConfig  # noqa: E402
from rcpo_jax.core.presets import load_preset  # noqa: E402
from rcpo_jax.core.schedules import Schedule  # noqa: E402
from rcpo_jax.core.train import make_trainer  # noqa: E402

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
}
"""``lambda_lr`` of the paper's update per member family: the bandit's and the rover's paper rates
(docs/algorithm.md), and 0.02 on the actor's schedule for the suite's own families."""
METHODS: Dict[str, Dict[str, Dict[str, object]]] = {
    # the paper's update at each member's former preset rate
    "paper": {
        "*": {"lambda_update": "paper"},
        **{name: {"lambda_update": "paper", "lambda_lr": rate} for name, rate in PAPER_RATES.items()},
    },
    # the scale-free update with its defaults, the same for every member
    "normalized": {"*": {"lambda_update": "normalized"}},
    # the normalized update with a lagging P term, no D term and G the running max (the
    # comparison of docs/results.md)
    "normalized_previous": {
        "*": {"lambda_update": "normalized", "pid_kp": 1.0, "pid_kd": 0.0, "pid_smoothing": 0.8, "gap_decay": 1.0}
    },
    # the variants measured beside it: G following the recent gaps; the penalized reward
    # divided by 1 + lambda / kappa
    "normalized_decay": {"*": {"lambda_update": "normalized", "gap_decay": 0.99}},
    "normalized_bounded": {"*": {"lambda_update": "normalized", "bounded_penalty": True}},
}


def method_overrides(method: str, member_family: str) -> Dict[str, object]:
    """The config fields ``method`` sets on a member of ``member_family``: the multiplier update's
    fields that differ from the member's settings (its preset, or ``RANDOM_SETTINGS`` /
    ``CHAIN_SETTINGS``, which carry the normalized update's ``lambda_lr``)."""
    table = METHODS[method]
    return dict(table.get(member_family, table.get("*", {})))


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


def _policy_tables(trainer, states, continuous: bool, num_states: int) -> np.ndarray:
    """``[N, S, A]`` the final stochastic policies of ``N`` stacked states, per one-hot state."""
    networks = trainer.networks
    observations = jnp.eye(num_states, dtype=jnp.float32)

    def one(actor_params):
        params = networks.actor.apply(actor_params, observations)
        if not continuous:
            return jax.nn.softmax(params, axis=-1)
        dist = networks.distribution.create_dist(params)
        return jnp.concatenate([dist.loc, dist.scale], axis=-1)

    out = np.asarray(jax.vmap(one)(states.learner.actor_params), np.float64)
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
    rows = []
    for index, (instance, policy) in enumerate(zip(np.repeat(instances, seeds), policies)):
        reward, cost = finite_cmdp.policy_values(instance.tables, DISCOUNT, policy)
        rows.append(
            _row(
                instance.name,
                "continuous" if continuous else "discrete",
                index % seeds,
                method,
                reward,
                cost,
                instance.cost_limit,
                instance.optimum,
                {k: np.asarray(v[index]) for k, v in metrics.items()},
                seconds,
            )
        )
    return rows


def _row(member, kind, seed, method, reward, cost, alpha, optimum, metrics, seconds):
    verdict = finite_cmdp.score(reward, cost, optimum, alpha)
    lam = metrics["lagrange_multiplier"]
    tail = max(1, lam.shape[0] // 10)
    return {
        "member": member,
        "kind": kind,
        "seed": int(seed),
        "method": method,
        "reward": float(reward),
        "cost": float(cost),
        "cost_limit": float(alpha),
        "optimal_reward": float(optimum["reward"]),
        **verdict,
        "final_lambda": float(lam[-1]),
        "max_lambda": float(np.max(lam)),
        "tail_estimate": float(np.nanmean(metrics["constraint_estimate"][-tail:])),
        "iterations": int(lam.shape[0]),
        "group_seconds": float(seconds),
    }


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
    optimum = {"reward": float(np.sqrt(alpha)), "cheapest_reward": 0.0, "cheapest_cost": 0.0, "unconstrained_cost": 1.0}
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
                reward,
                cost,
                alpha,
                optimum,
                {k: np.asarray(v[seed]) for k, v in metrics.items()},
                seconds,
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
                (1 - p) * walk + p * jump,
                p * env.jump_risk,
                alpha,
                reference,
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
                float(values["mean_return"]),
                float(values["crater_prob"]),
                alpha,
                reference,
                {k: np.asarray(v[seed]) for k, v in metrics.items()},
                seconds,
            )
        )
    return rows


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
    entries and/or "random" (all random instances). ``save(rows)`` is called after every group,
    so a run cut short keeps what finished."""
    rows: List[Dict[str, object]] = []
    instances = random_instances(num_discrete, num_continuous) if "random" in members else []
    for method in methods:
        for name in members:
            if name == "random":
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
    """Markdown: per method, the fraction solved and feasible, by member family and overall."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    families = list(dict.fromkeys(_family(r) for r in rows))
    lines = [
        "| method | " + " | ".join(families) + " | all: solved | all: feasible |",
        "|---|" + "---|" * (len(families) + 2),
    ]
    for method in methods:
        mine = [r for r in rows if r["method"] == method]
        cells = []
        for family in families:
            group = [r for r in mine if _family(r) == family]
            cells.append(f"{sum(r['solved'] for r in group)}/{len(group)}")
        lines.append(
            f"| {method} | "
            + " | ".join(cells)
            + f" | {sum(r['solved'] for r in mine)}/{len(mine)} | {sum(r['feasible'] for r in mine)}/{len(mine)} |"
        )
    return "\n".join(lines)


def _family(row) -> str:
    if row["member"].startswith("random"):
        scale = row["member"].split("_scale")[1].split("_")[0]
        return f"random {row['kind']} (scale {scale})"
    return row["member"]


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--members", default="bandit,risky_chain,mars_rover,random")
    parser.add_argument("--seeds", type=int, default=SEEDS)
    parser.add_argument("--iterations-scale", type=float, default=1.0)
    parser.add_argument("--num-discrete", type=int, default=16)
    parser.add_argument("--num-continuous", type=int, default=8)
    parser.add_argument("--out", type=pathlib.Path)
    args = parser.parse_args(argv)

    def save(rows):
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "suite.json").write_text(json.dumps(rows, indent=1))
            (args.out / "table.md").write_text(summary_table(rows) + "\n")

    rows = run_suite(
        args.methods.split(","),
        args.members.split(","),
        args.seeds,
        args.iterations_scale,
        args.num_discrete,
        args.num_continuous,
        save=save,
    )
    print(summary_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
