"""Single Sérsic or bulge + disk: the choice between a galaxy's two refined fits (``ref_delta_bic``, ``ref_class``).

The CNN's class alone calls too many single Sérsics ``bulge_disk`` (docs/results.md). Where both
refined fits ran, the data can say whether the second component is needed:

- :func:`delta_bic` compares the fits **on the same pixels**, the larger of their two windows (each
  drawn again there with its own sky on the larger of their grids, weighted as in its fit, masked
  pixels left out): ``ΔBIC = χ²_sersic − χ²_bulge+disk − (k_bulge+disk − k_sersic) ln N_pix``, with
  ``k`` the fitted parameters (8 and 12 with the sky), the Bayesian information criterion's
  difference as the classical fit's ``fit_delta_bic`` (> 0 favours bulge + disk). The χ² take the
  declared per-pixel noise as white; the drizzled mosaics' correlated noise makes the differences
  larger than a white-noise χ² would, which is why the threshold is measured, not taken from theory.
- :func:`refined_class`: the CNN's class, but ``sersic`` for the galaxies it calls ``bulge_disk``
  unless ``ΔBIC >`` :data:`DELTA_BIC_THRESHOLD` (the refinement only demotes the CNN's bulge +
  disks: by default the bulge + disk fit runs only on them).
"""

from __future__ import annotations

import numpy as np

from .bulge_disk import BULGE_DISK
from .lm import per_stamp_exposure, usable_pixels, window_chi2
from .sersic import SERSIC

__all__ = ["DELTA_BIC_THRESHOLD", "delta_bic", "refined_class"]

#: ``ref_delta_bic`` above which a galaxy the CNN classifies bulge_disk keeps that class (``ref_class``), chosen on
#: validation sets of the simulated survey (``benchmarks/bench_model_choice.py choose``, docs/results.md).
DELTA_BIC_THRESHOLD = -25.0


def delta_bic(images, sersic: dict, bulge_disk: dict, *, psf, background_rms, exposure_time_s=None,
              masks=None) -> np.ndarray:
    """ΔBIC of the single-Sérsic fit over the bulge + disk fit of each stamp, on the same pixels.

    Parameters
    ----------
    images : (N, S, S) float array
        The stamps both fits were given.
    sersic, bulge_disk : dict
        The results of :func:`~galsurvey.refine.sersic.refine_sersic` and
        :func:`~galsurvey.refine.bulge_disk.refine_bulge_disk` on these stamps.
    psf, background_rms, exposure_time_s, masks
        As the fits had them.

    Returns
    -------
    (N,) float array
        > 0 favours bulge + disk; NaN where either fit gave no parameters.
    """
    images = np.asarray(images, dtype=np.float32)
    rms = np.broadcast_to(np.asarray(background_rms, dtype=np.float64), (len(images),))
    t_exp = per_stamp_exposure(exposure_time_s, len(images))
    good = usable_pixels(images, masks)
    sides = np.maximum(sersic["window"], bulge_disk["window"])
    grids = np.maximum(sersic["grid"], bulge_disk["grid"])
    chi2 = {}
    for name, family, result in (("sersic", SERSIC, sersic), ("bulge_disk", BULGE_DISK, bulge_disk)):
        # the same window and mask for both: the same pixels counted
        chi2[name], pixels = window_chi2(family, result["theta"], images, good, rms=rms, exposure_time_s=t_exp,
                                         psf=psf, sides=sides, grids=grids)
    extra = bulge_disk["theta"].shape[1] - sersic["theta"].shape[1]
    return chi2["sersic"] - chi2["bulge_disk"] - extra * np.log(np.maximum(pixels, 1))


def refined_class(cnn_class, sersic_usable, bulge_disk_usable, delta, threshold: float = DELTA_BIC_THRESHOLD
                  ) -> np.ndarray:
    """``ref_class`` of each object: the CNN's class, but ``sersic`` for a galaxy it calls bulge_disk whose
    refined fits do not support a second component.

    Parameters
    ----------
    cnn_class : (N,) object array
        The CNN's ``class``.
    sersic_usable, bulge_disk_usable : (N,) bool arrays
        The single-Sérsic and bulge + disk fits gave parameters.
    delta : (N,) float array
        :func:`delta_bic` (NaN where not compared).
    threshold : float

    Returns
    -------
    (N,) object array
        ``sersic`` where the CNN says bulge_disk and the single Sérsic gave parameters but the bulge + disk none,
        or ΔBIC is not above ``threshold``; else the CNN's class (also where neither fit ran or gave parameters).
    """
    cnn_class = np.asarray(cnn_class, dtype=object)
    with np.errstate(invalid="ignore"):
        supported = bulge_disk_usable & (delta > threshold)
    return np.where((cnn_class == "bulge_disk") & sersic_usable & ~supported, "sersic", cnn_class).astype(object)
