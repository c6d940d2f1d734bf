"""Running Dask tasks on this machine's cores, with progress (a bar on a terminal, lines in a log).

The simulators and the classical fit use it; the survey pipeline's distributed cluster is
not here.
"""

from __future__ import annotations

import dask

__all__ = ["compute"]


def compute(tasks, workers: int, progress: bool, label: str = "compute") -> tuple:
    """Run Dask tasks in ``workers`` processes (threads when 1), with progress; their results.

    Parameters
    ----------
    tasks : iterable of dask.delayed
        The tasks to compute.
    workers : int
        Worker processes (1: a single thread of this process).
    progress : bool
        Show the tasks' progress (:func:`galsurvey.progress.dask_progress`).
    label : str
        What runs, at the start of each progress line.

    Returns
    -------
    tuple
        The tasks' results, in the order of ``tasks``.
    """
    from .progress import dask_progress

    scheduler = "threads" if workers == 1 else "processes"
    with dask_progress(label, enabled=progress):
        return dask.compute(*tasks, scheduler=scheduler, num_workers=workers)
