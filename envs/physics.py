"""MJX physics implementations for the Brax locomotion envs: ``"jax"`` or ``"warp"``.

``"jax"`` is Brax's own MJX pipeline, unchanged. ``"warp"`` steps the same MuJoCo model with the
same options through MJX's Warp implementation (``mujoco.mjx.put_model(m, impl="warp")``, MuJoCo
Warp called through JAX's FFI): a subclass of the Brax env class replaces its MJX model by the
Warp one and its pipeline by ``mjx.forward`` / ``mjx.step`` on Warp data; rewards, observations,
resets and costs are Brax's and ours, unchanged. Brax itself is not modified.

Three things differ from the JAX pipeline and are handled here:

* **Options.** Brax's Ant and Humanoid set their MJX solver options (Newton, 1 iteration, 4
  line-search iterations, no Euler damping) with ``sys.tree_replace`` on the JAX model only; the
  ``MjModel`` inside the system keeps its XML options. The Warp model is built from a copy of that
  ``MjModel`` with every option of ``sys.opt`` written into it, so both implementations solve the
  same problem (``model_with_options``).
* **Batched buffers.** Warp data holds one contact buffer for *all* the worlds (envs) of one
  vmapped call, of ``naconmax`` rows, while its constraint rows (``njmax``) are per world.
  ``mjx.make_data`` sizes ``naconmax`` for one world unless told otherwise, so under
  ``jax.vmap`` over N envs the worlds share that one world's room: contacts are dropped
  (broadphase overflow) and bodies sink into the floor or blow up. ``num_worlds`` (how many envs
  one vmapped call steps) sizes the buffer as N times the JAX implementation's own per-world
  contact count, and ``njmax`` as its constraint-row count, so Warp never has less room than
  JAX (``make_warp_data``).
* **Unit quaternions in ``qpos``.** MJX-JAX's kinematics writes the normalised quaternion of
  every free and ball joint back into ``qpos``; Warp (like MuJoCo C) leaves ``qpos`` as given.
  Brax's resets add noise to the free joint's quaternion, so the Warp env normalises them before
  its first ``mjx.forward``, and its reset state and observation are JAX's
  (``quaternion_slices``).

One difference is not removed (docs/performance.md has the measurements): MuJoCo C and MJX-JAX
start the constraint solver from whichever of ``qacc_warmstart`` and ``qacc_smooth`` has the
lower cost, MuJoCo Warp (for the Euler and implicit integrators) always from
``qacc_warmstart``. Where the solver converges within its iterations the start does not matter;
where it stops at its iteration limit (Brax's 1-iteration Ant and Humanoid, Walker2d's 4 at some
steps) it does. (MuJoCo C, the reference the tests also step, differs from both in its line
search: it counts every cost evaluation against ``ls_iterations``, MJX-JAX and Warp count
bracket updates, so at Brax's 4 line-search iterations C stops at another step size.)

Nothing here imports Brax, MuJoCo or Warp at module import (``envs`` stays light): they load
when a Warp env is built.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional

PHYSICS_IMPLS = ("jax", "warp")
"""Values of ``physics_impl``: MJX's JAX implementation (Brax's pipeline) or its Warp one."""

WARP_EXTRA_HINT = 'install it with pip install -e ".[warp]" (mujoco-mjx[warp], warp-lang)'


def check_physics_impl(physics_impl: str) -> None:
    """Raises ``ValueError`` unless ``physics_impl`` is one of ``PHYSICS_IMPLS``."""
    if physics_impl not in PHYSICS_IMPLS:
        raise ValueError(f"physics_impl: must be one of {PHYSICS_IMPLS}, got {physics_impl!r}")


def warp_available() -> bool:
    """Whether warp-lang imports (the ``[warp]`` extra is installed)."""
    import importlib.util

    return importlib.util.find_spec("warp") is not None


def model_with_options(sys) -> Any:
    """A copy of ``sys.mj_model`` whose options are those of ``sys.opt``.

    Args:
      sys: a Brax ``System`` on MJX (Brax's envs may have changed ``sys.opt`` after loading).

    Returns:
      A ``mujoco.MjModel``; every public MJX option field (solver, iterations, ls_iterations,
      disableflags, timestep, ...) equals ``sys.opt``'s.
    """
    import copy

    import numpy as np

    model = copy.deepcopy(sys.mj_model)
    for field in dataclasses.fields(sys.opt):
        if field.name == "_impl" or not hasattr(model.opt, field.name):
            continue
        value = np.asarray(getattr(sys.opt, field.name))
        current = getattr(model.opt, field.name)
        if isinstance(current, np.ndarray):
            current[...] = value
        else:
            setattr(model.opt, field.name, type(current)(value.item()))
    return model


def capacity(sys) -> tuple:
    """``(contacts, constraint_rows)`` of one world in MJX's JAX implementation of ``sys``: every
    contact its collision functions can return, and every constraint row (contacts, joint limits,
    equality, friction loss) it allocates. JAX preallocates exactly these; Warp gets as much."""
    from mujoco import mjx  # heavy: only when a Warp env is built

    data = mjx.make_data(sys, impl="jax")
    return int(data._impl.contact.dist.shape[0]), int(data._impl.efc_J.shape[0])


def warp_system(sys) -> Any:
    """``sys`` with its MJX model rebuilt on the Warp implementation.

    Args:
      sys: a Brax ``System`` on MJX's JAX implementation.

    Returns:
      The same Brax ``System`` (links, actuators, ``init_q``, ...), its MJX model fields those of
      ``mjx.put_model(model_with_options(sys), impl="warp")`` and ``mj_model`` that options-copied
      ``MjModel``. Warp's overflow printouts are on for its buffers (contacts, constraint rows)
      and off for reaching the solver's iteration limits, which Brax's 1-iteration settings do
      in every step by design.
    """
    from mujoco import mjx  # heavy: only when a Warp env is built
    from mujoco.mjx.third_party import mujoco_warp

    model = model_with_options(sys)
    warp_model = mjx.put_model(model, impl="warp")
    quiet = int(mujoco_warp.OverflowType.ALL) & ~int(
        mujoco_warp.OverflowType.ITERATIONS | mujoco_warp.OverflowType.LS_ITERATIONS
    )
    opt = warp_model.opt.replace(_impl=warp_model.opt._impl.replace(warn_overflow=quiet))
    fields = {f.name: getattr(warp_model, f.name) for f in dataclasses.fields(warp_model)}
    fields["opt"] = opt
    return sys.replace(**fields, mj_model=model)


def make_warp_data(model, num_worlds: int, contacts: int, constraint_rows: int) -> Any:
    """Warp ``mjx.Data`` for envs stepped ``num_worlds`` at a time (one unbatched template).

    Args:
      model: the ``mujoco.MjModel`` (Warp's ``make_data`` reads the host model).
      num_worlds: envs that one vmapped call steps together (>= 1).
      contacts, constraint_rows: per-world room (see ``capacity``).

    Returns:
      ``mjx.Data`` with ``naconmax = num_worlds * contacts`` (one buffer shared by the worlds)
      and ``njmax = constraint_rows`` (per world).
    """
    from mujoco import mjx  # heavy: only when a Warp env is built

    if not (isinstance(num_worlds, int) and not isinstance(num_worlds, bool) and num_worlds >= 1):
        raise ValueError(
            f"num_worlds: must be a positive integer (the envs one vmapped call steps), got {num_worlds!r}"
        )
    return mjx.make_data(model, impl="warp", naconmax=num_worlds * max(contacts, 1), njmax=max(constraint_rows, 1))


def quaternion_slices(model) -> tuple:
    """``(start, ...)`` of every free- and ball-joint quaternion (4 entries each) in ``qpos``."""
    import mujoco  # heavy: only when a Warp env is built

    starts = []
    for jnt_type, adr in zip(model.jnt_type, model.jnt_qposadr):
        if jnt_type == mujoco.mjtJoint.mjJNT_FREE:
            starts.append(int(adr) + 3)
        elif jnt_type == mujoco.mjtJoint.mjJNT_BALL:
            starts.append(int(adr))
    return tuple(starts)


def normalize_quaternions(q, starts: tuple):
    """``q`` (``[nq]``) with the 4 entries from each of ``starts`` scaled to unit norm, as
    MJX-JAX's kinematics does."""
    import jax.numpy as jnp

    for start in starts:
        quat = q[start : start + 4]
        q = q.at[start : start + 4].set(quat / jnp.linalg.norm(quat))
    return q


def _plain_data(state) -> Any:
    """The ``mjx.Data`` inside a Brax MJX ``State`` (its MJX fields only)."""
    from mujoco import mjx  # heavy: only when a Warp env is built

    return mjx.Data(**{f.name: getattr(state, f.name) for f in dataclasses.fields(mjx.Data)})


def _brax_state(sys, data) -> Any:
    """Brax's MJX ``State`` of ``data``, computed as ``brax.mjx.pipeline`` does (``x``, ``xd``
    from the body frames and velocities); ``contact`` is ``None`` (Warp data has no ``contact``
    struct, and no Brax locomotion env reads it)."""
    import jax.numpy as jnp
    from brax.base import Motion, Transform
    from brax.mjx.base import State

    x = Transform(pos=data.xpos[1:], rot=data.xquat[1:])
    cvel = Motion(vel=data.cvel[1:, 3:], ang=data.cvel[1:, :3])
    offset = data.xpos[1:, :] - data.subtree_com[jnp.asarray(sys.body_rootid)[1:]]
    xd = Transform.create(pos=offset).vmap().do(cvel)
    fields = {f.name: getattr(data, f.name) for f in dataclasses.fields(data)}
    return State(q=data.qpos, qd=data.qvel, x=x, xd=xd, contact=None, **fields)


@functools.lru_cache(maxsize=None)
def warp_env_class(base: type) -> type:
    """The Warp-physics subclass of the Brax ``PipelineEnv`` class ``base`` (built once per class).

    Its constructor takes ``num_worlds`` (envs one vmapped call steps; sizes the contact buffer)
    plus ``base``'s keyword arguments, with ``backend="mjx"``.
    """
    import jax
    from mujoco import mjx  # heavy: only when a Warp env is built

    class WarpEnv(base):
        """``base`` on MJX's Warp implementation (see ``envs.physics``)."""

        def __init__(self, num_worlds: Optional[int] = None, **kwargs):
            if kwargs.get("backend", "mjx") != "mjx":
                raise ValueError(f"backend: physics_impl='warp' runs on the MJX backend, got {kwargs['backend']!r}")
            if num_worlds is None:
                raise ValueError(
                    "num_worlds: physics_impl='warp' needs the number of envs one "
                    "vmapped call steps (it sizes Warp's contact buffer, shared by "
                    "all of them)"
                )
            if not warp_available():
                raise ImportError(f"physics_impl='warp' needs warp-lang: {WARP_EXTRA_HINT}")
            import warp  # optional dependency (the [warp] extra): only when a Warp env is built

            # Warp prints a line for every kernel module it loads (hundreds per compile); its
            # overflow warnings are kernel printouts and stay on.
            warp.config.quiet = True
            super().__init__(**{**kwargs, "backend": "mjx"})
            contacts, rows = capacity(self.sys)
            self.sys = warp_system(self.sys)
            self.num_worlds = num_worlds
            self._warp_data = make_warp_data(self.sys.mj_model, num_worlds, contacts, rows)
            self._quaternions = quaternion_slices(self.sys.mj_model)

        def pipeline_init(self, q, qd, act=None, ctrl=None):
            """Warp data at ``q``, ``qd`` (``[nq]``, ``[nv]``; quaternions normalised), after
            ``mjx.forward``, as a Brax MJX ``State``."""
            q = normalize_quaternions(q, self._quaternions)
            data = self._warp_data.replace(qpos=q, qvel=qd)
            if act is not None:
                data = data.replace(act=act)
            if ctrl is not None:
                data = data.replace(ctrl=ctrl)
            return _brax_state(self.sys, mjx.forward(self.sys, data))

        def pipeline_step(self, pipeline_state, action):
            """``n_frames`` Warp steps with ``ctrl = action`` (``[nu]``), as Brax's pipeline."""

            def frame(data, _):
                return mjx.step(self.sys, data.replace(ctrl=action)), None

            data = jax.lax.scan(frame, _plain_data(pipeline_state), (), self._n_frames)[0]
            return _brax_state(self.sys, data)

    WarpEnv.__name__ = WarpEnv.__qualname__ = f"Warp{base.__name__}"
    return WarpEnv
