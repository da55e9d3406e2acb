"""Sweeps over several processes and hosts: JAX's multi-process runtime, nothing home-made.

:func:`initialize` joins this process to the others through ``jax.distributed.initialize``
(auto-detected under SLURM and Open MPI, or an explicit coordinator ``HOST:PORT``, process
count and id). After it, ``jax.devices()`` holds every process's devices,
:func:`jexo.sim.batch.device_mesh` spans them and :func:`jexo.sim.sweep.run_sweep` gives each
process its share of every chunk: it builds and places only its own conditions
(``jax.make_array_from_process_local_data``), every device runs the same per-device program
(on CPU the processes gather the results with JAX's gloo collectives) and process 0 alone
writes the table.
"""

from __future__ import annotations

import os
import socket
import sys
import time

from jexo.errors import DistributedError

JOIN_TIMEOUT_S = 300  # jax's own default: how long a process waits for the others


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, *, timeout_s: int = JOIN_TIMEOUT_S) -> None:
    """Join the distributed run (before anything else touches jax's backends).

    With no ``coordinator`` the cluster is auto-detected (SLURM, Open MPI); otherwise all
    three arguments are needed. A process that cannot join within ``timeout_s`` raises
    :class:`jexo.errors.DistributedError` naming the coordinator.
    """
    import jax

    if coordinator is not None and (num_processes is None or process_id is None):
        raise DistributedError(f"--coordinator {coordinator} needs --num-processes and "
                               "--process-id")
    if coordinator is None and (num_processes is not None or process_id is not None):
        raise DistributedError("--num-processes and --process-id need --coordinator "
                               "HOST:PORT (or neither, to auto-detect SLURM / Open MPI)")
    if process_id is not None and not 0 <= process_id < num_processes:
        raise DistributedError(f"--process-id {process_id} is not in 0..{num_processes - 1}")
    where = coordinator or _detected_coordinator()
    if coordinator is not None and process_id != 0:
        _wait_for_coordinator(coordinator, timeout_s, f"process {process_id} of {num_processes}")
    elif coordinator is not None:
        print(f"[process 0/{num_processes}] coordinator at {coordinator}: waiting up to "
              f"{timeout_s} s for {num_processes - 1} more process(es)", file=sys.stderr,
              flush=True)
    try:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id, initialization_timeout=timeout_s)
    except Exception as err:  # jax raises RuntimeError / XlaRuntimeError / ValueError
        who = "" if process_id is None else f"process {process_id} of {num_processes} "
        raise DistributedError(
            f"{who}could not join the distributed run at coordinator {where} within "
            f"{timeout_s} s: is process 0 running there, and do all processes agree on the "
            f"address and the process count? ({type(err).__name__}: "
            f"{str(err).splitlines()[0] if str(err) else ''})") from err


def _wait_for_coordinator(address: str, timeout_s: float, who: str) -> None:
    """Raise DistributedError unless ``HOST:PORT`` accepts a TCP connection within timeout_s.

    jax's own client aborts the whole process (a fatal log, no exception) when the
    coordinator never answers; this check fails first, with a message that names it.
    """
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise DistributedError(f"--coordinator {address!r} is not HOST:PORT")
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=1.0):
                return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise DistributedError(
                    f"{who} could not join the distributed run at coordinator {address} "
                    f"within {timeout_s} s: nothing answers there ({err.strerror or err}); is "
                    "process 0 running there, and do all processes agree on the address?"
                ) from None
            time.sleep(0.5)


_READ_ALONE = """
import pickle, sys
import jax, numpy as np
from jexo.errors import JexoError
from jexo.models.artefact import load_artefact
try:
    params, meta = load_artefact(sys.argv[1])
except JexoError as err:
    sys.exit(str(err))
sys.stdout.buffer.write(pickle.dumps((jax.tree.map(np.asarray, params), meta)))
"""


def read_artefact(run_dir: str):
    """``load_artefact(run_dir)`` for a process of a distributed run, as numpy.

    The artefact's reader (orbax) treats a multi-process run as one checkpoint sharded over
    every process and refuses a controller saved by one process ("topology mismatch"); every
    process reads its own copy in a single-process Python (a second or two) instead.
    """
    import pickle
    import subprocess

    env = dict(os.environ, JAX_PLATFORMS="cpu")
    done = subprocess.run([sys.executable, "-c", _READ_ALONE, str(run_dir)], env=env,
                          capture_output=True)
    if done.returncode:
        message = done.stderr.decode(errors="replace").strip().splitlines()
        from jexo.errors import CheckpointError

        raise CheckpointError(message[-1] if message else f"cannot read {run_dir}")
    return pickle.loads(done.stdout)  # noqa: S301 - our own child's output


def barrier(name: str, timeout_s: int = JOIN_TIMEOUT_S) -> None:
    """Wait until every process reaches ``name`` (no-op in a single process).

    The coordinator's barrier, not a collective: JAX's CPU collectives (gloo) give the
    processes 30 s to meet at a collective's first use, and processes compile and roll out
    at their own pace, so each gather is preceded by one of these (:func:`together`).
    """
    import jax

    if jax.process_count() == 1:
        return
    from jax._src import distributed as jax_distributed  # the client of initialize()

    global _barriers
    _barriers += 1
    jax_distributed.global_state.client.wait_at_barrier(f"jexo:{name}:{_barriers}",
                                                        timeout_in_ms=timeout_s * 1000)


_barriers = 0
GLOO_MEETING_S = 30  # how long gloo waits for every process at a collective's first use


def together(name: str, fn, *args, attempts: int = 3, timeout_s: int = JOIN_TIMEOUT_S):
    """``fn(*args)`` where it holds a cross-process collective: every process first meets at
    a :func:`barrier`, and a collective that gloo gave up on (its processes arrived more than
    :data:`GLOO_MEETING_S` apart: one was still compiling it) runs again, now compiled.

    The same on every process; a single process just calls ``fn``.
    """
    import jax

    if jax.process_count() == 1:
        return fn(*args)
    for attempt in range(attempts):
        barrier(f"{name} ({attempt})", timeout_s)
        try:
            return fn(*args)
        except Exception as err:  # XlaRuntimeError, or wrapped (CheckpointError)
            if "gloo" not in str(err).lower() or attempt + 1 == attempts:
                raise
            print(f"[process {jax.process_index()}/{jax.process_count()}] {name}: the "
                  f"processes did not meet within {GLOO_MEETING_S} s; again", file=sys.stderr,
                  flush=True)
    raise AssertionError("unreachable")


def _detected_coordinator() -> str:
    """What auto-detection will use, for error messages."""
    if "SLURM_JOB_ID" in os.environ:
        return f"(SLURM job {os.environ['SLURM_JOB_ID']}: the first node, auto-detected)"
    if "OMPI_MCA_orte_hnp_uri" in os.environ or "OMPI_COMM_WORLD_SIZE" in os.environ:
        return "(Open MPI: auto-detected)"
    return "(none given and no SLURM / Open MPI environment found)"


def is_main_process() -> bool:
    """Process 0: the one that writes tables, plots and JSON."""
    import jax

    return jax.process_index() == 0
