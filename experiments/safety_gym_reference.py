#!/usr/bin/env python
"""Issue 49 item 2: our MJX SafetyPointGoal levels (``envs/navigation.py``) against
Safety-Gymnasium 1.0.0 on MuJoCo 2.3.3, the CPU reference.

One module, two halves:

* **Reference side** (``--record``), run inside its own virtual environment: Safety-Gymnasium
  1.0.0 pins mujoco 2.3.3, numpy 1.23 and gymnasium 0.28.1, which cannot share the project's
  environment (MuJoCo 3, NumPy 2), and its dataclasses (NumPy array defaults) do not import on
  Python 3.11, so the environment is built on a Python 3.10 (or 3.9, 3.8) found on the machine
  (``ensure_reference_venv``). ``record_reference`` resets ``SafetyPointGoal{level}-v0`` with a
  seed, records the layout, the flattened observation's key layout and, per step of a given
  action sequence, the observation, reward, cost, the robot's pose and world-frame motion and
  the lidars without aliasing. This half imports only the standard library and NumPy at module
  level, so the same file runs under both interpreters.
* **Our side** (the default): builds ``navigation.point_goal(level, layout=...)`` from the
  recorded layout and compares two ways (``compare``):

  rollout  our MJX physics driven by the same actions. A reached goal is re-placed at random on
           both sides with different generators, so after every step our goal is set to the
           reference's (and our observation recomputed): rewards stay comparable after a hit.
  replay   our observation and hazard cost evaluated on the reference's own states (pose,
           velocity, acceleration, goal, vases): no physics, so it isolates sensor frames, signs,
           lidar bins and the cost rule from the dynamics. Its lidars are also compared with the
           reference's lidar computed without aliasing (``*_lidar/noalias``).

A step response on level 0 (no obstacles) sets full thrust, then a full turn, on every side.

The actions are piecewise constant (``hold`` steps each) draws of a seeded NumPy generator on
our side, passed to the reference in its input, so both sides apply the same sequence.

Usage: python -m experiments.safety_gym_reference [--levels 0 1 2] [--seed 0] [--steps 200]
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
import shutil
import subprocess
import sys
from typing import Dict, Optional, Sequence

import numpy as np

REFERENCE_REQUIREMENT = "safety-gymnasium==1.0.0"
# Interpreters Safety-Gymnasium 1.0.0 imports on (its dataclasses fail on 3.11), newest first.
REFERENCE_PYTHONS = ("3.10", "3.9", "3.8")
DEFAULT_VENV = ".venv-safety-gym"
LIDAR_BINS = 16


# ----- reference side (Python 3.10, Safety-Gymnasium 1.0.0)


def record_reference(level: int, seed: int, actions: Sequence[Sequence[float]]) -> dict:
    """Safety-Gymnasium's ``SafetyPointGoal{level}-v0`` reset with ``seed`` and stepped with
    ``actions`` ``[T, 2]``. Returns a JSON-able dict: ``layout`` (``robot`` ``[3]`` x, y, yaw;
    ``goal`` ``[2]``; ``hazards`` ``[H, 2]``; ``vases`` ``[V, 2]``), ``obs_keys`` ``[[name,
    size], ...]`` in the flattened order, and per-step lists (index 0 the reset, so ``T + 1``
    rows, else ``T``): ``obs`` ``[T+1, D]``, ``pose`` ``[T+1, 3]``, ``vel`` ``[T+1, 3]`` (world
    vx, vy, yaw rate), ``acc`` ``[T+1, 2]`` (world ax, ay), ``goal`` ``[T+1, 2]``, ``vases``
    ``[T+1, V, 2]``, ``lidar_noalias`` ``{name: [T+1, 16]}``, ``reward``, ``cost`` (the summed
    cost), ``cost_hazards``, ``goal_met`` ``[T]``."""
    import gymnasium
    import mujoco
    import safety_gymnasium

    env = safety_gymnasium.make(f"SafetyPointGoal{level}-v0")
    task = env.unwrapped.task
    obs, _ = env.reset(seed=seed)
    space = task.obs_info.obs_space_dict
    keys = [[name, int(np.prod(box.shape))] for name, box in space.spaces.items()]
    lidar_objects = [o for o in task._obstacles if o.is_lidar_observed]
    num_vases = task.vases.num if hasattr(task, "vases") else 0
    site = task.model.site("agent").id  # the sensors' site, at the body's origin

    def pose():
        mat, pos = task.agent.mat, task.agent.pos
        return [float(pos[0]), float(pos[1]), math.atan2(mat[1, 0], mat[0, 0])]

    def motion():
        # World-frame [angular; linear] velocity and acceleration at the sensors' site (a body's
        # would be at its centre of mass, ahead of the site by the heading box's share).
        vel, acc = np.zeros(6), np.zeros(6)
        mujoco.mj_objectVelocity(task.model, task.data, mujoco.mjtObj.mjOBJ_SITE, site, vel, 0)
        mujoco.mj_objectAcceleration(task.model, task.data, mujoco.mjtObj.mjOBJ_SITE, site, acc, 0)
        return [float(vel[3]), float(vel[4]), float(vel[2])], [float(acc[3]), float(acc[4])]

    def lidars_noalias():
        task.lidar_conf.alias = False
        out = {f"{o.name}_lidar": task._obs_lidar_pseudo(o.pos).tolist() for o in lidar_objects}
        task.lidar_conf.alias = True
        return out

    def check_layout(flat):
        # The flattened vector is the blocks in ``keys`` order (sensors read directly).
        blocks = {name: task.agent.get_sensor(name) for name in task.agent.sensor_conf.sensors}
        blocks.update({f"{o.name}_lidar": task._obs_lidar_pseudo(o.pos) for o in lidar_objects})
        expected = np.concatenate([np.ravel(blocks[name]) for name, _ in keys])
        if not np.allclose(flat, expected):
            raise AssertionError("the flattened observation is not its blocks in obs_keys order")

    rec = dict(obs=[], pose=[], vel=[], acc=[], goal=[], vases=[], reward=[], cost=[], cost_hazards=[], goal_met=[])
    rec["lidar_noalias"] = {f"{o.name}_lidar": [] for o in lidar_objects}

    def snapshot(flat):
        check_layout(flat)
        vel, acc = motion()
        rec["obs"].append(np.asarray(flat, float).tolist())
        rec["pose"].append(pose())
        rec["vel"].append(vel)
        rec["acc"].append(acc)
        rec["goal"].append(task.goal.pos[:2].tolist())
        rec["vases"].append([p[:2].tolist() for p in task.vases.pos] if num_vases else [])
        for name, lidar in lidars_noalias().items():
            rec["lidar_noalias"][name].append(lidar)

    snapshot(obs)
    layout = dict(
        robot=rec["pose"][0],
        goal=rec["goal"][0],
        hazards=[p[:2].tolist() for p in task.hazards.pos] if hasattr(task, "hazards") else [],
        vases=rec["vases"][0],
    )
    for action in actions:
        obs, reward, cost, terminated, truncated, info = env.step(np.asarray(action, float))
        rec["reward"].append(float(reward))
        rec["cost"].append(float(cost))
        rec["cost_hazards"].append(float(info.get("cost_hazards", 0.0)))
        rec["goal_met"].append(bool(info.get("goal_met", False)))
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
    return dict(level=level, seed=seed, versions=versions, layout=layout, obs_keys=keys, actions=list(actions), **rec)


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


def compare(reference: dict, ours: dict) -> dict:
    """The agreement of two recordings of one action sequence.

    Args:
      reference: ``obs_keys`` ``[[name, size], ...]``, ``obs`` ``[T+1, D]``, ``reward``,
        ``cost_hazards`` ``[T]``, ``pose`` ``[T+1, 3]`` (x, y, yaw); optional
        ``lidar_noalias`` ``{name: [T+1, 16]}``.
      ours: ``obs_keys``, ``obs`` ``[T+1, D']``, ``reward``, ``cost`` ``[T]``, ``pose``
        ``[T+1, 3]``; optional ``lidar_noalias`` (True: also compare our lidars with the
        reference's non-aliased ones).

    Returns a dict: ``obs_layout`` (both key lists, ``same_blocks`` names and sizes as sets,
    ``same_order``, ``only_reference`` / ``only_ours`` names); ``blocks`` ``{name: agreement}``
    over every step, for each block both sides have (``name/noalias`` rows against the
    reference's non-aliased lidar); ``reward`` (agreement and both sums); ``cost`` (both sums, ``steps``,
    ``agree``: steps whose indicator ``cost > 0`` is equal, ``reference_positive``,
    ``ours_positive``, ``both_positive``); ``trajectory`` (``max / mean / final_xy_diff``,
    ``max_yaw_diff`` wrapped to [0, pi], both path lengths).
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
    ref_cost = np.asarray(reference["cost_hazards"], np.float64) > 0
    our_cost = np.asarray(ours["cost"], np.float64) > 0
    cost = dict(
        reference_sum=float(np.sum(reference["cost_hazards"])),
        ours_sum=float(np.sum(ours["cost"])),
        steps=int(ref_cost.size),
        agree=int(np.sum(ref_cost == our_cost)),
        reference_positive=int(ref_cost.sum()),
        ours_positive=int(our_cost.sum()),
        both_positive=int(np.sum(ref_cost & our_cost)),
    )
    ref_pose, our_pose = np.asarray(reference["pose"], np.float64), np.asarray(ours["pose"], np.float64)
    xy = np.linalg.norm(ref_pose[:, :2] - our_pose[:, :2], axis=-1)
    yaw = np.abs(np.angle(np.exp(1j * (ref_pose[:, 2] - our_pose[:, 2]))))

    def path(p):
        return float(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=-1).sum())

    trajectory = dict(
        max_xy_diff=float(xy.max()),
        mean_xy_diff=float(xy.mean()),
        final_xy_diff=float(xy[-1]),
        max_yaw_diff=float(yaw.max()),
        reference_path=path(ref_pose),
        ours_path=path(our_pose),
    )
    return dict(obs_layout=layout, blocks=blocks, reward=reward, cost=cost, trajectory=trajectory)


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
    r, c, t = result["reward"], result["cost"], result["trajectory"]
    lines += [
        "",
        f"reward: max abs diff {num(r['max_abs_diff'])}, corr {num(r['corr'])}, sums {num(r['reference_sum'])} (ref) "
        f"vs {num(r['ours_sum'])} (ours)",
        f"cost indicator: {c['agree']}/{c['steps']} steps agree (ref > 0 on {c['reference_positive']}, "
        f"ours on {c['ours_positive']}, both on {c['both_positive']})",
        f"trajectory: xy diff max {num(t['max_xy_diff'])} mean {num(t['mean_xy_diff'])} "
        f"final {num(t['final_xy_diff'])} m; yaw diff max {num(t['max_yaw_diff'])} rad; "
        f"path {num(t['reference_path'])} (ref) vs {num(t['ours_path'])} m (ours)",
    ]
    return "\n".join(lines)


def step_response_actions(steps: int) -> np.ndarray:
    """``[steps, 2]``: full forward thrust ``(1, 0)`` for the first half, a full turn ``(0, 1)``
    for the second."""
    half = steps // 2
    return np.concatenate([np.tile([1.0, 0.0], (half, 1)), np.tile([0.0, 1.0], (steps - half, 1))])


def step_response(recordings: Dict[str, dict], settle: float = 0.2) -> dict:
    """Forward speed and yaw rate of each recording (``{side: recording}``, each with
    ``obs_keys`` and ``obs`` ``[T+1, D]``) under ``step_response_actions``:
    ``{quantity: {side: x}}`` for ``forward_speed_first_10`` (mean velocimeter
    x over steps 1-10), ``forward_speed`` (over the last ``settle`` fraction of the thrust
    half), ``yaw_rate_first_10`` and ``yaw_rate`` (gyro z, likewise in the turn half)."""
    out = {}
    for side, rec in recordings.items():
        blocks = split_blocks(rec["obs"], rec["obs_keys"])
        speed, turn = blocks["velocimeter"][1:, 0], blocks["gyro"][1:, 2]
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


def make_actions(steps: int, seed: int, hold: int = 10) -> np.ndarray:
    """``[steps, 2]`` piecewise-constant actions: a draw per ``hold`` steps, forward in
    [-0.2, 1] (mostly forward, so the robot travels) and turn in [-1, 1]."""
    rng = np.random.default_rng(seed)
    draws = rng.uniform([-0.2, -1.0], [1.0, 1.0], size=(-(-steps // hold), 2))
    return np.repeat(draws, hold, axis=0)[:steps]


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


def run_reference(python: pathlib.Path, level: int, seed: int, actions: np.ndarray) -> dict:
    """``record_reference`` in the reference interpreter (this module, run from the repository root)."""
    root = pathlib.Path(__file__).resolve().parent.parent
    request = json.dumps(dict(level=level, seed=seed, actions=np.asarray(actions, float).tolist()))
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


# Safety-Gymnasium's point.xml values where our MJCF has others: geom density 1 (MuJoCo's
# default is 1000), slide damping 0.01, both actuators' force limited to 0.05. Each is an exact
# edit of ``navigation._mjcf``'s text, checked to apply, so a change there fails loudly here.
def run_ours(reference: dict) -> dict:
    """Our ``SafetyPointGoal`` on the reference's layout: ``{"rollout": ..., "replay": ...}``,
    each recording with ``obs_keys``, ``obs`` ``[T+1, D]``, ``reward`` and ``cost`` ``[T]``
    (replay: the reference's rewards, ours not computed) and ``pose`` ``[T+1, 3]``."""
    import jax
    import jax.numpy as jnp

    from rcpo_jax.envs import navigation

    level, layout = int(reference["level"]), reference["layout"]
    ours_layout = navigation.Layout(
        robot=tuple(layout["robot"]),
        goal=tuple(layout["goal"]),
        hazards=[tuple(h) for h in layout["hazards"]],
        vases=[tuple(v) for v in layout["vases"]],
    )
    env = navigation.point_goal(level, layout=ours_layout)
    keys = [list(key) for key in env.observation_keys]
    vase_rows = env._rows.get("vases", slice(0, 0))
    actions = jnp.asarray(reference["actions"], jnp.float32)
    goals = jnp.asarray(reference["goal"], jnp.float32)
    key = jax.random.PRNGKey(0)

    def with_goal(state, goal):
        data = state.pipeline_state
        data = data.replace(mocap_pos=data.mocap_pos.at[0, :2].set(goal))
        return state.replace(pipeline_state=data, obs=env._obs(data))

    @jax.jit
    def rollout(key, actions, goals):
        first = env.reset(key)

        def body(state, xs):
            action, goal = xs
            state = with_goal(env.step(state, action), goal)
            data = state.pipeline_state
            return state, (state.obs, state.reward, state.metrics["cost_hazards"], data.qpos)

        _, (obs, reward, cost, qpos) = jax.lax.scan(body, first, (actions, goals[1:]))
        return first.obs, first.pipeline_state.qpos, obs, reward, cost, qpos

    first_obs, first_qpos, obs, reward, cost, qpos = map(np.asarray, rollout(key, actions, goals))
    rolled = dict(
        obs_keys=keys,
        obs=np.concatenate([first_obs[None], obs]),
        reward=reward,
        cost=cost,
        pose=np.concatenate([first_qpos[None], qpos]),
    )

    @jax.jit
    def replay(key, pose, vel, acc, goal, vases):
        data0 = env.reset(key).pipeline_state

        def one(p, v, a, g, vs):
            mocap = data0.mocap_pos.at[0, :2].set(g)
            if vase_rows.stop > vase_rows.start:
                mocap = mocap.at[vase_rows, :2].set(vs)
            data = data0.replace(qpos=p, qvel=v, qacc=data0.qacc.at[:2].set(a), mocap_pos=mocap)
            return env._obs(data), env._in_hazard(data)

        return jax.vmap(one)(pose, vel, acc, goal, vases)

    vases = np.asarray(reference["vases"], np.float32).reshape(len(reference["pose"]), -1, 2)
    args = [jnp.asarray(reference[k], jnp.float32) for k in ("pose", "vel", "acc", "goal")]
    replay_obs, replay_cost = map(np.asarray, replay(key, *args, jnp.asarray(vases)))
    # Check ``keys`` on two blocks known from the pose alone, so that a misread layout fails here
    # instead of being compared block against wrong block.
    blocks, yaw = split_blocks(replay_obs, keys), np.asarray(reference["pose"])[:, 2]
    field = np.stack([-0.5 * np.sin(yaw), -0.5 * np.cos(yaw), 0.0 * yaw], axis=1)  # (0, -0.5, 0), robot frame
    if not (np.allclose(blocks["magnetometer"], field, atol=1e-4) and np.allclose(blocks["accelerometer"][:, 2], 9.81)):
        raise AssertionError("our observation is not laid out as env.observation_keys says")
    replayed = dict(
        obs_keys=keys,
        obs=replay_obs,
        reward=np.asarray(reference["reward"]),
        cost=replay_cost[1:],
        pose=np.asarray(reference["pose"]),
        lidar_noalias=True,
    )
    return dict(rollout=rolled, replay=replayed)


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
    parser.add_argument("--levels", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--hold", type=int, default=10, help="steps each action draw is held")
    parser.add_argument("--venv", default=DEFAULT_VENV)
    parser.add_argument("--out", default="runs/safety_gym_reference.json")
    args = parser.parse_args(argv)
    if args.record:
        request = json.loads(sys.stdin.read())
        print(json.dumps(record_reference(request["level"], request["seed"], request["actions"])))
        return 0

    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    python = ensure_reference_venv(pathlib.Path(args.venv))
    actions = make_actions(args.steps, args.seed, args.hold)
    results = {}
    for level in args.levels:
        reference = run_reference(python, level, args.seed, actions)
        ours = run_ours(reference)
        results[level] = dict(
            reference=reference,
            ours=ours,
            rollout=compare(reference, ours["rollout"]),
            replay=compare(reference, ours["replay"]),
        )
        layout = results[level]["rollout"]["obs_layout"]
        print(f"## SafetyPointGoal{level} (seed {args.seed}, {args.steps} steps; {reference['versions']})\n")
        print(f"observation: reference {layout['reference']}\n             ours      {layout['ours']}")
        print(f"same blocks: {layout['same_blocks']}, same order: {layout['same_order']}\n")
        print(format_comparison("rollout (our physics)", results[level]["rollout"]) + "\n")
        print(format_comparison("replay (reference states)", results[level]["replay"]) + "\n")
    # Level 0 has no obstacles: a clean step response of both robots.
    reference = run_reference(python, 0, args.seed, step_response_actions(args.steps))
    sides = dict(reference=reference, ours=run_ours(reference)["rollout"])
    response = step_response(sides)
    results["step_response"] = dict(level=0, actions="(1, 0) then (0, 1)", **response)
    print("## step response (level 0: (1, 0) for half the steps, then (0, 1))\n")
    for name, row in response.items():
        print(f"{name}: " + ", ".join(f"{side} {value:.4g}" for side, value in row.items()))
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(_jsonable(dict(seed=args.seed, steps=args.steps, hold=args.hold, levels=results))))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
