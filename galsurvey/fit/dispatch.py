"""Which fit runs, and what it gives the tables: one stamp's fit by model name, the fits' starts from the CNN,
the ``fit_*`` columns, and the objects chosen for the baseline.
"""

from __future__ import annotations

import hashlib
import time

import numpy as np

from ..conventions import SERSIC_PARAMETERS
from ..io.catalog import BULGE_DISK_COLUMNS, DELTA_BIC_BULGE_DISK
from .bulge_disk import failed_bulge_disk, fit_bulge_disk
from .sersic import failed_sersic, fit_sersic

__all__ = ["FITTERS", "baseline_sample", "fit_columns", "fit_or_fail", "fit_starts", "model_functions"]

#: The one-stamp fit function and the failed result of each model.
FITTERS = {"sersic": (fit_sersic, failed_sersic), "bulge_disk": (fit_bulge_disk, failed_bulge_disk)}


def model_functions(model: str):
    """``(fit, failed)`` of ``model`` (``sersic`` or ``bulge_disk``): its one-stamp fit and its all-NaN result.

    Parameters
    ----------
    model : {"sersic", "bulge_disk"}

    Raises
    ------
    KeyError
        For another ``model``.
    """
    return FITTERS[model]


def fit_or_fail(model: str, image, **kwargs) -> dict:
    """The fit of ``model`` (``sersic`` or ``bulge_disk``) of one stamp, but an unexpected error in one fit is that
    fit's ``failed`` status, not the run's end; ``kwargs`` are those of the model's fit function.

    Parameters
    ----------
    model : {"sersic", "bulge_disk"}
    image : (S, S) array, e-/s
    **kwargs
        Those of the model's fit function (``psf``, ``background_rms``, ``zero_point``, ...).

    Returns
    -------
    dict
        The fit's result, or the model's all-NaN result with ``error`` and ``time_s`` (s) after an exception.
    """
    fit, failed = model_functions(model)
    t0 = time.perf_counter()
    try:
        return fit(image, **kwargs)
    except Exception as exc:  # noqa: BLE001
        return failed(error=f"{type(exc).__name__}: {exc}", time_s=time.perf_counter() - t0)


def fit_starts(columns: dict, model: str, rows) -> list:
    """Starting values of the classical fits of ``model`` for the stamps ``rows`` from the CNN's columns (None
    where the CNN gave none).

    Parameters
    ----------
    columns : dict of (N,) arrays
        The CNN's ``cnn_*`` columns.
    model : {"sersic", "bulge_disk"}
    rows : sequence of int
        The stamps to fit.
    """
    starts = []
    for i in rows:
        if model == "sersic":
            start = {"x": 64.0, "y": 64.0, **{p: float(columns[f"cnn_{p}"][i]) for p in SERSIC_PARAMETERS}}
        else:
            start = {"x": 64.0, "y": 64.0, "mag": float(columns["cnn_bd_mag"][i]),
                     "bulge_pa": float(columns["cnn_disk_pa"][i]),
                     **{k: float(columns[f"cnn_{k}"][i]) for k in ("bt", "bulge_re", "bulge_n", "bulge_q", "disk_re",
                                                                  "disk_q", "disk_pa")}}
        starts.append(start if np.isfinite(list(start.values())).all() else None)
    return starts


#: The ``fit_*`` columns of the single-Sérsic fit and the keys of its results they hold.
SERSIC_FIT_COLUMNS = {f"fit_{key}": key
                      for key in [f"{p}{e}" for p in SERSIC_PARAMETERS for e in ("", "_err")] + ["chi2nu", "time_s"]}
#: The same for the bulge + disk fit.
BULGE_DISK_FIT_COLUMNS = {**{f"fit_{p}{e}": ("mag" if p == "bd_mag" else p) + e for p in BULGE_DISK_COLUMNS
                             for e in ("", "_err")}, "fit_bd_chi2nu": "chi2nu", "fit_bd_time_s": "time_s"}


def fit_columns(fits_sersic: list[dict], fits_bd: list[dict], n: int, rows) -> dict:
    """The ``fit_*`` columns of ``n`` stamps from the fits of the stamps ``rows`` (null for the others).

    Parameters
    ----------
    fits_sersic, fits_bd : list of dict
        The single-Sérsic and bulge + disk results of the stamps ``rows``, in that order.
    n : int
        Number of stamps (rows of the table).
    rows : sequence of int
        Which stamps were fitted.
    """
    def spread(values, dtype=float):
        column = np.full(n, np.nan if dtype is float else None, dtype=dtype)
        column[rows] = values
        return column

    cols = {column: spread([f[key] for f in fits])
            for names, fits in ((SERSIC_FIT_COLUMNS, fits_sersic), (BULGE_DISK_FIT_COLUMNS, fits_bd))
            for column, key in names.items()}
    cols["fit_status"] = spread([f["status"] for f in fits_sersic], object)
    cols["fit_bd_status"] = spread([f["status"] for f in fits_bd], object)
    delta = np.array([fs["bic"] - fb["bic"] for fs, fb in zip(fits_sersic, fits_bd, strict=True)], dtype=float)
    cols["fit_delta_bic"] = spread(delta)
    cols["fit_class"] = spread(np.where(np.isfinite(delta), np.where(delta > DELTA_BIC_BULGE_DISK, "bulge_disk",
                                                                     "sersic"), None), object)
    return cols


def baseline_sample(object_ids: np.ndarray, mode: str, fraction: float, seed: int) -> np.ndarray:
    """Which objects get the classical fit: all, none, or a sample chosen by a hash of (seed, object_id).

    The choice of an object depends only on its id and the seed, not on the tiling or the
    order of the work, so a rerun or a resumed run fits the same objects.

    Parameters
    ----------
    object_ids : (N,) int array
    mode : {"all", "none", "sample"}
    fraction : float
        Expected fraction of objects chosen by ``sample``.
    seed : int

    Returns
    -------
    (N,) bool array
    """
    if mode == "all":
        return np.ones(len(object_ids), bool)
    if mode == "none":
        return np.zeros(len(object_ids), bool)
    u = np.array([int.from_bytes(hashlib.blake2b(f"{seed}:{int(i)}".encode(), digest_size=8).digest(), "little")
                  for i in object_ids], dtype=np.float64) / 2.0**64
    return u < fraction
