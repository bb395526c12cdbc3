"""One study split over several processes, on one host or many (`jax.distributed`).

The processes join one group (`join`) before JAX computes anything; each
then filters its share of the study's chunks into the shared output folder,
they meet at a `barrier`, `leave` the group, and process 0 alone assembles
the results (see `jaxslam.cli`). Joining either takes the coordinator
HOST:PORT, the process count P and this process's index I explicitly, or
leaves them to what `jax.distributed.initialize` detects in the environment
of the launcher: SLURM (`srun`: SLURM_JOB_ID, SLURM_STEP_NODELIST,
SLURM_NTASKS, SLURM_PROCID, SLURM_LOCALID; the coordinator is the first node
of the step on port 61440 + job id mod 4096, or JAX_COORDINATOR_PORT), Open
MPI (`mpirun`: OMPI_MCA_orte_hnp_uri, OMPI_COMM_WORLD_SIZE,
OMPI_COMM_WORLD_RANK), Cloud TPU and Kubernetes jobs;
JAX_COORDINATOR_ADDRESS, when set, names the coordinator.

Failures end the processes rather than leave them waiting: a process other
than 0 that cannot reach the coordinator within the timeout stops with a
one-line error; a process 0 whose peers do not all connect within it, and
every process of a group one of whose members died (it stops sending
heartbeats: JAX notices within 100 s), are stopped by JAX itself (a
"DEADLINE_EXCEEDED" or "unhealthy tasks" message and exit status 134).
"""

from __future__ import annotations

import socket
import time
from typing import Callable, NamedTuple

import jax

BARRIER_TIMEOUT_S = 24 * 3600
"""How long a process waits at a barrier for the slowest one [s] (a dead one is noticed sooner, by its missing heartbeats)."""


class ProcessGroup(NamedTuple):
    """This process's place in the group: index I in 0..count-1 of `count` processes."""

    index: int
    count: int


SINGLE = ProcessGroup(0, 1)
"""A study run by one process alone."""


def parse_coordinator(address: str) -> tuple[str, int]:
    """(host, port) of "HOST:PORT" (an IPv6 host in brackets, "[::1]:1234"); a one-line ValueError otherwise."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--coordinator must be HOST:PORT with a port in 1..65535, got {address!r}")
    return host.strip("[]"), int(port)


def _wait_for_coordinator(host: str, port: int, timeout_s: float) -> None:
    """Return once the coordinator accepts TCP connections; a one-line OSError after `timeout_s` seconds of trying."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=max(0.1, min(5.0, deadline - time.monotonic()))):
                return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise OSError(f"cannot reach the coordinator {host}:{port} within {timeout_s:g} s ({err.strerror or err}); is process 0 running there?") from None
            time.sleep(0.2)


def join(
    coordinator: str | None, num_processes: int | None, process_id: int | None, *, detect: bool = False, timeout_s: int = 300, announce: Callable[[str], None] | None = None
) -> ProcessGroup:
    """Join the group of processes of one study (`jax.distributed.initialize`), before any JAX computation.

    coordinator "HOST:PORT" (process 0's host; it listens on PORT),
    num_processes P, process_id I in 0..P-1: given together; or `detect`,
    which takes whatever of them is not given from the launcher's
    environment (see the module docstring). With neither (or P = 1 and
    no coordinator) the study runs alone: `SINGLE`, and nothing is
    started. timeout_s [s]: how long the processes wait for each other
    to connect, and at the end for each other to leave. Inconsistent
    options are one-line ValueErrors. announce: called with a line saying
    what this process waits for, once the options are checked.
    """
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num-processes must be positive, got {num_processes}")
    if process_id is not None and process_id < 0:
        raise ValueError(f"--process-id must be at least 0, got {process_id}")
    if process_id is not None and num_processes is not None and process_id >= num_processes:
        raise ValueError(f"--process-id must be in 0..{num_processes - 1} for --num-processes {num_processes}, got {process_id}")
    if timeout_s < 1:
        raise ValueError(f"--coordinator-timeout must be at least 1 s, got {timeout_s}")
    if not detect:
        if coordinator is None and (num_processes or 1) == 1 and not process_id:
            return SINGLE
        if coordinator is None or num_processes is None or process_id is None:
            raise ValueError("give --coordinator HOST:PORT, --num-processes P and --process-id I together (or --distributed under a launcher such as SLURM's srun)")
    address = parse_coordinator(coordinator) if coordinator is not None else None
    if announce is not None:
        who = f"process {process_id} of {num_processes}" if num_processes is not None and process_id is not None else "this process"
        announce(f"{who} joining the study's processes at {coordinator or 'the coordinator the launcher names'} (waiting up to {timeout_s} s for all of them)")
    if address is not None and process_id:
        _wait_for_coordinator(*address, timeout_s)
    try:
        jax.distributed.initialize(
            coordinator_address=coordinator,
            num_processes=num_processes,
            process_id=process_id,
            initialization_timeout=timeout_s,
            shutdown_timeout_seconds=timeout_s,
        )
    except ValueError as err:
        raise ValueError(f"--distributed: {err} No launcher was detected (SLURM, Open MPI, ...): give --coordinator, --num-processes and --process-id") from None
    except RuntimeError as err:  # joined already, or JAX computed before
        raise ValueError(f"cannot join the processes of the study: {err}") from None
    return ProcessGroup(jax.process_index(), jax.process_count())


def barrier(group: ProcessGroup, name: str) -> None:
    """Wait until every process of `group` has reached the barrier `name` (nothing for a single process)."""
    if group.count > 1:
        # the coordination service's barrier: the public multihost_utils.sync_global_devices goes
        # through the CPU collectives, which give up after 30 s, too soon for processes that finish
        # their shares minutes apart
        from jax._src.distributed import global_state

        global_state.client.wait_at_barrier(name, BARRIER_TIMEOUT_S * 1000)


def leave(group: ProcessGroup) -> None:
    """Leave the group (every process waits for all to leave); JAX then computes on this process's devices alone."""
    if group.count > 1:
        jax.distributed.shutdown()
