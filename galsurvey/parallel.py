"""Running Dask tasks on this machine's cores, with a progress bar.

The simulators and the classical fit use it; the survey pipeline's distributed cluster is
not here.
"""

from __future__ import annotations

import dask

__all__ = ["compute"]


def compute(tasks, workers: int, progress: bool) -> tuple:
    """Run Dask tasks in ``workers`` processes (threads when 1), with a progress bar; their results.

    Parameters
    ----------
    tasks : iterable of dask.delayed
        The tasks to compute.
    workers : int
        Worker processes (1: a single thread of this process).
    progress : bool
        Show a Dask progress bar.

    Returns
    -------
    tuple
        The tasks' results, in the order of ``tasks``.
    """
    from dask.diagnostics import ProgressBar

    scheduler = "threads" if workers == 1 else "processes"
    bar = ProgressBar(dt=0.5) if progress else None
    if bar:
        bar.register()
    try:
        return dask.compute(*tasks, scheduler=scheduler, num_workers=workers)
    finally:
        if bar:
            bar.unregister()
