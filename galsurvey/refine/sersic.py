"""A batched Levenberg-Marquardt fit of PSF-convolved Sérsic models, started from the CNN.

:func:`refine_sersic` fits flux, centre, ``re``, ``n``, ``q``, PA and a constant sky of every stamp
of a batch at once (torch, no Python loop over stamps; the engine, its weights, convergence and
errors: :mod:`galsurvey.refine.lm`):

- **Models** and their exact derivatives from :mod:`galsurvey.nets.render` (Fourier space, the
  exact Sérsic transform), on a centred window of the stamp and a periodic grid 1.5–3 times the
  window, as the galaxy's wings require (:func:`~galsurvey.refine.lm.windows`).
- **Prior** (unless switched off): the CNN's estimate and σ as a Gaussian on ``ln flux, ln re,
  ln n, q, pa`` (none on the centre, which starts at the light's weighted centroid). Where the
  data are rich (bright galaxies) it hardly matters and the answer is the weighted
  least-squares fit; where they are poor it keeps the CNN's robustness instead of wandering the
  way an unguided fit does on faint galaxies. The sky has a prior of its own about 0
  (:data:`~galsurvey.refine.lm.SKY_PRIOR_RMS`), whether or not the CNN's is used.

Statuses (:data:`STATUSES`): ``converged``, ``max_iter``, ``no_signal`` (the data alone measure
the flux at less than :data:`~galsurvey.refine.lm.MIN_FLUX_SNR` σ: nothing to fit) and
``diverged`` (a value turned non-finite, or the centre ran more than
:data:`~galsurvey.refine.lm.MAX_SHIFT_PX` from the start); the last two give no parameters (NaN).
"""

from __future__ import annotations

import numpy as np

from ..conventions import flux_to_mag, mag_to_flux
from ..io.catalog import REFINE_STATUSES as STATUSES
from ..io.cutouts import MASK_SHARE_RADIUS, mask_share
from ..nets.render import N_RANGE, model_spectra
from .calibration import scale_errors
from .lm import Q_RANGE, Family, RefineSettings, common_results, fit_arguments, fit_stamps, usable_pixels, windows

__all__ = ["MASK_SHARE_RADIUS", "SERSIC", "STATUSES", "mask_share", "refine_sersic"]

_LN_N_RANGE = (float(np.log(N_RANGE[0])), float(np.log(N_RANGE[1])))
#: One Sérsic: ``ln flux, x, y, ln re, ln n, q, pa`` (:data:`~galsurvey.nets.render.PARAMETERS`).
SERSIC = Family("sersic", model_spectra,
                lower=(-np.inf, -np.inf, -np.inf, -np.inf, _LN_N_RANGE[0], Q_RANGE[0], -np.inf),
                upper=(np.inf, np.inf, np.inf, np.inf, _LN_N_RANGE[1], Q_RANGE[1], np.inf), angles=(6,))


def refine_sersic(images, start: dict, *, psf, background_rms, zero_point: float, pixel_scale_arcsec: float,
                  exposure_time_s=None, masks=None, settings: RefineSettings | None = None) -> dict:
    """Refine single-Sérsic parameters of stamps that share one PSF.

    Parameters
    ----------
    images : (N, S, S) float array, e-/s
        Background-subtracted stamps, the galaxy near the centre pixel.
    start : dict of (N,) arrays
        ``mag, re, n, q, pa`` (AB, semi-major arcsec, -, -, degrees from +y) and their ``*_err`` (the prior's σ),
        and the centre ``x, y`` (0-based pixels).
    psf : (P, P) float array
        The effective (pixel-convolved) PSF at the stamps' pixel scale.
    background_rms : float or (N,) float array, e-/s
    zero_point : float
        AB magnitude of 1 e-/s.
    pixel_scale_arcsec : float
    exposure_time_s : float or (N,) float array, optional
        For the source Poisson term of the weights, one for all stamps or one per stamp (None: background only).
    masks : (N, S, S) bool array, optional
        True = pixel left out (neighbours, bad pixels).
    settings : RefineSettings, optional
        How to fit (default: ``RefineSettings()``).

    Returns
    -------
    dict of (N,) arrays
        ``mag, re, n, q, pa`` with ``*_err`` (marginal σ of the posterior, covariances included, scaled by the
        calibration as ``settings`` says: :func:`~galsurvey.refine.calibration.scale_errors`), ``x, y``,
        ``chi2nu``, ``flux_snr`` (the flux over its error from the data alone), ``status`` (:data:`STATUSES`),
        ``iterations``, ``mag_re_corr`` (the correlation of the magnitude and log-radius errors), ``sky,
        sky_err`` (e-/s per pixel; NaN without ``settings.sky``), ``mask_share`` (:func:`mask_share`), and the
        engine's parameters ``theta`` (N, P) with the ``window`` and ``grid`` they were fitted on
        (:func:`~galsurvey.refine.choice.delta_bic` draws the model again from them).
    """
    settings = settings or RefineSettings()
    images = np.asarray(images, dtype=np.float32)
    count = len(images)
    rms = np.broadcast_to(np.asarray(background_rms, dtype=np.float64), (count,))
    flux = mag_to_flux(np.asarray(start["mag"], float), zero_point)
    re_px = np.asarray(start["re"], float) / pixel_scale_arcsec
    theta0 = np.stack([np.log(flux), start["x"], start["y"], np.log(re_px), np.log(np.clip(start["n"], *N_RANGE)),
                       start["q"], np.radians(start["pa"])], axis=1)
    sigma = np.stack([np.asarray(start["mag_err"], float) * np.log(10) / 2.5, np.full(count, np.inf),
                      np.full(count, np.inf), np.asarray(start["re_err"], float) / np.asarray(start["re"], float),
                      np.asarray(start["n_err"], float) / np.asarray(start["n"], float), start["q_err"],
                      np.radians(start["pa_err"])], axis=1)
    good = usable_pixels(images, masks)
    window, length = windows([(flux, re_px, np.asarray(start["n"], float))], rms, images.shape[-1])
    fitted = fit_stamps(SERSIC, images, good, **fit_arguments(theta0, sigma, rms, exposure_time_s, settings),
                        psf=psf, sides=window, grids=length)
    out = _sersic_result(fitted, theta0, zero_point, pixel_scale_arcsec)
    out["mask_share"] = mask_share(~good, out["x"], out["y"], out["re"] / pixel_scale_arcsec)
    scale_errors(out, signal=settings.signal_calibration, prior=settings.prior,
                 share=masks is not None and settings.cutout_calibration, background_rms=rms)
    return out


def _sersic_result(fitted, theta0, zero_point: float, scale: float) -> dict:
    """:func:`refine_sersic`'s result dict from the engine's (without ``mask_share``)."""
    theta, cov = fitted.theta, fitted.cov
    out, err, nan = common_results(fitted, theta0, SERSIC)
    out["mag"] = flux_to_mag(np.exp(theta[:, 0]), zero_point) * nan
    out["mag_err"] = 2.5 / np.log(10) * err[:, 0] * nan
    out["re"] = np.exp(theta[:, 3]) * scale * nan
    out["re_err"] = out["re"] * err[:, 3]
    out["n"] = np.exp(theta[:, 4]) * nan
    out["n_err"] = out["n"] * err[:, 4]
    out["q"], out["q_err"] = theta[:, 5] * nan, err[:, 5] * nan
    out["pa"] = np.degrees(np.remainder(theta[:, 6], np.pi)) * nan
    out["pa_err"] = np.minimum(np.degrees(err[:, 6]), 90.0) * nan
    out["mag_re_corr"] = cov[:, 0, 3] / np.clip(err[:, 0] * err[:, 3], 1e-300, None) * nan
    return out
