"""``rcpo_jax.train``: RCPO behind the signature of Brax's ``brax.training.agents.ppo.train.train``.

A script written against Brax's PPO (or MuJoCo Playground's use of it) runs with only the import
changed::

    train_fn = functools.partial(rcpo_jax.train, num_timesteps=..., episode_length=..., cost_limit=...)
    make_inference_fn, params, metrics = train_fn(environment=env, progress_fn=progress)
    action, extras = make_inference_fn(params, deterministic=True)(obs, key)

Every keyword of ``ppo.train`` is in the one table ``BRAX_KEYWORDS``: mapped to an
``RCPOConfig`` field, handled here (evaluation, callbacks, networks), or refused by name
(``TypeError``) unless it holds the value that means what rcpo-jax does anyway. ``RCPOConfig``
fields may be given by their own names too (``cost_limit``, ``lambda_lr``, ...); a keyword that
is neither is refused by name. Keywords not given take ``RCPOConfig``'s defaults, not
``ppo.train``'s. Training is ``core.train.make_trainer`` in the one host loop
(``runner.run_training``), writing no file.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from types import MappingProxyType
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

import jax
import jax.numpy as jnp

from rcpo_jax import envs
from rcpo_jax.envs import wrappers as env_wrappers
from rcpo_jax.core.config import CUSTOM_ENV, RCPOConfig
from rcpo_jax.core.policy import inference_params, make_inference_fn
from rcpo_jax.core.train import make_trainer
from rcpo_jax.envs.resolve import build_env
from rcpo_jax.host.evals import EVAL_LENGTH, EVAL_METRICS, EVAL_PREFIX, make_state_evaluator
from rcpo_jax.host.hooks import Hook
from rcpo_jax.host.runner import run_training


@dataclasses.dataclass(frozen=True)
class BraxKeyword:
    """How ``rcpo_jax.train`` takes one keyword of Brax's ``ppo.train``: the ``RCPOConfig``
    ``field`` it sets unchanged; or what ``train`` does with it (``handled``); or refused, but
    for the ``accepted`` values (Brax's defaults) that mean what rcpo-jax does anyway: any other
    raises ``TypeError`` naming the keyword and ``why``."""

    field: Optional[str] = None
    handled: str = ""
    accepted: Tuple[Any, ...] = ()
    why: str = ""


def _field(name: str) -> BraxKeyword:
    return BraxKeyword(field=name)


def _handled(what: str) -> BraxKeyword:
    return BraxKeyword(handled=what)


def _refused(accepted: Tuple[Any, ...], why: str) -> BraxKeyword:
    return BraxKeyword(accepted=accepted, why=why)


BRAX_KEYWORDS: Mapping[str, BraxKeyword] = MappingProxyType(
    {
        "environment": _handled("a registered env name, a constrained env (info['cost']), or a Brax env with cost_fn"),
        "num_timesteps": _field("num_timesteps"),
        "max_devices_per_host": _handled("num_devices (None: one device, RCPOConfig's default)"),
        "wrap_env": _refused((True,), "rcpo-jax always adds its own episode and auto-reset wrappers"),
        "vision": _refused((False,), "no pixel observations"),
        "augment_pixels": _refused((False,), "no pixel observations"),
        "num_envs": _field("num_envs"),
        "episode_length": _field("episode_length"),
        "action_repeat": _field("action_repeat"),
        "wrap_env_fn": _handled(
            "None, or Playground's wrapper.wrap_for_brax_training: the vmap, episode and auto-reset "
            "wrappers, which rcpo-jax applies itself (with the episode costs); any other is refused"
        ),
        "randomization_fn": _refused((None,), "no domain randomization"),
        "learning_rate": _handled("actor_lr; critic_lr = 10/3 x it (RCPOConfig's ratio, eta2 < eta3)"),
        "entropy_cost": _field("entropy_cost"),
        "discounting": _field("discount"),
        "unroll_length": _field("unroll_length"),
        "batch_size": _field("batch_size"),
        "num_minibatches": _field("num_minibatches"),
        "num_updates_per_batch": _field("num_epochs"),
        "num_resets_per_eval": _refused((0,), "every env auto-resets on the device"),
        "normalize_observations": _field("normalize_observations"),
        "normalize_observations_std_eps": _refused((0.0,), "the normaliser takes no epsilon"),
        "normalize_observations_mode": _refused(("welford",), "the normaliser is Welford's running statistics"),
        "normalize_until_count": _refused((None,), "the normaliser updates for the whole run"),
        "reward_scaling": _field("reward_scaling"),
        "clipping_epsilon": _field("clip_epsilon"),
        "clipping_epsilon_value": _refused((None,), "the critic's loss is not clipped"),
        "gae_lambda": _field("gae_lambda"),
        "max_grad_norm": _field("max_grad_norm"),
        "normalize_advantage": _field("normalize_advantage"),
        "vf_loss_coefficient": _refused((0.5,), "the critic has its own Adam (its rate is critic_lr)"),
        "bootstrap_on_timeout": _refused((True,), "GAE always bootstraps at the time limit (leave it out or True)"),
        "use_distributional_critic": _refused((False,), "the critic is a scalar MLP"),
        "desired_kl": _handled("target_kl, with learning_rate_schedule='ADAPTIVE_KL'"),
        "learning_rate_schedule": _handled("'ADAPTIVE_KL': target_kl = desired_kl (the rate never exceeds its start)"),
        "learning_rate_schedule_min_lr": _refused((1e-5,), "the KL-adaptive rate has a fixed floor (core/sgd.py)"),
        "learning_rate_schedule_max_lr": _refused((1e-2,), "the KL-adaptive rate never exceeds learning_rate"),
        "network_factory": _handled("ppo_networks.make_ppo_networks (or a partial of it): its hidden layer sizes"),
        "seed": _field("seed"),
        "use_pmap_on_reset": _refused((True,), "envs are reset inside the jitted trainer"),
        "num_evals": _handled(
            "progress_fn calls: at step 0 (if > 1), then num_evals - 1 times over the run, each with an "
            "evaluation (RCPOConfig's num_evals = num_evals - 1, at least 1; 0 with run_evals=False)"
        ),
        "eval_env": _handled("the env of the evaluations (converted as environment)"),
        "num_eval_envs": _handled("episodes of each evaluation (RCPOConfig's num_eval_envs)"),
        "deterministic_eval": _field("deterministic_eval"),
        "log_training_metrics": _handled("any value: progress_fn always gets the training metrics"),
        "training_metrics_steps": _refused((None,), "training metrics come at each progress_fn call"),
        "progress_fn": _handled("progress_fn(env_steps, metrics), Brax's keys and J_C, lambda"),
        "policy_params_fn": _handled("policy_params_fn(env_steps, make_inference_fn, params) at each progress point"),
        "save_checkpoint_path": _refused((None,), "checkpoints are run folders' (rcpo-train, docs/runs.md)"),
        "restore_checkpoint_path": _refused((None,), "resume a run folder with rcpo-train --resume"),
        "restore_params": _refused((None,), "resume a run folder with rcpo-train --resume"),
        "restore_value_fn": _refused((True,), "nothing is restored"),
        "run_evals": _handled("False: no evaluation, progress_fn gets the training metrics only"),
    }
)
"""Every keyword of Brax 0.14's ``ppo.train`` and what ``rcpo_jax.train`` makes of it
(docs/runs.md cites this table; ``tests/test_brax_api.py`` checks it against Brax's signature)."""

EXTRA_KEYWORDS: Mapping[str, str] = MappingProxyType(
    {"cost_fn": "cost_fn(state, action, next_state) -> [] for a Brax env that writes no info['cost']"}
)
"""Keywords of ``rcpo_jax.train`` beyond Brax's and ``RCPOConfig``'s fields (``cost`` is the
field: a named env's registered cost, or "torque", the mean |a|, for any Brax env)."""

CRITIC_TO_ACTOR_LR = RCPOConfig.critic_lr / RCPOConfig.actor_lr
"""critic_lr / actor_lr of ``RCPOConfig``'s defaults: ``learning_rate`` sets both in this ratio."""


def _same(value, accepted) -> bool:
    """``value`` is ``accepted`` (``True`` is not ``1``, ``0`` is ``0.0``)."""
    if value is accepted or {type(value), type(accepted)} & {bool, type(None)}:
        return value is accepted
    try:
        return bool(value == accepted)
    except Exception:  # noqa: BLE001 - an array or an odd type: not the default
        return False


def _network_sizes(factory) -> Dict[str, Tuple[int, ...]]:
    """``policy_hidden_sizes`` and ``value_hidden_sizes`` of a ``network_factory``: Brax's
    ``make_ppo_networks``, or a ``functools.partial`` of it whose other keywords hold their
    defaults (rcpo-jax's networks are swish MLPs with a tanh-Gaussian policy on the state)."""
    import inspect

    from brax.training.agents.ppo import networks as ppo_networks

    func, given = factory, {}
    if isinstance(factory, functools.partial) and not factory.args:
        func, given = factory.func, dict(factory.keywords)
    if func is not ppo_networks.make_ppo_networks:
        raise TypeError(
            f"network_factory: only brax's ppo_networks.make_ppo_networks (or a functools.partial of it "
            f"with keywords) maps to rcpo-jax's networks, got {factory!r}"
        )
    defaults = {
        name: p.default
        for name, p in inspect.signature(func).parameters.items()
        if p.default is not inspect.Parameter.empty
    }
    sizes = {"policy_hidden_layer_sizes": "policy_hidden_sizes", "value_hidden_layer_sizes": "value_hidden_sizes"}
    for name, value in given.items():
        if name not in sizes and not _same(value, defaults.get(name, inspect.Parameter.empty)):
            raise TypeError(
                f"network_factory: make_ppo_networks keyword {name!r}={value!r} has no counterpart in "
                f"rcpo-jax (swish MLPs, a tanh-Gaussian policy on the state); only "
                f"{sorted(sizes)} map (to {sorted(sizes.values())})"
            )
    return {ours: tuple(given.get(theirs, defaults[theirs])) for theirs, ours in sizes.items()}


def _has_cost(env) -> bool:
    """Whether ``env``'s reset writes ``info["cost"]`` (traced, not run)."""
    return envs.COST_KEY in getattr(jax.eval_shape(env.reset, jax.random.PRNGKey(0)), "info", {})


def constrained_env(environment, cost: Optional[str], cost_fn: Optional[Callable]):
    """``(env name for RCPOConfig, cost name, unbatched constrained env or None, default
    constraint or None)`` of ``rcpo_jax.train``'s ``environment``; TypeError / ValueError
    naming ``environment``, ``cost`` or ``cost_fn``.

    A name is a registered env (``cost`` one of its costs, default its first); an env instance
    whose reset writes ``info["cost"]`` trains as it is (the custom-env contract, docs/envs.md);
    any other Brax env is wrapped by ``envs.CostWrapper`` with ``cost_fn``, or with the torque
    cost for ``cost="torque"``; a MuJoCo Playground env likewise, through
    ``envs.from_playground``. An instance's constraint defaults to "mean" (J_C: the episode mean
    of the per-step cost, as the torque cost's is registered)."""
    from brax.envs.base import Env

    if env_wrappers.is_playground_env(environment):
        if cost_fn is not None and cost is not None:
            raise TypeError("cost, cost_fn: give one of them")
        if cost_fn is None and cost != "torque":
            raise TypeError(
                f"environment: a Playground {type(environment).__name__} writes no info['cost']; pass "
                "cost='torque' or cost_fn=fn(state, action, next_state) -> [], or adapt it first with "
                "envs.from_playground(env, cost='velocity', velocity_threshold=...)"
                + ("" if cost is None else f", not cost={cost!r}")
            )
        adapted = env_wrappers.from_playground(environment, cost=cost_fn if cost_fn is not None else "torque")
        return CUSTOM_ENV, "torque" if cost_fn is None else RCPOConfig.cost, adapted, "mean"
    if isinstance(environment, str):
        if cost_fn is not None:
            raise TypeError("cost_fn: only for an env instance; for a named env register it with envs.register_cost")
        costs = envs.list_envs().get(environment)
        if costs is None:
            raise ValueError(f"environment: unknown env {environment!r}; valid: {sorted(envs.list_envs())}")
        return environment, costs[0] if cost is None else cost, None, None
    if not isinstance(environment, Env):
        raise TypeError(
            f"environment: expected a registered env name or a brax.envs.Env, got {type(environment).__name__}"
        )
    if _has_cost(environment):
        if cost is not None or cost_fn is not None:
            raise TypeError("cost, cost_fn: this env writes info['cost'] already; leave them out")
        return CUSTOM_ENV, RCPOConfig.cost, environment, "mean"
    if cost_fn is not None:
        if cost is not None:
            raise TypeError("cost, cost_fn: give one of them")
        return CUSTOM_ENV, RCPOConfig.cost, envs.CostWrapper(environment, cost_fn), "mean"
    if cost != "torque":
        raise TypeError(
            f"environment: {type(environment).__name__} writes no info['cost']; pass cost_fn=fn(state, action, "
            "next_state) -> [] or cost='torque' (the mean |a| over actuators)"
            + ("" if cost is None else f", not cost={cost!r}")
        )
    return CUSTOM_ENV, "torque", envs.CostWrapper(environment, envs.torque_cost), "mean"


def config_of(environment, num_timesteps: int, kwargs: Dict[str, Any]):
    """``(RCPOConfig, env or None, options)`` of ``rcpo_jax.train``'s keywords, every one
    checked against ``BRAX_KEYWORDS``, ``RCPOConfig``'s fields and ``EXTRA_KEYWORDS`` before
    anything is built: ``env`` the unbatched constrained env of an env instance, ``options`` the
    handled keywords ``train`` reads itself. TypeError names an unknown or refused keyword, or
    one given twice (a Brax name and its field); ValueError the field of a value refused."""
    field_names = {f.name for f in dataclasses.fields(RCPOConfig)}
    fields: Dict[str, Any] = {}
    source: Dict[str, str] = {}

    def put(field: str, value, keyword: str) -> None:
        if field in source:
            raise TypeError(f"{keyword}: sets {field}, which {source[field]} sets already; give one of them")
        fields[field], source[field] = value, keyword

    options = {"num_evals": 1, "num_eval_envs": 128, "run_evals": True, "eval_env": None}
    schedule, desired_kl = None, 0.01
    for keyword, value in kwargs.items():
        rule = BRAX_KEYWORDS.get(keyword)
        if rule is None:
            if keyword in field_names:
                put(keyword, value, keyword)
            elif keyword not in EXTRA_KEYWORDS:
                raise TypeError(
                    f"{keyword}: not a keyword of brax's ppo.train nor an RCPOConfig field; "
                    "rcpo_jax.host.brax_train.BRAX_KEYWORDS lists Brax's"
                )
        elif rule.field is not None:
            put(rule.field, value, keyword)
        elif not rule.handled:
            if not any(_same(value, accepted) for accepted in rule.accepted):
                raise TypeError(
                    f"{keyword}={value!r}: not supported by rcpo_jax.train ({rule.why}); "
                    f"only {', '.join(repr(a) for a in rule.accepted)} is accepted"
                )
        elif keyword == "learning_rate":
            put("actor_lr", value, keyword)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                put("critic_lr", CRITIC_TO_ACTOR_LR * value, keyword)
        elif keyword == "wrap_env_fn":
            if value is not None and not (env_wrappers.installed() and _is_playground_wrapper(value)):
                raise TypeError(
                    f"wrap_env_fn={value!r}: not supported by rcpo_jax.train (the training wrappers are "
                    "rcpo-jax's, they carry the episode costs); only None or Playground's "
                    "wrapper.wrap_for_brax_training is accepted"
                )
        elif keyword == "max_devices_per_host":
            if value is not None:
                put("num_devices", value, keyword)
        elif keyword == "network_factory":
            for field, sizes in _network_sizes(value).items():
                put(field, sizes, keyword)
        elif keyword == "learning_rate_schedule":
            schedule = getattr(value, "value", value)  # Brax's LRSchedule enum or its name
            if schedule not in (None, "NONE", "ADAPTIVE_KL"):
                raise TypeError(f"learning_rate_schedule: must be None, 'NONE' or 'ADAPTIVE_KL', got {value!r}")
        elif keyword == "desired_kl":
            desired_kl = value  # read only under ADAPTIVE_KL, as Brax does
        elif keyword in options:
            options[keyword] = value
    if schedule == "ADAPTIVE_KL":
        put("target_kl", desired_kl, "learning_rate_schedule")
    env_name, cost, env, constraint = constrained_env(environment, fields.pop("cost", None), kwargs.get("cost_fn"))
    source.pop("cost", None)
    put("env", env_name, "environment")
    put("cost", cost, "environment")
    if constraint is not None:
        fields.setdefault("constraint", constraint)
    put("num_timesteps", num_timesteps, "num_timesteps")
    fields.setdefault("lambda_lr", _lambda_lr(fields))
    fields.setdefault("deterministic_eval", False)  # Brax's default: its evaluations sample
    if options["eval_env"] is not None:
        options["eval_env"] = _eval_env(options["eval_env"], kwargs.get("cost") if env is not None else None, kwargs)
    value = options["num_evals"]
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
        raise ValueError(f"num_evals: must be a positive integer, got {value!r}")
    # Brax counts the evaluation at step 0 (made here, before training) among its num_evals;
    # RCPOConfig's num_evals counts those after iterations, the last at the end.
    put("num_evals", max(value - 1, 1) if options["run_evals"] else 0, "num_evals")
    put("num_eval_envs", options["num_eval_envs"], "num_eval_envs")
    return RCPOConfig(**fields), env, options


def _is_playground_wrapper(fn) -> bool:
    from mujoco_playground import wrapper

    return fn is wrapper.wrap_for_brax_training


def _eval_env(eval_env, torque: Optional[str], kwargs: Dict[str, Any]):
    """``eval_env`` as a constrained env: as it is if it writes ``info["cost"]``, else wrapped
    as ``environment`` was (``cost_fn``, or the torque cost)."""
    from brax.envs.base import Env

    if isinstance(eval_env, Env) and _has_cost(eval_env):
        return eval_env
    env = constrained_env(eval_env, torque, kwargs.get("cost_fn"))[2]
    if env is None:
        raise TypeError("eval_env: an env instance (a named environment is evaluated on its own env)")
    return env


def _lambda_lr(fields: Dict[str, Any]):
    """``RCPOConfig``'s lambda_lr, or half the actor's per-iteration rate where that is smaller:
    Brax-sized runs take fewer SGD steps per iteration than rcpo-jax's defaults, and lambda
    must stay the slowest of the three timescales (``schedules.check_timescales``)."""
    numbers = [fields.get(name, getattr(RCPOConfig, name)) for name in ("actor_lr", "num_epochs", "num_minibatches")]
    actor_lr, epochs, minibatches = numbers
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0 for x in numbers):
        return RCPOConfig.lambda_lr  # a schedule, or a bad size that RCPOConfig names
    return min(RCPOConfig.lambda_lr, 0.5 * actor_lr * epochs * minibatches)


class _ProgressCalls(Hook):
    """Calls ``report(state, row, ctx)`` at the chunk ends at or after each of ``targets``
    (iterations; with evaluations they end chunks, and their rows hold the ``eval/`` values);
    keeps the final state."""

    def __init__(self, targets: List[int], report: Callable):
        self.targets, self.report = list(targets), report
        self.state = None

    def on_chunk(self, ctx, state, rows):
        done = int(rows[-1]["iteration"])
        reached = [t for t in self.targets if done >= t]
        if reached:
            self.targets = self.targets[len(reached) :]
            self.report(state, rows[-1], ctx)

    def on_end(self, ctx, state, summary):
        self.state = state


def _training_metrics(row: Mapping[str, Any], seconds: float) -> Dict[str, float]:
    """Brax's ``training/`` keys of one row, and rcpo-jax's ``J_C``, ``lambda``, ``cost_limit``."""
    value = lambda x: math.nan if x is None else float(x)  # noqa: E731
    metrics = {f"training/{k}": value(x) for k, x in row.items() if k != "iteration" and not k.startswith(EVAL_PREFIX)}
    metrics["training/sps"] = value(row["steps_this_run"]) / max(seconds, 1e-9)
    metrics["training/walltime"] = float(seconds)
    for name, key in (("J_C", "constraint_estimate"), ("lambda", "lagrange_multiplier"), ("cost_limit", "cost_limit")):
        metrics[name] = value(row[key])
    return metrics


def _eval_metrics(values: Mapping[str, Any], num_episodes: int, seconds: float) -> Dict[str, float]:
    """Brax's ``eval/`` keys of an evaluation's values (``evals.EVAL_METRICS``, NaN for
    non-finite), with its time and env steps per second."""
    metrics = {name: math.nan if values.get(name) is None else float(values[name]) for name in EVAL_METRICS}
    metrics["eval/epoch_eval_time"] = seconds
    metrics["eval/sps"] = metrics[EVAL_LENGTH] * num_episodes / max(seconds, 1e-9)
    return metrics


def train(environment, num_timesteps: int, *, progress_fn: Optional[Callable] = None, **kwargs):
    """RCPO with Brax PPO's ``train`` signature (module docstring).

    ``environment``: a registered env name (``envs.list_envs()``), an unbatched env whose step
    writes ``info["cost"]`` (docs/envs.md), or a ``brax.envs.Env`` with ``cost_fn`` or
    ``cost="torque"``; ``num_timesteps``: env steps of the run; ``progress_fn(env_steps,
    metrics)`` gets ``eval/episode_reward``, ``eval/J_C``, ``eval/violation_rate``, ...
    (``num_eval_envs`` fresh episodes), ``training/NAME`` of each per-iteration metric, ``J_C``,
    ``lambda`` and ``cost_limit``, at step 0 when ``num_evals`` > 1, then ``num_evals - 1``
    times; ``kwargs``: ``BRAX_KEYWORDS``, ``RCPOConfig`` fields (``cost_limit``, required for an
    env instance; ``constraint``, default "mean" there), ``EXTRA_KEYWORDS``.

    Returns ``(make_inference_fn, params, metrics)``: ``make_inference_fn(params,
    deterministic=False)`` -> ``inference(obs [..., obs], key) -> (action [..., action_size],
    extras)``; ``params`` the final ``(normalizer, actor params, critic params)``; ``metrics``
    the last dict ``progress_fn`` got. TypeError (an unknown or refused keyword) and ValueError
    (a config field) come before anything compiles; ``NonFiniteError`` if training goes
    non-finite."""
    policy_params_fn = kwargs.get("policy_params_fn")
    cfg, env, options = config_of(environment, num_timesteps, kwargs)
    env = build_env(cfg, env)  # once, for the trainer, the policy and the evaluations
    trainer = make_trainer(cfg, env)
    make_inference = make_inference_fn(cfg, env)
    evaluator = None
    if cfg.num_evals:  # run_training's evaluations
        eval_env = options["eval_env"] if options["eval_env"] is not None else env
        evaluator = make_state_evaluator(cfg, eval_env, mesh=trainer.mesh)
    last: Dict[str, Any] = {}
    eval_seconds = [0.0]  # the run's evaluation seconds at the last report

    def report(state, row: Optional[Mapping[str, Any]], ctx) -> None:
        params = jax.tree.map(jnp.copy, inference_params(state))  # the state's buffers are donated next
        if row is None:  # step 0: evaluated here, before training
            metrics: Dict[str, Any] = {"lambda": float(jax.device_get(state.multiplier.value))}
            metrics["cost_limit"] = cfg.resolved_cost_limit
            if evaluator is not None:
                start = time.perf_counter()
                (values,) = evaluator.fetch(evaluator.dispatch(state, 0))
                metrics.update(_eval_metrics(values, cfg.num_eval_envs, time.perf_counter() - start))
        else:
            metrics = _training_metrics(row, ctx.train_seconds)
            if evaluator is not None:
                metrics.update(_eval_metrics(row, cfg.num_eval_envs, ctx.eval_seconds - eval_seconds[0]))
                eval_seconds[0] = ctx.eval_seconds
        steps = 0 if row is None else int(row["env_steps"])
        last.clear()
        last.update(metrics)
        if progress_fn is not None:
            progress_fn(steps, dict(metrics))
        if policy_params_fn is not None:
            policy_params_fn(steps, make_inference, params)

    num_iterations = cfg.num_iterations
    calls = max(options["num_evals"] - 1, 1)
    targets = sorted({max(1, math.ceil(i * num_iterations / calls)) for i in range(1, calls + 1)})
    hook = _ProgressCalls(list(cfg.eval_iterations) or targets, report)
    init = trainer.init if trainer.mesh is not None else jax.jit(trainer.init)
    state = init(jax.random.PRNGKey(cfg.seed))
    if options["num_evals"] > 1:
        report(state, None, None)
    log_every = max(1, math.ceil(num_iterations / calls))
    run_training(cfg, None, [hook], log_every=log_every, state=state, env=env, trainer=trainer, evaluator=evaluator)
    return make_inference, inference_params(hook.state), dict(last)
