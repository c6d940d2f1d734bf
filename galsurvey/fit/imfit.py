"""What the single-Sérsic and the bulge + disk fits share: Imfit's settings and call, the stamp prepared
for it, starts from image moments, restarts, and the result of a failed fit.

Not a fit of its own: :mod:`.sersic` and :mod:`.bulge_disk` build their models on this.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..conventions import STAMP_CENTER, flux_to_mag, imfit_to_sersic
from ..moments import image_moments

__all__ = ["FIT_STATUSES", "FitData", "ImfitSettings", "best_fit", "failed_result", "finish_fit", "fit_summary",
           "fft_friendly_psf", "moment_guess", "run_imfit", "sersic_errors"]

#: The largest prime factor of an FFT size that Imfit's FFTW transforms at full speed: measured on region sides
#: of 48-128 px with the F160W PSF (benchmarks/bench_imfit_fft.py, docs/benchmarks.md), sizes with a factor of
#: 59 or more took 1.6-4.4 times as long as the padded size, of 37-41 1.4-1.7 times, of 43-53 up to 1.2 times.
FFT_LARGEST_PRIME = 31

#: ``timed_out`` comes from :class:`~galsurvey.fit.guarded.GuardedFitter` (a fit stopped at its time limit).
FIT_STATUSES = ("converged", "hit_bound", "failed", "timed_out")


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
    fft_max_pad: int = 8
    """Most rings of zeros put around the PSF for a fast FFT size (:func:`fft_friendly_psf`); 0: the PSF as
    given (the same fit, slower for some region sizes)."""


def moment_guess(image: np.ndarray, *, psf: np.ndarray, background_rms: float, zero_point: float,
                 pixel_scale_arcsec: float, mask: np.ndarray | None = None) -> dict:
    """Starting parameters from image moments around the stamp centre (our conventions).

    Parameters
    ----------
    image : (S, S) array, e-/s
        The stamp, centred on pixel ``(STAMP_CENTER, STAMP_CENTER)``, bad pixels zeroed.
    psf : (P, P) array
        Effective PSF at the image's pixel scale; its second moments are subtracted from the galaxy's.
    background_rms : float
        Per-pixel background rms, e-/s; pixels above 2 rms make the moments.
    zero_point : float
        AB magnitude of 1 e-/s.
    pixel_scale_arcsec : float
    mask : (S, S) bool array, optional
        True for pixels to ignore.

    Returns
    -------
    dict
        ``x, y`` (0-based pixels, within 3 px of the centre), ``mag`` (AB, flux within 40 px), ``re`` (semi-major,
        arcsec), ``n`` (1.5), ``q`` and ``pa`` (degrees from +y); fixed defaults (centre, 3 px, q = 0.7)
        where the moments fail.
    """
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


def sersic_errors(values: dict, errs: dict, zero_point: float, scale: float) -> dict:
    """1-sigma errors in our parameters from Imfit's, propagated to first order (no covariances).

    Parameters
    ----------
    values : dict
        Imfit's ``Sersic`` parameters of one component: ``X0, Y0`` (1-based pixels), ``PA``, ``ell``, ``n``, ``I_e``
        (e-/s/pixel), ``r_e`` (pixels).
    errs : dict
        Imfit's formal errors of ``PA, ell, n, I_e, r_e``, same units.
    zero_point : float
        AB magnitude of 1 e-/s.
    scale : float
        Pixel scale, arcsec/pixel.

    Returns
    -------
    dict
        Errors of ``mag`` (AB), ``re`` (arcsec), ``n``, ``q`` (that of ``ell``) and ``pa`` (degrees).
    """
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


def best_fit(run, start: dict, alternatives: list[dict], restart_chi2nu: float) -> dict:
    """``run(start)``; if its reduced chi² is above ``restart_chi2nu`` (or not finite), ``run`` each of the
    ``alternatives`` too and keep the result with the lowest chi².

    Parameters
    ----------
    run : callable
        ``run(start) -> dict``: one fit from a start, a result with ``chi2nu`` (inf when it failed).
    start : dict
        The first start.
    alternatives : list of dict
        The other starts, tried in order.
    restart_chi2nu : float
        Reduced chi² above which the alternatives are tried.
    """
    best = run(start)
    if not best["chi2nu"] <= restart_chi2nu:
        for alternative in alternatives:
            trial = run(alternative)
            if trial["chi2nu"] < best["chi2nu"] or not np.isfinite(best["chi2nu"]):
                best = trial
    return best


def finish_fit(best: dict, *, corner: int, start: dict, region_px: int, t0: float) -> dict:
    """A fit result in stamp coordinates, with its first start, region size and wall time (since ``t0``).

    Parameters
    ----------
    best : dict
        The chosen result, ``x, y`` in region pixels; changed in place and returned (non-finite ``chi2nu`` to NaN).
    corner : int
        Offset of the fitted region in the stamp, pixels (added to ``x`` and ``y``).
    start : dict
        The first start, in stamp coordinates, kept as ``start``.
    region_px : int
        Side of the fitted square, pixels.
    t0 : float
        ``time.perf_counter()`` when the fit began.
    """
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
        """The stamp ``image`` ready for Imfit.

        Parameters
        ----------
        image : (S, S) array, e-/s
        mask : (S, S) bool array or None
            True for pixels to ignore (besides the non-finite ones).
        background_rms : float
            Per-pixel background rms, e-/s.
        exposure_time_s : float or None
            Adds the source Poisson term ``max(image, 0) / exposure_time_s`` to the variance (None or 0: none).
        """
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

        Parameters
        ----------
        re_px : float
            Semi-major half-light radius of the galaxy, pixels.
        min_region_px : int
            Smallest side of the square, pixels (never more than the stamp).

        Returns
        -------
        clean, sigma, bad : (R, R) arrays
            Views of the stamp's ``clean``, ``sigma`` and ``bad`` on the region.
        corner : int
            Stamp pixel of the region's first row and column (the same on both axes).
        """
        half = _region_half_size(re_px, self.clean.shape[0], min_region_px)
        c = self.clean.shape[0] // 2
        cut = (slice(c - half, c + half), slice(c - half, c + half))
        return self.clean[cut], self.sigma[cut], self.bad[cut], c - half


def failed_result(parameters, **extra) -> dict:
    """A result with every one of ``parameters`` and its error NaN and status ``failed`` (``extra`` added).

    Parameters
    ----------
    parameters : iterable of str
        Names of the parameters (each also gets ``<name>_err``).
    **extra
        Further keys (``error``, ``time_s``, ...); they override the defaults, e.g. ``status="timed_out"``.
    """
    result = {f"{p}{s}": np.nan for p in parameters for s in ("", "_err")}
    return {**result, "chi2nu": np.nan, "bic": np.nan, "status": "failed", **extra}


def _region_half_size(re_px: float, size: int, minimum: int) -> int:
    """Half the side of the fitted square: 4 Re plus 10 pixels of PSF and sky, within [minimum/2, size/2]."""
    return int(np.clip(np.ceil(4.0 * re_px + 10.0), minimum // 2, size // 2))


def _largest_prime_factor(size: int) -> int:
    factor, largest = 2, 1
    while size > 1:
        while size % factor == 0:
            size, largest = size // factor, factor
        factor += 1
    return largest


def fft_friendly_psf(psf: np.ndarray, region_px: int, max_pad: int = 8) -> np.ndarray:
    """``psf`` with rings of zeros around it so that Imfit's FFTs of a ``region_px`` square are of a fast size.

    Imfit computes the model on the region grown by the PSF's side on every side and pads that by the side less
    one for the convolution: FFTs of ``region_px + 3 P - 1`` per axis. FFTW takes 1.6-4.4 times longer for a size
    with a large prime factor (226 = 2 x 113 for a region of 104 px and a PSF of 41 px) than for one whose
    factors are at most :data:`FFT_LARGEST_PRIME`. Zeros around the PSF do not change the convolution (the
    same chi² to 1e-15) and each ring adds 6 to the size, so the fewest rings (up to ``max_pad``) that make the
    size fast are added; none where it already is or no ring up to ``max_pad`` makes it so.

    Parameters
    ----------
    psf : (P, P) array
    region_px : int
        Side of the square fitted, pixels.
    max_pad : int
        Most rings of zeros added.
    """
    side = psf.shape[0]
    for rings in range(max_pad + 1):
        if _largest_prime_factor(region_px + 3 * (side + 2 * rings) - 1) <= FFT_LARGEST_PRIME:
            return np.pad(psf, rings) if rings else psf
    return psf


def run_imfit(model, image, sigma, bad, psf, settings: ImfitSettings):
    """Imfit's Levenberg–Marquardt on one model description (one thread); returns (fit result, fitter).

    Parameters
    ----------
    model : pyimfit.SimpleModelDescription
        Starting values and bounds in Imfit's conventions (1-based pixels, PA from +y, ell = 1 - q).
    image : (R, R) float64 array, e-/s
        The region fitted, bad pixels zeroed.
    sigma : (R, R) array, e-/s
        Per-pixel sigma.
    bad : (R, R) bool array
        True for pixels Imfit ignores.
    psf : (P, P) array
        PSF without its pixel response (Imfit integrates over pixels itself); given zeros around it for a fast
        FFT size (:func:`fft_friendly_psf`, up to ``settings.fft_max_pad`` rings).
    settings : ImfitSettings
        Its ``ftol`` (Imfit's relative tolerance on chi² for convergence) and ``fft_max_pad``.
    """
    import pyimfit

    psf = fft_friendly_psf(psf, image.shape[0], settings.fft_max_pad)
    fitter = pyimfit.Imfit(model, psf=psf, maxThreads=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fitter.fit(image, error=sigma, mask=bad.astype(np.int32), solver="LM", ftol=settings.ftol)
    return fit, fitter


def fit_summary(fit, fitter) -> dict:
    """``chi2nu``, ``bic`` and ``status`` (converged, hit_bound: a parameter pegged at a bound, failed) of a fit.

    Parameters
    ----------
    fit : pyimfit.FitResult
        The fit result of :func:`run_imfit`.
    fitter : pyimfit.Imfit
        The fitter that made it.
    """
    status = "failed" if not fit.fitConverged else "hit_bound" if fitter.nPegged > 0 else "converged"
    return {"chi2nu": float(fit.fitStatReduced), "bic": float(fitter.BIC), "status": status}
