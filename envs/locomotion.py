"""Brax MuJoCo locomotion tasks on the MJX backend, with their velocity-cost definitions.

Nothing here imports Brax at module import: ``build_locomotion`` does, when an env is made.
"""

from __future__ import annotations

import warnings

import dataclasses
import functools
import importlib
from typing import Callable, Optional

from .costs import PositionFn, center_of_mass_xy, root_slide_xy, torso_xy
from .physics import check_physics_impl, warp_env_class


@dataclasses.dataclass(frozen=True)
class LocomotionSpec:
    """How a locomotion task's speed is measured for the velocity constraint.

    Attributes:
      brax_name: name in ``brax.envs``.
      velocity_threshold: Safety-Gymnasium v1 speed limit (m/s).
      planar: True: the limit is on ``sqrt(vx^2 + vy^2)``; False: on the signed ``vx``.
      position_fn: ``pipeline_state -> [2]`` point whose displacement Brax's reward differentiates.
      position_name: ``position_fn`` in words, for docs and listings.
    """

    brax_name: str
    velocity_threshold: float
    planar: bool
    position_fn: PositionFn
    position_name: str


LOCOMOTION: dict = {
    "ant": LocomotionSpec("ant", 2.6222, True, torso_xy, "torso frame x.pos[0]"),
    "halfcheetah": LocomotionSpec("halfcheetah", 3.2096, False, torso_xy, "torso frame x.pos[0]"),
    "hopper": LocomotionSpec("hopper", 0.7402, False, torso_xy, "torso frame x.pos[0]"),
    "walker2d": LocomotionSpec("walker2d", 2.3415, False, torso_xy, "torso frame x.pos[0]"),
    "humanoid": LocomotionSpec("humanoid", 1.4149, True, center_of_mass_xy, "whole-body COM"),
    "swimmer": LocomotionSpec("swimmer", 0.2282, False, root_slide_xy, "root slides qpos[0:2]"),
}
"""Velocity thresholds: Safety-Gymnasium ``Safety*Velocity-v1`` (see docs/envs.md)."""

_BRAX_CLASSES = {
    "ant": ("brax.envs.ant", "Ant"),
    "halfcheetah": ("brax.envs.half_cheetah", "Halfcheetah"),
    "hopper": ("brax.envs.hopper", "Hopper"),
    "walker2d": ("brax.envs.walker2d", "Walker2d"),
    "humanoid": ("brax.envs.humanoid", "Humanoid"),
}
"""Module and class of each Brax env (swimmer: ``MjxSwimmer``), for the Warp subclasses."""


def build_locomotion(name: str, physics_impl: str = "jax", num_worlds: Optional[int] = None, **overrides):
    """Builds Brax's ``name`` env on the MJX backend (unless ``backend`` is overridden).

    Args:
      name: a key of ``LOCOMOTION``.
      physics_impl: ``"jax"`` (Brax's MJX pipeline) or ``"warp"`` (MJX's Warp implementation of
        the same model and options; needs the ``[warp]`` extra and the MJX backend).
      num_worlds: Warp only, and required there: how many envs one vmapped call steps (sizes
        Warp's contact buffer, which all of them share; see ``envs.physics``).
      **overrides: keyword arguments for the Brax env constructor (e.g. ``n_frames``).

    Returns:
      An unbatched ``brax.envs.PipelineEnv``.
    """
    check_physics_impl(physics_impl)
    if physics_impl == "jax" and num_worlds is not None:
        raise ValueError("num_worlds: only for physics_impl='warp' (the JAX implementation sizes its buffers per env)")
    overrides = {"backend": "mjx", **overrides}
    with warnings.catch_warnings():
        # Brax warns on every model load that its own pipelines are unmaintained; we use MJX.
        warnings.filterwarnings("ignore", message="Brax System, piplines and environments")
        if physics_impl == "warp":
            return warp_env_class(_brax_class(name))(num_worlds=num_worlds, **overrides)
        if name == "swimmer":
            return MjxSwimmer(**overrides)
        from brax import envs as brax_envs  # heavy import, deferred until an env is built

        return brax_envs.get_environment(LOCOMOTION[name].brax_name, **overrides)


def _brax_class(name: str) -> type:
    """The Brax ``PipelineEnv`` class of task ``name`` (imports Brax)."""
    if name == "swimmer":
        return _mjx_swimmer_class()
    module, cls = _BRAX_CLASSES[name]
    return getattr(importlib.import_module(module), cls)


def locomotion_factory(name: str) -> Callable[..., object]:
    """Returns ``factory(**overrides) -> env`` building the MJX locomotion task ``name``."""
    return lambda **overrides: build_locomotion(name, **overrides)


@functools.lru_cache(maxsize=None)
def _mjx_swimmer_class():
    """The MJX Swimmer class, defined on first use so that importing envs imports no Brax."""
    from brax.envs import swimmer
    from brax.envs.base import PipelineEnv

    class _MjxSwimmer(swimmer.Swimmer):
        """Brax's Swimmer on MJX: Brax 0.14 only lets it run on its ``generalized`` pipeline.

        MJX implements MuJoCo's inertia-based fluid model (the swimmer's ``density`` and
        ``viscosity`` options) and matches MuJoCo C on this model, so only the pipeline changes;
        the reward, observation and reset are Brax's.
        """

        def __init__(self, backend: str = "mjx", **kwargs):
            n_frames = kwargs.pop("n_frames", 4)
            debug = kwargs.pop("debug", False)
            # Brax's constructor rejects backend="mjx": build on "generalized", then swap pipelines.
            super().__init__(backend="generalized", n_frames=n_frames, **kwargs)
            PipelineEnv.__init__(self, sys=self.sys, backend=backend, n_frames=n_frames, debug=debug)

    return _MjxSwimmer


def MjxSwimmer(**kwargs):  # noqa: N802 (a factory that reads as the class it builds)
    """Builds Brax's Swimmer on the MJX pipeline (see ``_mjx_swimmer_class``)."""
    return _mjx_swimmer_class()(**kwargs)
