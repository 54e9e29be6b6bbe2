"""Evaluation of a trained policy on fresh episodes: reward, the constraint J_C vs alpha, and the
violation rate, all episodes vmapped and stepped on the device.

``evaluate_policy(cfg, policy, num_episodes, key)`` needs only a policy (e.g.
``rcpo_jax.make_policy(cfg, state)``); the command loads a run folder's latest checkpoint:

    python -m rcpo_jax.evaluate RUN_DIR --episodes 100      (or: python evaluate.py RUN_DIR)

prints the numbers and writes ``RUN_DIR/eval.json``.
"""

from __future__ import annotations

import argparse
import inspect
import json
import pathlib
import sys
from typing import TYPE_CHECKING, Any, Callable, Dict, List, NamedTuple, Optional

import numpy as np

from rcpo_jax.config import RCPOConfig

if TYPE_CHECKING:  # for the annotations only: the functions below import jax themselves
    import jax


def _accepts_key(policy: Callable) -> bool:
    """Whether ``policy`` takes a PRNG key after the observation (``make_policy``'s do)."""
    try:
        params = list(inspect.signature(policy).parameters.values())
    except (TypeError, ValueError):
        return True
    if any(p.kind == p.VAR_POSITIONAL for p in params):
        return True
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 2


class EvalCarry(NamedTuple):
    """The evaluation loop's state; ``[B]`` per episode unless noted.

    Attributes:
      state: the batched env state.
      alive: 1.0 while the episode has not ended.
      reward, cost, discounted_cost: the episode sums so far.
      discount_power: gamma^t of the next step.
      steps: agent steps taken in the episode.
      t: ``[]`` loop iteration.
      key: PRNG key for the policy's samples.
    """

    state: Any
    alive: jax.Array
    reward: jax.Array
    cost: jax.Array
    discounted_cost: jax.Array
    discount_power: jax.Array
    steps: jax.Array
    t: jax.Array
    key: jax.Array


def make_evaluator(cfg: RCPOConfig, policy: Callable, num_episodes: int, env=None,
                   episode_length: Optional[int] = None) -> Callable:
    """Returns the jittable ``run(key) -> per-episode arrays`` behind ``evaluate_policy``.

    The env is wrapped as in training (vmap, Brax's episode limit with ``action_repeat``) but
    without auto-reset: each of the ``num_episodes`` envs plays one episode from its own reset;
    after an env is done its later steps are masked out, and the loop stops once all are done or
    after ``episode_length`` agent steps.

    Args:
      cfg: the run's config (env, constraint, discount, episode_length, action_repeat).
      policy: jittable ``policy(obs [B, obs], key) -> action [B, ...]`` (or ``policy(obs)``).
      num_episodes: B, the number of parallel episodes.
      env: the unbatched constrained env if not buildable from ``cfg``.
      episode_length: override of ``cfg.episode_length`` (agent steps = length / action_repeat).

    Returns:
      ``run(key)`` -> dict of ``[B]`` arrays: ``reward`` (undiscounted return), ``cost_sum``,
      ``discounted_cost``, ``length`` (env steps), ``constraint`` (J_C of the episode).
    """
    import jax
    import jax.numpy as jnp
    from brax.envs.wrappers import training as brax_training

    from rcpo_jax.lagrange import episode_constraint_value
    from rcpo_jax.rollout import COST_KEY
    from rcpo_jax.train import build_env

    if not (isinstance(num_episodes, int) and num_episodes >= 1):
        raise ValueError(f"num_episodes: must be a positive integer, got {num_episodes!r}")
    length = cfg.episode_length if episode_length is None else int(episode_length)
    if length < 1:
        raise ValueError(f"episode_length: must be a positive integer, got {episode_length!r}")
    constraint = cfg.resolved_constraint
    discount = cfg.discount
    base_env = build_env(cfg, env, num_worlds=num_episodes)
    batched = brax_training.EpisodeWrapper(brax_training.VmapWrapper(base_env), length, cfg.action_repeat)
    max_steps = -(-length // cfg.action_repeat)  # agent steps until the episode limit
    with_key = _accepts_key(policy)

    def run(key: jax.Array) -> Dict[str, jax.Array]:
        reset_key, loop_key = jax.random.split(key)
        state = batched.reset(jax.random.split(reset_key, num_episodes))
        zeros = jnp.zeros((num_episodes,), jnp.float32)
        ones = jnp.ones((num_episodes,), jnp.float32)
        carry = EvalCarry(state=state, alive=ones, reward=zeros, cost=zeros, discounted_cost=zeros,
                          discount_power=ones, steps=zeros, t=jnp.zeros((), jnp.int32), key=loop_key)

        def cond(c: EvalCarry):
            return (c.t < max_steps) & jnp.any(c.alive > 0)

        def body(c: EvalCarry) -> EvalCarry:
            key, action_key = jax.random.split(c.key)
            action = policy(c.state.obs, action_key) if with_key else policy(c.state.obs)
            nxt = batched.step(c.state, action)
            cost_t = nxt.info[COST_KEY]
            # Episode sums as training keeps them (rollout.make_unroll): one discount per agent step.
            return EvalCarry(
                state=nxt,
                alive=c.alive * (1.0 - nxt.done),
                reward=c.reward + c.alive * nxt.reward,
                cost=c.cost + c.alive * cost_t,
                discounted_cost=c.discounted_cost + c.alive * c.discount_power * cost_t,
                discount_power=jnp.where(c.alive > 0, c.discount_power * discount, c.discount_power),
                steps=c.steps + c.alive,
                t=c.t + 1,
                key=key,
            )

        final = jax.lax.while_loop(cond, body, carry)
        reward, cost, disc_cost, steps = final.reward, final.cost, final.discounted_cost, final.steps
        return {
            "reward": reward,
            "cost_sum": cost,
            "discounted_cost": disc_cost,
            "length": steps * cfg.action_repeat,
            "constraint": episode_constraint_value(cost, disc_cost, steps, constraint),
        }

    return run


def summarize(episodes: Dict[str, np.ndarray], cost_limit: float, constraint: str) -> Dict[str, Any]:
    """Scalars of per-episode arrays: means, standard deviations, the violation rate.

    Args:
      episodes: ``[B]`` arrays as ``make_evaluator``'s ``run`` returns them.
      cost_limit: alpha.
      constraint: "mean", "sum" or "discounted" (reported, already applied).

    Returns:
      ``reward_mean``, ``reward_std``, ``constraint_mean`` (J_C), ``constraint_std``,
      ``cost_limit``, ``constraint`` (the kind), ``feasible`` (J_C mean <= alpha),
      ``violation_rate`` (fraction of episodes with J_C > alpha), ``length_mean``,
      ``num_episodes`` and ``episodes`` (the per-episode lists).
    """
    values = {k: np.asarray(v, np.float64) for k, v in episodes.items()}
    constraint_values = values["constraint"]
    return {
        "num_episodes": int(constraint_values.size),
        "reward_mean": float(values["reward"].mean()),
        "reward_std": float(values["reward"].std()),
        "constraint": constraint,
        "constraint_mean": float(constraint_values.mean()),
        "constraint_std": float(constraint_values.std()),
        "cost_limit": float(cost_limit),
        "feasible": bool(constraint_values.mean() <= cost_limit),
        "violation_rate": float(np.mean(constraint_values > cost_limit)),
        "length_mean": float(values["length"].mean()),
        "episodes": {k: v.tolist() for k, v in values.items()},
    }


def evaluate_policy(cfg: RCPOConfig, policy: Callable, num_episodes: int, key, env=None,
                    cost_limit: Optional[float] = None,
                    episode_length: Optional[int] = None) -> Dict[str, Any]:
    """Runs ``policy`` on ``num_episodes`` fresh episodes (vmapped, jitted) and summarizes them.

    Each episode runs for ``episode_length`` (default the config's) or until done. J_C of an
    episode follows the config's constraint: "mean" = average penalty per step, "sum" = total,
    "discounted" = sum of discount^t c_t.

    Args:
      cfg: the run's config.
      policy: jittable ``policy(obs [B, obs], key) -> action`` (deterministic: ignores the key),
        e.g. ``rcpo_jax.make_policy(cfg, state)``, or ``policy(obs)``.
      num_episodes: number of episodes B.
      key: PRNG key for the resets (and a stochastic policy's samples).
      env: unbatched env when not buildable from ``cfg`` (custom envs).
      cost_limit: alpha to judge violations against (default the config's).

    Returns:
      ``summarize``'s dict.
    """
    import jax

    run = jax.jit(make_evaluator(cfg, policy, num_episodes, env, episode_length))
    episodes = jax.device_get(run(key))
    alpha = cfg.resolved_cost_limit if cost_limit is None else float(cost_limit)
    return summarize(episodes, alpha, cfg.resolved_constraint)


def format_report(result: Dict[str, Any]) -> str:
    """Three lines: reward, J_C vs alpha, violation rate."""
    verdict = "satisfied" if result["feasible"] else "VIOLATED"
    return (f"episodes: {result['num_episodes']} (mean length {result['length_mean']:.1f} env steps)\n"
            f"reward: {result['reward_mean']:.4g} +- {result['reward_std']:.3g}\n"
            f"J_C ({result['constraint']}): {result['constraint_mean']:.4g} +- "
            f"{result['constraint_std']:.3g} vs alpha {result['cost_limit']:g}: {verdict}\n"
            f"violation rate (episodes with J_C > alpha): {result['violation_rate']:.1%}")


def load_run_policy(run_dir: pathlib.Path, deterministic: bool = True):
    """``(cfg, policy)`` of a run folder's latest checkpoint, through ``rcpo_jax.load_policy``
    (``rcpo_jax.checkpoint``).

    Raises:
      RuntimeError if this installation has no checkpoint support.
    """
    import rcpo_jax

    load = getattr(rcpo_jax, "load_policy", None)
    if load is None:
        try:
            from rcpo_jax.checkpoint import load_policy as load
        except ImportError as error:
            raise RuntimeError("checkpoint loading (rcpo_jax.load_policy / rcpo_jax.checkpoint) is "
                               f"not available in this installation: {error}") from None
    return load(run_dir, deterministic=deterministic)


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m rcpo_jax.evaluate",
        description="Evaluate a run's latest checkpoint on fresh episodes: reward, J_C vs alpha, "
                    "violation rate.")
    parser.add_argument("run_dir", metavar="RUN_DIR", type=pathlib.Path)
    parser.add_argument("--episodes", type=int, default=100, help="episodes (vmapped; default 100)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed of the resets (default 0)")
    parser.add_argument("--stochastic", action="store_true",
                        help="sample actions instead of the deterministic mode")
    parser.add_argument("--cost-limit", type=float, help="alpha to judge against (default: the run's)")
    parser.add_argument("--episode-length", type=int, help="steps per episode (default: the run's)")
    parser.add_argument("--out", type=pathlib.Path, help="JSON output (default RUN_DIR/eval.json)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes: must be a positive integer, got {args.episodes}")
    if args.cost_limit is not None and not (np.isfinite(args.cost_limit) and args.cost_limit >= 0):
        parser.error(f"--cost-limit: must be finite and >= 0 (alpha), got {args.cost_limit}")
    if args.episode_length is not None and args.episode_length < 1:
        parser.error(f"--episode-length: must be a positive integer, got {args.episode_length}")
    if not args.run_dir.is_dir():
        parser.error(f"RUN_DIR: {args.run_dir} is not a folder")
    import jax

    try:
        cfg, policy = load_run_policy(args.run_dir, deterministic=not args.stochastic)
    except (RuntimeError, FileNotFoundError, ValueError) as error:
        print(f"evaluate: {error}", file=sys.stderr)
        return 1
    result = evaluate_policy(cfg, policy, args.episodes, jax.random.PRNGKey(args.seed),
                             cost_limit=args.cost_limit, episode_length=args.episode_length)
    result["policy"] = "stochastic" if args.stochastic else "deterministic"
    result["seed"] = args.seed
    print(f"{args.run_dir}: {cfg.env}/{cfg.cost}, {result['policy']} policy")
    print(format_report(result))
    out = args.out or args.run_dir / "eval.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
