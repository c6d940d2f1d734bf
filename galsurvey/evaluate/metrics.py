"""The error definitions shared by evaluation and training: what "error", "bias", "dispersion", "outlier" and
"coverage" mean for each kind of parameter, and the per-magnitude-bin statistics.

Errors per kind of parameter (``ERRORS``): magnitude, axis ratio and B/T absolute (pred −
true), radius and Sérsic index relative (pred / true − 1), position angle absolute and
wrapped to [−90°, 90°). In each 1-mag bin of true (total) magnitude: bias = median error,
dispersion = 68th percentile of |error − median|, outlier fraction = share of |error|
above ``OUTLIER``, and the bias's standard error √(π/2) · dispersion / √N (that of the median
of N normal errors, with the dispersion as their σ; :data:`MEDIAN_ERROR_FACTOR`), so that a
bias can be told from the scatter of the sample that measured it. A single-Sérsic truth
table is evaluated on ``mag, re, n, q, pa`` (``SERSIC_EVALUATED``); a bulge + disk one on
``BULGE_DISK_EVALUATED`` (each component's parameters only where it holds at least
``COMPONENT_MIN_FRACTION`` of the light).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..conventions import SERSIC_PARAMETERS, wrap_pa_difference

__all__ = ["BULGE_DISK_EVALUATED", "COMPONENT_MIN_FRACTION", "ERRORS", "MAG_BINS", "MEDIAN_ERROR_FACTOR", "OUTLIER",
           "PA_Q_MAX", "PARAMETERS", "SERSIC_EVALUATED", "Evaluated", "binned_stats", "coverage_error", "dispersion",
           "error_stats", "parameter_errors", "scaled_sigma"]

PARAMETERS = SERSIC_PARAMETERS
ERRORS = {"mag": "Δmag", "re": "Δre/re", "n": "Δn/n", "q": "Δq", "pa": "ΔPA [deg]", "bt": "ΔB/T"}
#: Outlier thresholds on |error|, per kind of parameter.
OUTLIER = {"mag": 0.5, "re": 0.5, "n": 0.5, "q": 0.2, "pa": 30.0, "bt": 0.2}
#: PA errors are counted only where the shape is measurable (q_true <= this).
PA_Q_MAX = 0.8
MAG_BINS = (18.0, 19.0, 20.0, 21.0, 22.0, 23.0)
#: A bulge (disk) parameter is evaluated only where the true B/T (1 - B/T) is at least this.
COMPONENT_MIN_FRACTION = 0.2
#: The standard error of the median of N normal errors is this × σ / √N (asymptotically; 1.2533).
MEDIAN_ERROR_FACTOR = float(np.sqrt(np.pi / 2))
#: The ±1σ coverage that calibrated errors give (the targets' 0.63-0.73 about it).
TARGET_COVERAGE = 0.68


@dataclass(frozen=True)
class Evaluated:
    """One evaluated parameter: the measure column ``<method>_<name>`` against the truth column ``truth``."""

    name: str
    truth: str
    kind: str
    where: str = ""
    select: Callable | None = None  # truth table -> bool array of the rows evaluated

    def rows(self, truth: pd.DataFrame) -> np.ndarray:
        """Which rows of the truth table this parameter is evaluated on.

        Parameters
        ----------
        truth : pandas.DataFrame
            The truth table (or a measure table merged with it), N rows.

        Returns
        -------
        (N,) bool array
        """
        return np.ones(len(truth), bool) if self.select is None else np.asarray(self.select(truth), bool)


SERSIC_EVALUATED = tuple(
    Evaluated(p, p, p, *((f"q ≤ {PA_Q_MAX}", lambda t: t.q <= PA_Q_MAX) if p == "pa" else ()))
    for p in PARAMETERS)


def _bulge(t):
    return t.bt >= COMPONENT_MIN_FRACTION


def _disk(t):
    return t.bt <= 1.0 - COMPONENT_MIN_FRACTION


_B, _D = f"B/T ≥ {COMPONENT_MIN_FRACTION}", f"B/T ≤ {1 - COMPONENT_MIN_FRACTION:g}"
BULGE_DISK_EVALUATED = (
    Evaluated("bd_mag", "mag", "mag"),
    Evaluated("bt", "bt", "bt"),
    Evaluated("bulge_mag", "bulge_mag", "mag", _B, _bulge),
    Evaluated("bulge_re", "bulge_re", "re", _B, _bulge),
    Evaluated("bulge_n", "bulge_n", "n", _B, _bulge),
    Evaluated("bulge_q", "bulge_q", "q", _B, _bulge),
    Evaluated("disk_mag", "disk_mag", "mag", _D, _disk),
    Evaluated("disk_re", "disk_re", "re", _D, _disk),
    Evaluated("disk_q", "disk_q", "q", _D, _disk),
    Evaluated("disk_pa", "disk_pa", "pa", f"{_D}, disk q ≤ {PA_Q_MAX}", lambda t: _disk(t) & (t.disk_q <= PA_Q_MAX)),
    Evaluated("total_re", "total_re", "re"),
)


def parameter_errors(pred, true, parameter: str) -> np.ndarray:
    """Errors of one parameter in the documented sense (relative for radii and indices); arrays or Series.

    A component's parameter (``bulge_re``, ``disk_pa``, ...) is treated as its kind (``re``, ``pa``).

    Parameters
    ----------
    pred, true : (N,) array or Series
        Measured and true values, in the table's units (AB mag, arcsec, degrees from +y, ...).
    parameter : str
        The parameter or its kind; the part after the last ``_`` picks the definition.

    Returns
    -------
    (N,) float array
        pred - true; pred / true - 1 for ``re`` and ``n``; wrapped to [-90, 90) degrees for ``pa``.
    """
    p, t = np.asarray(pred, dtype=float), np.asarray(true, dtype=float)
    kind = parameter.rsplit("_", 1)[-1]
    if kind in ("re", "n"):
        return p / t - 1.0
    if kind == "pa":
        return wrap_pa_difference(p - t)
    return p - t


def scaled_sigma(sigma, true, parameter: str) -> np.ndarray:
    """A 1-sigma error in the units of :func:`parameter_errors` (relative for radii and indices).

    Parameters
    ----------
    sigma : (N,) float array
        1-sigma uncertainties, in the parameter's units.
    true : (N,) float array
        True values (divide ``sigma`` for radii and indices).
    parameter : str
        The parameter or its kind, as for :func:`parameter_errors`.
    """
    return sigma / true if parameter.rsplit("_", 1)[-1] in ("re", "n") else sigma


def dispersion(err: np.ndarray) -> np.ndarray:
    """The dispersion of errors: the 68th percentile of |error − median|, along the last axis (a float for 1-D
    ``err``; one per row for a stack of resampled sets)."""
    return np.percentile(np.abs(err - np.median(err, axis=-1, keepdims=True)), 68, axis=-1)


def coverage_error(n: int) -> float:
    """The binomial standard error of a ±1σ coverage counted on ``n`` objects, were it on target
    (:data:`TARGET_COVERAGE`); NaN for none."""
    return float(np.sqrt(TARGET_COVERAGE * (1 - TARGET_COVERAGE) / n)) if n else np.nan


def error_stats(err: np.ndarray, kind: str) -> dict:
    """Statistics of the finite errors; ``missing`` counts the non-finite (null) measurements.

    Parameters
    ----------
    err : (N,) float array
        Errors as :func:`parameter_errors` gives them.
    kind : str
        Kind of parameter, a key of ``OUTLIER`` (``mag``, ``re``, ``n``, ``q``, ``pa``, ``bt``).

    Returns
    -------
    dict
        ``n``, ``bias`` (median), ``bias_err`` (its standard error, ``MEDIAN_ERROR_FACTOR`` × dispersion /
        √n; NaN for fewer than 2 errors), ``dispersion`` (68th percentile of |err - median|), ``outliers``
        (share of |err| above ``OUTLIER[kind]``) and ``missing``; NaN statistics where no error is finite.
    """
    finite = np.isfinite(err)
    missing = int(np.count_nonzero(~finite))
    err = err[finite]
    if len(err) == 0:
        return {"n": 0, "bias": np.nan, "bias_err": np.nan, "dispersion": np.nan, "outliers": np.nan,
                "missing": missing}
    spread = float(dispersion(err))
    return {"n": int(len(err)), "bias": float(np.median(err)),
            "bias_err": float(MEDIAN_ERROR_FACTOR * spread / np.sqrt(len(err))) if len(err) > 1 else np.nan,
            "dispersion": spread,
            "outliers": float(np.mean(np.abs(err) > OUTLIER[kind])), "missing": missing}


def binned_stats(result: dict, key: str, pred, truth: pd.DataFrame, spec: Evaluated) -> tuple[np.ndarray, np.ndarray]:
    """Fill ``result["overall"][key]`` and ``result["per_bin"][f"{key}_{lo}-{hi}"]`` (bins of true magnitude)
    with the error statistics of ``pred`` against ``truth``; returns the errors and the rows used.

    Parameters
    ----------
    result : dict
        Holds the ``overall`` and ``per_bin`` dicts to fill (changed in place).
    key : str
        Name of the statistics, e.g. ``"cnn_re"``.
    pred : (N,) array or Series
        Measured values, row for row with ``truth``.
    truth : pandas.DataFrame
        N rows with the true ``mag`` (AB) and the ``spec.truth`` column.
    spec : Evaluated
        The parameter: its truth column, kind and rows evaluated.

    Returns
    -------
    err : (N,) float array
        Errors of every row (:func:`parameter_errors`).
    use : (N,) bool array
        The rows evaluated (``spec.rows(truth)``).
    """
    err = parameter_errors(pred, truth[spec.truth], spec.kind)
    use = spec.rows(truth)
    result["overall"][key] = error_stats(err[use], spec.kind)
    for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
        sel = use & truth.mag.between(lo, hi, inclusive="left").to_numpy()
        result["per_bin"][f"{key}_{lo:g}-{hi:g}"] = error_stats(err[sel], spec.kind)
    return err, use
