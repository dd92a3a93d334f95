"""The ensemble axis ("runs") sharded over every device, and over every process.

A Monte-Carlo ensemble or a tuning batch is a leading axis of independent runs. This
module lays that axis out over a 1-D :class:`jax.sharding.Mesh` named ``"runs"`` and hands
the results back to the host; :mod:`jax` does the distribution (``shard_map`` runs the
single-device program on each device's slice), nothing here schedules work.

* :func:`ensemble_mesh` -- the mesh over ``jax.devices()`` (every device of every process
  when :mod:`jax.distributed` is initialised; see :mod:`wmrjax.runtime.distributed`), or the first
  ``devices`` of them. Any backend: CPU, GPU or TPU, whatever JAX sees.
* :func:`pad_to_multiple`, :func:`pad_rows` -- a run count rounded up to a multiple of
  the device count, and a (n, ...) array padded with copies of its last row (a padded run
  is a valid duplicate; callers drop or mask it before any statistic).
* :func:`shard_runs` -- a host (n, ...) array placed with ``NamedSharding(mesh, P("runs"))``:
  device ``d`` holds rows ``d n/D .. (d+1) n/D - 1``; each process supplies only the
  shards of its own devices.
* :func:`replicate` -- a pytree placed whole on every device of the mesh.
* :func:`to_host` -- a (possibly sharded, possibly multi-process) result as NumPy on every
  process (``process_allgather`` when some shards live in another process).
* :func:`runs_sharded` -- wrap a per-slice function in ``jax.shard_map`` over the runs axis.
* :func:`cpu_device_per_core` -- on a CPU, one XLA device per core (the command-line
  programs call it at start-up): XLA-CPU runs the closed loop's small per-step kernels on
  one thread, so a chunk split over one device per core uses every core.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

__all__ = [
    "AXIS",
    "cpu_device_per_core",
    "device_summary",
    "ensemble_mesh",
    "pad_rows",
    "pad_to_multiple",
    "replicate",
    "runs_sharded",
    "shard_runs",
    "shard_shapes",
    "to_host",
]

#: Name of the mesh axis the runs are split along.
AXIS = "runs"


def _device_text() -> str:
    kinds: dict[str, int] = {}
    for d in jax.devices():
        kinds[d.platform] = kinds.get(d.platform, 0) + 1
    per = ", ".join(f"{v} {k}" for k, v in kinds.items())
    procs = jax.process_count()
    return per + (f" over {procs} processes" if procs > 1 else "")


def ensemble_mesh(devices: int | None = None, *, option: str = "devices") -> Mesh:
    """A 1-D mesh (axis :data:`AXIS`) over all devices JAX sees, or ``devices`` of them.

    ``devices=None`` takes every device of every process. With one process, ``devices=N``
    takes the first ``N`` of ``jax.devices()``. With several processes, ``N`` must be a
    multiple of the process count and each process contributes its first
    ``N / process_count`` local devices (every process then computes its share). Raises
    ``ValueError`` naming ``option`` for a count outside ``1 .. jax.device_count()``.
    """
    available = jax.device_count()
    procs = jax.process_count()
    if devices is None:
        n = available
    else:
        if isinstance(devices, bool) or not isinstance(devices, (int, np.integer)):
            raise ValueError(f"{option}={devices!r} is not an integer; allowed: an integer "
                             f"from 1 to {available}")
        n = int(devices)
        if not 1 <= n <= available:
            raise ValueError(f"{option}={n} is not allowed; allowed: an integer from 1 to "
                             f"{available} (the devices JAX sees: {_device_text()})")
        if procs > 1 and n % procs:
            raise ValueError(f"{option}={n} is not allowed with {procs} processes; allowed: "
                             f"a multiple of {procs} up to {available} (each process "
                             "contributes the same number of devices)")
    per = n // procs
    chosen = []
    for p in range(procs):
        local = sorted((d for d in jax.devices() if d.process_index == p), key=lambda d: d.id)
        chosen += local[:per]
    return Mesh(np.array(chosen, dtype=object), (AXIS,))


def pad_to_multiple(n: int, k: int) -> int:
    """The smallest multiple of ``k`` that is >= ``n`` (``n, k >= 1``)."""
    if n < 1 or k < 1:
        raise ValueError(f"pad_to_multiple needs n >= 1 and k >= 1, got n={n}, k={k}")
    return -(-int(n) // int(k)) * int(k)


def pad_rows(x: Any, m: int) -> Any:
    """``x`` (n, ...) padded to ``m`` rows with copies of its last row (NumPy in, NumPy out;
    a traced array in, a traced array out). ``m == n`` returns ``x`` itself."""
    n = int(x.shape[0])
    if m < n:
        raise ValueError(f"pad_rows: cannot pad {n} rows to {m}")
    if m == n:
        return x
    if isinstance(x, np.ndarray):
        return np.concatenate([x, np.repeat(x[-1:], m - n, axis=0)])
    import jax.numpy as jnp

    return jnp.concatenate([x, jnp.repeat(x[-1:], m - n, axis=0)])


def shard_runs(x: Any, mesh: Mesh) -> jax.Array:
    """Place the host array ``x`` (n, ...) with rows split over the mesh (``n`` a multiple
    of ``mesh.size``). Every process passes the same ``x``; each supplies only the shards
    of its own devices (``jax.make_array_from_callback``), so this works with one or many
    processes, on any backend."""
    x = np.asarray(x)
    if x.shape[0] % mesh.size:
        raise ValueError(f"shard_runs: {x.shape[0]} rows do not split over {mesh.size} "
                         "devices; pad them first (pad_rows)")
    sharding = NamedSharding(mesh, P(AXIS))
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def replicate(tree: Any, mesh: Mesh) -> Any:
    """Every array leaf of ``tree`` placed whole on every device of ``mesh``.

    One process: ``jax.device_put`` (weak types kept). Several processes: each leaf goes
    through ``jax.make_array_from_callback`` from its host value (the same on every
    process), since a process can only fill its own devices."""
    sharding = NamedSharding(mesh, P())
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    def place(leaf: Any) -> Any:
        if isinstance(leaf, jax.Array) and leaf.sharding == sharding:
            return leaf
        value = np.asarray(leaf)
        return jax.make_array_from_callback(value.shape, sharding, lambda idx: value[idx])

    return jax.tree_util.tree_map(place, tree)


def to_host(tree: Any) -> Any:
    """Every leaf of ``tree`` as a NumPy array holding the *global* value, on every process.

    Arrays whose shards all live in this process are copied directly; otherwise the
    shards of the other processes are gathered (``multihost_utils.process_allgather``, a
    collective: every process must call this)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    remote = [i for i, x in enumerate(leaves) if isinstance(x, jax.Array)
              and not x.is_fully_addressable and not x.is_fully_replicated]
    out = [np.asarray(x) if i not in remote else None for i, x in enumerate(leaves)]
    if remote:
        from jax.experimental import multihost_utils

        got = multihost_utils.process_allgather([leaves[i] for i in remote], tiled=True)
        for i, g in zip(remote, got):
            out[i] = np.asarray(g)
    return jax.tree_util.tree_unflatten(treedef, out)


def shard_shapes(x: jax.Array) -> list[tuple[int, tuple[int, ...]]]:
    """``(device id, shard shape)`` of each shard of ``x`` held by this process (for
    checking that the work really is split)."""
    return [(int(s.device.id), tuple(s.data.shape)) for s in x.addressable_shards]


def runs_sharded(fn: Callable[..., Any], mesh: Mesh, in_specs: tuple[Any, ...],
                 out_specs: Any) -> Callable[..., Any]:
    """``jax.shard_map(fn)`` over ``mesh``: each device runs ``fn`` on its slice of the
    arguments whose spec is ``P("runs")`` (the others are whole on every device).

    The varying-manual-axes check is off: the closed-loop ``scan`` starts from a carry
    built from replicated values (the reference) and carries per-run values, which that
    check rejects although the program is per-device by construction. Gradients with
    respect to replicated inputs are still summed over the devices by the transpose of
    ``shard_map``.
    """
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs,
                         check_vma=False)


def device_summary(mesh: Mesh) -> dict[str, Any]:
    """What the runs were split over, for reports: device count, processes, platform."""
    devs = list(mesh.devices.flat)
    return {
        "devices": len(devs),
        "processes": len({d.process_index for d in devs}),
        "platform": sorted({d.platform for d in devs}),
        "device_kind": sorted({str(getattr(d, "device_kind", d.platform)) for d in devs}),
    }


def cpu_device_per_core(cores: int | None = None) -> int | None:
    """Ask JAX for one CPU device per core (``cores`` default: the cores this process may
    run on). Call it before JAX starts: it only sets ``jax_num_cpu_devices``.

    Why: inside the time loop every kernel works on one chunk's per-run vectors, too small
    for XLA-CPU to split over threads, so a single CPU device keeps one core busy. With a
    device per core, :func:`ensemble_mesh` spreads the runs over all of them. Only the CPU
    backend is affected (on a GPU or TPU machine ``jax.devices()`` is unchanged).

    Returns the device count it set, or ``None`` when it left things as they were: the
    user already chose (``JAX_NUM_CPU_DEVICES`` / ``jax_num_cpu_devices``, or
    ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``), or JAX's backends are
    already running (a process keeps the devices it started with).
    """
    if getattr(jax.config, "jax_num_cpu_devices", -1) != -1:
        return None
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return None
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            cores = os.cpu_count() or 1
    if cores < 1:
        raise ValueError(f"cores={cores!r} is not allowed; allowed: an integer >= 1")
    try:
        jax.config.update("jax_num_cpu_devices", int(cores))
    except RuntimeError:  # backends already initialised: keep them
        return None
    return int(cores)
