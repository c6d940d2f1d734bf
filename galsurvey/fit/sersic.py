"""Single-Sérsic fits with pyimfit (Imfit's Levenberg–Marquardt), PSF-convolved.

One stamp at a time (``fit_sersic``) or many in parallel Dask processes with one thread
each (``fit_stamps``). Starting values come from image moments (the default, independent
of the CNN) or from given parameters (e.g. the CNN's). Parameters go in and out in our
conventions (``galsurvey.conventions``); the conversions to Imfit's happen there.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from functools import partial

import numpy as np

from ..conventions import SERSIC_PARAMETERS, STAMP_CENTER, flux_to_mag, imfit_to_sersic, sersic_to_imfit, wrap_pa
from ..moments import image_moments
from ..sim.psf import remove_pixel_response

__all__ = ["FIT_STATUSES", "FitData", "FitSettings", "ImfitSettings", "best_fit", "finish_fit", "fit_or_fail",
           "fit_sersic", "fit_stamps", "model_functions", "moment_guess"]

#: ``timed_out`` comes from :class:`~galsurvey.fit.guarded.GuardedFitter` (a fit stopped at its time limit).
FIT_STATUSES = ("converged", "hit_bound", "failed", "timed_out")
PARAMETERS = SERSIC_PARAMETERS


@dataclass(frozen=True)
class ImfitSettings:
    """Bounds and options shared by the single-Sérsic and the bulge + disk fits."""

    q_min: float = 0.05
    """Smallest axis ratio of a component (largest ellipticity 1 - q_min)."""
    re_range_px: tuple[float, float] = (0.2, 400.0)
    """Bounds of a component's semi-major half-light radius, pixels."""
    center_box_px: float = 4.0
    """The centre may move this far from its start, pixels per axis."""
    ftol: float = 1e-8
    """Imfit's relative tolerance on chi² for convergence."""
    min_region_px: int = 48
    """Smallest side of the square region around the centre that is fitted, pixels."""
    restart_chi2nu: float = 1.5
    """A fit with a larger reduced chi² is retried from two other starts (single Sérsic: n = 4 and n = 1;
    bulge + disk: B/T = 0.8 and 0.15)."""


@dataclass(frozen=True)
class FitSettings(ImfitSettings):
    """Bounds and options of the single-Sérsic fit."""

    n_range: tuple[float, float] = (0.2, 8.0)
    """Bounds of the Sérsic index."""


def moment_guess(image: np.ndarray, *, psf: np.ndarray, background_rms: float, zero_point: float,
                 pixel_scale_arcsec: float, mask: np.ndarray | None = None) -> dict:
    """Starting parameters from image moments around the stamp centre (our conventions)."""
    c = float(STAMP_CENTER)
    m = image_moments(image, mask=mask, radius_px=40, center=(c, c), threshold=2.0 * background_rms, psf=psf)
    ny, nx = image.shape
    yy, xx = np.mgrid[:ny, :nx]
    window = (xx - c) ** 2 + (yy - c) ** 2 <= 40**2
    if mask is not None:
        window &= ~mask
    flux = float(np.nansum(image[window]))
    if not np.isfinite(m.x) or not flux > 0:
        return {"x": c, "y": c, "mag": zero_point - 2.5 * np.log10(max(flux, 1e-3)), "re": 3 * pixel_scale_arcsec,
                "n": 1.5, "q": 0.7, "pa": 0.0}
    q = float(np.clip(m.q, 0.1, 0.95))
    # A Gaussian has semi-major Re = 1.177 sigma_major; sigma_px is the geometric mean.
    re_px = max(1.177 * m.sigma_px / np.sqrt(q), 0.6)
    return {"x": float(np.clip(m.x, c - 3, c + 3)), "y": float(np.clip(m.y, c - 3, c + 3)),
            "mag": float(flux_to_mag(flux, zero_point)), "re": re_px * pixel_scale_arcsec, "n": 1.5, "q": q,
            "pa": float(m.pa_deg)}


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


def _errors(values: dict, errs: dict, zero_point: float, scale: float) -> dict:
    """1-sigma errors in our parameters from Imfit's, propagated to first order (no covariances)."""
    out = {"re": errs["r_e"] * scale, "n": errs["n"], "q": errs["ell"], "pa": errs["PA"]}
    # d mag from I_e, r_e, n, ell by finite differences of the total-flux formula.
    base = imfit_to_sersic(values, zero_point=zero_point, pixel_scale_arcsec=scale)["mag"]
    var = 0.0
    for key in ("I_e", "r_e", "n", "ell"):
        step = max(abs(values[key]) * 1e-4, 1e-8)
        shifted = dict(values, **{key: values[key] + step})
        dmag = (imfit_to_sersic(shifted, zero_point=zero_point, pixel_scale_arcsec=scale)["mag"] - base) / step
        var += (dmag * errs[key]) ** 2
    out["mag"] = float(np.sqrt(var))
    return out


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


def best_fit(run, start: dict, alternatives: list[dict], restart_chi2nu: float) -> dict:
    """``run(start)``; if its reduced chi² is above ``restart_chi2nu`` (or not finite), ``run`` each of the
    ``alternatives`` too and keep the result with the lowest chi²."""
    best = run(start)
    if not best["chi2nu"] <= restart_chi2nu:
        for alternative in alternatives:
            trial = run(alternative)
            if trial["chi2nu"] < best["chi2nu"] or not np.isfinite(best["chi2nu"]):
                best = trial
    return best


def finish_fit(best: dict, *, corner: int, start: dict, region_px: int, t0: float) -> dict:
    """A fit result in stamp coordinates, with its first start, region size and wall time (since ``t0``)."""
    best["x"] += corner
    best["y"] += corner
    if not np.isfinite(best["chi2nu"]):
        best["chi2nu"] = np.nan
    best["start"] = start
    best["region_px"] = region_px
    best["time_s"] = time.perf_counter() - t0
    return best


@dataclass(frozen=True)
class FitData:
    """A stamp ready for Imfit: bad pixels (non-finite or masked) zeroed and flagged, per-pixel sigma."""

    clean: np.ndarray
    sigma: np.ndarray
    bad: np.ndarray

    @classmethod
    def prepare(cls, image, *, mask, background_rms, exposure_time_s) -> FitData:
        image = np.asarray(image, dtype=np.float64)
        bad = ~np.isfinite(image)
        if mask is not None:
            bad |= np.asarray(mask, dtype=bool)
        clean = np.where(bad, 0.0, image)
        var = np.full(image.shape, float(background_rms) ** 2)
        if exposure_time_s:
            var = var + np.clip(clean, 0.0, None) / exposure_time_s
        return cls(clean, np.sqrt(var), bad)

    def region(self, re_px: float, min_region_px: int):
        """``clean, sigma, bad`` of the centred square that holds the galaxy, and its corner offset (px).

        The square is ~8 Re plus 20 px across, at least ``min_region_px``: the cost of each
        model evaluation grows with the area.
        """
        half = _region_half_size(re_px, self.clean.shape[0], min_region_px)
        c = self.clean.shape[0] // 2
        cut = (slice(c - half, c + half), slice(c - half, c + half))
        return self.clean[cut], self.sigma[cut], self.bad[cut], c - half


def _failed(**extra) -> dict:
    """A result with every parameter and error NaN and status ``failed``."""
    result = {f"{p}{s}": np.nan for p in (*PARAMETERS, "x", "y") for s in ("", "_err")}
    return {**result, "chi2nu": np.nan, "bic": np.nan, "status": "failed", **extra}


def _region_half_size(re_px: float, size: int, minimum: int) -> int:
    """Half the side of the fitted square: 4 Re plus 10 pixels of PSF and sky, within [minimum/2, size/2]."""
    return int(np.clip(np.ceil(4.0 * re_px + 10.0), minimum // 2, size // 2))


def run_imfit(model, image, sigma, bad, psf, ftol: float):
    """Imfit's Levenberg–Marquardt on one model description (one thread); returns (fit result, fitter)."""
    import pyimfit

    fitter = pyimfit.Imfit(model, psf=psf, maxThreads=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fitter.fit(image, error=sigma, mask=bad.astype(np.int32), solver="LM", ftol=ftol)
    return fit, fitter


def fit_summary(fit, fitter) -> dict:
    """``chi2nu``, ``bic`` and ``status`` (converged, hit_bound: a parameter pegged at a bound, failed) of a fit."""
    status = "failed" if not fit.fitConverged else "hit_bound" if fitter.nPegged > 0 else "converged"
    return {"chi2nu": float(fit.fitStatReduced), "bic": float(fitter.BIC), "status": status}


def _run_imfit(image, sigma, bad, psf, start, settings, zero_point, scale) -> dict:
    result = _failed(chi2nu=np.inf)
    try:
        fit, fitter = run_imfit(_model(start, settings, zero_point, scale), image, sigma, bad, psf, settings.ftol)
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
    result.update({f"{k}_err": v for k, v in _errors(values, errs, zero_point, scale).items()})
    result.update(fit_summary(fit, fitter))
    return result


def model_functions(model: str):
    """``(fit, failed)`` of ``model`` (``sersic`` or ``bulge_disk``): its one-stamp fit and its all-NaN result."""
    if model == "bulge_disk":
        from .bulge_disk import _failed as failed_bd
        from .bulge_disk import fit_bulge_disk

        return fit_bulge_disk, failed_bd
    return fit_sersic, _failed


def fit_or_fail(model: str, image, **kwargs) -> dict:
    """The fit of ``model``, but an unexpected error in one fit is that fit's ``failed`` status, not the run's end."""
    fit, failed = model_functions(model)
    t0 = time.perf_counter()
    try:
        return fit(image, **kwargs)
    except Exception as exc:  # noqa: BLE001
        return failed(error=f"{type(exc).__name__}: {exc}", time_s=time.perf_counter() - t0)


def _fit_chunk(images, masks, starts, rms, kwargs, model, time_limit_s):
    if time_limit_s is None:
        fit = partial(fit_or_fail, model)
    else:
        from .guarded import shared_fitter

        fit = partial(shared_fitter(time_limit_s).fit, model=model)
    return [fit(img, mask=m, start=s, background_rms=float(r), **kwargs)
            for img, m, s, r in zip(images, masks, starts, rms, strict=True)]


def fit_stamps(images, *, psf, background_rms, zero_point, pixel_scale_arcsec, exposure_time_s=None, masks=None,
               starts=None, workers: int | None = None, chunk: int = 8, progress: bool = False,
               model: str = "sersic", time_limit_s: float | None = None) -> list[dict]:
    """Fit many stamps in parallel Dask processes (one Imfit thread each); results in input order.

    ``background_rms`` is a scalar or one value per stamp, ``masks`` None or one (S, S) bool
    array per stamp, ``starts`` None or one start dict (or None, for moments) per stamp;
    ``model`` is ``sersic`` (:func:`fit_sersic`) or ``bulge_disk``
    (:func:`~galsurvey.fit.bulge_disk.fit_bulge_disk`). With ``time_limit_s`` each fit runs in a
    :class:`~galsurvey.fit.guarded.GuardedFitter` and one that runs longer is stopped (status
    ``timed_out``).
    """
    import os

    import dask

    from ..parallel import compute

    n = len(images)
    rms = np.broadcast_to(np.asarray(background_rms, dtype=float), (n,))
    masks = [None] * n if masks is None else masks
    starts = [None] * n if starts is None else list(starts)
    kwargs = {"psf": np.asarray(psf, dtype=float), "zero_point": zero_point, "pixel_scale_arcsec": pixel_scale_arcsec,
              "exposure_time_s": exposure_time_s}
    tasks = [dask.delayed(_fit_chunk)(np.asarray(images[i:i + chunk], dtype=np.float32), masks[i:i + chunk],
                                      starts[i:i + chunk], rms[i:i + chunk], kwargs, model, time_limit_s)
             for i in range(0, n, chunk)]
    parts = compute(tasks, workers or len(os.sched_getaffinity(0)), progress)
    return [r for part in parts for r in part]
