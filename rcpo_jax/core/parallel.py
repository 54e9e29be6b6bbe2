"""Data parallelism over devices and processes (``RCPOConfig.num_devices``, docs/performance.md).

The sharded trainer runs the single-device ``train_step`` inside ``shard_map`` over a 1-D
``jax.sharding.Mesh`` whose axis is ``AXIS``. The env state and the per-env episode sums are
sharded along the env axis (device d holds envs ``[d B/N, (d+1) B/N)``); everything else
(parameters, optimizer states, normaliser, lambda, RNG key, iteration) is replicated. Inside,
``DataParallel`` reduces what the devices must agree on: gradients before the optimizer update,
the normaliser statistics, the advantage normalisation, the J_C estimate and the metrics.

Multi-process (multi-host): ``initialize_distributed`` calls ``jax.distributed.initialize``; the
mesh then spans every process's devices, each process steps the envs of its own devices, and only
process 0 writes logs and files (``is_main_process``); orbax checkpoints are written
collectively (each process its shards, process 0 the metadata and the commit).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jax._src import distributed as jax_distributed  # the coordination client has no public accessor

from rcpo_jax.core.types import TrainState

AXIS = "devices"
"""Name of the mesh axis the envs and the batch are sharded along."""
SHARDED_FIELDS = ("envs",)
"""``TrainState`` fields sharded along the env axis (every leaf's leading dimension is
``num_envs``): the envs' state and their running episode sums (``types.EnvsState``)."""


def shard_map(f, mesh: Mesh, in_specs, out_specs):
    """``jax.shard_map`` (JAX >= 0.6) or ``jax.experimental.shard_map.shard_map``, without the
    replication check: the code reduces explicitly what must be replicated, and the tests check
    that replicated outputs are identical on every device."""
    if hasattr(jax, "shard_map"):
        return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    from jax.experimental.shard_map import shard_map as experimental_shard_map

    return experimental_shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


@dataclasses.dataclass(frozen=True)
class DataParallel:
    """The collectives of one ``train_step``; with ``axis_name=None`` (one device) each is the
    identity, so the single-device trainer runs no extra operation.

    Attributes:
      axis_name: the mesh axis inside ``shard_map``, or ``None``.
      num_shards: devices along it (1 without a mesh).
    """

    axis_name: Optional[str] = None
    num_shards: int = 1

    @property
    def sharded(self) -> bool:
        return self.axis_name is not None

    def mean(self, tree):
        """Mean over devices of equally sized per-device means = the mean over the global batch."""
        return tree if self.axis_name is None else jax.lax.pmean(tree, self.axis_name)

    def sum(self, tree):
        return tree if self.axis_name is None else jax.lax.psum(tree, self.axis_name)

    def shard_index(self) -> jax.Array:
        """``[]`` int32 index of this device along the axis (0 without a mesh)."""
        return jnp.zeros((), jnp.int32) if self.axis_name is None else jax.lax.axis_index(self.axis_name)

    def device_key(self, key: jax.Array) -> jax.Array:
        """A key of this device's own stream (for draws over device-local data: minibatch
        shuffles, the entropy estimate's noise); ``key`` itself on a single device or a mesh of
        one, so those runs draw exactly what the unsharded trainer draws."""
        if self.num_shards == 1:
            return key
        return jax.random.fold_in(key, self.shard_index())

    def standardize(self, x: jax.Array) -> jax.Array:
        """``(x - mean) / (std + 1e-8)`` over the global ``[N]`` batch (all devices' rows)."""
        if self.axis_name is None:
            return (x - x.mean()) / (x.std() + 1e-8)
        mean = self.mean(x.mean())
        std = jnp.sqrt(self.mean(jnp.mean(jnp.square(x - mean))))
        return (x - mean) / (std + 1e-8)


def sample_shard_rows(distribution, dist_params: jax.Array, key: jax.Array, parallel: DataParallel) -> jax.Array:
    """Raw actions for this device's ``[b, ...]`` rows of a global ``[N b, ...]`` batch.

    Each device draws the noise of the whole global batch from the shared ``key`` and keeps its
    own rows, so every env (global index) gets exactly the sample it would get in the unsharded
    run with the same global batch: the sharded rollout is the single-device rollout, and no two
    devices or processes ever share noise. The extra cost is the noise of ``N b`` rows per device
    per step (Ant: 8 actions), small next to the physics.
    """
    if not parallel.sharded:
        return distribution.sample_no_postprocessing(dist_params, key)
    rows = dist_params.shape[0]
    start = parallel.shard_index() * rows
    full = jnp.zeros((parallel.num_shards * rows,) + dist_params.shape[1:], dist_params.dtype)
    full = jax.lax.dynamic_update_slice_in_dim(full, dist_params, start, axis=0)
    raw = distribution.sample_no_postprocessing(full, key)
    return jax.lax.dynamic_slice_in_dim(raw, start, rows, axis=0)


# ----- devices, meshes and placement -----


def resolve_num_devices(num_devices: int) -> int:
    """The device count a ``num_devices`` setting means here (0: every device of every process).

    Raises:
      ValueError naming ``num_devices`` if more devices are asked for than JAX sees, or if a
      multi-process run would leave some process's devices out of the mesh.
    """
    available = jax.device_count()
    resolved = available if num_devices == 0 else num_devices
    if resolved > available:
        raise ValueError(
            f"num_devices: must be at most the {available} device(s) JAX sees here "
            f"({', '.join(sorted({d.platform for d in jax.devices()}))}), got {num_devices} "
            "(on a CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N makes N host devices)"
        )
    if jax.process_count() > 1 and resolved != available:
        raise ValueError(
            f"num_devices: must be 0 or {available} (every device of the {jax.process_count()} "
            f"processes) in a multi-process run, got {num_devices}"
        )
    return resolved


def make_mesh(num_devices: int, devices: Optional[Sequence[jax.Device]] = None) -> Mesh:
    """A 1-D mesh named ``AXIS`` over ``devices`` (default: the first ``num_devices`` of
    ``jax.devices()``, which lists every process's devices in process order)."""
    devices = list(devices) if devices is not None else jax.devices()[:num_devices]
    if len(devices) != num_devices:
        raise ValueError(f"num_devices: {num_devices}, but {len(devices)} devices were given")
    return Mesh(np.asarray(devices), (AXIS,))


def state_partition_specs() -> TrainState:
    """A ``TrainState`` of ``PartitionSpec`` prefixes: ``SHARDED_FIELDS`` split along ``AXIS``
    (their leading dimension is the env), the rest replicated."""
    specs = {f.name: PartitionSpec() for f in dataclasses.fields(TrainState)}
    for name in SHARDED_FIELDS:
        specs[name] = PartitionSpec(AXIS)
    return TrainState(**specs)


def state_shardings(mesh: Mesh, abstract_state, num_envs: int) -> Any:
    """``NamedSharding`` for every leaf of ``abstract_state`` (a ``TrainState`` of arrays or
    ``ShapeDtypeStruct``), after checking that every sharded leaf is ``[num_envs, ...]``."""
    for name in SHARDED_FIELDS:
        for path, leaf in jax.tree_util.tree_flatten_with_path(getattr(abstract_state, name))[0]:
            if not leaf.shape or leaf.shape[0] != num_envs:
                raise ValueError(
                    f"{name}{jax.tree_util.keystr(path)}: shape {tuple(leaf.shape)} is not "
                    f"[num_envs={num_envs}, ...]; the env state must be batched along its first "
                    "axis to be sharded over devices"
                )
    specs = state_partition_specs()
    return type(abstract_state)(
        **{
            f.name: jax.tree.map(
                lambda _, spec=getattr(specs, f.name): NamedSharding(mesh, spec), getattr(abstract_state, f.name)
            )
            for f in dataclasses.fields(abstract_state)
        }
    )


def replicated(mesh: Mesh) -> NamedSharding:
    """The sharding of a value every device holds whole (metrics, scalars)."""
    return NamedSharding(mesh, PartitionSpec())


# ----- processes -----


def initialize_distributed(
    coordinator_address: Optional[str] = None, num_processes: Optional[int] = None, process_id: Optional[int] = None
) -> None:
    """``jax.distributed.initialize`` for a multi-process (multi-host) run; must come before
    anything touches a JAX device. Arguments left ``None`` are detected from the cluster
    environment (SLURM, Open MPI, Kubernetes, ...) as JAX does. On CPUs it selects the gloo
    collectives, so a multi-process run also works on one machine (what the tests do)."""
    try:  # only the CPU client reads it; GPU collectives are NCCL's either way
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except (AttributeError, KeyError, ValueError):
        pass
    jax.distributed.initialize(
        coordinator_address=coordinator_address, num_processes=num_processes, process_id=process_id
    )


PROCESS_BARRIER_TIMEOUT_MS = 600_000
"""How long ``wait_for_all_processes`` waits for the slowest process."""


def wait_for_all_processes(name: str) -> None:
    """Blocks until every process of a multi-process run reaches the barrier ``name`` (a no-op in
    one process). It waits on the coordination service, not on a device collective: the first
    gloo collective of a CPU run sets up its context with a fixed 30 s wait, which fails when
    process 0 is still writing its run folder's first files (logs, plots, TensorBoard) while the
    others have reached the collective. ``name`` must be unique per call site and run."""
    if jax.process_count() == 1:
        return
    jax_distributed.global_state.client.wait_at_barrier(name, PROCESS_BARRIER_TIMEOUT_MS)


def is_main_process() -> bool:
    """Whether this process writes logs and files: process 0 (always true in one process)."""
    return jax.process_index() == 0


def host_value(x) -> np.ndarray:
    """A replicated (or single-device) array as NumPy on any process; in a multi-process run
    ``jax.device_get`` refuses arrays spanning other processes' devices, but every local shard
    of a replicated array holds the whole value."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        if not x.is_fully_replicated:
            raise ValueError("host_value: the array is sharded over other processes' devices")
        return np.asarray(x.addressable_shards[0].data)
    return np.asarray(jax.device_get(x))
