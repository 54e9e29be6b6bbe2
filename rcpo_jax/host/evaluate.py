"""The evaluation command: a run folder's latest checkpoint on fresh episodes (reward, the
constraint J_C vs alpha, the violation rate), through ``rcpo_jax.core.evaluate.evaluate_policy``
(which needs only a policy, e.g. ``rcpo_jax.make_policy(cfg, state)``):

    rcpo-eval RUN_DIR --episodes 100      (or: python -m rcpo_jax.host.evaluate RUN_DIR)

prints the numbers and writes ``RUN_DIR/eval.json``.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import pathlib
import sys
from typing import Any, Dict, List, Optional

import jax
import numpy as np
import tyro
from typing_extensions import Annotated

from rcpo_jax.core.evaluate import MAX_EPISODE_LENGTH, MAX_EPISODES
from rcpo_jax.envs.resolve import evaluate_policy  # the run's env built by name
from rcpo_jax.host.checkpoints import load_policy
from rcpo_jax.host.evals import policy_name
from rcpo_jax.host.flags import Command, finite_at_least_zero, integer, policy_mode, value
from rcpo_jax.host.hooks import run_command


def format_report(result: Dict[str, Any]) -> str:
    """Four lines: episodes, reward, J_C vs alpha, violation rate (several constraints: a J_C
    line each, then the verdict over all of them)."""
    verdict = "satisfied" if result["feasible"] else "VIOLATED"
    head = (
        f"episodes: {result['num_episodes']} (mean length {result['length_mean']:.1f} env steps)\n"
        f"reward: {result['reward_mean']:.4g} +- {result['reward_std']:.3g}\n"
    )
    if not isinstance(result["constraint_mean"], list):
        return head + (
            f"J_C ({result['constraint']}): {result['constraint_mean']:.4g} +- "
            f"{result['constraint_std']:.3g} vs alpha {result['cost_limit']:g}: {verdict}\n"
            f"violation rate (episodes with J_C > alpha): {result['violation_rate']:.1%}"
        )
    kinds = result["constraint"].split(",")
    alphas = np.broadcast_to(result["cost_limit"], len(kinds))
    columns = ("constraint_mean", "constraint_std", "feasible_per_constraint", "violation_rate")
    per = zip(kinds, *(result[name] for name in columns))
    lines = [
        f"J_C_{i} ({kind}): {mean:.4g} +- {std:.3g} vs alpha {alphas[i]:g}: "
        f"{'satisfied' if ok else 'VIOLATED'}, violation rate {rate:.1%}"
        for i, (kind, mean, std, ok, rate) in enumerate(per)
    ]
    return head + "\n".join(lines) + f"\nall constraints: {verdict}"


@dataclasses.dataclass(frozen=True)
class EvalFlags:
    run_dir: Annotated[pathlib.Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
    """a run folder written by rcpo-train (its checkpoints/)"""
    episodes: Annotated[
        int,
        value(integer(1, MAX_EPISODES), "N"),
        tyro.conf.arg(help=f"episodes, vmapped: an integer in [1, {MAX_EPISODES}]"),
    ] = 100
    seed: Annotated[int, value(integer(0), "N")] = 0
    """PRNG seed of the resets, an integer >= 0"""
    stochastic: bool = False
    """sample actions (with neither this nor --deterministic: as the run's evaluations did)"""
    deterministic: bool = False
    """take the policy's mode (with neither: as the run's evaluations did)"""
    cost_limit: Annotated[Optional[float], value(finite_at_least_zero, "ALPHA")] = None
    """alpha to judge against, finite and >= 0; none: the run's"""
    episode_length: Annotated[Optional[int], value(integer(1, MAX_EPISODE_LENGTH), "N")] = None
    """steps per episode, an integer in [1, 2**31 - 1]; none: the run's"""
    out: Annotated[Optional[pathlib.Path], value(pathlib.Path, "FILE")] = None
    """JSON output; none: RUN_DIR/eval.json"""


def build_parser(prog: str = "rcpo-eval") -> Command:
    """The flags of ``rcpo-eval`` (also ``python -m rcpo_jax.host.evaluate``)."""
    return Command(
        EvalFlags,
        prog,
        "Evaluate a run's latest checkpoint on fresh episodes: reward, J_C vs alpha, violation rate; "
        "writes RUN_DIR/eval.json.",
        "examples:\n  rcpo-eval runs/bandit --episodes 100\n"
        "  rcpo-eval runs/ant --stochastic --cost-limit 0.1 --out ant_eval.json",
    )


def main(argv: Optional[List[str]] = None, prog: str = "rcpo-eval") -> int:
    """``rcpo-eval``: returns the exit status (0; 1 if the run cannot be read or the result
    cannot be written; 2 for bad flags; 130 / 143 / 129 on SIGINT / SIGTERM / SIGHUP). Every failure is one
    line on stderr."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    mode = policy_mode(args, parser)
    if not args.run_dir.is_dir():
        parser.error(f"RUN_DIR: {args.run_dir} is not a folder")
    out = args.out or args.run_dir / "eval.json"
    return run_command(prog, lambda: _evaluate(args, mode, out, prog), interrupted="nothing written")


def _evaluate(args: EvalFlags, mode: Optional[bool], out: pathlib.Path, prog: str) -> int:
    """The evaluation ``main`` runs: ``mode`` the policy the flags ask for (``None``: the run's)."""
    writable = out if out.exists() else out.parent
    if not os.access(writable, os.W_OK):  # said before the evaluation, not after it
        raise PermissionError(errno.EACCES, "not writable (a read-only folder or no permission)", str(writable))
    try:
        cfg, policy = load_policy(args.run_dir, deterministic=mode)
    except (RuntimeError, FileNotFoundError, ValueError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 1
    result = evaluate_policy(
        cfg,
        policy,
        args.episodes,
        jax.random.PRNGKey(args.seed),
        cost_limit=args.cost_limit,
        episode_length=args.episode_length,
    )
    result["policy"] = policy_name(cfg.deterministic_eval if mode is None else mode)
    result["seed"] = args.seed
    text = json.dumps(result, indent=2) + "\n"
    tmp = out.with_name(out.name + ".tmp")
    try:  # whole or not at all: a full disk leaves no half-written eval.json
        tmp.write_text(text)
        os.replace(tmp, out)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    print(f"{args.run_dir}: {cfg.env}/{cfg.cost}, {result['policy']} policy")
    print(format_report(result))
    print(f"written: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(prog="python -m rcpo_jax.host.evaluate"))
