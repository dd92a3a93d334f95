"""Several processes (hosts) as one JAX program: ``jax.distributed``, started from options
(the command-line flags for them are :func:`wmrjax.cli.flags.add_distributed_arguments`).

Every process runs the same command with the same options plus its own ``--process-id``
(or ``WMRJAX_PROCESS_ID``)::

    # host 0 (also the coordinator)            # host 1
    python -m tuning.montecarlo ... \\          python -m tuning.montecarlo ... \\
        --coordinator host0:1234 \\                 --coordinator host0:1234 \\
        --num-processes 2 --process-id 0            --num-processes 2 --process-id 1

Environment variables ``WMRJAX_COORDINATOR``, ``WMRJAX_NUM_PROCESSES`` and
``WMRJAX_PROCESS_ID`` stand in for the options (an option given on the command line
wins). ``--coordinator auto`` lets JAX detect the cluster (SLURM, Open MPI, TPU pods,
...; :func:`jax.distributed.initialize` without arguments). Without a coordinator
nothing is initialised: one process, its local devices.

After :func:`initialize`, ``jax.devices()`` lists the devices of every process, and
:func:`wmrjax.runtime.sharding.ensemble_mesh` spans them all. Only process 0 writes files and
prints results (:func:`is_writer`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

__all__ = [
    "ENV",
    "DistributedOptions",
    "initialize",
    "is_writer",
    "resolve",
]

#: Environment variables read when the option is not on the command line.
ENV = {"coordinator": "WMRJAX_COORDINATOR", "num_processes": "WMRJAX_NUM_PROCESSES",
       "process_id": "WMRJAX_PROCESS_ID"}


@dataclasses.dataclass(frozen=True)
class DistributedOptions:
    """Validated options of :func:`jax.distributed.initialize` (all None: one process)."""

    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None

    @property
    def enabled(self) -> bool:
        return self.coordinator is not None


def _env_int(name: str, environ: Mapping[str, str]) -> int | None:
    text = environ.get(name)
    if text is None or not text.strip():
        return None
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"${name}={text!r} is not an integer") from None


def resolve(coordinator: str | None = None, num_processes: int | None = None,
            process_id: int | None = None, environ: Mapping[str, str] | None = None
            ) -> DistributedOptions:
    """Options (or, where None, the :data:`ENV` variables), checked; pure Python.

    ``HOST:PORT`` needs ``num_processes >= 1`` and ``0 <= process_id < num_processes``;
    ``auto`` takes them from the cluster unless given. Process options without a
    coordinator are an error. Raises ``ValueError`` naming the option.
    """
    env = os.environ if environ is None else environ
    if coordinator is None:
        coordinator = (env.get(ENV["coordinator"]) or "").strip() or None
    if num_processes is None:
        num_processes = _env_int(ENV["num_processes"], env)
    if process_id is None:
        process_id = _env_int(ENV["process_id"], env)
    if coordinator is None:
        if (num_processes is not None and num_processes != 1) or process_id not in (None, 0):
            raise ValueError("--num-processes/--process-id need --coordinator HOST:PORT (or "
                             f"${ENV['coordinator']})")
        return DistributedOptions()
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num-processes={num_processes} is not allowed; allowed: an "
                         "integer >= 1")
    if process_id is not None and process_id < 0:
        raise ValueError(f"--process-id={process_id} is not allowed; allowed: an integer >= 0")
    if coordinator == "auto":
        return DistributedOptions("auto", num_processes, process_id)
    host, sep, port = coordinator.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"--coordinator={coordinator!r} is not allowed; allowed: HOST:PORT "
                         "(port 1..65535) or auto")
    if num_processes is None or process_id is None:
        raise ValueError(f"--coordinator {coordinator} needs --num-processes and --process-id "
                         f"(or ${ENV['num_processes']} and ${ENV['process_id']})")
    if process_id >= num_processes:
        raise ValueError(f"--process-id={process_id} is not allowed; allowed: 0 .. "
                         f"{num_processes - 1} (--num-processes={num_processes})")
    return DistributedOptions(coordinator, num_processes, process_id)


def initialize(options: DistributedOptions) -> bool:
    """Start ``jax.distributed`` if ``options`` ask for it (before any JAX computation);
    returns whether this is a multi-process run. Idempotent."""
    if not options.enabled:
        return False
    import jax

    if jax.distributed.is_initialized():
        return True
    kwargs: dict[str, Any] = {}
    if options.coordinator != "auto":
        kwargs["coordinator_address"] = options.coordinator
    if options.num_processes is not None:
        kwargs["num_processes"] = options.num_processes
    if options.process_id is not None:
        kwargs["process_id"] = options.process_id
    jax.distributed.initialize(**kwargs)
    return True


def is_writer() -> bool:
    """True in the process that writes results and prints (process 0; the only one when
    ``jax.distributed`` is not initialised)."""
    import jax

    return jax.process_index() == 0
