"""Several processes (hosts) as one JAX program: ``jax.distributed.initialize`` at the CLI's edge.

One process per host (or per GPU group); every process runs the same command with its own
``--process-id``::

    # host 0 (also the coordinator)             # host 1
    hvla lm train ... --coordinator-address host0:1234 --num-processes 2 --process-id 0
    hvla lm train ... --coordinator-address host0:1234 --num-processes 2 --process-id 1

After :func:`initialize`, ``jax.devices()`` lists the devices of every process, and the
training loops build their meshes over all of them. The work directory must be one shared
folder (orbax writes each checkpoint from all processes together). On a cluster that JAX
recognises (SLURM, Open MPI, Kubernetes, ...) ``--num-processes`` and ``--process-id`` may be
left out: :func:`jax.distributed.initialize` finds them itself.
"""

from __future__ import annotations

import os

ENV = {
    "coordinator_address": "HVLA_COORDINATOR_ADDRESS",
    "num_processes": "HVLA_NUM_PROCESSES",
    "process_id": "HVLA_PROCESS_ID",
}


def add_args(parser) -> None:
    """The three launch flags (each may also come from its HVLA_* environment variable)."""
    g = parser.add_argument_group("several processes (jax.distributed)")
    g.add_argument(
        "--coordinator-address",
        default=None,
        help="HOST:PORT of process 0; turns on jax.distributed (env HVLA_COORDINATOR_ADDRESS)",
    )
    g.add_argument("--num-processes", type=int, default=None, help="env HVLA_NUM_PROCESSES")
    g.add_argument("--process-id", type=int, default=None, help="env HVLA_PROCESS_ID")


def initialize(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> bool:
    """Join a multi-process JAX program when a coordinator is given (argument or environment).

    Returns True when it did. Must run before anything touches a JAX device. On CPU, the
    processes' collectives go through gloo (JAX's CPU backend has no other cross-process
    transport).
    """
    coordinator_address = coordinator_address or os.environ.get(ENV["coordinator_address"])
    if num_processes is None and os.environ.get(ENV["num_processes"]):
        num_processes = _env_int("num_processes")
    if process_id is None and os.environ.get(ENV["process_id"]):
        process_id = _env_int("process_id")
    if coordinator_address is None:
        if num_processes not in (None, 1) or process_id not in (None, 0):
            raise ValueError(
                "--num-processes / --process-id need --coordinator-address HOST:PORT "
                f"(or {ENV['coordinator_address']})"
            )
        return False
    host, _, port = coordinator_address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(
            f"--coordinator-address {coordinator_address!r}: expected HOST:PORT, e.g. node0:1234"
        )
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num-processes {num_processes}: expected at least 1")
    if process_id is not None and num_processes is not None and not 0 <= process_id < num_processes:
        raise ValueError(
            f"--process-id {process_id}: expected 0 <= id < --num-processes ({num_processes})"
        )
    import jax

    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except (AttributeError, ValueError):  # a JAX without the option: its default then
        pass
    jax.distributed.initialize(
        coordinator_address=coordinator_address,
        num_processes=num_processes,
        process_id=process_id,
    )
    return True


def from_args(args) -> bool:
    return initialize(
        getattr(args, "coordinator_address", None),
        getattr(args, "num_processes", None),
        getattr(args, "process_id", None),
    )


def is_primary() -> bool:
    """Process 0 (the only one when not distributed): the one that logs and writes side files."""
    import jax

    return jax.process_index() == 0


def _env_int(key: str) -> int:
    name = ENV[key]
    try:
        return int(os.environ[name])
    except ValueError:
        raise ValueError(f"{name}={os.environ[name]!r}: expected an integer") from None
