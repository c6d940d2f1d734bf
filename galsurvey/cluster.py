"""Where a run's tasks execute: a local cluster, an existing scheduler, or a batch system.

- nothing given: a :class:`distributed.LocalCluster` with one single-threaded worker
  process per core (``--workers N`` to choose), dashboard on a free port, its workers started
  with glibc allocation thresholds that reuse freed memory (:data:`WORKER_ENVIRON`);
- ``scheduler="tcp://host:port"``: a running Dask scheduler and its workers;
- ``cluster="slurm"`` or ``"pbs"``: dask-jobqueue submits ``cluster.jobs`` batch jobs, each
  running ``cluster.processes`` Dask workers of ``cores / processes`` threads each, from the
  ``cluster:`` section of the pipeline YAML.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os

import dask

from .config import ClusterConfig
from .errors import InputError

__all__ = ["BATCH_SYSTEMS", "WORKER_ENVIRON", "batch_cluster", "connect", "job_script", "local_workers", "trim_heap"]

BATCH_SYSTEMS = ("slurm", "pbs")
#: Seconds to wait for the first worker of a batch cluster or an existing scheduler.
WORKER_TIMEOUT_S = 600
#: Dask configuration for the local cluster's worker processes: glibc's allocation thresholds. Dask sets only
#: ``MALLOC_TRIM_THRESHOLD_`` (65536), which also fixes the mmap threshold at 128 KiB, so that every mid-sized array
#: the CNN and the refined fits allocate and free is a fresh ``mmap`` of zeroed pages: on 2 cores that made the
#: CNN stage 2 x slower (docs/benchmarks.md). Arrays up to 32 MiB come from the heap instead, which keeps up to
#: 64 MiB free for reuse, in at most 2 arenas per process (a bound on what the workers hold beyond their data).
WORKER_ENVIRON = {f"distributed.nanny.pre-spawn-environ.{name}": value for name, value in (
    ("MALLOC_TRIM_THRESHOLD_", 64 << 20), ("MALLOC_MMAP_THRESHOLD_", 32 << 20), ("MALLOC_ARENA_MAX", 2))}


@functools.cache
def _malloc_trim():
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


def trim_heap() -> None:
    """Give the free pages of this process's heap back to the system: glibc's ``malloc_trim(0)`` (elsewhere nothing).

    With :data:`WORKER_ENVIRON`'s thresholds freed memory stays in the heap for reuse, and a tile leaves it
    fragmented: the tile task calls this when it is done, so a worker holds only what the next tile needs. It
    locks the process's arenas while it walks them (milliseconds; the local workers run one thread each).
    """
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def _jobqueue_class(kind: str):
    if kind not in BATCH_SYSTEMS:
        raise InputError(f"cluster must be one of {', '.join(BATCH_SYSTEMS)}, got {kind!r}", arguments=("cluster",))
    try:
        import dask_jobqueue
    except ImportError:
        raise InputError("cluster needs dask-jobqueue: pip install 'galsurvey[cluster]'",
                         arguments=("cluster",)) from None
    return dask_jobqueue.SLURMCluster if kind == "slurm" else dask_jobqueue.PBSCluster


def batch_cluster(kind: str, config: ClusterConfig):
    """A dask-jobqueue cluster (no jobs submitted yet) built from the ``cluster:`` section.

    Parameters
    ----------
    kind : {"slurm", "pbs"}
        The batch system.
    config : ClusterConfig
        The ``cluster:`` section of the pipeline configuration.

    Raises
    ------
    InputError
        For an unknown ``kind``, or if dask-jobqueue is not installed.
    """
    cls = _jobqueue_class(kind)
    kwargs = dict(cores=config.cores, processes=config.processes, memory=config.memory, walltime=config.walltime,
                  job_extra_directives=list(config.job_extra_directives),
                  job_script_prologue=list(config.job_script_prologue), queue=config.queue, account=config.account)
    if config.local_directory:
        kwargs["local_directory"] = config.local_directory
    # The dashboard on a free port (printed), so that two runs on one host do not collide.
    kwargs["scheduler_options"] = {"dashboard_address": ":0"}
    if config.scheduler_host:
        kwargs["scheduler_options"]["host"] = config.scheduler_host
    return cls(**kwargs)


def job_script(kind: str, config: ClusterConfig) -> str:
    """The batch script each worker job would run (``galsurvey run --cluster X --dry-run``).

    Parameters
    ----------
    kind : {"slurm", "pbs"}
        The batch system.
    config : ClusterConfig
        The ``cluster:`` section of the pipeline configuration.

    Raises
    ------
    InputError
        As :func:`batch_cluster`.
    """
    cluster = batch_cluster(kind, config)
    try:
        return cluster.job_script()
    finally:
        cluster.close()


def local_workers(workers: int | None = None) -> int:
    """Worker processes of a local cluster: ``workers``, or one per core this process may use."""
    return workers or len(os.sched_getaffinity(0))


@contextlib.contextmanager
def connect(*, scheduler: str | None = None, cluster: str | None = None, workers: int | None = None,
            config: ClusterConfig | None = None, echo=print):
    """A :class:`distributed.Client` for the run; the cluster it started (if any) is closed afterwards.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running Dask scheduler, e.g. ``"tcp://host:port"``.
    cluster : {"slurm", "pbs"}, optional
        Submit ``config.jobs`` batch jobs of Dask workers instead (not with ``scheduler``).
    workers : int, optional
        Worker processes of the local cluster used when neither is given (default: all cores).
    config : ClusterConfig, optional
        The batch jobs' settings (default: ``ClusterConfig()``).
    echo : callable
        Where to say what cluster is used and its dashboard.

    Yields
    ------
    distributed.Client
        Connected, with at least one worker for a scheduler or batch cluster.

    Raises
    ------
    InputError
        If both ``scheduler`` and ``cluster`` are given, the scheduler cannot be reached, or the
        batch cluster cannot be built (see :func:`batch_cluster`).
    """
    from distributed import Client, LocalCluster

    config = config or ClusterConfig()
    if scheduler is not None and cluster is not None:
        raise InputError("give either scheduler or cluster, not both", arguments=("scheduler", "cluster"))
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="30s")
        except OSError as exc:
            raise InputError(f"cannot reach the Dask scheduler at {scheduler} ({exc}); start it or fix the "
                             f"address") from None
        with client:
            client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S)
            echo(f"scheduler {scheduler}: {len(client.scheduler_info()['workers'])} workers")
            yield client
        return
    if cluster is not None:
        batch = batch_cluster(cluster, config)
        with batch, Client(batch) as client:
            batch.scale(jobs=config.jobs)
            echo(f"{cluster} cluster: submitted {config.jobs} jobs; dashboard {client.dashboard_link}")
            client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S)
            yield client
        return
    n = local_workers(workers)
    with dask.config.set(WORKER_ENVIRON), \
            LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0") as local, \
            Client(local) as client:
        echo(f"local cluster: {n} workers; dashboard {client.dashboard_link}")
        yield client
