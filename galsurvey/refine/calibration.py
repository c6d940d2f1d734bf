"""The refined fit's errors on pipeline cutouts: scale factors by the share of masked pixels near the galaxy.

The refinement's errors are statistical (the noise, and the χ² excess through the residuals'
covariance). On isolated stamps they cover about 68% of the truths; on pipeline cutouts a galaxy
next to a masked neighbour is also disturbed by the neighbour's light beyond its segment, which
a fit of one galaxy does not model, and its errors cover far less. Like the CNN's calibration
cells, the factors here are measured on validation cutouts (never on the test sets): per
parameter and per group of ``mask_share`` (:data:`SHARE_GROUPS`), the factor that makes the
±1σ interval hold 68% of the truths (at least 1: the errors are only ever widened).
:func:`~galsurvey.refine.sersic.refine_sersic` applies them to stamps given with masks.

The bulge + disk fit's errors are scaled the same way, by their own factors (the ``bulge_disk`` part of
the table, per parameter of :data:`BULGE_DISK_PARAMETERS`) and the share masked within 3 ``total_re`` + 5 px.

The shipped table (``error_scale.json`` beside this module) is measured by
:mod:`galsurvey.refine.calibrate`::

    galsurvey simulate cutouts data/cut_cal510 --n 5000 --seed 510
    galsurvey simulate cutouts data/cut_cal511 --n 5000 --seed 511
    python -m galsurvey.refine.calibrate data/cut_cal510 data/cut_cal511

(with the survey model's seventh stage; see :mod:`galsurvey.refine.calibrate` for the seeds of a new one).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..io.catalog import BULGE_DISK_COLUMNS
from ..io.cutouts import SHARE_GROUPS, share_group

__all__ = ["BULGE_DISK_PARAMETERS", "PARAMETERS", "SHARE_GROUPS", "TABLE_PATH", "error_scales", "scale_errors",
           "share_group"]

#: The parameters whose errors are scaled: of the single-Sérsic fit, and of the bulge + disk fit.
PARAMETERS = ("mag", "re", "n", "q", "pa")
BULGE_DISK_PARAMETERS = BULGE_DISK_COLUMNS
#: The shipped factors.
TABLE_PATH = Path(__file__).with_name("error_scale.json")


@lru_cache(maxsize=2)
def error_scales(family: str = "sersic") -> dict[str, np.ndarray]:
    """The shipped factors of a family (``sersic`` or ``bulge_disk``): per parameter an array over
    :data:`SHARE_GROUPS`."""
    table = json.loads(TABLE_PATH.read_text())
    if family == "bulge_disk":
        return {p: np.asarray(table["bulge_disk"]["scale"][p], dtype=float) for p in BULGE_DISK_PARAMETERS}
    return {p: np.asarray(table["scale"][p], dtype=float) for p in PARAMETERS}


def scale_errors(result: dict, family: str = "sersic") -> None:
    """Scale ``result``'s ``*_err`` (a :func:`~galsurvey.refine.sersic.refine_sersic` result, or with ``family``
    ``bulge_disk`` a :func:`~galsurvey.refine.bulge_disk.refine_bulge_disk` one) in place by the factor of each
    stamp's ``mask_share`` group."""
    group = share_group(result["mask_share"])
    for p, factors in error_scales(family).items():
        result[f"{p}_err"] = result[f"{p}_err"] * np.where(group >= 0, factors[np.clip(group, 0, None)], 1.0)
    for pa in ("pa_err", "disk_pa_err"):  # a PA is known modulo 180°
        if pa in result:
            result[pa] = np.minimum(result[pa], 90.0)
