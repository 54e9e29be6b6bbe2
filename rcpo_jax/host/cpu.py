"""The host CPU under JAX: how many threads XLA's CPU client gets, and when MJX on that client
risks jaxlib's LAPACK thread-pool deadlock (docs/performance.md, "On a CPU").

MJX factors each env's mass matrix (and, with the Newton solver, its Hessian) with a batched
Cholesky, which jaxlib's CPU backend runs as a LAPACK custom call: on a pool of more than one
thread a batch of ``B`` matrices of order ``n`` with ``B * n**3 // 3 >= 200_000`` FLOP is split
over XLA's intra-op thread pool (``ParallelBatchMap`` in ``jaxlib/cpu/lapack_kernels.cc``) while
the pool thread that called it waits for the pieces. As many such calls at once as the pool has
threads wait for good on work queued behind them: the run stops at 0% CPU without an error
(``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` does not reach this pool). The ways out: fewer
envs per jitted call, or a one-thread pool (``limit_cpu_threads(1)``, ``train.py --cpu-threads
1``), which never splits; the pool is sized from the process's CPU affinity when the CPU client
starts, so the limit must come before JAX's first computation.
"""

from __future__ import annotations

import os
import warnings
from typing import Optional

# jaxlib's kMinWorkPerTask: a LAPACK batch below this many FLOP runs on the calling thread.
LAPACK_MIN_WORK_PER_TASK = 200_000


def available_cpus() -> int:
    """How many CPUs this process may run on (its affinity where the OS has one), which is the
    size XLA gives its CPU thread pool."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def limit_cpu_threads(num_threads: int) -> None:
    """Restricts this process (and so XLA's CPU thread pool) to its first ``num_threads`` CPUs.
    ValueError outside ``[1, available_cpus()]``; RuntimeError once a JAX backend has started
    (its pool is sized already) or where the OS has no CPU affinity (macOS, Windows)."""
    from jax._src import xla_bridge

    cpus = available_cpus()
    if not 1 <= num_threads <= cpus:
        raise ValueError(f"cpu_threads must be in [1, {cpus}] (the CPUs this process may use), got {num_threads}")
    if not hasattr(os, "sched_setaffinity"):
        raise RuntimeError(
            "cpu_threads: this OS has no CPU affinity (os.sched_setaffinity); run "
            "on Linux, or keep the envs per jitted call below the LAPACK split size"
        )
    if xla_bridge.backends_are_initialized():
        raise RuntimeError(
            "cpu_threads: a JAX backend has already started; set the limit before JAX's first computation"
        )
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:num_threads])


def lapack_split_batch(dofs: int) -> Optional[int]:
    """The smallest batch of ``dofs x dofs`` Cholesky factorizations that jaxlib splits over a
    multi-thread pool (``B * n**3 // 3 >= 200,000``): 219 for Ant (14 dofs), 4,879 for swimmer
    (5); ``None`` for one dof (its cost rounds to 0 FLOP, so it is never split)."""
    cost = dofs**3 // 3
    return -(-LAPACK_MIN_WORK_PER_TASK // cost) if cost > 0 else None


def lapack_deadlock_warning(
    env,
    envs_per_call: int,
    platform: str,
    num_threads: Optional[int] = None,
    remedy: str = "--cpu-threads 1 (one core)",
) -> Optional[str]:
    """A warning when one jitted call would hand jaxlib's CPU LAPACK a batch it splits over a
    multi-thread pool (the deadlock in the module docstring), else ``None``: only an MJX/Brax
    ``env`` (with ``sys.nv``) on the ``"cpu"`` ``platform`` is at risk. ``envs_per_call``: envs
    one device steps in one call (``num_envs / num_devices`` x sweep members); ``num_threads``:
    XLA's CPU pool size (default ``available_cpus()``); ``remedy``: how the reader gets a
    one-thread pool (the CLI's flag by default)."""
    dofs = getattr(getattr(env, "sys", None), "nv", None)
    threads = available_cpus() if num_threads is None else num_threads
    if platform != "cpu" or threads <= 1 or not isinstance(dofs, int) or dofs < 1:
        return None
    split = lapack_split_batch(dofs)
    if split is None or envs_per_call < split:
        return None
    return (
        f"warning: on the CPU, {envs_per_call} envs per jitted call of a {dofs}-dof MJX model "
        f"(split size {split}) makes jaxlib's batched Cholesky wait on XLA's {threads}-thread "
        f"pool, which can deadlock (the run stops at 0% CPU with no error; rcpo_jax/host/cpu.py). "
        f"If progress stops, rerun with {remedy} or fewer than {split} envs per call."
    )


def trainer_deadlock_warning(trainer, members: int = 1, remedy: str = "--cpu-threads 1 (one core)") -> Optional[str]:
    """``lapack_deadlock_warning`` for a built ``Trainer`` on the current backend: its envs per
    device (``num_envs`` over its mesh), times ``members`` runs vmapped into the same call (a
    sweep's). ``None`` for ``trainer=None`` (nothing built to judge)."""
    if trainer is None:
        return None
    import jax

    devices = trainer.mesh.size if trainer.mesh is not None else 1
    return lapack_deadlock_warning(
        trainer.env, trainer.config.num_envs // devices * members, jax.default_backend(), remedy=remedy
    )


LIBRARY_REMEDY = "rcpo_jax.host.cpu.limit_cpu_threads(1) before JAX's first computation (one core)"
"""The one-thread pool as a library user gets it (the CLI's users pass ``--cpu-threads 1``)."""


def warn_library_user(trainer, stacklevel: int = 2) -> None:
    """Warns (``RuntimeWarning``) where ``trainer_deadlock_warning`` finds the trainer's envs per
    device at jaxlib's LAPACK deadlock batch, naming the library's remedy: what
    ``rcpo_jax.make_train`` says to a user who trains without the CLI (whose header says it)."""
    warning = trainer_deadlock_warning(trainer, remedy=LIBRARY_REMEDY)
    if warning:
        warnings.warn(warning + " Seeds vmapped together count together.", RuntimeWarning, stacklevel=stacklevel + 1)
