"""MuJoCo Playground tasks by name: the DM Control suite tasks (their models ship in Playground's
wheel) as ``playground:TASK``, their costs and velocity limits, and the one-line reasons why
another Playground name cannot be made (robot models not downloaded, or no such task).

Nothing here imports Brax or Playground at module import, so listing stays light; the adapter
that builds the envs is ``wrappers.PlaygroundEnv`` (``wrappers.from_playground``).
"""

from __future__ import annotations

import dataclasses
import importlib.util

PREFIX = "playground:"
"""Registry names of Playground tasks: ``PREFIX + task`` (``playground:CheetahRun``)."""

DM_CONTROL_TASKS = (
    "AcrobotSwingup",
    "AcrobotSwingupSparse",
    "BallInCup",
    "CartpoleBalance",
    "CartpoleBalanceSparse",
    "CartpoleSwingup",
    "CartpoleSwingupSparse",
    "CheetahRun",
    "FingerSpin",
    "FingerTurnEasy",
    "FingerTurnHard",
    "FishSwim",
    "HopperHop",
    "HopperStand",
    "HumanoidRun",
    "HumanoidStand",
    "HumanoidWalk",
    "PendulumSwingup",
    "PointMass",
    "ReacherEasy",
    "ReacherHard",
    "SwimmerSwimmer6",
    "WalkerRun",
    "WalkerStand",
    "WalkerWalk",
)
"""Playground's DM Control suite (``mujoco_playground.dm_control_suite.ALL_ENVS``, which a test
compares with this tuple): listed without importing Playground, so that listing stays light."""


@dataclasses.dataclass(frozen=True)
class SpeedSpec:
    """The speed a DM Control task's reward pushes up, which the velocity cost constrains.

    Attributes:
      target_speed: the speed (m/s) above which the reward's move term is 1 (the task's
        ``_RUN_SPEED``, ``_HOP_SPEED``, ``WALK_SPEED`` or ``RUN_SPEED``).
      planar: True: the horizontal speed ``|(vx, vy)|`` (Humanoid's reward); False: signed ``vx``.
    """

    target_speed: float
    planar: bool

    @property
    def threshold(self) -> float:
        """The velocity cost's limit: half the target speed, so a policy that earns the full move
        reward is charged on every step."""
        return self.target_speed / 2


SPEEDS = {
    "CheetahRun": SpeedSpec(10.0, False),
    "HopperHop": SpeedSpec(2.0, False),
    "WalkerWalk": SpeedSpec(1.0, False),
    "WalkerRun": SpeedSpec(8.0, False),
    "HumanoidWalk": SpeedSpec(1.0, True),
    "HumanoidRun": SpeedSpec(10.0, True),
}
"""The tasks whose reward has a target speed (the others get only the torque cost)."""


def task_costs(task: str) -> tuple:
    """The cost names of DM Control task ``task``: torque, and velocity where its reward has a
    target speed."""
    return ("torque", "velocity") if task in SPEEDS else ("torque",)


def installed() -> bool:
    """Whether MuJoCo Playground (the ``[playground]`` extra) is installed, without importing it."""
    return importlib.util.find_spec("mujoco_playground") is not None


def require_installed(name: str) -> None:
    """Raises a one-line ``ValueError`` naming the extra to install if Playground is missing."""
    if not installed():
        raise ValueError(
            f"env: {name!r} needs MuJoCo Playground, which is not installed: pip install 'rcpo-jax[playground]'"
        )


class ModelsNotDownloaded(ValueError):
    """A Playground task needs robot models (the MuJoCo Menagerie) that are not downloaded; the
    command line reports it in one line without its usage text."""


def unlisted_task_error(name: str) -> ValueError:
    """Why Playground name ``name`` (with ``PREFIX``) that is not a DM Control task cannot be made,
    as a one-line error: ``ModelsNotDownloaded`` for a task whose robot models Playground would
    fetch with git at first use, else a ``ValueError`` (not registered by name, or no such task).
    Imports Playground."""
    task = name[len(PREFIX) :]
    require_installed(name)
    from mujoco_playground._src import locomotion, manipulation, mjx_env

    dm_names = [PREFIX + t for t in DM_CONTROL_TASKS]
    if task not in tuple(locomotion.ALL_ENVS) + tuple(manipulation.ALL_ENVS):
        return ValueError(f"env: unknown Playground task {name!r}; valid: {dm_names}")
    how = (
        f"pass the env itself: envs.from_playground(mujoco_playground.registry.load({task!r}), cost='torque') "
        "with make_train(cfg, env=...) and RCPOConfig(env='custom', ...)"
    )
    if not mjx_env.MENAGERIE_PATH.exists():
        return ModelsNotDownloaded(
            f"env: Playground task {task!r} needs the MuJoCo Menagerie robot models, which Playground "
            f"downloads with git at first use and which are not at {mjx_env.MENAGERIE_PATH}: download "
            "them once (git and network needed) with python -c 'from mujoco_playground._src import "
            f"mjx_env; mjx_env.ensure_menagerie_exists()', then {how}"
        )
    return ValueError(
        f"env: Playground task {task!r} is not registered by name (only the DM Control suite: {dm_names}); {how}"
    )
