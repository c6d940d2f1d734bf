"""The refined fit's errors calibrated: scale factors by the fit's signal and noise level and, on cutouts, by
the share of masked pixels and the noise level again.

The refinement's errors are statistical (the noise, and the χ² excess through the residuals'
covariance). Three things they do not know, each corrected by factors measured on validation data
(never on the test sets), per parameter and per group, as the factor that makes the ±1σ
interval hold 68% of the truths:

- **The signal** (``flux_snr``, the flux over its error from the data alone; groups
  :data:`SIGNAL_GROUPS`), on every stamp. With the CNN's prior a faint galaxy's errors are too
  narrow (the prior, the CNN's reading of the same pixels, is counted as independent
  information), a bright one's too wide: uncalibrated, they cover 0.70-0.82 of the truths at
  18-19 mag and 0.55-0.69 at 22-23 (docs/results.md, "The targets on 3,000 stamps a cell").
  Measured on validation stamps whose noise and PSF are drawn over the survey's training
  conditions (:func:`galsurvey.refine.calibrate.validation_conditions`), separately with the prior
  and without it (``RefineSettings(prior=False)``).
- **The noise level**, on top of the signal: at the same ``flux_snr`` a galaxy in deep data needs
  wider errors than one in shallow data (on the test sweep at 0.5× the CANDELS-Wide rms the errors
  cover 0.65-0.67 of the truths once scaled by the signal alone, at 3× 0.73-0.74; docs/results.md,
  "The refined errors calibrated along the noise level"). The factor is a power of the
  stamp's background rms over the table's ``noise_reference_rms`` (the CANDELS-Wide rms),
  ``ratio ** slope``, the ratio clipped to the range the validation stamps cover; the slope per
  parameter is the one that makes the coverage the same at every noise level
  (:func:`galsurvey.refine.calibrate.noise_slope`).
- **The cutout** (``mask_share`` groups, :data:`SHARE_GROUPS`), on stamps given with masks
  (pipeline cutouts): a galaxy next to a masked neighbour is also disturbed by the neighbour's
  light beyond its segment, which a fit of one galaxy does not model, and every cutout by its
  local background and unmasked faint neighbours. Measured on validation cutouts on top of the
  signal and noise-level factors, so they multiply. These errors add to the noise's at every
  depth, so they weigh more in deep data than in shallow: the cutouts' factors may have a noise
  slope of their own (``share_noise``, measured as the stamps' is, on the cutouts' share groups;
  docs/results.md, "The cutouts' errors along the noise level").

A slope is kept only where it evens the coverage over the noise levels by more than the counts'
scatter would (:data:`galsurvey.refine.calibrate.SLOPE_SIGNIFICANCE`); the others are 0.

A factor may be below 1 (the errors narrowed) as well as above. The bulge + disk fit's errors are
scaled the same way, by their own factors (the ``bulge_disk`` part of the table, per parameter of
:data:`BULGE_DISK_PARAMETERS`), its signal its own fit's ``flux_snr`` and its share that within
3 ``total_re`` + 5 px. :func:`scale_errors` applies them to a fit's result.

The shipped table (``error_scale.json`` beside this module) is measured by
:mod:`galsurvey.refine.calibrate`::

    python -m galsurvey.refine.calibrate stamps data/ref_cal --seed 520
    galsurvey simulate cutouts data/cut_cal510 --n 5000 --seed 510
    galsurvey simulate cutouts data/cut_cal511 --n 5000 --seed 511
    python -m galsurvey.refine.calibrate measure --stamps data/ref_cal --cutouts data/cut_cal510 data/cut_cal511

(with the survey model's seventh stage; see :mod:`galsurvey.refine.calibrate` for the seeds of a new one).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..io.catalog import BULGE_DISK_COLUMNS
from ..io.cutouts import SHARE_GROUPS, share_group

__all__ = ["BULGE_DISK_PARAMETERS", "FAMILIES", "PARAMETERS", "SHARE_GROUPS", "SIGNAL_GROUPS", "TABLE_PATH",
           "error_scales", "group_factors", "noise_factors", "noise_log_ratio", "scale_errors", "share_group",
           "signal_group"]

#: The parameters whose errors are scaled: of the single-Sérsic fit, and of the bulge + disk fit.
PARAMETERS = ("mag", "re", "n", "q", "pa")
BULGE_DISK_PARAMETERS = BULGE_DISK_COLUMNS
#: The fits calibrated, as the table names them.
FAMILIES = ("sersic", "bulge_disk")
#: Upper edges of the groups of a fit's ``flux_snr`` but the last, which has none: 8 groups.
SIGNAL_GROUPS = (15.0, 30.0, 60.0, 120.0, 250.0, 500.0, 1000.0)
#: The shipped factors.
TABLE_PATH = Path(__file__).with_name("error_scale.json")


def signal_group(flux_snr, groups=SIGNAL_GROUPS) -> np.ndarray:
    """Index of each ``flux_snr`` among the groups of upper edges ``groups`` (default :data:`SIGNAL_GROUPS`;
    ``len(groups)`` is the last, unbounded group; NaN: -1).

    Parameters
    ----------
    flux_snr : (N,) float array
    groups : sequence of float
        Increasing upper edges of all groups but the last.
    """
    snr = np.asarray(flux_snr, dtype=float)
    return np.where(np.isfinite(snr), np.searchsorted(np.asarray(groups, dtype=float), snr, side="left"), -1)


def group_factors(factors: np.ndarray, group: np.ndarray) -> np.ndarray:
    """The factor of each stamp's group (``factors[group]``; 1 for a stamp in no group, -1)."""
    return np.where(group >= 0, factors[np.clip(group, 0, None)], 1.0)


@lru_cache(maxsize=1)
def _table() -> dict:
    return json.loads(TABLE_PATH.read_text())


def noise_factors(background_rms, family: str = "sersic", prior: bool = True,
                  part: str = "signal") -> dict[str, np.ndarray]:
    """The shipped noise-level factors of a family for stamps of background rms ``background_rms`` (e-/s per
    pixel): per parameter ``ratio ** slope``, ``ratio`` the rms over the table's ``noise_reference_rms`` clipped
    to its ``noise_ratio_range`` (1 for a NaN rms).

    Parameters
    ----------
    background_rms : float or (N,) float array
    family : {"sersic", "bulge_disk"}
    prior : bool
        With ``part="signal"``, the slopes measured with the CNN's prior or, False, without it.
    part : {"signal", "share"}
        The slopes of every stamp's errors (measured on stamps, beside the signal factors), or the further ones
        of a cutout's (measured on cutouts, beside the share factors, with the prior).
    """
    table = _table()
    entries = table[family]["noise"]["prior" if prior else "no_prior"] if part == "signal" \
        else table[family]["share_noise"]
    slopes = {p: entry["slope"] for p, entry in entries.items()}
    log_ratio = np.nan_to_num(noise_log_ratio(background_rms, table["noise_reference_rms"],
                                              table["noise_ratio_range"]), nan=0.0)
    return {p: np.exp(float(slope) * log_ratio) for p, slope in slopes.items()}


def noise_log_ratio(background_rms, reference_rms: float, ratio_range) -> np.ndarray:
    """ln of the noise ratio of the calibration: ``background_rms / reference_rms`` clipped to ``ratio_range``
    (lowest, highest); NaN where the ratio is not finite."""
    ratio = np.asarray(background_rms, dtype=float) / reference_rms
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(ratio), np.log(np.clip(ratio, *ratio_range)), np.nan)


def error_scales(family: str = "sersic", part: str = "share", prior: bool = True) -> dict[str, np.ndarray]:
    """The shipped factors of a family (of :data:`FAMILIES`): per parameter an array over the groups of
    ``part``, ``share`` (:data:`SHARE_GROUPS`) or ``signal`` (:data:`SIGNAL_GROUPS`, the factors measured with
    the CNN's prior or, ``prior=False``, without it)."""
    entry = _table()[family][part]
    if part == "signal":
        entry = entry["prior" if prior else "no_prior"]
    parameters = BULGE_DISK_PARAMETERS if family == "bulge_disk" else PARAMETERS
    return {p: np.asarray(entry["scale"][p], dtype=float) for p in parameters}


def scale_errors(result: dict, family: str = "sersic", *, signal: bool = True, prior: bool = True,
                 share: bool = False, background_rms=None) -> None:
    """Scale ``result``'s ``*_err`` (a :func:`~galsurvey.refine.sersic.refine_sersic` result, or with ``family``
    ``bulge_disk`` a :func:`~galsurvey.refine.bulge_disk.refine_bulge_disk` one) in place.

    Parameters
    ----------
    result : dict
        With ``flux_snr`` and ``mask_share``.
    family : {"sersic", "bulge_disk"}
    signal : bool
        By the factor of each stamp's ``flux_snr`` group and, given ``background_rms``, its noise level's
        (:func:`noise_factors`), those measured with the CNN's prior or without it as ``prior`` says.
    prior : bool
        Whether the fit used the CNN's prior.
    share : bool
        Also by the factor of each stamp's ``mask_share`` group and, given ``background_rms``, the cutouts'
        noise-level factor (``noise_factors(..., part="share")``): stamps given with masks, pipeline cutouts.
    background_rms : float or (N,) float array, optional
        The stamps' background rms, e-/s per pixel (None: no noise-level factor).
    """
    parts = []
    if signal:
        parts.append(("signal", signal_group(result["flux_snr"])))
    if share:
        parts.append(("share", share_group(result["mask_share"])))
    for part, group in parts:  # each part's group factors, then its noise-level factors
        for p, factor in error_scales(family, part, prior).items():
            result[f"{p}_err"] = result[f"{p}_err"] * group_factors(factor, group)
        if background_rms is not None:
            for p, factor in noise_factors(background_rms, family, prior, part).items():
                result[f"{p}_err"] = result[f"{p}_err"] * factor
    for pa in ("pa_err", "disk_pa_err"):  # a PA is known modulo 180°
        if pa in result:
            result[pa] = np.minimum(result[pa], 90.0)
