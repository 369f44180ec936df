"""Sweeps across processes: `jax.distributed` for runs on several hosts (or several processes
on one host).

`initialize` joins this process to a multi-process JAX run. Afterwards ``jax.devices()`` lists
the devices of every process, and `sweep` (hence `walk_cells`, `sweep_states`, `basin`) splits
its cells over all of them and returns the full result in every process (module docstring of
`sweep`, "Multi-host"). Where the settings come from, first match wins:

1. the arguments ``coordinator`` ("HOST:PORT" of process 0), ``num_processes``, ``process_id``
   (all three, or none);
2. the environment variables ``BTSLIP_COORDINATOR``, ``BTSLIP_NUM_PROCESSES``,
   ``BTSLIP_PROCESS_ID`` (all three, or none);
3. a cluster launch that JAX detects by itself: a SLURM step (``srun``) or an Open MPI job
   (``mpirun``) of more than one task; JAX reads the coordinator, process count and id from
   the launcher's environment. ``BTSLIP_DISTRIBUTED=0`` turns this detection off.

Otherwise nothing happens: a plain single-process run is untouched. So is a run of one process
(``num_processes == 1``).

It must run before JAX starts its backend: before the first computation, ``jax.devices()``
and `devices.use_all_cores` (which asks JAX for its device count). Call `use_all_cores` (or set
``XLA_FLAGS=--xla_force_host_platform_device_count=N``) after it: each process may have several
CPU devices, and processes sharing a machine should share its cores. On CPU, the processes
exchange data through gloo (TCP), JAX's default CPU collectives; `initialize` sets
``jax_cpu_collectives_implementation`` to "gloo" if it was unset.
"""

from __future__ import annotations

import contextlib
import os
import sys

import jax
import numpy as np

ENV_COORDINATOR = "BTSLIP_COORDINATOR"
ENV_NUM_PROCESSES = "BTSLIP_NUM_PROCESSES"
ENV_PROCESS_ID = "BTSLIP_PROCESS_ID"
ENV_DETECT = "BTSLIP_DISTRIBUTED"

_SLURM = ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID",
          "SLURM_LOCALID")  # what JAX's SLURM detection reads
_OMPI = "OMPI_MCA_orte_hnp_uri"  # set by Open MPI's mpirun / mpiexec (what JAX reads)


def _int(text, name):
    try:
        return int(text)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an integer, got {text!r}") from None


def detect_cluster(environ=None) -> str | None:
    """"slurm" or "ompi" when this process is one of several tasks of a cluster launch that
    JAX's ``jax.distributed.initialize()`` detects; else None."""
    env = os.environ if environ is None else environ
    if env.get(ENV_DETECT, "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    if all(k in env for k in _SLURM):
        tasks = env.get("SLURM_STEP_NUM_TASKS", env["SLURM_NTASKS"])
        if tasks.isdigit() and int(tasks) > 1:
            return "slurm"
    if _OMPI in env:
        size = env.get("OMPI_COMM_WORLD_SIZE", "")
        if size.isdigit() and int(size) > 1:
            return "ompi"
    return None


def settings(coordinator=None, num_processes=None, process_id=None, environ=None):
    """What `initialize` would do, without doing it: None (a single process), "slurm" or
    "ompi" (JAX detects the cluster), or (coordinator, num_processes, process_id). Raises
    ValueError for incomplete or inconsistent settings."""
    env = os.environ if environ is None else environ
    given = (coordinator, num_processes, process_id)
    source = "initialize"
    names = ("coordinator", "num_processes", "process_id")
    if all(v is None for v in given):
        given = tuple(env.get(k) for k in (ENV_COORDINATOR, ENV_NUM_PROCESSES, ENV_PROCESS_ID))
        given = tuple(None if v is None or not v.strip() else v.strip() for v in given)
        source, names = "environment", (ENV_COORDINATOR, ENV_NUM_PROCESSES, ENV_PROCESS_ID)
        if all(v is None for v in given):
            return detect_cluster(env)
    missing = [n for n, v in zip(names, given, strict=True) if v is None]
    if missing:
        raise ValueError(f"{source}: a multi-process run needs the coordinator (HOST:PORT), "
                         f"the number of processes and the process id; missing "
                         f"{', '.join(missing)}")
    coordinator, n, i = given
    n, i = _int(n, names[1]), _int(i, names[2])
    if n < 1:
        raise ValueError(f"{names[1]} must be >= 1, got {n}")
    if not 0 <= i < n:
        raise ValueError(f"{names[2]} must be in [0, {names[1]}) = [0, {n}), got {i}")
    coordinator = check_coordinator(coordinator, names[0])
    return None if n == 1 else (coordinator, n, i)


def check_coordinator(text, name="coordinator") -> str:
    """text if it is HOST:PORT with a port in 1..65535, else ValueError naming `name`."""
    host, sep, port = str(text).rpartition(":")
    if not (sep and host and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"{name} must be HOST:PORT (port 1..65535), got {text!r}")
    return str(text)


def initialize(coordinator=None, num_processes=None, process_id=None, *,
               initialization_timeout=300) -> bool:
    """Join a multi-process JAX run (module docstring: where the settings come from). Returns
    True if this process is now one of several (already so: checked against the settings),
    False for a single-process run. Raises ValueError for incomplete or inconsistent
    settings and RuntimeError if JAX has already started its backend.

    initialization_timeout: seconds to wait for every process to connect.
    """
    how = settings(coordinator, num_processes, process_id)
    if jax.distributed.is_initialized():
        if isinstance(how, tuple) and (jax.process_count(), jax.process_index()) != how[1:]:
            raise ValueError(f"initialize: already running as process {jax.process_index()} "
                             f"of {jax.process_count()}, not {how[2]} of {how[1]}")
        return True
    if how is None:
        return False
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        raise RuntimeError("distributed.initialize must run before JAX starts: before any "
                           "computation, jax.devices() and use_all_cores()")
    if jax.config.jax_cpu_collectives_implementation is None:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if isinstance(how, tuple):
        jax.distributed.initialize(*how, initialization_timeout=initialization_timeout)
    else:  # JAX reads the cluster's environment itself
        jax.distributed.initialize(cluster_detection_method=how,
                                   initialization_timeout=initialization_timeout)
    return True


def process_index() -> int:
    """This process's index (0 in a single-process run), without starting JAX's backend."""
    if not jax.distributed.is_initialized():
        return 0
    from jax._src import distributed

    pid = getattr(distributed.global_state, "process_id", None)
    return jax.process_index() if pid is None else int(pid)


def is_main_process() -> bool:
    """True in process 0 (the one that writes files and prints results), and in a
    single-process run."""
    return process_index() == 0


def process_gather(x) -> np.ndarray:
    """The host array x (same shape and dtype in every process) of every process, stacked:
    ``[P, ...]`` in process order (``x[None]`` in a single process). A collective: every
    process must call it."""
    x = np.asarray(x)
    if jax.process_count() == 1:
        return x[None]
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=False))


@contextlib.contextmanager
def stdout_to_stderr(enabled=True):
    """Send everything written to file descriptor 1 (native code included) to stderr until
    the block ends. gloo prints a line to stdout when the processes connect; the command
    line keeps its stdout for the result."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
