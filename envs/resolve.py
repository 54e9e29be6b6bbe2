"""A config's env built by name, and the device core's entry points with it.

The core (``rcpo_jax.core``) takes a built env and builds none: ``core.train.make_trainer(cfg,
env)``. These functions take the core's arguments with ``env`` optional: without one they build
``cfg.env`` with ``cfg.cost`` (``build_env``); a given env is checked as the run will use it. The
package face (``rcpo_jax.make_trainer``, ``make_policy``, ``evaluate_policy``) and the host call
them. Importing this module imports Brax and the core.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, Optional, Sequence

from jax.sharding import Mesh

from rcpo_jax.core import evaluate as core_evaluate
from rcpo_jax.core import policy as core_policy
from rcpo_jax.core import train as core_train
from rcpo_jax.core.config import RCPOConfig

from .playground import PREFIX
from .registry import make
from .wrappers import is_playground_env


def build_env(cfg: RCPOConfig, env=None, num_worlds: Optional[int] = None):
    """The unbatched constrained env of a run: ``env`` if given, else ``envs.make(cfg.env, cfg.cost)``.

    Args:
      cfg: the run's config (``env``, ``cost``, ``env_kwargs``, ``physics_impl``; a Playground
        task by name also gets its ``episode_length`` and ``action_repeat``, which
        ``env_kwargs`` that set them must agree with).
      env: an unbatched env whose ``step`` writes ``info["cost"]``, if not built by name.
      num_worlds: (``physics_impl="warp"`` only) how many envs one vmapped call steps, which
        sizes Warp's contact buffer; default ``cfg.num_envs``.

    Returns:
      The unbatched ``brax.envs.Env``.

    Raises:
      ValueError naming ``env`` for an unadapted MuJoCo Playground env, or ``episode_length`` /
      ``action_repeat`` where an adapted one's config differs from the run's.
    """
    if env is None:
        kwargs = dict(cfg.env_kwargs)
        if cfg.env.startswith(PREFIX):
            kwargs = {"episode_length": cfg.episode_length, "action_repeat": cfg.action_repeat, **kwargs}
        if cfg.physics_impl == "jax":
            env = make(cfg.env, cost=cfg.cost, **kwargs)
        else:
            worlds = cfg.num_envs if num_worlds is None else num_worlds
            env = make(cfg.env, cost=cfg.cost, physics_impl=cfg.physics_impl, num_worlds=worlds, **kwargs)
    _check_env(cfg, env)
    return env


def _check_env(cfg: RCPOConfig, env) -> None:
    """A MuJoCo Playground env must be adapted (``envs.from_playground``), and its config's
    episode length and action repeat must be the run's, which are the ones applied."""
    if is_playground_env(env):
        raise ValueError(
            f"env: {type(env).__name__} is a MuJoCo Playground env, which writes no cost: pass "
            "envs.from_playground(env, cost='torque') ('velocity' with velocity_threshold=, or a cost_fn)"
        )
    if getattr(env, "playground_env", None) is None:
        return
    for field in ("episode_length", "action_repeat"):
        theirs, ours = getattr(env, field), getattr(cfg, field)
        if theirs is not None and theirs != ours:
            raise ValueError(
                f"{field}: the config's {ours} differs from the Playground env's config ({theirs}); rcpo-jax "
                f"applies the config's: set {field}={theirs} in RCPOConfig, or the env's config to {ours}"
            )


def make_trainer(
    cfg: RCPOConfig, env=None, mesh: Optional[Mesh] = None, rules: Optional[Sequence[str]] = None
) -> core_train.Trainer:
    """``core.train.make_trainer`` on ``build_env(cfg, env)``: a ``Trainer`` (nothing compiled).

    Args:
      cfg: the run configuration.
      env: optional unbatched env whose ``step`` writes ``info["cost"]`` (default: ``cfg.env``
        by name); one with a ``num_discrete_actions`` attribute gets a categorical policy.
      mesh: optional 1-D device mesh to run data-parallel on (``core.train.trainer_mesh``).
      rules: optional multiplier rules of a sweep that mixes them (each member's by its
        ``rule_index``); one rule or none: ``cfg.lambda_update``'s.
    """
    several = rules is not None and len(rules) > 1
    return core_train.make_trainer(cfg, build_env(cfg, env), mesh, rules=tuple(rules) if several else None)


def make_inference_fn(cfg: RCPOConfig, env=None) -> Callable:
    """``core.policy.make_inference_fn`` on ``build_env(cfg, env)``: ``make_inference(params,
    deterministic=False)`` -> ``inference(obs [..., obs], key) -> (action [..., action_size], extras)``."""
    return core_policy.make_inference_fn(cfg, build_env(cfg, env))


def make_policy(cfg: RCPOConfig, state, env=None, deterministic: bool = True) -> Callable:
    """``core.policy.make_policy`` on ``build_env(cfg, env)``: the jittable ``policy(obs [..., obs],
    key=None) -> action [..., action_size]`` (``[...]`` int32 if discrete) of a ``TrainState`` or
    its ``LearnerState``."""
    return core_policy.make_policy(cfg, state, build_env(cfg, env), deterministic)


def make_evaluator(
    cfg: RCPOConfig, policy: Callable, num_episodes: int, env=None, episode_length: Optional[int] = None
) -> Callable:
    """``core.evaluate.make_evaluator`` on ``build_env(cfg, env, num_worlds=num_episodes)``: the
    jittable ``run(key)`` -> dict of ``[num_episodes]`` arrays."""
    env = build_env(cfg, env, num_worlds=num_episodes)
    return core_evaluate.make_evaluator(cfg, policy, num_episodes, env, episode_length)


def make_learner_evaluator(cfg: RCPOConfig, num_episodes: int, env=None, deterministic: bool = True) -> Callable:
    """``core.evaluate.make_learner_evaluator`` on ``build_env(cfg, env, num_worlds=num_episodes)``:
    the jittable ``evaluate(learner, key)`` -> dict of ``[num_episodes]`` arrays."""
    env = build_env(cfg, env, num_worlds=num_episodes)
    return core_evaluate.make_learner_evaluator(cfg, num_episodes, env, deterministic)


def evaluate_policy(
    cfg: RCPOConfig,
    policy: Callable,
    num_episodes: int,
    key,
    env=None,
    cost_limit: Optional[float] = None,
    episode_length: Optional[int] = None,
) -> Dict[str, Any]:
    """``core.evaluate.evaluate_policy`` on ``build_env(cfg, env, num_worlds=num_episodes)``: runs
    ``policy(obs [B, obs], key) -> action`` (or ``policy(obs)``) on ``num_episodes`` fresh episodes
    and returns ``core.evaluate.summarize``'s dict."""
    env = build_env(cfg, env, num_worlds=num_episodes)
    return core_evaluate.evaluate_policy(cfg, policy, num_episodes, key, env, cost_limit, episode_length)
