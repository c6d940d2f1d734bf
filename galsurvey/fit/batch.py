"""Many classical fits at once: stamps spread over parallel Dask processes, one Imfit thread each."""

from __future__ import annotations

from functools import partial

import dask
import numpy as np

from ..cluster import local_workers
from ..parallel import compute
from .dispatch import fit_or_fail
from .guarded import shared_fitter

__all__ = ["fit_stamps"]


def _fit_chunk(images, masks, starts, rms, kwargs, model, time_limit_s):
    if time_limit_s is None:
        fit = partial(fit_or_fail, model)
    else:
        fit = partial(shared_fitter(time_limit_s).fit, model=model)
    return [fit(img, mask=m, start=s, background_rms=float(r), **kwargs)
            for img, m, s, r in zip(images, masks, starts, rms, strict=True)]


def fit_stamps(images, *, psf, background_rms, zero_point, pixel_scale_arcsec, exposure_time_s=None, masks=None,
               starts=None, workers: int | None = None, chunk: int = 8, progress: bool = False,
               model: str = "sersic", time_limit_s: float | None = None) -> list[dict]:
    """Fit many stamps in parallel Dask processes (one Imfit thread each); results in input order.

    ``background_rms`` is a scalar or one value per stamp, ``masks`` None or one (S, S) bool
    array per stamp, ``starts`` None or one start dict (or None, for moments) per stamp;
    ``model`` is ``sersic`` (:func:`~galsurvey.fit.sersic.fit_sersic`) or ``bulge_disk``
    (:func:`~galsurvey.fit.bulge_disk.fit_bulge_disk`). With ``time_limit_s`` each fit runs in a
    :class:`~galsurvey.fit.guarded.GuardedFitter` and one that runs longer is stopped (status
    ``timed_out``).

    Parameters
    ----------
    images : (N, S, S) array, e-/s
        The stamps (sent to the workers as float32).
    psf : (P, P) array
        Effective (pixel-convolved) PSF at the stamps' pixel scale, the same for every stamp.
    background_rms : float or (N,) array
        Per-pixel background rms, e-/s.
    zero_point : float
        AB magnitude of 1 e-/s.
    pixel_scale_arcsec : float
    exposure_time_s : float, optional
        For the source Poisson term of the per-pixel sigma (None: background only).
    masks : sequence of N (S, S) bool arrays or None, optional
        True for pixels to ignore; a None entry masks nothing.
    starts : sequence of N dict or None, optional
        Starting values in our conventions (the model's ``start``); None: from moments.
    workers : int, optional
        Dask processes (threads when 1; default: the CPUs this process may use).
    chunk : int
        Stamps per Dask task (fewer where there are fewer than ``chunk`` per worker).
    progress : bool
        Show progress (a bar on a terminal, lines in a log).
    model : {"sersic", "bulge_disk"}
    time_limit_s : float, optional
        Wall-time limit of one fit, s (None: no limit, no child process).

    Returns
    -------
    list of dict
        One result per stamp, as the model's fit function returns it (``failed`` on an error).
    """
    n = len(images)
    rms = np.broadcast_to(np.asarray(background_rms, dtype=float), (n,))
    masks = [None] * n if masks is None else masks
    starts = [None] * n if starts is None else list(starts)
    kwargs = {"psf": np.asarray(psf, dtype=float), "zero_point": zero_point, "pixel_scale_arcsec": pixel_scale_arcsec,
              "exposure_time_s": exposure_time_s}
    workers = local_workers(workers)
    chunk = max(1, min(chunk, -(-n // workers)))  # a few stamps: one task per worker, not all in one
    tasks = [dask.delayed(_fit_chunk)(np.asarray(images[i:i + chunk], dtype=np.float32), masks[i:i + chunk],
                                      starts[i:i + chunk], rms[i:i + chunk], kwargs, model, time_limit_s)
             for i in range(0, n, chunk)]
    # No pool of processes for a single task (it would only start them): it runs here, in a thread.
    parts = compute(tasks, min(workers, len(tasks)) or 1, progress, "fit")
    return [r for part in parts for r in part]
