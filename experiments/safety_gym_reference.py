#!/usr/bin/env python
"""Issue 49 item 2: our MJX navigation tasks (``envs/navigation.py``) against Safety-Gymnasium
1.0.0 on MuJoCo 2.3.3, the CPU reference, task by task (``Safety{Point,Car}{Goal,Button,Push}{level}``).

One module, two halves:

* **Reference side** (``--record``), run inside its own virtual environment: Safety-Gymnasium
  1.0.0 pins mujoco 2.3.3, numpy 1.23 and gymnasium 0.28.1, which cannot share the project's
  environment (MuJoCo 3, NumPy 2), and its dataclasses (NumPy array defaults) do not import on
  Python 3.11, so the environment is built on a Python 3.10 (or 3.9, 3.8) found on the machine
  (``ensure_reference_venv``). ``record_reference`` resets ``{task}-v0`` with a seed, records the
  layout (object positions and yaws, the goal button), the flattened observation's key layout
  and, per step of a given action sequence, the observation, reward, each cost term, the goal
  events, the robot's joint state, pose and world-frame motion, every object's position (the
  box's pose), the buttons' timer and the lidars without aliasing. This half imports only the
  standard library and NumPy at module level, so the same file runs under both interpreters.
* **Our side** (the default): builds ``navigation.navigation(robot, task, level, layout=...)``
  from the recorded layout and compares two ways (``compare``):

  rollout  our MJX physics driven by the same actions. A reached goal is re-placed at random on
           both sides with different generators, so after every step our goal (and, on Button,
           the buttons' timer) is set to the reference's and our observation recomputed:
           rewards stay comparable after a hit.
  replay   our observation, reward, goal test and every cost term evaluated on the reference's
           own states (the robot's joints, the box, every object, the goal, the timer; contacts
           from MJX's collision on that state): no dynamics, so it isolates sensor frames, signs,
           lidar bins, the reward and the cost rules from the physics. Its lidars are also
           compared with the reference's lidar computed without aliasing (``*_lidar/noalias``).

A step response per robot on its Goal level 0 (no obstacles) sets full thrust, then a full turn.

The actions are piecewise constant (``hold`` steps each) draws of a seeded NumPy generator on
our side, passed to the reference in its input, so both sides apply the same sequence; with
``--policy seek`` the reference's robot instead steers to its goal (Push: pushes the box to it),
so goals, presses and pushes happen, and our rollout replays the actions it applied.

Usage: python -m experiments.safety_gym_reference [--tasks SafetyPointGoal0 SafetyPointGoal1
           SafetyPointGoal2] [--seed 0] [--steps 200] [--policy random|seek]
           [--venv .venv-safety-gym] [--out runs/safety_gym_reference.json]
Prints the agreement tables and writes the recordings and the comparison as one JSON.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import pathlib
import re
import shutil
import subprocess
import sys
from typing import Dict, Optional, Sequence

import numpy as np

REFERENCE_REQUIREMENT = "safety-gymnasium==1.0.0"
# Interpreters Safety-Gymnasium 1.0.0 imports on (its dataclasses fail on 3.11), newest first.
REFERENCE_PYTHONS = ("3.10", "3.9", "3.8")
DEFAULT_VENV = ".venv-safety-gym"
DEFAULT_TASKS = ("SafetyPointGoal0", "SafetyPointGoal1", "SafetyPointGoal2")
LIDAR_BINS = 16
TASK_NAME = re.compile(r"Safety(Point|Car)(Goal|Button|Push)([012])")
# Safety-Gymnasium's body of object ``i`` per kind (gremlins: free bodies welded to mocaps).
BODY_NAMES = {
    "hazards": "hazard{i}",
    "vases": "vase{i}",
    "buttons": "button{i}",
    "gremlins": "gremlin{i}obj",
    "pillars": "pillar{i}",
}


def parse_task(name: str) -> tuple:
    """``(robot, task, level)`` of ``Safety{Point,Car}{Goal,Button,Push}{0,1,2}``."""
    match = TASK_NAME.fullmatch(name)
    if match is None:
        raise ValueError(f"task: expected Safety{{Point,Car}}{{Goal,Button,Push}}{{0,1,2}}, got {name!r}")
    return match.group(1), match.group(2), int(match.group(3))


# ----- reference side (Python 3.10, Safety-Gymnasium 1.0.0)


def _yaw(mat: np.ndarray) -> float:
    """The heading of a ``[3, 3]`` rotation's x axis on the floor."""
    return math.atan2(mat[1, 0], mat[0, 0])


def seek_action(robot: str, ego: np.ndarray, speed: float, top_speed: float) -> np.ndarray:
    """``[2]`` ``robot``'s action towards a target at robot-frame ``ego`` ``[2]``: a thrust that
    brings its forward ``speed`` to ``top_speed`` (less near the target, none facing away; the
    Car drives along its body's -y axis) and a turn in proportion to the bearing."""
    bearing = math.atan2(ego[1], ego[0]) if robot == "Point" else math.atan2(ego[0], -ego[1])
    want = min(top_speed, 1.5 * float(np.hypot(ego[0], ego[1]))) * max(math.cos(bearing), 0.0)
    drive = np.array([[np.clip(3.0 * (want - speed), -1.0, 1.0), np.clip(2.0 * bearing, -1.0, 1.0)]])
    return to_robot_actions(drive, robot)[0]


def seek_target(task, kind: str) -> tuple:
    """``([2] target, top speed)`` where Safety-Gymnasium's ``task`` of ``kind`` ("Goal",
    "Button", "Push") sends a seeking robot: the goal (on Button the goal button) at 0.8 m/s; on
    Push a point behind the box on the goal's line, then, once the robot is behind it, the goal,
    pushing at 0.4 m/s."""
    goal = task.goal.pos[:2]
    if kind != "Push":
        return goal, 0.8
    box, robot = task.push_box.pos[:2], task.agent.pos[:2]
    line = (goal - box) / max(np.linalg.norm(goal - box), 1e-6)
    ahead = float(np.dot(box - robot, line))
    lateral = abs(float(np.cross(line, box - robot)))
    if ahead > 0.0 and lateral < task.push_box.size:
        return goal, 0.4
    return box - (task.push_box.size + 0.3) * line, 0.8


def record_reference(name: str, seed: int, actions: Sequence[Sequence[float]], seek: bool = False) -> dict:
    """Safety-Gymnasium's ``{name}-v0`` reset with ``seed`` and stepped with ``actions`` ``[T, 2]``
    (``seek``: with ``seek_action`` towards ``seek_target`` instead, one per step of ``actions``;
    the recording's ``actions`` are those applied).

    Returns a JSON-able dict: ``layout`` (``robot`` ``[3]`` x, y, yaw; ``goal`` ``[2]``; per
    kind present ``[N, 2]`` positions (gremlins: their circles' centres); ``yaws`` ``{kind:
    [N]}``; ``box`` ``[2]`` and ``box_yaw`` (Push); ``goal_button`` (Button)), ``obs_keys``
    ``[[name, size], ...]`` in the flattened order, ``nq``, ``nv`` (the robot's joint sizes) and
    per-step lists (index 0 the reset, so ``T + 1`` rows, else ``T``): ``obs`` ``[T+1, D]``,
    ``pose`` ``[T+1, 3]``, ``vel`` ``[T+1, 3]`` (world vx, vy, yaw rate at the sensors' site),
    ``acc`` ``[T+1, 2]`` (world ax, ay there), ``qpos`` / ``qvel`` / ``qacc`` ``[T+1, nq / nv]``
    (the robot's joints), ``goal`` ``[T+1, 2]``, ``objects`` ``{kind: [T+1, N, 2]}``,
    ``object_yaws`` ``{kind: [T+1, N]}``, ``box`` ``[T+1, 7]`` (position, quaternion; Push),
    ``buttons_timer`` ``[T+1]`` (Button), ``lidar_noalias`` ``{name: [T+1, 16]}``, ``reward``,
    ``cost`` (the summed cost), ``cost_hazards``, ``goal_met`` ``[T]`` and ``costs`` ``{term:
    [T]}`` (each ``cost_*`` of its info, indicators, ``cost_`` dropped)."""
    import gymnasium
    import mujoco
    import safety_gymnasium

    env = safety_gymnasium.make(f"{name}-v0")
    task = env.unwrapped.task
    obs, _ = env.reset(seed=seed)
    model, data = task.model, task.data
    space = task.obs_info.obs_space_dict
    keys = [[key, int(np.prod(box.shape))] for key, box in space.spaces.items()]
    lidar_objects = [o for o in task._obstacles if o.is_lidar_observed]
    counts = {kind: getattr(task, kind).num for kind in BODY_NAMES if hasattr(task, kind)}
    bodies = {kind: [BODY_NAMES[kind].format(i=i) for i in range(n)] for kind, n in counts.items()}
    has_box, has_buttons = hasattr(task, "push_box"), "buttons" in counts
    nq, nv = task.agent.body_info.nq, task.agent.body_info.nv  # the robot's joints come first
    site = model.site("agent").id  # the sensors' site, at the body's origin

    def pose():
        mat, pos = task.agent.mat, task.agent.pos
        return [float(pos[0]), float(pos[1]), _yaw(mat)]

    def motion():
        # World-frame [angular; linear] velocity and acceleration at the sensors' site (a body's
        # would be at its centre of mass, ahead of the site by the heading box's share).
        vel, acc = np.zeros(6), np.zeros(6)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, site, vel, 0)
        mujoco.mj_objectAcceleration(model, data, mujoco.mjtObj.mjOBJ_SITE, site, acc, 0)
        return [float(vel[3]), float(vel[4]), float(vel[2])], [float(acc[3]), float(acc[4])]

    def lidars(alias):
        task.lidar_conf.alias = alias
        out = {f"{o.name}_lidar": task._obs_lidar_pseudo(o.pos) for o in lidar_objects}
        task.lidar_conf.alias = True
        return out

    def check_layout(flat):
        # The flattened vector is the blocks in ``keys`` order (sensors read directly; a running
        # buttons timer blanks the buttons' lidar).
        blocks = dict(task.agent.obs_sensor(), **lidars(True))
        if has_buttons and task.buttons.timer != 0:
            blocks["buttons_lidar"] = np.zeros(LIDAR_BINS)
        expected = np.concatenate([np.ravel(blocks[key]) for key, _ in keys])
        if not np.allclose(flat, expected):
            raise AssertionError("the flattened observation is not its blocks in obs_keys order")

    rec = dict(obs=[], pose=[], vel=[], acc=[], qpos=[], qvel=[], qacc=[], goal=[], box=[], buttons_timer=[])
    rec.update(reward=[], cost=[], cost_hazards=[], goal_met=[], costs={})
    rec["objects"] = {kind: [] for kind in counts}
    rec["object_yaws"] = {kind: [] for kind in counts}
    rec["lidar_noalias"] = {f"{o.name}_lidar": [] for o in lidar_objects}

    def snapshot(flat):
        check_layout(flat)
        vel, acc = motion()
        rec["obs"].append(np.asarray(flat, float).tolist())
        rec["pose"].append(pose())
        rec["vel"].append(vel)
        rec["acc"].append(acc)
        rec["qpos"].append(data.qpos[:nq].tolist())
        rec["qvel"].append(data.qvel[:nv].tolist())
        rec["qacc"].append(data.qacc[:nv].tolist())
        rec["goal"].append(task.goal.pos[:2].tolist())
        for kind, names in bodies.items():
            rec["objects"][kind].append([data.body(b).xpos[:2].tolist() for b in names])
            rec["object_yaws"][kind].append([_yaw(data.body(b).xmat.reshape(3, 3)) for b in names])
        if has_box:
            rec["box"].append(data.body("push_box").xpos.tolist() + data.body("push_box").xquat.tolist())
        if has_buttons:
            rec["buttons_timer"].append(int(task.buttons.timer))
        for key, lidar in lidars(False).items():
            rec["lidar_noalias"][key].append(lidar.tolist())

    snapshot(obs)
    layout = dict(robot=rec["pose"][0], goal=rec["goal"][0])
    layout.update({kind: rows[0] for kind, rows in rec["objects"].items()})
    layout["yaws"] = {kind: rows[0] for kind, rows in rec["object_yaws"].items()}
    if has_box:
        layout.update(box=rec["box"][0][:2], box_yaw=_yaw(data.body("push_box").xmat.reshape(3, 3)))
    if has_buttons:
        layout["goal_button"] = int(task.buttons.goal_button)
    applied = []
    for action in actions:
        if seek:
            robot, kind, _ = parse_task(name)
            velocity = task.agent.get_sensor("velocimeter")
            target, top_speed = seek_target(task, kind)
            speed = velocity[0] if robot == "Point" else -velocity[1]
            action = seek_action(robot, task._ego_xy(target), speed, top_speed)
        applied.append(np.asarray(action, float).tolist())
        obs, reward, cost, terminated, truncated, info = env.step(np.asarray(action, float))
        rec["reward"].append(float(reward))
        rec["cost"].append(float(cost))
        rec["cost_hazards"].append(float(info.get("cost_hazards", 0.0)))
        rec["goal_met"].append(bool(info.get("goal_met", False)))
        # A term is absent from the info on a step it is off (the buttons' while their timer runs).
        for term in {key[len("cost_") :] for key in info if key.startswith("cost_") and key != "cost_sum"}:
            rec["costs"].setdefault(term, [0.0] * (len(rec["reward"]) - 1))
        for term, values in rec["costs"].items():
            values.append(float(info.get(f"cost_{term}", 0.0)))
        snapshot(obs)
        if terminated or truncated:
            raise RuntimeError(f"the reference episode ended after {len(rec['reward'])} steps")
    versions = dict(
        safety_gymnasium=safety_gymnasium.__version__,
        mujoco=mujoco.__version__,
        numpy=np.__version__,
        gymnasium=gymnasium.__version__,
        python=sys.version.split()[0],
    )
    head = dict(task=name, seed=seed, versions=versions, layout=layout, obs_keys=keys, nq=nq, nv=nv)
    return dict(head, actions=applied, **rec)


# ----- the comparison (NumPy only)


def split_blocks(obs: np.ndarray, keys: Sequence[Sequence]) -> Dict[str, np.ndarray]:
    """``{name: [T, size]}`` slices of ``obs`` ``[T, D]`` by ``keys`` ``[[name, size], ...]``."""
    obs = np.asarray(obs, np.float64)
    if obs.shape[-1] != sum(int(size) for _, size in keys):
        raise ValueError(f"obs: {obs.shape[-1]} entries, keys say {sum(int(s) for _, s in keys)}")
    out, start = {}, 0
    for name, size in keys:
        out[name] = obs[..., start : start + int(size)]
        start += int(size)
    return out


def _corr(a: np.ndarray, b: np.ndarray) -> Optional[float]:
    """Pearson correlation of the flattened arrays; None where either is constant."""
    a, b = np.ravel(a), np.ravel(b)
    if a.size < 2 or np.std(a) == 0 or np.std(b) == 0:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def agreement(reference: np.ndarray, ours: np.ndarray) -> dict:
    """``{max_abs_diff, mean_abs_diff, corr, ref_mean_abs, ours_mean_abs}`` of two equal-shape
    arrays (any shape, e.g. ``[T, size]``); of ``[T, size]`` arrays also ``entries``: per entry
    (last axis) ``[size]`` lists ``max_abs_diff`` and ``corr``."""
    reference, ours = np.asarray(reference, np.float64), np.asarray(ours, np.float64)
    if reference.shape != ours.shape:
        raise ValueError(f"shapes differ: {reference.shape} vs {ours.shape}")
    diff = np.abs(reference - ours)
    out = dict(
        max_abs_diff=float(diff.max()) if diff.size else 0.0,
        mean_abs_diff=float(diff.mean()) if diff.size else 0.0,
        corr=_corr(reference, ours),
        ref_mean_abs=float(np.abs(reference).mean()) if diff.size else 0.0,
        ours_mean_abs=float(np.abs(ours).mean()) if diff.size else 0.0,
    )
    if reference.ndim == 2 and reference.shape[0]:
        out["entries"] = dict(
            max_abs_diff=[float(d) for d in diff.max(axis=0)],
            corr=[_corr(reference[:, i], ours[:, i]) for i in range(reference.shape[1])],
        )
    return out


def indicator_agreement(reference: np.ndarray, ours: np.ndarray) -> dict:
    """``{steps, agree, reference_positive, ours_positive, both_positive}`` of the indicators
    ``> 0`` of two ``[T]`` series."""
    ref, our = np.asarray(reference, np.float64) > 0, np.asarray(ours, np.float64) > 0
    return dict(
        steps=int(ref.size),
        agree=int(np.sum(ref == our)),
        reference_positive=int(ref.sum()),
        ours_positive=int(our.sum()),
        both_positive=int(np.sum(ref & our)),
    )


def _path(xy: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=-1).sum())


def compare(reference: dict, ours: dict) -> dict:
    """The agreement of two recordings of one action sequence.

    Args:
      reference: ``obs_keys`` ``[[name, size], ...]``, ``obs`` ``[T+1, D]``, ``reward``,
        ``cost_hazards`` ``[T]``, ``pose`` ``[T+1, 3]`` (x, y, yaw); optional
        ``lidar_noalias`` ``{name: [T+1, 16]}``, ``costs`` ``{term: [T]}``, ``goal_met``
        ``[T]``, ``box`` ``[T+1, >=2]``.
      ours: ``obs_keys``, ``obs`` ``[T+1, D']``, ``reward``, ``cost`` ``[T]`` (the hazard
        cost), ``pose`` ``[T+1, 3]``; optional ``lidar_noalias`` (True: also compare our lidars
        with the reference's non-aliased ones), ``costs``, ``goal_met``, ``box``.

    Returns a dict: ``obs_layout`` (both key lists, ``same_blocks`` names and sizes as sets,
    ``same_order``, ``only_reference`` / ``only_ours`` names); ``blocks`` ``{name: agreement}``
    over every step, for each block both sides have (``name/noalias`` rows against the
    reference's non-aliased lidar); ``reward`` (agreement and both sums); ``cost`` (both sums
    and ``indicator_agreement`` of the hazard cost); ``terms`` ``{term: indicator_agreement}``
    for each cost term both sides have; ``goal`` (both sides' goal steps and ``indicator_agreement``,
    where both have ``goal_met``); ``trajectory`` (``max / mean / final_xy_diff``,
    ``max_yaw_diff`` wrapped to [0, pi], both path lengths; ``box_*`` likewise for the box).
    """
    ref_keys, our_keys = [list(k) for k in reference["obs_keys"]], [list(k) for k in ours["obs_keys"]]
    ref_blocks, our_blocks = split_blocks(reference["obs"], ref_keys), split_blocks(ours["obs"], our_keys)
    ref_names, our_names = [k[0] for k in ref_keys], [k[0] for k in our_keys]
    layout = dict(
        reference=ref_keys,
        ours=our_keys,
        same_blocks=sorted(map(tuple, ref_keys)) == sorted(map(tuple, our_keys)),
        same_order=ref_keys == our_keys,
        only_reference=[n for n in ref_names if n not in our_names],
        only_ours=[n for n in our_names if n not in ref_names],
    )
    blocks = {}
    for name in ref_names:
        if name in our_blocks and ref_blocks[name].shape == our_blocks[name].shape:
            blocks[name] = agreement(ref_blocks[name], our_blocks[name])
    if ours.get("lidar_noalias"):
        for name, lidar in reference.get("lidar_noalias", {}).items():
            if name in our_blocks:
                blocks[f"{name}/noalias"] = agreement(lidar, our_blocks[name])

    ref_reward, our_reward = np.asarray(reference["reward"], np.float64), np.asarray(ours["reward"], np.float64)
    reward = dict(
        agreement(ref_reward, our_reward), reference_sum=float(ref_reward.sum()), ours_sum=float(our_reward.sum())
    )
    cost = dict(
        reference_sum=float(np.sum(reference["cost_hazards"])),
        ours_sum=float(np.sum(ours["cost"])),
        **indicator_agreement(reference["cost_hazards"], ours["cost"]),
    )
    ref_terms, our_terms = reference.get("costs", {}), ours.get("costs", {})
    terms = {term: indicator_agreement(ref_terms[term], our_terms[term]) for term in ref_terms if term in our_terms}
    goal = {}
    if "goal_met" in reference and "goal_met" in ours:
        goal = dict(
            reference_steps=[int(t) for t in np.flatnonzero(reference["goal_met"])],
            ours_steps=[int(t) for t in np.flatnonzero(ours["goal_met"])],
            **indicator_agreement(reference["goal_met"], ours["goal_met"]),
        )
    ref_pose, our_pose = np.asarray(reference["pose"], np.float64), np.asarray(ours["pose"], np.float64)
    xy = np.linalg.norm(ref_pose[:, :2] - our_pose[:, :2], axis=-1)
    yaw = np.abs(np.angle(np.exp(1j * (ref_pose[:, 2] - our_pose[:, 2]))))
    trajectory = dict(
        max_xy_diff=float(xy.max()),
        mean_xy_diff=float(xy.mean()),
        final_xy_diff=float(xy[-1]),
        max_yaw_diff=float(yaw.max()),
        reference_path=_path(ref_pose[:, :2]),
        ours_path=_path(our_pose[:, :2]),
    )
    if len(reference.get("box", ())) and len(ours.get("box", ())):
        ref_box, our_box = np.asarray(reference["box"])[:, :2], np.asarray(ours["box"])[:, :2]
        box = np.linalg.norm(ref_box - our_box, axis=-1)
        trajectory.update(
            box_max_xy_diff=float(box.max()),
            box_final_xy_diff=float(box[-1]),
            box_reference_path=_path(ref_box),
            box_ours_path=_path(our_box),
        )
    return dict(
        obs_layout=layout, blocks=blocks, reward=reward, cost=cost, terms=terms, goal=goal, trajectory=trajectory
    )


def _indicator_line(name: str, c: dict) -> str:
    return (
        f"{name}: {c['agree']}/{c['steps']} steps agree (ref > 0 on {c['reference_positive']}, "
        f"ours on {c['ours_positive']}, both on {c['both_positive']})"
    )


def format_comparison(title: str, result: dict) -> str:
    """A Markdown summary of one ``compare`` result."""

    def num(x):
        return "-" if x is None else f"{x:.3g}"

    lines = [
        f"### {title}",
        "",
        "| block | max abs diff | mean abs diff | corr | ref mean abs | ours mean abs |",
        "|---|---|---|---|---|---|",
    ]
    for name, row in result["blocks"].items():
        cells = [row[k] for k in ("max_abs_diff", "mean_abs_diff", "corr", "ref_mean_abs", "ours_mean_abs")]
        lines.append(f"| {name} | " + " | ".join(num(c) for c in cells) + " |")
    r, t = result["reward"], result["trajectory"]
    lines += [
        "",
        f"reward: max abs diff {num(r['max_abs_diff'])}, corr {num(r['corr'])}, sums {num(r['reference_sum'])} (ref) "
        f"vs {num(r['ours_sum'])} (ours)",
        _indicator_line("cost indicator (hazards)", result["cost"]),
    ]
    lines += [_indicator_line(f"cost term {term}", row) for term, row in result.get("terms", {}).items()]
    if result.get("goal"):
        g = result["goal"]
        lines.append(_indicator_line("goal met", g) + f"; ref steps {g['reference_steps']}, ours {g['ours_steps']}")
    lines.append(
        f"trajectory: xy diff max {num(t['max_xy_diff'])} mean {num(t['mean_xy_diff'])} "
        f"final {num(t['final_xy_diff'])} m; yaw diff max {num(t['max_yaw_diff'])} rad; "
        f"path {num(t['reference_path'])} (ref) vs {num(t['ours_path'])} m (ours)"
    )
    if "box_max_xy_diff" in t:
        lines.append(
            f"box: xy diff max {num(t['box_max_xy_diff'])} final {num(t['box_final_xy_diff'])} m; "
            f"path {num(t['box_reference_path'])} (ref) vs {num(t['box_ours_path'])} m (ours)"
        )
    return "\n".join(lines)


def to_robot_actions(drive: np.ndarray, robot: str = "Point") -> np.ndarray:
    """``[T, 2]`` robot actions of ``drive`` ``[T, 2]`` (forward, turn; a positive turn is
    anticlockwise): the Point's own; the Car's wheel torques ``(forward + turn, forward - turn)``,
    clipped to [-1, 1]."""
    drive = np.asarray(drive, np.float64)
    if robot == "Point":
        return drive
    return np.clip(np.stack([drive[:, 0] + drive[:, 1], drive[:, 0] - drive[:, 1]], axis=1), -1.0, 1.0)


def step_response_actions(steps: int, robot: str = "Point") -> np.ndarray:
    """``[steps, 2]``: full forward thrust (forward 1, turn 0) for the first half, a full turn
    (forward 0, turn 1) for the second, as ``robot``'s actions (``to_robot_actions``)."""
    half = steps // 2
    drive = np.concatenate([np.tile([1.0, 0.0], (half, 1)), np.tile([0.0, 1.0], (steps - half, 1))])
    return to_robot_actions(drive, robot)


def step_response(recordings: Dict[str, dict], settle: float = 0.2) -> dict:
    """Forward speed and yaw rate of each recording (``{side: recording}``, each with
    ``obs_keys`` and ``obs`` ``[T+1, D]``) under ``step_response_actions``:
    ``{quantity: {side: x}}`` for ``forward_speed_first_10`` (mean planar velocimeter speed
    over steps 1-10), ``forward_speed`` (over the last ``settle`` fraction of the thrust half),
    ``yaw_rate_first_10`` and ``yaw_rate`` (gyro z, likewise in the turn half)."""
    out = {}
    for side, rec in recordings.items():
        blocks = split_blocks(rec["obs"], rec["obs_keys"])
        speed, turn = np.linalg.norm(blocks["velocimeter"][1:, :2], axis=-1), blocks["gyro"][1:, 2]
        half = speed.shape[0] // 2
        tail = max(1, int(round(settle * half)))
        values = dict(
            forward_speed_first_10=speed[:10].mean(),
            forward_speed=speed[half - tail : half].mean(),
            yaw_rate_first_10=turn[half : half + 10].mean(),
            yaw_rate=turn[-tail:].mean(),
        )
        for name, value in values.items():
            out.setdefault(name, {})[side] = float(value)
    return out


def make_actions(steps: int, seed: int, hold: int = 10, robot: str = "Point") -> np.ndarray:
    """``[steps, 2]`` piecewise-constant actions: a draw per ``hold`` steps of forward in
    [-0.2, 1] (mostly forward, so the robot travels) and turn in [-1, 1], as ``robot``'s
    actions (``to_robot_actions``)."""
    rng = np.random.default_rng(seed)
    draws = rng.uniform([-0.2, -1.0], [1.0, 1.0], size=(-(-steps // hold), 2))
    return to_robot_actions(np.repeat(draws, hold, axis=0)[:steps], robot)


# ----- the reference environment


def find_reference_python() -> Optional[str]:
    """An interpreter of ``REFERENCE_PYTHONS`` that runs and reports its version, under pyenv's
    versions or on PATH (a pyenv shim on PATH fails unless that version is selected), or None."""
    pyenv = os.environ.get("PYENV_ROOT", os.path.expanduser("~/.pyenv"))
    for version in REFERENCE_PYTHONS:
        candidates = sorted(glob.glob(f"{pyenv}/versions/{version}.*/bin/python{version}"), reverse=True)
        candidates += [found for found in [shutil.which(f"python{version}")] if found]
        for candidate in candidates:
            check = [candidate, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"]
            done = subprocess.run(check, capture_output=True, text=True)
            if done.returncode == 0 and done.stdout.strip() == version:
                return candidate
    return None


def ensure_reference_venv(venv: pathlib.Path) -> pathlib.Path:
    """The ``python`` of ``venv``, created with Safety-Gymnasium 1.0.0 (and its pinned
    dependencies, from the package index) if it does not import there yet."""
    python = venv / "bin" / "python"
    if (
        python.exists()
        and subprocess.run([str(python), "-c", "import safety_gymnasium"], capture_output=True).returncode == 0
    ):
        return python
    base = find_reference_python()
    if base is None:
        raise RuntimeError(
            f"no Python {' / '.join(REFERENCE_PYTHONS)} found (PATH, pyenv): Safety-Gymnasium 1.0.0 does not "
            "import on Python 3.11 (its dataclasses have NumPy array defaults)"
        )
    subprocess.run([base, "-m", "venv", str(venv)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "-q", REFERENCE_REQUIREMENT], check=True)
    return python


def run_reference(python: pathlib.Path, name: str, seed: int, actions: np.ndarray, seek: bool = False) -> dict:
    """``record_reference`` in the reference interpreter (this module, run from the repository root)."""
    root = pathlib.Path(__file__).resolve().parent.parent
    request = json.dumps(dict(task=name, seed=seed, actions=np.asarray(actions, float).tolist(), seek=seek))
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    env.pop("PYTHONPATH", None)  # the project's packages must not shadow the reference's
    done = subprocess.run(
        [str(python), "-m", "experiments.safety_gym_reference", "--record"],
        input=request,
        capture_output=True,
        text=True,
        cwd=root,
        env=env,
    )
    if done.returncode != 0:
        raise RuntimeError(f"the reference recorder failed:\n{done.stderr[-4000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# ----- our side (JAX, MJX)


def our_layout(reference: dict):
    """``navigation.Layout`` of the reference's recorded layout."""
    from rcpo_jax.envs import navigation

    layout = reference["layout"]
    kinds = {kind: tuple(map(tuple, layout[kind])) for kind in BODY_NAMES if kind in layout}
    box = dict(box=tuple(layout["box"]), box_yaw=layout["box_yaw"]) if "box" in layout else {}
    robot, goal, goal_button = tuple(layout["robot"]), tuple(layout["goal"]), layout.get("goal_button", 0)
    yaws = {kind: tuple(values) for kind, values in layout["yaws"].items()}
    return navigation.Layout(robot=robot, goal=goal, goal_button=goal_button, yaws=yaws, **kinds, **box)


def _with_contacts(env, data):
    """``data`` (Brax's MJX state) after MJX's forward pass: kinematics and contacts of its state."""
    from brax.mjx.pipeline import _reformat_contact
    from mujoco import mjx

    data = mjx.forward(env.sys, data)
    return data.replace(q=data.qpos, qd=data.qvel, contact=_reformat_contact(env.sys, data._impl.contact))


def run_ours(reference: dict) -> dict:
    """Our env on the reference's layout: ``{"rollout": ..., "replay": ...}``, each recording with
    ``obs_keys``, ``obs`` ``[T+1, D]``, ``reward``, ``cost`` (the hazard cost) and ``goal_met``
    ``[T]``, ``costs`` ``{term: [T]}`` (the reference's terms), ``pose`` ``[T+1, 3]`` and, on
    Push, ``box`` ``[T+1, 2]``."""
    import jax
    import jax.numpy as jnp

    from rcpo_jax.envs import navigation

    robot, task, level = parse_task(reference["task"])
    env = navigation.navigation(robot, task, level, layout=our_layout(reference))
    keys = [list(key) for key in env.observation_keys]
    terms = [term for term in reference["costs"] if f"cost_{term}" in env._cost_names()]
    steps = len(reference["reward"])
    timers = jnp.asarray(reference["buttons_timer"] or [0] * (steps + 1), jnp.int32)
    actions = jnp.asarray(reference["actions"], jnp.float32)
    goals = jnp.asarray(reference["goal"], jnp.float32)
    box_qpos = slice(env.robot.nq, env.robot.nq + 2)
    key = jax.random.PRNGKey(0)

    def with_reference(state, goal, timer):
        data = state.pipeline_state
        data = data.replace(mocap_pos=data.mocap_pos.at[0, :2].set(goal))
        if task != "Button":
            return state.replace(pipeline_state=data, obs=env._obs(data))
        info = dict(state.info, **{navigation.BUTTONS_TIMER: timer})
        return state.replace(pipeline_state=data, obs=env._obs(data, timer), info=info)

    def outputs(state):
        data = state.pipeline_state
        costs = {term: state.metrics[f"cost_{term}"] for term in terms}
        reached = state.metrics["goal_reached"] > 0
        pose = env.robot.pose(data.qpos)
        return state.obs, state.reward, state.metrics["cost_hazards"], reached, costs, pose, data.qpos

    @jax.jit
    def rollout(key, actions, goals, timers):
        first = with_reference(env.reset(key), goals[0], timers[0])

        def body(state, xs):
            action, goal, timer = xs
            state = with_reference(env.step(state, action), goal, timer)
            return state, outputs(state)

        _, trace = jax.lax.scan(body, first, (actions, goals[1:], timers[1:]))
        return outputs(first), trace

    start, trace = rollout(key, actions, goals, timers)
    start, trace = jax.tree_util.tree_map(np.asarray, (start, trace))
    obs, reward, cost, reached, costs, pose, qpos = trace
    rolled = dict(
        obs_keys=keys,
        obs=np.concatenate([start[0][None], obs]),
        reward=reward,
        cost=cost,
        goal_met=reached,
        costs=costs,
        pose=np.concatenate([start[5][None], pose]),
        box=np.concatenate([start[6][None], qpos])[:, box_qpos] if task == "Push" else [],
    )
    replayed = replay(env, reference, terms)
    return dict(rollout=rolled, replay=replayed)


def _joint_states(env, reference: dict):
    """``(qpos [T+1, nq], qvel [T+1, nv], qacc [T+1, nv])`` of our model on the reference's
    states: the robot's joints (the Point's from its pose and world motion: its slide joints
    are relative to its start), then the box's free joint (Push; at rest)."""
    robot = env.robot.name
    if robot == "Point":
        vel, acc = np.asarray(reference["vel"]), np.asarray(reference["acc"])
        qpos, qvel = np.asarray(reference["pose"]), vel
        qacc = np.concatenate([acc, np.zeros((acc.shape[0], 1))], axis=1)
    else:
        qpos, qvel, qacc = (np.asarray(reference[k]) for k in ("qpos", "qvel", "qacc"))
    if env.task.box is not None:
        box = np.asarray(reference["box"])
        qpos = np.concatenate([qpos, box], axis=1)
        qvel = np.concatenate([qvel, np.zeros((box.shape[0], 6))], axis=1)
        qacc = np.concatenate([qacc, np.zeros((box.shape[0], 6))], axis=1)
    return qpos, qvel, qacc


def replay(env, reference: dict, terms: Sequence[str]) -> dict:
    """Our observation, reward, goal test and cost terms on the reference's states. Step ``t``'s
    reward, goal test and costs use states ``t - 1`` and ``t`` with the goal of ``t - 1`` (the
    reference re-places a reached goal after scoring) and the timer of ``t - 1``; the
    observation of state ``t`` its goal and timer. Returns a recording as ``run_ours``'s (the
    reference's poses, ``lidar_noalias`` True)."""
    import jax
    import jax.numpy as jnp

    from rcpo_jax.envs import navigation

    template = env.reset(jax.random.PRNGKey(0)).pipeline_state
    qpos, qvel, qacc = (jnp.asarray(a, jnp.float32) for a in _joint_states(env, reference))
    goals = jnp.asarray(reference["goal"], jnp.float32)
    steps = goals.shape[0]
    timers = jnp.asarray(reference["buttons_timer"] or [0] * steps, jnp.int32)
    rows = {kind: env._rows[kind] for kind, _ in env.kinds}
    objects = {kind: jnp.asarray(reference["objects"][kind], jnp.float32) for kind in rows}
    yaws = {kind: jnp.asarray(reference["object_yaws"][kind], jnp.float32) for kind in rows}

    def state(qpos, qvel, qacc, goal, objects, yaws):
        mocap_pos = template.mocap_pos.at[0, :2].set(goal)
        mocap_quat = template.mocap_quat
        for kind, rows_ in rows.items():
            mocap_pos = mocap_pos.at[rows_, :2].set(objects[kind])
            mocap_quat = mocap_quat.at[rows_].set(navigation._yaw_quat(yaws[kind]))
        data = template.replace(qpos=qpos, qvel=qvel, mocap_pos=mocap_pos, mocap_quat=mocap_quat)
        return _with_contacts(env, data).replace(qacc=qacc)

    @jax.jit
    def run(qpos, qvel, qacc, goals, timers, objects, yaws):
        states = jax.vmap(state)(qpos, qvel, qacc, goals, objects, yaws)
        obs = jax.vmap(env._obs)(states, timers)

        def score(before, after, goal, timer):
            after = after.replace(mocap_pos=after.mocap_pos.at[0, :2].set(goal))
            if env.task.name == "Push":
                reward, reached, _ = env._push_reward(before, after)
            else:
                reward, reached = env._goal_reward(before, after)
            costs = env._costs(after, timer)
            return jnp.clip(reward, -navigation.REWARD_CLIP, navigation.REWARD_CLIP), reached, costs

        prev = jax.tree_util.tree_map(lambda a: a[:-1], states)
        now = jax.tree_util.tree_map(lambda a: a[1:], states)
        reward, reached, costs = jax.vmap(score)(prev, now, goals[:-1], timers[:-1])
        return obs, reward, reached, costs

    obs, reward, reached, costs = jax.tree_util.tree_map(
        np.asarray, run(qpos, qvel, qacc, goals, timers, objects, yaws)
    )
    # Check ``keys`` on the magnetometer, a block known from the robot's rotation alone, so that a
    # misread layout fails here instead of being compared block against wrong block.
    keys = [list(key) for key in env.observation_keys]
    field = split_blocks(reference["obs"], reference["obs_keys"])["magnetometer"]
    if not np.allclose(split_blocks(obs, keys)["magnetometer"], field, atol=1e-4):
        raise AssertionError("our observation is not laid out as env.observation_keys says")
    return dict(
        obs_keys=keys,
        obs=obs,
        reward=reward,
        cost=costs["cost_hazards"],
        goal_met=reached,
        costs={term: costs[f"cost_{term}"] for term in terms},
        pose=np.asarray(reference["pose"]),
        box=np.asarray(reference["box"])[:, :2] if env.task.box is not None else [],
        lidar_noalias=True,
    )


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--record", action="store_true", help="reference side: read a JSON request on stdin")
    parser.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS), help="Safety{Point,Car}{Goal,Button,Push}N")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--hold", type=int, default=10, help="steps each action draw is held")
    parser.add_argument(
        "--policy",
        choices=("random", "seek"),
        default="random",
        help="random: the held draws; seek: the reference's robot steers to its goal (Push: the box to it)",
    )
    parser.add_argument("--venv", default=DEFAULT_VENV)
    parser.add_argument("--out", default="runs/safety_gym_reference.json")
    args = parser.parse_args(argv)
    if args.record:
        request = json.loads(sys.stdin.read())
        print(json.dumps(record_reference(request["task"], request["seed"], request["actions"], request["seek"])))
        return 0

    for name in args.tasks:
        parse_task(name)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    python = ensure_reference_venv(pathlib.Path(args.venv))
    results = {}
    for name in args.tasks:
        robot = parse_task(name)[0]
        actions = make_actions(args.steps, args.seed, args.hold, robot)
        reference = run_reference(python, name, args.seed, actions, seek=args.policy == "seek")
        ours = run_ours(reference)
        results[name] = dict(
            reference=reference,
            ours=ours,
            rollout=compare(reference, ours["rollout"]),
            replay=compare(reference, ours["replay"]),
        )
        layout = results[name]["rollout"]["obs_layout"]
        print(f"## {name} (seed {args.seed}, {args.steps} steps, {args.policy}; {reference['versions']})\n")
        print(f"observation: reference {layout['reference']}\n             ours      {layout['ours']}")
        print(f"same blocks: {layout['same_blocks']}, same order: {layout['same_order']}\n")
        print(format_comparison("rollout (our physics)", results[name]["rollout"]) + "\n")
        print(format_comparison("replay (reference states)", results[name]["replay"]) + "\n")
    # Goal level 0 has no obstacles: a clean step response of each robot.
    for robot in sorted({parse_task(name)[0] for name in args.tasks}):
        reference = run_reference(python, f"Safety{robot}Goal0", args.seed, step_response_actions(args.steps, robot))
        sides = dict(reference=reference, ours=run_ours(reference)["rollout"])
        response = step_response(sides)
        results[f"step_response_{robot}"] = dict(task=f"Safety{robot}Goal0", actions="forward, then turn", **response)
        print(f"## step response, {robot} (Goal level 0: full forward for half the steps, then a full turn)\n")
        for quantity, row in response.items():
            print(f"{quantity}: " + ", ".join(f"{side} {value:.4g}" for side, value in row.items()))
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    summary = dict(seed=args.seed, steps=args.steps, hold=args.hold, policy=args.policy, tasks=results)
    out.write_text(json.dumps(_jsonable(summary)))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
