"""A batched Levenberg-Marquardt fit of PSF-convolved Sérsic models, started from the CNN.

:func:`refine_sersic` fits flux, centre, ``re``, ``n``, ``q``, PA and a constant sky of every stamp
of a batch at once (torch, no Python loop over stamps):

- **Models** and their exact derivatives from :mod:`galsurvey.nets.render` (Fourier space, the
  exact Sérsic transform), on a centred window of the stamp (:data:`WINDOWS`: the smallest at
  whose edge the starting model has fallen below :data:`EDGE_SNR` of the noise) and a periodic
  grid 1.5–3 times the window, as the galaxy's wings require.
- **Weights** ``1 / (rms² + model / t_exp)`` (the source Poisson term only with an exposure
  time; the weights follow the model from one iteration to the next), masked and non-finite
  pixels left out.
- **Prior** (unless switched off): the CNN's estimate and σ as a Gaussian on ``ln flux, ln re,
  ln n, q, pa`` (none on the centre, which starts at the light's weighted centroid). Where the
  data are rich (bright galaxies) it hardly matters and the answer is the weighted
  least-squares fit; where they are poor it keeps the CNN's robustness instead of wandering the
  way an unguided fit does on faint galaxies. The sky has a prior of its own about 0
  (:data:`SKY_PRIOR_RMS`), whether or not the CNN's is used.
- **Convergence**: where a full Gauss-Newton step would lower χ² by less than 0.01 (the Newton
  decrement), or no step lowers it; n and q that sit on a bound and are pushed beyond it are
  held there. Hopeless fits stop early: a flux the data alone measure at less than
  :data:`MIN_FLUX_SNR` σ after two iterations (``no_signal``), a centre run away (``diverged``).
- **Errors**: the sandwich ``A⁻¹ (Jᵀ W Σ W J + P) A⁻¹`` (``A`` the curvature with the prior
  ``P``), ``Σ`` the noise covariance measured from each stamp's own residuals at lags up to
  :data:`NOISE_LAGS` px: drizzled mosaics have correlated noise, which the curvature alone
  ignores (Imfit's formal errors cover 18–45% of the truths for that reason).

Statuses (:data:`STATUSES`): ``converged``, ``max_iter``, ``no_signal`` (the data alone measure
the flux at less than :data:`MIN_FLUX_SNR` σ: nothing to fit) and ``diverged`` (a value turned
non-finite, or the centre ran more than :data:`MAX_SHIFT_PX` from the start); the last two
give no parameters (NaN).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.special import gamma, gammaincinv

from ..conventions import flux_to_mag, mag_to_flux
from ..io.catalog import REFINE_STATUSES as STATUSES
from ..nets.render import N_RANGE, fft_length, model_spectra, psf_spectrum
from .calibration import scale_errors

__all__ = ["MASK_SHARE_RADIUS", "MAX_SHIFT_PX", "MIN_FLUX_SNR", "SKY_PRIOR_RMS", "STATUSES", "RefineSettings",
           "mask_share", "refine_sersic"]

#: A centre that moves further than this from its start (pixels, either axis) is ``diverged``.
MAX_SHIFT_PX = 5.0
#: Below this flux / σ(flux) of the data alone the status is ``no_signal``.
MIN_FLUX_SNR = 3.0
#: Window sides (pixels) a stamp's fit may be cut down to, and the noise fraction the galaxy must have fallen to
#: at the window's edge.
WINDOWS, EDGE_SNR = (32, 48, 64, 96), 0.2
#: Lags (pixels) of the noise autocovariance measured from the residuals for the errors.
NOISE_LAGS = 4
#: The galaxy's neighbourhood for ``mask_share`` (``ref_mask_share``): ``a re + b`` pixels of its centre.
MASK_SHARE_RADIUS = (3.0, 5.0)
#: σ of the Gaussian prior on the fitted sky, in units of the background rms: the spread of the offsets the
#: survey's box background leaves under galaxies (the fitted sky on pipeline cutouts at the Wide depth: median
#: -0.068, 16-84% from -0.14 to +0.08 of the rms; on clean stamps -0.010, -0.048 to +0.033; docs/refine.md).
SKY_PRIOR_RMS = 0.1
_Q_RANGE = (0.05, 1.0)
_LN_N_RANGE = (float(np.log(N_RANGE[0])), float(np.log(N_RANGE[1])))


@dataclass(frozen=True)
class RefineSettings:
    """How :func:`refine_sersic` fits.

    Attributes
    ----------
    prior : bool
        Use the CNN's estimate and σ as a Gaussian prior (False: the start only).
    max_iter : int
        Levenberg-Marquardt iterations at most.
    sky : bool
        Also fit a constant background over the window (e-/s per pixel; Gaussian prior of σ
        :data:`SKY_PRIOR_RMS` × the rms about 0), as GALFIT fits its sky: the survey's box background holds
        some of the galaxy's own light, so cutouts are over-subtracted by a fraction of the noise, which a fit
        of the wings otherwise reads as a fainter, smaller, lower-n galaxy (at the Wide depth the refined
        magnitudes' σ68 on pipeline cutouts, 18-23 mag, 0.036 without the sky, 0.018 with it; on clean stamps
        it costs up to 1.3× at 20-22 mag).
    cutout_calibration : bool
        Scale the errors of stamps given with masks (pipeline cutouts) by the cutout calibration of
        :mod:`galsurvey.refine.calibration`, by the share of masked pixels near the galaxy (False: the
        statistical errors, which the calibration itself starts from).
    batch_size : int
        Stamps fitted together on the 192-px grid of a full stamp (more on smaller grids, fewer on larger;
        memory: a few MB per stamp).
    """

    prior: bool = True
    max_iter: int = 20
    batch_size: int = 64
    sky: bool = True
    cutout_calibration: bool = True


def _windows(flux, re_px, n, rms, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Per stamp the fitted window (a centred square) and the periodic grid its model is drawn on.

    The window is the smallest of :data:`WINDOWS` (or the stamp) at whose edge the profile falls below
    :data:`EDGE_SNR` of the noise; the grid the smallest of 1.5, 2 and 3 times the window whose wrapped wings
    (the light beyond the grid, which wraps around onto the window's far edge at about twice the profile's
    surface brightness ``L - W/2`` from the centre) stay below 2% of the noise. Both along the major axis: an
    upper bound."""
    n = np.clip(n, *N_RANGE)
    b = gammaincinv(2 * n, 0.5)
    i_e = flux / (2 * np.pi * re_px**2 * n * np.exp(b) * b ** (-2 * n) * gamma(2 * n))

    def brightness(radius):
        return i_e * np.exp(-b * ((radius / re_px) ** (1 / n) - 1))

    window = np.full(len(flux), size)
    for w in sorted((w for w in WINDOWS if w < size), reverse=True):
        window = np.where(brightness(w / 2) < EDGE_SNR * rms, w, window)
    length = np.zeros(len(flux), dtype=np.int64)
    for factor in (3, 2, 1.5):
        candidate = np.array([fft_length(int(np.ceil(factor * w))) for w in window])
        length = np.where((length == 0) | (2 * brightness(candidate - window / 2) < 0.02 * rms), candidate, length)
    return window, length


def _inverse(spectra: torch.Tensor, length: int, size: int) -> torch.Tensor:
    """Real (…, size, size) images of (…, L, L//2 + 1) spectra: the grid's corner that holds the window."""
    rows = torch.fft.ifft(spectra, dim=-2)[..., :size, :]
    return torch.fft.irfft(rows, n=length, dim=-1)[..., :size]


class _Batch:
    """One batch: the windows' pixels, the weights' ingredients, the prior, the model evaluation, and the
    results (``theta``, ``cov``, ``flux_snr``, ``chi2nu``) that :func:`_store` fills as stamps finish."""

    def __init__(self, images, good, rms, exposure_time_s, psf_hat, length, prior_mean, prior_weight):
        # prior_mean, prior_weight: (B, P), P = 7 parameters of the Sérsic model (+ 1 for the sky)
        self.images, self.good, self.rms2 = images, good, (rms**2)[:, None, None]
        self.exposure_time_s = exposure_time_s
        self.psf_hat, self.length, self.size = psf_hat, length, images.shape[-1]
        # (B, P): the start, and the prior's mean where its weight (1/σ²) is not 0.
        self.prior_mean, self.prior_weight = prior_mean, prior_weight
        count, self.n_params = prior_mean.shape
        self.theta, self.cov = np.zeros((count, self.n_params)), np.zeros((count, self.n_params, self.n_params))
        self.flux_snr, self.chi2nu = np.zeros(count), np.zeros(count)

    def evaluate(self, theta):
        """Model images and their (B, P, S, S) derivatives (:data:`~galsurvey.nets.render.PARAMETERS`, then the
        sky) at ``theta``."""
        images = _inverse(model_spectra(theta[:, :7], self.psf_hat, self.length), self.length, self.size)
        if self.n_params == 7:
            return images[:, 0], images  # d model / d ln flux = model
        return images[:, 0] + theta[:, 7, None, None], torch.cat([images, torch.ones_like(images[:, :1])], 1)

    def weights(self, model, rows):
        var = self.rms2[rows]
        if self.exposure_time_s is not None:
            var = var + torch.clamp(model, min=0.0) / self.exposure_time_s[rows, None, None]
        return self.good[rows] / var

    def prior_residual(self, theta, rows):
        d = theta - self.prior_mean[rows]
        d[:, 6] = torch.remainder(d[:, 6] + np.pi / 2, np.pi) - np.pi / 2  # PA is defined modulo 180°
        return d

    def cost(self, theta, model, w, rows):
        resid = ((self.images[rows] - model) ** 2 * w).double()
        prior = (self.prior_residual(theta, rows) ** 2 * self.prior_weight[rows]).double()
        return resid.sum(dim=(1, 2)) + prior.sum(1)


_LOWER = torch.tensor([-np.inf] * 4 + [_LN_N_RANGE[0], _Q_RANGE[0], -np.inf, -np.inf], dtype=torch.float64)
_UPPER = torch.tensor([np.inf] * 4 + [_LN_N_RANGE[1], _Q_RANGE[1], np.inf, np.inf], dtype=torch.float64)


def _clamp(theta: torch.Tensor) -> torch.Tensor:
    p = theta.shape[1]
    theta = torch.clamp(theta, _LOWER[:p].float(), _UPPER[:p].float())
    theta[:, 6] = torch.remainder(theta[:, 6], np.pi)
    return theta


def _freeze_bounds(theta, hess, grad):
    """The Newton system with the parameters that sit on a bound and are pushed beyond it held fixed (n at the
    ends of GalSim's range, q at 1 or 0.05): their rows and columns become the identity and their gradient 0."""
    t, p = theta.double(), theta.shape[1]
    frozen = ((t <= _LOWER[:p] + 1e-6) & (grad < 0)) | ((t >= _UPPER[:p] - 1e-6) & (grad > 0))
    free = (~frozen).double()
    return hess * free[:, :, None] * free[:, None, :] + torch.diag_embed(frozen.double()), grad * free


def _fit_batch(batch: _Batch, settings: RefineSettings):
    """LM on every stamp of the batch from its start (the prior's mean); the stamps that finish (converged, or
    stopped early) leave the active set."""
    count = len(batch.prior_mean)
    theta = _clamp(batch.prior_mean)
    status = np.full(count, "max_iter", dtype=object)
    iterations = np.zeros(count, dtype=np.int32)
    lam = torch.full((count,), 1e-3, dtype=torch.float64)
    rows = torch.arange(count)
    model, jac = batch.evaluate(theta)
    w = batch.weights(model, rows)
    cost = batch.cost(theta, model, w, rows)
    for _ in range(settings.max_iter):
        if len(rows) == 0:
            break
        wj = jac * w[:, None]
        data_hess = torch.einsum("bipq,bjpq->bij", wj, jac).double()
        grad = torch.einsum("bipq,bpq->bi", wj, batch.images[rows] - model).double()
        pw = batch.prior_weight[rows].double()
        grad = grad - pw * batch.prior_residual(theta, rows).double()
        hess, grad = _freeze_bounds(theta, data_hess + torch.diag_embed(pw), grad)
        # Converged where a full Gauss-Newton step would lower χ² by less than 0.01 (the Newton decrement):
        # nearer the minimum than the float32 models can tell apart. Stuck where no step lowers it.
        decrement = (grad[..., None] * torch.linalg.solve(hess, grad[..., None])).sum((1, 2))
        # Hopeless fits stop early: a flux the data alone measure at < MIN_FLUX_SNR σ (after two iterations),
        # a centre run away.
        flux_var = torch.linalg.pinv(data_hess)[:, 0, 0]
        faint = (iterations[rows.numpy()] >= 2) & (flux_var > 1 / MIN_FLUX_SNR**2).numpy()
        away = (theta[:, 1:3] - batch.prior_mean[rows, 1:3]).abs().amax(1).numpy() > MAX_SHIFT_PX
        diag = torch.clamp(torch.diagonal(hess, dim1=1, dim2=2), min=1e-12)
        step = torch.linalg.solve(hess + torch.diag_embed(lam[rows, None] * diag), grad[..., None])[..., 0]
        trial = _clamp(theta + step.float())
        t_model, t_jac = batch.evaluate(trial)
        t_cost = batch.cost(trial, t_model, w, rows)  # the current weights: one objective per iteration
        better = torch.isfinite(t_cost) & (t_cost < cost)
        iterations[rows.numpy()] += 1
        converged = (decrement < 0.01) | ((~better) & (lam[rows] > 1e8))
        done = converged | torch.from_numpy(faint | away)
        lam[rows] = torch.where(better, torch.clamp(lam[rows] / 3, min=1e-7), lam[rows] * 4)
        theta = torch.where(better[:, None], trial, theta)
        model = torch.where(better[:, None, None], t_model, model)
        jac = torch.where(better[:, None, None, None], t_jac, jac)
        w = batch.weights(model, rows)  # the weights follow the model (the source's Poisson term)
        cost = batch.cost(theta, model, w, rows)
        if done.any():
            finished = rows[done]
            status[finished.numpy()] = np.where(away[done.numpy()], "diverged", np.where(
                faint[done.numpy()], "no_signal", "converged"))
            _store(batch, finished, theta[done], model[done], jac[done], w[done])
            keep = ~done
            rows, theta, model, jac, w, cost = rows[keep], theta[keep], model[keep], jac[keep], w[keep], cost[keep]
    if len(rows):
        _store(batch, rows, theta, model, jac, w)
    return status, iterations


def _noise_autocovariance(resid: torch.Tensor, good: torch.Tensor, length: int) -> torch.Tensor:
    """Each stamp's autocovariance of its whitened residuals at lags up to :data:`NOISE_LAGS` pixels, tapered
    (Bartlett) and wrapped onto a (length, length) grid: (B, length, length)."""
    def autocorrelation(a):
        spectrum = torch.fft.rfft2(a, s=(length, length))
        return torch.fft.irfft2(spectrum.abs() ** 2, s=(length, length))

    pairs = torch.clamp(autocorrelation(good), min=1.0)
    cov = autocorrelation(resid) / pairs
    lag = torch.fft.fftfreq(length, 1.0 / length).abs()
    taper = torch.clamp(1 - lag / (NOISE_LAGS + 1), min=0.0)
    return cov * (taper[:, None] * taper[None, :])[None]


def _store(batch: _Batch, rows, theta, model, jac, w) -> None:
    """Keep each finished stamp's parameters, covariance and χ².

    The covariance is the sandwich ``A⁻¹ (Jᵀ W Σ W J + P) A⁻¹`` with ``A = Jᵀ W J + P`` (``P`` the prior's
    weights) and ``Σ`` the noise covariance measured from the stamp's own whitened residuals: correlated
    noise (drizzled mosaics) and a χ² above 1 widen the errors as they should; white noise of the declared
    rms leaves ``A⁻¹``.
    """
    root_w = torch.sqrt(w)
    u = jac * root_w[:, None]
    data_hess = torch.einsum("bipq,bjpq->bij", u, u).double()
    prior = torch.diag_embed(batch.prior_weight[rows].double())
    resid = (batch.images[rows] - model) * root_w
    good = batch.good[rows]
    size = resid.shape[-1]
    length = fft_length(size + NOISE_LAGS)
    noise_hat = torch.clamp(torch.fft.fft2(_noise_autocovariance(resid, good, length)).real, min=0.0)
    u_hat = torch.fft.fft2(u, s=(length, length))
    middle = torch.einsum("biyx,bjyx->bij", u_hat.conj() * noise_hat[:, None], u_hat).real.double() / length**2
    inverse = torch.linalg.pinv(data_hess + prior)
    idx = rows.numpy()
    batch.theta[idx] = theta.double().numpy()
    batch.cov[idx] = (inverse @ (middle + prior) @ inverse).numpy()
    data_inverse = torch.linalg.pinv(data_hess)
    flux_var = (data_inverse @ middle @ data_inverse)[:, 0, 0]
    batch.flux_snr[idx] = (1.0 / torch.sqrt(torch.clamp(flux_var, min=1e-30))).numpy()
    dof = torch.clamp(good.sum(dim=(1, 2)) - batch.n_params, min=1)
    batch.chi2nu[idx] = ((resid**2).sum(dim=(1, 2)) / dof).double().numpy()


def refine_sersic(images, start: dict, *, psf, background_rms, zero_point: float, pixel_scale_arcsec: float,
                  exposure_time_s=None, masks=None, settings: RefineSettings = RefineSettings()
                  ) -> dict:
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
    settings : RefineSettings

    Returns
    -------
    dict of (N,) arrays
        ``mag, re, n, q, pa`` with ``*_err`` (marginal σ of the posterior, covariances included), ``x, y``,
        ``chi2nu``, ``status`` (:data:`STATUSES`), ``iterations``, ``mag_re_corr`` (the correlation of the
        magnitude and log-radius errors), ``sky, sky_err`` (e-/s per pixel; NaN without ``settings.sky``) and
        ``mask_share`` (:func:`mask_share`).
    """
    images = np.asarray(images, dtype=np.float32)
    count, size = len(images), images.shape[-1]
    rms = np.broadcast_to(np.asarray(background_rms, dtype=np.float64), (count,))
    t_exp = None if exposure_time_s is None else np.broadcast_to(np.asarray(exposure_time_s, np.float32), (count,))
    flux = mag_to_flux(np.asarray(start["mag"], float), zero_point)
    re_px = np.asarray(start["re"], float) / pixel_scale_arcsec
    theta0 = np.stack([np.log(flux), start["x"], start["y"], np.log(re_px), np.log(np.clip(start["n"], *N_RANGE)),
                       start["q"], np.radians(start["pa"])], axis=1)
    sigma = np.stack([np.asarray(start["mag_err"], float) * np.log(10) / 2.5, np.full(count, np.inf),
                      np.full(count, np.inf), np.asarray(start["re_err"], float) / np.asarray(start["re"], float),
                      np.asarray(start["n_err"], float) / np.asarray(start["n"], float), start["q_err"],
                      np.radians(start["pa_err"])], axis=1)
    prior_weight = np.where(np.isfinite(sigma) & (sigma > 0), 1.0 / np.where(sigma > 0, sigma, 1.0) ** 2, 0.0)
    if not settings.prior:
        prior_weight[:] = 0.0
    if settings.sky:  # starts at 0, Gaussian prior of σ SKY_PRIOR_RMS x the noise
        theta0 = np.concatenate([theta0, np.zeros((count, 1))], axis=1)
        prior_weight = np.concatenate([prior_weight, 1.0 / (SKY_PRIOR_RMS * rms[:, None]) ** 2], axis=1)
    good = np.isfinite(images)
    if masks is not None:
        masks = np.asarray(masks, dtype=bool)
        good &= ~masks
    windows, lengths = _windows(flux, re_px, np.asarray(start["n"], float), rms, size)

    out = {k: np.full(count, np.nan) for k in ("mag", "re", "n", "q", "pa", "x", "y", "chi2nu", "mag_err", "re_err",
                                                "n_err", "q_err", "pa_err", "mag_re_corr", "sky", "sky_err")}
    out["status"] = np.full(count, "diverged", dtype=object)
    out["iterations"] = np.zeros(count, dtype=np.int32)
    valid = np.all(np.isfinite(theta0), axis=1)
    for window, length in sorted(set(zip(windows.tolist(), lengths.tolist(), strict=True))):
        psf_hat = psf_spectrum(psf, length)
        members = np.flatnonzero((windows == window) & (lengths == length) & valid)
        cut = slice((size - window) // 2, (size - window) // 2 + window)
        origin = np.zeros(theta0.shape[1])
        origin[1:3] = cut.start  # the window's corner in stamp pixels
        step = max(1, int(settings.batch_size * (192 / length) ** 2))
        for i in range(0, len(members), step):
            k = members[i:i + step]
            batch = _Batch(torch.from_numpy(np.nan_to_num(images[k, cut, cut])),
                           torch.from_numpy(good[k, cut, cut].astype(np.float32)),
                           torch.as_tensor(rms[k], dtype=torch.float32),
                           None if t_exp is None else torch.from_numpy(t_exp[k].copy()), psf_hat, length,
                           torch.as_tensor(theta0[k] - origin, dtype=torch.float32),
                           torch.as_tensor(prior_weight[k], dtype=torch.float32))
            status, iterations = _fit_batch(batch, settings)
            batch.theta += origin
            _write(out, k, batch, status, iterations, theta0[k], zero_point, pixel_scale_arcsec)
    out["mask_share"] = mask_share(~good, out["x"], out["y"], out["re"] / pixel_scale_arcsec)
    if masks is not None and settings.cutout_calibration:
        scale_errors(out)
    return out


def mask_share(unusable: np.ndarray, x, y, re_px) -> np.ndarray:
    """Per stamp the share of unusable (masked or non-finite) pixels within :data:`MASK_SHARE_RADIUS` of the
    galaxy (``3 re + 5`` px of its centre; NaN where the fit gave no parameters).

    Parameters
    ----------
    unusable : (N, S, S) bool array
    x, y, re_px : (N,) float arrays
        Centre (0-based stamp pixels) and semi-major half-light radius (pixels).
    """
    size = unusable.shape[-1]
    coords = np.arange(size, dtype=np.float32)
    out = np.full(len(unusable), np.nan)
    for k in np.flatnonzero(np.isfinite(x) & np.isfinite(y) & np.isfinite(re_px)):
        radius = MASK_SHARE_RADIUS[0] * re_px[k] + MASK_SHARE_RADIUS[1]
        inside = (coords[None, :] - x[k]) ** 2 + (coords[:, None] - y[k]) ** 2 < radius**2
        out[k] = unusable[k][inside].mean() if inside.any() else 0.0
    return out


def _write(out, k, batch, status, iterations, theta0, zero_point, scale) -> None:
    theta, cov = batch.theta, batch.cov
    err = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0, None))
    shifted = np.any(np.abs(theta[:, 1:3] - theta0[:, 1:3]) > MAX_SHIFT_PX, axis=1)
    finite = np.all(np.isfinite(theta), axis=1) & np.all(np.isfinite(err), axis=1)
    status = np.where(~finite, "diverged", np.where(batch.flux_snr < MIN_FLUX_SNR, "no_signal",
                                                     np.where(shifted, "diverged", status)))
    usable = (status == "converged") | (status == "max_iter")
    nan = np.where(usable, 1.0, np.nan)
    out["mag"][k] = flux_to_mag(np.exp(theta[:, 0]), zero_point) * nan
    out["mag_err"][k] = 2.5 / np.log(10) * err[:, 0] * nan
    out["x"][k], out["y"][k] = theta[:, 1] * nan, theta[:, 2] * nan
    out["re"][k] = np.exp(theta[:, 3]) * scale * nan
    out["re_err"][k] = out["re"][k] * err[:, 3]
    out["n"][k] = np.exp(theta[:, 4]) * nan
    out["n_err"][k] = out["n"][k] * err[:, 4]
    out["q"][k], out["q_err"][k] = theta[:, 5] * nan, err[:, 5] * nan
    out["pa"][k] = np.degrees(np.remainder(theta[:, 6], np.pi)) * nan
    out["pa_err"][k] = np.minimum(np.degrees(err[:, 6]), 90.0) * nan
    out["mag_re_corr"][k] = cov[:, 0, 3] / np.clip(err[:, 0] * err[:, 3], 1e-300, None) * nan
    out["chi2nu"][k] = batch.chi2nu * nan
    if theta.shape[1] > 7:
        out["sky"][k], out["sky_err"][k] = theta[:, 7] * nan, err[:, 7] * nan
    out["status"][k] = status
    out["iterations"][k] = iterations
