"""Single-Sérsic fits with pyimfit (Imfit's Levenberg–Marquardt), PSF-convolved.

One stamp at a time (``fit_sersic``; many in parallel: :func:`~galsurvey.fit.batch.fit_stamps`).
Starting values come from image moments (the default, independent
of the CNN) or from given parameters (e.g. the CNN's). Parameters go in and out in our
conventions (``galsurvey.conventions``); the conversions to Imfit's happen there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..conventions import SERSIC_PARAMETERS, imfit_to_sersic, sersic_to_imfit, wrap_pa
from ..psf_image import remove_pixel_response
from .imfit import (
    FitData,
    ImfitSettings,
    best_fit,
    failed_result,
    finish_fit,
    fit_summary,
    moment_guess,
    run_imfit,
    sersic_errors,
)

__all__ = ["SERSIC_KEYS", "FitSettings", "failed_sersic", "fit_sersic"]

#: Parameters of a single-Sérsic result; each also has an ``_err``.
SERSIC_KEYS = (*SERSIC_PARAMETERS, "x", "y")


@dataclass(frozen=True)
class FitSettings(ImfitSettings):
    """Bounds and options of the single-Sérsic fit."""

    n_range: tuple[float, float] = (0.2, 8.0)
    """Bounds of the Sérsic index."""


def _model(start: dict, settings: FitSettings, zero_point: float, scale: float):
    import pyimfit

    p = sersic_to_imfit(x=start["x"], y=start["y"], mag=start["mag"], re_arcsec=start["re"], n=start["n"],
                        q=start["q"], pa_deg=start["pa"], zero_point=zero_point, pixel_scale_arcsec=scale)
    lo_n, hi_n = settings.n_range
    lo_r, hi_r = settings.re_range_px
    model = pyimfit.SimpleModelDescription()
    box = settings.center_box_px
    model.x0.setValue(p["X0"], [p["X0"] - box, p["X0"] + box])
    model.y0.setValue(p["Y0"], [p["Y0"] - box, p["Y0"] + box])
    sersic = pyimfit.make_imfit_function("Sersic")
    sersic.PA.setValue(p["PA"], [p["PA"] - 90.0, p["PA"] + 90.0])  # every orientation, no wrap
    sersic.ell.setValue(float(np.clip(p["ell"], 0.0, 1 - settings.q_min - 1e-3)), [0.0, 1.0 - settings.q_min])
    sersic.n.setValue(float(np.clip(p["n"], lo_n + 1e-3, hi_n - 1e-3)), [lo_n, hi_n])
    sersic.I_e.setValue(p["I_e"], [p["I_e"] * 1e-5, p["I_e"] * 1e5])
    sersic.r_e.setValue(float(np.clip(p["r_e"], lo_r + 1e-3, hi_r - 1e-3)), [lo_r, hi_r])
    model.addFunction(sersic)
    return model


def fit_sersic(image: np.ndarray, *, psf: np.ndarray, background_rms: float, zero_point: float,
               pixel_scale_arcsec: float, exposure_time_s: float | None = None, mask: np.ndarray | None = None,
               start: dict | None = None, settings: FitSettings = FitSettings()) -> dict:
    """Fit one stamp with a PSF-convolved Sérsic; returns our parameters, errors and status.

    Parameters
    ----------
    image : (S, S) array, e-/s
    psf : (P, P) array
        Effective (pixel-convolved) PSF at the image's pixel scale; its pixel response is
        removed before Imfit, which integrates the model over pixels itself.
    background_rms : float
        Per-pixel background rms, e-/s. The per-pixel sigma is
        ``sqrt(background_rms² + max(image, 0) / exposure_time_s)`` (the source term only
        when ``exposure_time_s`` is given).
    mask : (S, S) bool array, optional
        True for pixels to ignore (neighbours, bad pixels). Non-finite pixels are always ignored.
    start : dict, optional
        Starting ``x, y, mag, re, n, q, pa`` (our conventions); default from moments.

    Returns
    -------
    dict
        ``mag, re, n, q, pa, x, y``, their ``*_err`` (Imfit's formal errors), ``chi2nu``,
        ``bic`` (Imfit's Bayesian information criterion), ``status`` (converged / hit_bound /
        failed) of the best of the tries, ``time_s`` (all tries), ``start`` (the first guess)
        and ``region_px`` (side of the fitted square, ~8 moment radii plus 20 px).
    """
    t0 = time.perf_counter()
    data = FitData.prepare(image, mask=mask, background_rms=background_rms, exposure_time_s=exposure_time_s)
    moments = moment_guess(data.clean, psf=psf, background_rms=background_rms, zero_point=zero_point,
                           pixel_scale_arcsec=pixel_scale_arcsec, mask=data.bad)
    start = moments if start is None else start
    psf_fit = remove_pixel_response(psf)  # Imfit integrates over pixels itself
    # The region comes from the moments whatever the start, so that the Sérsic and bulge + disk
    # fits of a stamp see the same pixels and their BICs compare.
    clean, sigma, bad, corner = data.region(moments["re"] / pixel_scale_arcsec, settings.min_region_px)
    start_in_region = dict(start, x=start["x"] - corner, y=start["y"] - corner)
    # Levenberg–Marquardt can settle in a wrong minimum (seen for compact galaxies started
    # from moments); if the fit is poor, try two other starts and keep the best chi².
    alternatives = [dict(start_in_region, n=n_start, re=start["re"] * re_factor)
                    for n_start, re_factor in ((4.0, 0.5), (1.0, 2.0))]
    best = best_fit(lambda s: _run_imfit(clean, sigma, bad, psf_fit, s, settings, zero_point, pixel_scale_arcsec),
                    start_in_region, alternatives, settings.restart_chi2nu)
    return finish_fit(best, corner=corner, start=start, region_px=clean.shape[0], t0=t0)


def failed_sersic(**extra) -> dict:
    """A single-Sérsic result with every parameter and error NaN and status ``failed``."""
    return failed_result(SERSIC_KEYS, **extra)


def _run_imfit(image, sigma, bad, psf, start, settings, zero_point, scale) -> dict:
    result = failed_sersic(chi2nu=np.inf)
    try:
        fit, fitter = run_imfit(_model(start, settings, zero_point, scale), image, sigma, bad, psf, settings)
    except Exception as exc:  # noqa: BLE001 - a failed fit is a result, not a crash
        result["error"] = f"{type(exc).__name__}: {exc}"
        return result
    names = ["X0", "Y0", "PA", "ell", "n", "I_e", "r_e"]
    values = dict(zip(names, fit.params, strict=True))
    # Imfit gives no errors when the fit did not converge.
    param_errs = fit.get("paramErrs")
    errs = dict(zip(names, param_errs if param_errs is not None else np.full(len(names), np.nan), strict=True))
    ours = imfit_to_sersic(values, zero_point=zero_point, pixel_scale_arcsec=scale)
    result.update({"mag": ours["mag"], "re": ours["re_arcsec"], "n": ours["n"], "q": ours["q"],
                   "pa": float(wrap_pa(ours["pa_deg"])), "x": ours["x"], "y": ours["y"],
                   "x_err": errs["X0"], "y_err": errs["Y0"]})
    result.update({f"{k}_err": v for k, v in sersic_errors(values, errs, zero_point, scale).items()})
    result.update(fit_summary(fit, fitter))
    return result
