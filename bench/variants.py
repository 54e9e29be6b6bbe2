"""The throughput benchmark's plan: which workers run, in which order, and what their times mean.

``plan(args)`` turns the command line (``throughput.build_parser``) into worker specs in device
order, most wanted first, so that a budget cut drops the least wanted: size by size (the training
size first) the limit, Brax PPO and rcpo-jax, the breakdown variants after the training size
(``--breakdown``, ``--option-variants``), then the XLA-flag variants (``XLA_VARIANTS``), each
worker repeated per MJX physics implementation (``--physics-impls``). ``time_breakdown`` reads
the breakdown variants' results back into seconds per ``train_step`` spent on each part.
"""

from __future__ import annotations

import os
from typing import Any, Dict, List, Optional

OPTION_VARIANTS = {
    # Each network's Adam state as one array per parameter (the layout before the flat default):
    # more, smaller kernels per SGD step (152 -> 190 fused kernels on XLA:CPU).
    "perarray": (dict(flat_optimizer_state=False), "flat_optimizer_saving_s", True),
    # Mixed precision: the critic (most of the FLOPs: its value passes and 128 SGD steps)
    # computing in bfloat16 with float32 parameters.
    "bf16": (dict(critic_dtype="bfloat16"), "bf16_critic_saving_s", False),
}
"""Name suffix -> (config overrides, ``time_breakdown`` key of the seconds per step the option
saves, whether the overrides *turn off* a default option) for the ``--breakdown`` variants:
the saving is t(default) - t(variant) for an opt-in option, t(variant) - t(default) for one the
variant turns off."""

XLA_VARIANTS = {
    # MJX's recommended flag: Triton for every GEMM.
    "triton": "--xla_gpu_triton_gemm_any=true",
    # Loops inside CUDA graphs: XLA's default command-buffer set (fusions, cuBLAS, cuDNN, custom
    # calls) leaves while loops out, so each iteration of MJX's solver loops and of our scans
    # launches its graphs from the host and reads a data-dependent loop predicate back.
    "cmdbuf": "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL",
}
"""Name suffix -> the XLA flag its ``--SUFFIX-variant`` runs under."""


def plan(args) -> List[Dict[str, Any]]:
    """Workers in device order: most wanted first, so a budget cut drops the least wanted."""
    sizes = [int(s) for s in args.sizes.split(",") if s]
    parts = [p for p in args.parts.split(",") if p]
    train_envs = args.train_envs
    ppo_over = {}
    if args.ppo_batch_size:
        ppo_over["batch_size"] = args.ppo_batch_size
    if args.ppo_minibatches:
        ppo_over["num_minibatches"] = args.ppo_minibatches
    rcpo_over = {}
    if args.cpu_test:
        rcpo_over["lambda_lr"] = 1e-4  # tiny test sizes: keep eta1 < eta2 for RCPOConfig's check
    if args.ppo_batch_size:
        rcpo_over["batch_size"] = args.ppo_batch_size
    if args.ppo_minibatches:
        rcpo_over["num_minibatches"] = args.ppo_minibatches
    ordered_sizes = sorted(sizes, key=lambda n: (n != train_envs, -n))

    def name(kind: str, n: int, suffix: str) -> str:
        return f"{kind}-{n}-{suffix}" if suffix else f"{kind}-{n}"

    def limit(n: int, suffix: str = "", **extra) -> Dict[str, Any]:
        steps = dict(limit_steps=args.limit_steps, iters=args.iters)
        return dict(kind="limit", name=name("limit", n, suffix), num_envs=n, **steps, **extra)

    def ppo(n: int, long: bool, suffix: str = "", **extra) -> Dict[str, Any]:
        """Brax's PPO; ``long``: the long run at the training size, with the policy statistics."""
        return dict(
            kind="ppo",
            name=name("ppo", n, suffix),
            num_envs=n,
            num_timesteps=args.ppo_steps if long else args.ppo_short_steps,
            epochs=args.ppo_epochs if long else args.ppo_short_epochs,
            eval_envs=args.eval_envs,
            eval_steps=args.eval_steps,
            measure_policies=long and not args.no_policy_stats,
            overrides=ppo_over,
            **extra,
        )

    def rcpo(n: int, suffix: str = "", overrides: Optional[Dict[str, Any]] = None, **extra) -> Dict[str, Any]:
        over = rcpo_over if overrides is None else overrides
        return dict(
            kind="rcpo", name=name("rcpo", n, suffix), num_envs=n, iters=args.rcpo_iters, overrides=over, **extra
        )

    # Where the time goes: the same train_step with one SGD epoch instead of num_epochs, so
    # (t(4 epochs) - t(1 epoch)) / 3 is one epoch of SGD and the rest is rollout + GAE. One epoch
    # is 32 actor updates, so lambda_lr goes below 3e-4 x 32 for the timescale check (its value
    # does not change the time of a step).
    breakdown = []
    if args.breakdown and "rcpo" in parts:
        one_epoch = dict(rcpo_over, num_epochs=1, lambda_lr=min(rcpo_over.get("lambda_lr", 0.02), 0.005))
        breakdown = [rcpo(train_envs, "epochs1", one_epoch)]
        # The rollout alone, with the policy and with random actions through the same wrappers:
        # splits rollout + GAE into physics, our wrappers, policy + bookkeeping, and GAE + rest.
        breakdown += [
            dict(
                kind="rollout",
                name=f"rollout-{train_envs}-{mode}",
                num_envs=train_envs,
                mode=mode,
                iters=args.rcpo_iters,
                overrides=rcpo_over,
            )
            for mode in ("policy", "random")
        ]
    # The same train_step with each speed option (OPTION_VARIANTS) on or off.
    if (args.breakdown or args.option_variants) and "rcpo" in parts:
        breakdown += [
            rcpo(train_envs, suffix, dict(rcpo_over, **option)) for suffix, (option, _, _) in OPTION_VARIANTS.items()
        ]
    # Size by size (the training size first), each size's limit, Brax PPO and rcpo-jax together,
    # the breakdown right after the training size: a budget cut then still leaves the 4096-env
    # triple that both target ratios need.
    specs = []
    for n in ordered_sizes:
        main = n == train_envs
        if "limit" in parts:
            specs.append(limit(n))
        if "ppo" in parts:
            specs.append(ppo(n, long=main))
        if "rcpo" in parts:
            specs.append(rcpo(n))
        if main:
            specs += breakdown
    if train_envs not in sizes:
        specs += breakdown
    # XLA-flag variants at the training size, last: each runs rcpo-jax, the limit and a short
    # Brax PPO under the same flags, so a flag that speeds the physics moves all three. rcpo-jax
    # of every flag first (whether a flag helps our step is the open question; the limit and
    # PPO under it give the ratios), so a budget cut drops PPO runs before any rcpo run.
    flagged = []
    for suffix, flag in XLA_VARIANTS.items():
        if not getattr(args, f"{suffix}_variant"):
            continue
        tv = dict(XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " " + flag).strip())
        if "rcpo" in parts:
            flagged.append((0, rcpo(train_envs, suffix, env=tv)))
        if "limit" in parts:
            flagged.append((1, limit(train_envs, suffix, env=tv)))
        if "ppo" in parts:
            flagged.append((2, ppo(train_envs, False, suffix, env=tv)))
    specs += [spec for _, spec in sorted(flagged, key=lambda item: item[0])]
    return _with_physics_impls(specs, args.physics_impls)


def _with_physics_impls(specs: List[Dict[str, Any]], impls: str) -> List[Dict[str, Any]]:
    """``specs`` with, after each plain limit and rcpo worker, the same worker on each other MJX
    physics implementation of ``impls`` (comma list; ``NAME-IMPL``, e.g. ``limit-4096-warp``).
    A list without "jax" drops the JAX workers."""
    impls = [i for i in impls.split(",") if i]
    out = []
    for spec in specs:
        plain = spec["kind"] in ("limit", "rcpo") and spec["name"] == f"{spec['kind']}-{spec['num_envs']}"
        if not plain:
            out.append(spec)
            continue
        for impl in impls:
            if impl == "jax":
                out.append(spec)
            elif spec["kind"] == "limit":
                out.append(dict(spec, name=f"{spec['name']}-{impl}", physics_impl=impl))
            else:
                out.append(
                    dict(
                        spec,
                        name=f"{spec['name']}-{impl}",
                        overrides=dict(spec.get("overrides", {}), physics_impl=impl),
                    )
                )
    return out


def time_breakdown(results: List[Dict[str, Any]], num_envs: int, num_epochs: int = 4) -> Optional[Dict[str, float]]:
    """Seconds per train_step split into env stepping, the rest of the rollout + GAE, and SGD.

    From the median step times of ``rcpo-N`` (``num_epochs`` epochs) and ``rcpo-N-epochs1`` and
    the env limit ``limit-N`` (steps/s): sgd_epoch = (t_full - t_one) / (num_epochs - 1);
    rollout_and_gae = t_one - sgd_epoch; env_physics = env steps per iteration / limit steps/s
    (the raw physics share of the rollout, Brax's wrappers). With the rollout-alone variants
    ``rollout-N-policy`` and ``rollout-N-random`` (median call seconds) also:
    rollout = the policy rollout; our_wrappers = random-action rollout - env_physics (what
    ``RecordFinalObs`` and ``ResetNonfiniteEnvs`` add); policy_and_bookkeeping = policy rollout -
    random-action rollout (sampling, episode sums, stored transitions); gae_and_rest =
    rollout_and_gae - rollout (values, GAE, normaliser update, lambda step, metrics). With
    each ``OPTION_VARIANTS`` variant ``rcpo-N-SUFFIX`` (``perarray``: per-array Adam states, i.e.
    the flat default off; ``bf16``: bfloat16 critic): its option's saving key = t_full - its step
    time (the negative for a variant that turns a default off).
    ``None`` unless both rcpo variants ran.
    """
    by_name = {r["name"]: r for r in results if r.get("status") == "ok"}
    full, one = by_name.get(f"rcpo-{num_envs}"), by_name.get(f"rcpo-{num_envs}-epochs1")
    if not full or not one or num_epochs < 2:
        return None
    t_full, t_one = full["median_step_s"], one["median_step_s"]
    sgd_epoch = (t_full - t_one) / (num_epochs - 1)
    out = dict(step_s=t_full, sgd_s=num_epochs * sgd_epoch, rollout_and_gae_s=t_one - sgd_epoch)
    limit = by_name.get(f"limit-{num_envs}")
    if limit and limit.get("steps_per_s"):
        out["env_physics_s"] = full["env_steps_per_call"] / limit["steps_per_s"]
    policy, random = by_name.get(f"rollout-{num_envs}-policy"), by_name.get(f"rollout-{num_envs}-random")
    if policy:
        out["rollout_s"] = policy["median_call_s"]
        out["gae_and_rest_s"] = out["rollout_and_gae_s"] - policy["median_call_s"]
    if random and "env_physics_s" in out:
        out["our_wrappers_s"] = random["median_call_s"] - out["env_physics_s"]
    if policy and random:
        out["policy_and_bookkeeping_s"] = policy["median_call_s"] - random["median_call_s"]
    for suffix, (_, saving_key, turns_off_default) in OPTION_VARIANTS.items():
        variant = by_name.get(f"rcpo-{num_envs}-{suffix}")
        if variant:
            saving = t_full - variant["median_step_s"]
            out[saving_key] = -saving if turns_off_default else saving
    return out
