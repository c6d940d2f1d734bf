"""Bulge + disk fits with pyimfit: two PSF-convolved Sérsic functions sharing one centre.

The classical baseline beside the bulge + disk CNN, in the same conventions and output
style as :func:`~galsurvey.fit.sersic.fit_sersic`. As in the simulation priors, the *disk*
is exponential (n fixed at 1) and the *bulge* is the component whose n is free within
``bulge_n_range`` (>= 1.5), so the labels cannot swap. Each component has its own radius,
axis ratio and PA. Starting values come from image moments (the default) or from given
parameters (e.g. the bulge + disk CNN's); a poor fit is retried from bulge-dominated and
disk-dominated starts and the best chi² is kept.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..conventions import bulge_disk_total_re, imfit_to_sersic, mag_to_flux, sersic_to_imfit, wrap_pa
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

__all__ = ["BULGE_DISK_KEYS", "BulgeDiskFitSettings", "bulge_disk_start", "failed_bulge_disk", "fit_bulge_disk"]

#: Parameters of a bulge + disk result; each also has an ``_err``.
BULGE_DISK_KEYS = ("mag", "bt", "bulge_mag", "bulge_re", "bulge_n", "bulge_q", "bulge_pa", "disk_mag", "disk_re",
                   "disk_q", "disk_pa", "total_re", "x", "y")
_COMPONENTS = ("bulge", "disk")
_IMFIT_NAMES = ("PA", "ell", "n", "I_e", "r_e")


@dataclass(frozen=True)
class BulgeDiskFitSettings(ImfitSettings):
    """Bounds and options of the bulge + disk fit (the shared ones apply to each component)."""

    bulge_n_range: tuple[float, float] = (1.5, 8.0)
    """Bounds of the bulge's Sérsic index (the disk's is fixed at ``disk_n``)."""
    disk_n: float = 1.0
    """The disk's Sérsic index (exponential), as in the simulation priors."""


def failed_bulge_disk(**extra) -> dict:
    """A bulge + disk result with every parameter and error NaN and status ``failed``."""
    return failed_result(BULGE_DISK_KEYS, **extra)


def bulge_disk_start(single: dict, bt: float = 0.4) -> dict:
    """A bulge + disk start from a single-component guess (``x, y, mag, re, q, pa``) and a B/T.

    The bulge gets a third of the radius and n = 3, the disk 1.2 times the radius; both the
    guess's axis ratio (the bulge rounder) and PA.

    Parameters
    ----------
    single : dict
        ``x, y`` (0-based pixels), ``mag`` (AB), ``re`` (semi-major, arcsec), ``q`` and ``pa`` (degrees from +y),
        e.g. from :func:`~galsurvey.fit.imfit.moment_guess`; other keys are ignored.
    bt : float
        Bulge-to-total flux ratio of the start.

    Returns
    -------
    dict
        ``x, y, mag, bt, bulge_re, bulge_n, bulge_q, bulge_pa, disk_re, disk_q, disk_pa``, the ``start`` of
        :func:`fit_bulge_disk`.
    """
    return {"x": single["x"], "y": single["y"], "mag": single["mag"], "bt": bt,
            "bulge_re": 0.35 * single["re"], "bulge_n": 3.0, "bulge_q": float(min(single["q"] + 0.2, 0.95)),
            "bulge_pa": single["pa"], "disk_re": 1.2 * single["re"], "disk_q": single["q"], "disk_pa": single["pa"]}


def _component_imfit(start: dict, c: str, n: float, zero_point: float, scale: float) -> dict:
    fraction = start["bt"] if c == "bulge" else 1.0 - start["bt"]
    mag = start["mag"] - 2.5 * np.log10(np.clip(fraction, 0.02, 0.98))
    return sersic_to_imfit(x=start["x"], y=start["y"], mag=mag, re_arcsec=start[f"{c}_re"], n=n,
                           q=start[f"{c}_q"], pa_deg=start[f"{c}_pa"], zero_point=zero_point,
                           pixel_scale_arcsec=scale)


def _model(start: dict, settings: BulgeDiskFitSettings, zero_point: float, scale: float):
    import pyimfit

    lo_n, hi_n = settings.bulge_n_range
    lo_r, hi_r = settings.re_range_px
    model = pyimfit.SimpleModelDescription()
    box = settings.center_box_px
    bulge_n = float(np.clip(start["bulge_n"], lo_n + 1e-3, hi_n - 1e-3))
    for c in _COMPONENTS:
        p = _component_imfit(start, c, bulge_n if c == "bulge" else settings.disk_n, zero_point, scale)
        if c == "bulge":
            model.x0.setValue(p["X0"], [p["X0"] - box, p["X0"] + box])
            model.y0.setValue(p["Y0"], [p["Y0"] - box, p["Y0"] + box])
        f = pyimfit.make_imfit_function("Sersic", label=c)
        f.PA.setValue(p["PA"], [p["PA"] - 90.0, p["PA"] + 90.0])
        f.ell.setValue(float(np.clip(p["ell"], 0.0, 1 - settings.q_min - 1e-3)), [0.0, 1.0 - settings.q_min])
        if c == "bulge":
            f.n.setValue(bulge_n, [lo_n, hi_n])
        else:
            f.n.setValue(settings.disk_n, fixed=True)
        f.I_e.setValue(p["I_e"], [p["I_e"] * 1e-5, p["I_e"] * 1e5])
        f.r_e.setValue(float(np.clip(p["r_e"], lo_r + 1e-3, hi_r - 1e-3)), [lo_r, hi_r])
        model.addFunction(f)
    return model


def _total_re_and_error(ours: dict, errs: dict) -> tuple[float, float]:
    """Total half-light radius and its error, by finite differences in B/T and the component radii and n."""
    base = bulge_disk_total_re(ours)
    var = 0.0
    for key in ("bt", "bulge_re", "disk_re", "bulge_n"):
        if not np.isfinite(errs[key]) or errs[key] == 0:
            continue
        step = max(abs(ours[key]) * 1e-3, 1e-5)
        if key == "bt":
            step = min(step, 1.0 - ours["bt"]) if ours["bt"] < 0.5 else -min(step, ours["bt"])
        shifted = dict(ours, **{key: ours[key] + step})
        var += ((bulge_disk_total_re(shifted) - base) / step * errs[key]) ** 2
    return base, float(np.sqrt(var))


def _results(values: list, errors, zero_point: float, scale: float) -> dict:
    """Our bulge + disk parameters and errors from Imfit's (X0, Y0, then PA, ell, n, I_e, r_e per component)."""
    out = {"x": values[0] - 1.0, "y": values[1] - 1.0, "x_err": errors[0], "y_err": errors[1]}
    flux, flux_err = {}, {}
    for i, c in enumerate(_COMPONENTS):
        raw = {"X0": values[0], "Y0": values[1], **dict(zip(_IMFIT_NAMES, values[2 + 5 * i:7 + 5 * i], strict=True))}
        raw_err = dict(zip(_IMFIT_NAMES, errors[2 + 5 * i:7 + 5 * i], strict=True))
        ours = imfit_to_sersic(raw, zero_point=zero_point, pixel_scale_arcsec=scale)
        comp_err = sersic_errors(raw, raw_err, zero_point, scale)
        out.update({f"{c}_mag": ours["mag"], f"{c}_re": ours["re_arcsec"], f"{c}_n": ours["n"], f"{c}_q": ours["q"],
                    f"{c}_pa": float(wrap_pa(ours["pa_deg"])), f"{c}_mag_err": comp_err["mag"],
                    f"{c}_re_err": comp_err["re"], f"{c}_n_err": comp_err["n"], f"{c}_q_err": comp_err["q"],
                    f"{c}_pa_err": comp_err["pa"]})
        flux[c] = float(mag_to_flux(ours["mag"], zero_point))
        flux_err[c] = flux[c] * comp_err["mag"] / (2.5 / np.log(10.0))
    total = flux["bulge"] + flux["disk"]
    out["mag"] = float(zero_point - 2.5 * np.log10(total))
    out["mag_err"] = float(2.5 / np.log(10.0) * np.hypot(flux_err["bulge"], flux_err["disk"]) / total)
    out["bt"] = flux["bulge"] / total
    out["bt_err"] = float(np.hypot(flux["disk"] * flux_err["bulge"], flux["bulge"] * flux_err["disk"]) / total**2)
    out["total_re"], out["total_re_err"] = _total_re_and_error(
        out, {k: out[f"{k}_err"] for k in ("bt", "bulge_re", "disk_re", "bulge_n")})
    out.pop("disk_n")
    out.pop("disk_n_err")
    return out


def _run_imfit(clean, sigma, bad, psf, start, settings, zero_point, scale) -> dict:
    result = failed_bulge_disk(chi2nu=np.inf)
    try:
        fit, fitter = run_imfit(_model(start, settings, zero_point, scale), clean, sigma, bad, psf, settings)
    except Exception as exc:  # noqa: BLE001 - a failed fit is a result, not a crash
        result["error"] = f"{type(exc).__name__}: {exc}"
        return result
    values = list(fit.params)
    errors = fit.get("paramErrs")  # None when the fit did not converge
    errors = list(errors) if errors is not None else [np.nan] * len(values)
    with np.errstate(divide="ignore", invalid="ignore"):
        result.update(_results(values, errors, zero_point, scale))
    result.update(fit_summary(fit, fitter))
    return result


def fit_bulge_disk(image: np.ndarray, *, psf: np.ndarray, background_rms: float, zero_point: float,
                   pixel_scale_arcsec: float, exposure_time_s: float | None = None, mask: np.ndarray | None = None,
                   start: dict | None = None, settings: BulgeDiskFitSettings = BulgeDiskFitSettings()) -> dict:
    """Fit one stamp with a PSF-convolved bulge + disk; returns our parameters, errors and status.

    Parameters are as for :func:`~galsurvey.fit.sersic.fit_sersic`; ``start`` holds ``x, y,
    mag, bt, bulge_re, bulge_n, bulge_q, bulge_pa, disk_re, disk_q, disk_pa`` (default:
    :func:`bulge_disk_start` of the moments).

    Returns
    -------
    dict
        ``BULGE_DISK_KEYS`` and their ``*_err`` (Imfit's formal errors, propagated to the
        total magnitude, B/T and total radius as independent), ``chi2nu``, ``bic`` (Imfit's
        Bayesian information criterion, to compare with the single-Sérsic fit), ``status``,
        ``time_s``, ``start`` and ``region_px``.
    """
    t0 = time.perf_counter()
    data = FitData.prepare(image, mask=mask, background_rms=background_rms, exposure_time_s=exposure_time_s)
    moments = moment_guess(data.clean, psf=psf, background_rms=background_rms, zero_point=zero_point,
                           pixel_scale_arcsec=pixel_scale_arcsec, mask=data.bad)
    start = bulge_disk_start(moments) if start is None else start
    psf_fit = remove_pixel_response(psf)
    # The same region as fit_sersic's (from the moments), so that the two BICs compare.
    clean, sigma, bad, corner = data.region(moments["re"] / pixel_scale_arcsec, settings.min_region_px)
    local = dict(start, x=start["x"] - corner, y=start["y"] - corner)
    # A poor fit is retried from a bulge-dominated and a disk-dominated start.
    single = {"x": local["x"], "y": local["y"], "mag": start["mag"], "q": start["disk_q"], "pa": start["disk_pa"],
              "re": start["disk_re"] / 1.2}
    best = best_fit(lambda s: _run_imfit(clean, sigma, bad, psf_fit, s, settings, zero_point, pixel_scale_arcsec),
                    local, [bulge_disk_start(single, bt) for bt in (0.8, 0.15)], settings.restart_chi2nu)
    return finish_fit(best, corner=corner, start=start, region_px=clean.shape[0], t0=t0)
