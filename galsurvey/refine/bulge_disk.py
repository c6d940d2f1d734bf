"""The batched bulge + disk fit, started from the bulge + disk CNN: two PSF-convolved Sérsics sharing one centre.

:func:`refine_bulge_disk` fits, for every stamp of a batch at once, the total flux, the centre,
B/T, the bulge's ``re, n, q, PA``, the disk's ``re, q, PA`` (its n fixed at 1, as in the
simulation priors and the classical fit of :mod:`galsurvey.fit.bulge_disk`) and a constant sky,
with the engine of :mod:`galsurvey.refine.lm` (the single-Sérsic fit's weights, masks, sky and
windows). The model is linear in the two components: its spectrum and derivatives are the
components' Fourier-space profiles (:func:`~galsurvey.nets.render.profile_factors`), weighted by
``B/T`` and ``1 − B/T``, through one phase and PSF product of the total flux ``F``.

- **Parameters**: ``ln F`` (total flux), ``x, y``, ``B/T`` (bounded to 0–1: at 0 the bulge's
  shape is held, having no light to measure it by, and its magnitude is inf; at 1 likewise the
  disk's), the bulge's ``ln re, ln n`` (n within :data:`BULGE_N_RANGE`: the bulge is by
  definition the component with n > 1, so the labels cannot swap), ``q, pa`` and the disk's
  ``ln re, q, pa``.
- **Prior** (unless switched off): the bulge + disk CNN's estimate and σ on ``ln F, B/T``, the
  bulge's ``ln re, ln n, q`` and the disk's ``ln re, q, pa``. The CNN gives no bulge PA: its prior
  is the disk's PA with σ :data:`BULGE_PA_PRIOR_DEG` (bulges are near-aligned with their disks;
  the simulator draws 5°), which keeps a round or faint bulge's PA from wandering.
- **Errors** from the sandwich covariance of :mod:`~galsurvey.refine.lm`; those of the
  component magnitudes include the covariance of the total flux and B/T, that of ``total_re``
  the covariance of B/T and the components' radii, n and shapes (through the derivatives of
  :func:`~galsurvey.conventions.bulge_disk_total_re_many`). A parameter the data and the prior
  leave unmeasured (the bulge's shape at B/T = 0 without prior) has a NaN error. On stamps given
  with masks (cutouts) the errors are scaled by the bulge + disk factors of
  :mod:`~galsurvey.refine.calibration`, by the share masked within 3 ``total_re`` + 5 px.
"""

from __future__ import annotations

import numpy as np
import torch

from ..conventions import bulge_disk_total_re_many, flux_to_mag, mag_to_flux
from ..nets.render import N_RANGE, centred_spectra, profile_factors
from .calibration import scale_errors
from .lm import Q_RANGE, Family, RefineSettings, common_results, fit_arguments, fit_stamps, usable_pixels, windows
from .sersic import mask_share

__all__ = ["BULGE_DISK", "BULGE_N_RANGE", "BULGE_PA_PRIOR_DEG", "refine_bulge_disk"]

#: The bulge's Sérsic index range (the disk's is 1), as the classical bulge + disk fit's lower bound.
BULGE_N_RANGE = (1.5, N_RANGE[1])
#: σ of the prior of the bulge's PA about the disk's (degrees; with the CNN's disk PA error in quadrature).
BULGE_PA_PRIOR_DEG = 10.0


def _spectra(theta: torch.Tensor, psf_hat: torch.Tensor, length: int, derivatives: bool = True) -> torch.Tensor:
    """Spectra of bulge + disk models and their 10 derivatives: (B, 11, L, L//2 + 1) (without ``derivatives``
    the model alone, (B, 1, ...)).

    The two components share the centre and the PSF, so their real profiles are combined first and put through
    the centre's phase and the PSF once (:func:`~galsurvey.nets.render.centred_spectra`); the disk, an
    exponential, is drawn analytically."""
    ln_f, x, y, bt = theta[:, 0], theta[:, 1], theta[:, 2], theta[:, 3, None, None]
    bulge, d_bulge = profile_factors(*theta[:, 4:8].unbind(1), length, derivatives)  # ln re, ln n, q, pa
    disk, d_disk = profile_factors(theta[:, 8], None, theta[:, 9], theta[:, 10], length, derivatives)  # ln re, q, pa
    model = (bt * bulge + (1 - bt) * disk)[:, None]
    if not derivatives:
        return centred_spectra(ln_f, x, y, model, psf_hat, length, derivatives=False)
    factors = torch.cat([model, (bulge - disk)[:, None], bt[:, None] * d_bulge, (1 - bt)[:, None] * d_disk], 1)
    return centred_spectra(ln_f, x, y, factors, psf_hat, length)


#: Bounds of the components' ``ln re`` (pixels): a component with little light and no prior has little to hold
#: its radius, which must not run off to where the model cannot be drawn.
_LN_RE_RANGE = (float(np.log(0.05)), float(np.log(1000.0)))
#: Bulge + disk: ``ln F, x, y, B/T``, the bulge's ``ln re, ln n, q, pa`` and the disk's ``ln re, q, pa``.
BULGE_DISK = Family("bulge_disk", _spectra,
                    lower=(-np.inf, -np.inf, -np.inf, 0.0, _LN_RE_RANGE[0], float(np.log(BULGE_N_RANGE[0])),
                           Q_RANGE[0], -np.inf, _LN_RE_RANGE[0], Q_RANGE[0], -np.inf),
                    upper=(np.inf, np.inf, np.inf, 1.0, _LN_RE_RANGE[1], float(np.log(BULGE_N_RANGE[1])),
                           Q_RANGE[1], np.inf, _LN_RE_RANGE[1], Q_RANGE[1], np.inf), angles=(7, 10))


def refine_bulge_disk(images, start: dict, *, psf, background_rms, zero_point: float, pixel_scale_arcsec: float,
                      exposure_time_s=None, masks=None, settings: RefineSettings | None = None) -> dict:
    """Refine bulge + disk parameters of stamps that share one PSF.

    Parameters
    ----------
    images : (N, S, S) float array, e-/s
        Background-subtracted stamps, the galaxy near the centre pixel.
    start : dict of (N,) arrays
        ``bd_mag`` (total, AB), ``bt``, ``bulge_re, bulge_n, bulge_q``, ``disk_re, disk_q, disk_pa`` (semi-major
        arcsec, degrees from +y) and their ``*_err`` (the prior's σ), and the centre ``x, y`` (0-based pixels):
        the bulge + disk CNN's columns without their ``cnn_`` prefix.
    psf, background_rms, zero_point, pixel_scale_arcsec, exposure_time_s, masks, settings
        As for :func:`~galsurvey.refine.sersic.refine_sersic`.

    Returns
    -------
    dict of (N,) arrays
        :data:`~galsurvey.io.catalog.BULGE_DISK_COLUMNS` with ``*_err``, ``bulge_pa`` with ``bulge_pa_err``,
        ``x, y``, ``chi2nu``, ``flux_snr``, ``status`` (:data:`~galsurvey.io.catalog.REFINE_STATUSES`),
        ``iterations``, ``sky, sky_err``, ``mask_share`` (within 3 ``total_re`` + 5 px), ``theta``, ``window``,
        ``grid`` (as :func:`~galsurvey.refine.sersic.refine_sersic`'s); parameters NaN unless the status is
        ``converged`` or ``max_iter``.
    """
    settings = settings or RefineSettings()
    images = np.asarray(images, dtype=np.float32)
    count = len(images)
    rms = np.broadcast_to(np.asarray(background_rms, dtype=np.float64), (count,))
    get = {k: np.asarray(v, dtype=float) for k, v in start.items()}
    flux = mag_to_flux(get["bd_mag"], zero_point)
    bt = np.clip(get["bt"], 0.0, 1.0)
    bulge_re, disk_re = get["bulge_re"] / pixel_scale_arcsec, get["disk_re"] / pixel_scale_arcsec
    pa = np.radians(get["disk_pa"])
    theta0 = np.stack([np.log(flux), get["x"], get["y"], bt, np.log(bulge_re),
                       np.log(np.clip(get["bulge_n"], *BULGE_N_RANGE)), np.clip(get["bulge_q"], *Q_RANGE), pa,
                       np.log(disk_re), np.clip(get["disk_q"], *Q_RANGE), pa], axis=1)
    free = np.full(count, np.inf)
    sigma = np.stack([get["bd_mag_err"] * np.log(10) / 2.5, free, free, get["bt_err"],
                      get["bulge_re_err"] / get["bulge_re"], get["bulge_n_err"] / get["bulge_n"], get["bulge_q_err"],
                      np.radians(np.hypot(get["disk_pa_err"], BULGE_PA_PRIOR_DEG)),
                      get["disk_re_err"] / get["disk_re"], get["disk_q_err"], np.radians(get["disk_pa_err"])], axis=1)
    good = usable_pixels(images, masks)
    window, length = windows([(flux * bt, bulge_re, get["bulge_n"]), (flux * (1 - bt), disk_re, np.ones(count))],
                             rms, images.shape[-1])
    fitted = fit_stamps(BULGE_DISK, images, good, **fit_arguments(theta0, sigma, rms, exposure_time_s, settings),
                        psf=psf, sides=window, grids=length)
    out = _result(fitted, theta0, zero_point, pixel_scale_arcsec)
    out["mask_share"] = mask_share(~good, out["x"], out["y"], out["total_re"] / pixel_scale_arcsec)
    scale_errors(out, "bulge_disk", signal=settings.signal_calibration, prior=settings.prior,
                 share=masks is not None and settings.cutout_calibration, background_rms=rms)
    return out


def _result(fitted, theta0, zero_point: float, scale: float) -> dict:
    """:func:`refine_bulge_disk`'s result dict from the engine's."""
    theta, cov = fitted.theta, fitted.cov
    out, err, nan = common_results(fitted, theta0, BULGE_DISK)
    var = np.clip(np.diagonal(cov, axis1=1, axis2=2), 0, None)
    mag_scale = 2.5 / np.log(10)
    flux, bt = np.exp(theta[:, 0]), theta[:, 3]
    out["bd_mag"], out["bd_mag_err"] = flux_to_mag(flux, zero_point) * nan, mag_scale * err[:, 0] * nan
    out["bt"], out["bt_err"] = bt * nan, err[:, 3] * nan
    with np.errstate(divide="ignore", invalid="ignore"):
        for name, share, sign in (("bulge", bt, 1.0), ("disk", 1 - bt, -1.0)):
            # mag = zp - 2.5 log10(F · share): d mag ∝ d ln F ± d bt / share
            out[f"{name}_mag"] = np.where(share > 0, flux_to_mag(flux * share, zero_point), np.inf) * nan
            component_var = var[:, 0] + 2 * sign * cov[:, 0, 3] / share + var[:, 3] / share**2
            out[f"{name}_mag_err"] = np.where(share > 0, mag_scale * np.sqrt(np.clip(component_var, 0, None)),
                                              np.nan) * nan
    for name, k in (("bulge_re", 4), ("disk_re", 8)):
        out[name] = np.exp(theta[:, k]) * scale * nan
        out[f"{name}_err"] = out[name] * err[:, k]
    out["bulge_n"] = np.exp(theta[:, 5]) * nan
    out["bulge_n_err"] = out["bulge_n"] * err[:, 5]
    for name, k in (("bulge_q", 6), ("disk_q", 9)):
        out[name], out[f"{name}_err"] = theta[:, k] * nan, err[:, k] * nan
    for name, k in (("bulge_pa", 7), ("disk_pa", 10)):
        out[name] = np.degrees(np.remainder(theta[:, k], np.pi)) * nan
        out[f"{name}_err"] = np.minimum(np.degrees(err[:, k]), 90.0) * nan
    out["total_re"], out["total_re_err"] = _total_re(out, cov)
    return out


def _total_re(out: dict, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``total_re`` and its error per galaxy (NaN without parameters), all galaxies at once: the error from the
    fit's covariance of B/T and the components' radii, n and shapes (correlated: a larger bulge is a fainter disk;
    the disk's shape is the aperture's, which matters most where the bulge dominates)."""
    total, total_err = np.full(len(out["bt"]), np.nan), np.full(len(out["bt"]), np.nan)
    k = np.flatnonzero(np.isfinite(out["bt"]))
    if len(k) == 0:
        return total, total_err
    ours = {key: out[key][k] for key in ("bt", "bulge_re", "bulge_n", "bulge_q", "bulge_pa", "disk_re", "disk_q",
                                         "disk_pa")}
    total[k], grad = bulge_disk_total_re_many({**ours, "disk_n": np.ones(len(k))}, gradient=True)
    # d total_re / d θ for θ = bt, ln re_b, ln n_b, q_b, pa_b, ln re_d, q_d, pa_d (indices 3-10 of the fit's
    # parameters; PAs in radians).
    per_radian = 180.0 / np.pi
    g = np.stack([grad["bt"], grad["bulge_re"] * ours["bulge_re"], grad["bulge_n"] * ours["bulge_n"],
                  grad["bulge_q"], grad["bulge_pa"] * per_radian, grad["disk_re"] * ours["disk_re"], grad["disk_q"],
                  grad["disk_pa"] * per_radian], axis=1)
    block = cov[np.ix_(k, range(3, 11), range(3, 11))]
    # An unmeasured bulge (B/T = 0, no prior) has NaN variances and no weight in total_re (its gradient is 0).
    total_err[k] = np.sqrt(np.clip(np.einsum("bi,bij,bj->b", g, np.nan_to_num(block), g), 0, None))
    return total, total_err
