"""The batched Levenberg-Marquardt engine of the refined fits, for any family of PSF-convolved models.

A :class:`Family` says how to draw a model and its derivatives in Fourier space
(:func:`~galsurvey.nets.render.model_spectra` for one Sérsic, two profiles about one centre for a
bulge + disk), where its parameters are bounded and which of them are position angles. :func:`fit_stamps` fits
every stamp of a set with it, in batches of stamps that share a window and a grid, and returns
the parameters, the covariance, χ²ν and the statuses; :mod:`~galsurvey.refine.sersic` and
:mod:`~galsurvey.refine.bulge_disk` build the starts and priors from the CNN's answers
(:func:`fit_arguments`) and turn the results into our conventions.

- **Window and grid** (:func:`windows`): each stamp is fitted on a centred window of the stamp
  (:data:`WINDOWS`: the smallest at whose edge the starting model has fallen below
  :data:`EDGE_SNR` of the noise) and its model drawn on a periodic grid 1.5–3 times the window,
  as the galaxy's wings require.
- **Weights** ``1 / (rms² + model / t_exp)`` (the source Poisson term only with an exposure
  time; the weights follow the model from one iteration to the next), masked and non-finite
  pixels left out, and on pipeline cutouts the pixels near a neighbour's segment too
  (:func:`with_neighbour_margin`).
- **Sky** (optional, :attr:`RefineSettings.sky`): a constant after the family's parameters, drawn
  as a flat image, with a Gaussian prior about 0 of σ :data:`SKY_PRIOR_RMS` × the rms.
- **Convergence**: where a full Gauss-Newton step would lower χ² by less than 0.01 (the Newton
  decrement), or no step lowers it; parameters that sit on a bound and are pushed beyond it are
  held there, and so are those the data and the prior leave unmeasured (:data:`UNMEASURED`: a
  bulge's shape at B/T = 0 without prior), whose errors are NaN. Hopeless fits stop early: a flux
  the data alone measure at less than :data:`MIN_FLUX_SNR` σ after two iterations
  (``no_signal``), a centre run away (``diverged``).
- **Errors**: the sandwich ``A⁻¹ (Jᵀ W Σ W J + P) A⁻¹`` (``A`` the curvature with the prior
  ``P``), ``Σ`` the noise covariance measured from each stamp's own residuals at lags up to
  :data:`NOISE_LAGS` px: drizzled mosaics have correlated noise, which the curvature alone
  ignores (Imfit's formal errors cover 18–45% of the truths for that reason).

Every family puts ``ln flux`` (total) first and the centre ``x, y`` (pixels) second and third.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage
from scipy.special import gamma, gammaincinv

from ..config import BULGE_DISK_CHOICES, NEIGHBOUR_MARGIN_PX
from ..nets.render import N_RANGE, corner_images, fft_length, psf_spectrum

__all__ = ["EDGE_SNR", "MAX_SHIFT_PX", "MIN_FLUX_SNR", "NOISE_LAGS", "Q_RANGE", "SKY_PRIOR_RMS", "UNMEASURED",
           "WINDOWS", "Family", "Fitted", "RefineSettings", "common_results", "fit_arguments", "fit_stamps",
           "per_stamp_exposure", "usable_pixels", "usable_status", "window_chi2", "windows", "with_neighbour_margin"]

#: A centre that moves further than this from its start (pixels, either axis) is ``diverged``.
MAX_SHIFT_PX = 5.0
#: Below this flux / σ(flux) of the data alone the status is ``no_signal``.
MIN_FLUX_SNR = 3.0
#: Lags (pixels) of the noise autocovariance measured from the residuals for the errors.
NOISE_LAGS = 4
#: A parameter whose curvature (data and prior, in its own units) is below this is unmeasured (σ > 1000: a
#: bulge's shape at B/T = 0, the PA of a round galaxy without prior): held where it is, its error NaN.
UNMEASURED = 1e-6
#: Window sides (pixels) a stamp's fit may be cut down to, and the noise fraction the galaxy must have fallen to
#: at the window's edge.
WINDOWS, EDGE_SNR = (32, 48, 64, 96), 0.2

#: σ of the Gaussian prior on the fitted sky, in units of the background rms: the spread of the offsets the
#: survey's box background leaves under galaxies (the fitted sky on pipeline cutouts at the Wide depth: median
#: -0.068, 16-84% from -0.14 to +0.08 of the rms; on clean stamps -0.010, -0.048 to +0.033; docs/refine.md).
SKY_PRIOR_RMS = 0.1
#: Bounds of the axis ratio q.
Q_RANGE = (0.05, 1.0)


@dataclass(frozen=True)
class RefineSettings:
    """How the refined fits (:func:`~galsurvey.refine.sersic.refine_sersic`,
    :func:`~galsurvey.refine.bulge_disk.refine_bulge_disk`) fit.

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
    signal_calibration : bool
        Scale the errors of every stamp by the calibration of :mod:`galsurvey.refine.calibration` for the fit's
        signal (its ``flux_snr``) and noise level, measured with or without the prior as ``prior`` says (False:
        the statistical errors, which the calibration itself starts from); the bulge + disk fit's by its own
        factors.
    cutout_calibration : bool
        Also scale the errors of stamps given with masks (pipeline cutouts) by the share of masked pixels near
        the galaxy (:mod:`galsurvey.refine.calibration`).
    neighbour_margin_px : float
        On stamps whose masks say which pixels are other sources' segments (pipeline cutouts), also leave out
        the pixels within this distance of them (:func:`with_neighbour_margin`): a neighbour's light reaches
        beyond its segment, and the fit would read it as the galaxy's. 0: the masks as they are.
    batch_size : int
        Stamps fitted together on the 192-px grid of a full stamp (more on smaller grids, fewer on larger;
        memory: a few MB per stamp for a single Sérsic, about 3 times that for a bulge + disk).
    bulge_disk : {"classified", "all", "none"}
        Not how but what: which galaxies :func:`~galsurvey.infer.infer` also refines with a bulge + disk model
        (:func:`~galsurvey.refine.bulge_disk.refine_bulge_disk`, the ``ref_`` bulge + disk columns): those the
        CNN classifies ``bulge_disk``, every galaxy refined, or none.
    """

    prior: bool = True
    max_iter: int = 20
    batch_size: int = 64
    sky: bool = True
    signal_calibration: bool = True
    cutout_calibration: bool = True
    bulge_disk: str = "classified"
    neighbour_margin_px: float = NEIGHBOUR_MARGIN_PX

    def __post_init__(self):
        if self.bulge_disk not in BULGE_DISK_CHOICES:
            raise ValueError(f"bulge_disk must be one of {BULGE_DISK_CHOICES}, not {self.bulge_disk!r}")
        if not self.neighbour_margin_px >= 0:
            raise ValueError(f"neighbour_margin_px must be >= 0, not {self.neighbour_margin_px!r}")


@dataclass(frozen=True)
class Family:
    """A family of models the engine fits.

    Attributes
    ----------
    name : str
    spectra : callable
        ``spectra(theta, psf_hat, length, derivatives=True)``: (B, P) parameters to the (B, P, L, L//2 + 1)
        spectra of the model (index 0, which is also its derivative with respect to parameter 0, ``ln flux``) and
        of its derivatives with respect to parameters 1 .. P-1 (without ``derivatives``: the model alone,
        (B, 1, L, L//2 + 1)).
    lower, upper : tuple of float
        Bounds of the P parameters (±inf where free).
    angles : tuple of int
        Indices of the position angles (radians, defined modulo π).
    """

    name: str
    spectra: Callable
    lower: tuple
    upper: tuple
    angles: tuple

    def bounds(self, sky: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """(P,) float64 tensors of the lower and upper bounds, with the sky's (none) after the family's."""
        lower, upper = self.lower + ((-np.inf,) if sky else ()), self.upper + ((np.inf,) if sky else ())
        return torch.tensor(lower, dtype=torch.float64), torch.tensor(upper, dtype=torch.float64)


@dataclass
class Fitted:
    """What :func:`fit_stamps` gives per stamp: ``theta`` (N, P) in stamp pixels, ``cov`` (N, P, P), ``chi2nu``,
    ``flux_snr`` (the flux over its error from the data alone), ``status``, ``iterations``, and the ``sides`` and
    ``grids`` of the window and the grid it was fitted on."""

    theta: np.ndarray
    cov: np.ndarray
    chi2nu: np.ndarray
    flux_snr: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    sides: np.ndarray
    grids: np.ndarray


def windows(components, rms, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Per stamp the fitted window (a centred square) and the periodic grid its model is drawn on.

    The window is the smallest of :data:`WINDOWS` (or the stamp) at whose edge the profile falls below
    :data:`EDGE_SNR` of the noise; the grid the smallest of 1.5, 2 and 3 times the window whose wrapped wings
    (the light beyond the grid, which wraps around onto the window's far edge at about twice the profile's
    surface brightness ``L - W/2`` from the centre) stay below 2% of the noise. Both along the major axis: an
    upper bound.

    Parameters
    ----------
    components : list of (flux, re_px, n) tuples of (N,) arrays
        The Sérsic components of the starting model (their surface brightnesses add up).
    rms : (N,) float array
    size : int
        The stamps' side.
    """
    profiles = []
    for flux, re_px, n in components:
        n = np.clip(n, *N_RANGE)
        b = gammaincinv(2 * n, 0.5)
        i_e = flux / (2 * np.pi * re_px**2 * n * np.exp(b) * b ** (-2 * n) * gamma(2 * n))
        profiles.append((i_e, b, re_px, n))

    def brightness(radius):
        return sum(np.nan_to_num(i_e * np.exp(-b * ((radius / re_px) ** (1 / n) - 1))) for i_e, b, re_px, n in profiles)

    window = np.full(len(rms), size)
    for w in sorted((w for w in WINDOWS if w < size), reverse=True):
        window = np.where(brightness(w / 2) < EDGE_SNR * rms, w, window)
    length = np.zeros(len(rms), dtype=np.int64)
    for factor in (3, 2, 1.5):
        candidate = np.array([fft_length(int(np.ceil(factor * w))) for w in window])
        length = np.where((length == 0) | (2 * brightness(candidate - window / 2) < 0.02 * rms), candidate, length)
    return window, length


def with_neighbour_margin(masks: np.ndarray | None, neighbours: np.ndarray | None, margin_px: float):
    """``masks`` with the pixels within ``margin_px`` of a neighbour's segment added.

    Parameters
    ----------
    masks : (N, S, S) bool array or None
        True = pixel left out.
    neighbours : (N, S, S) bool array or None
        The pixels of other sources' segments (a part of ``masks``; None: not known, nothing added).
    margin_px : float
        The distance, pixels (Euclidean, centre to centre); 0 adds nothing.

    Returns
    -------
    (N, S, S) bool array or None
        A new array where pixels were added, else ``masks`` itself.
    """
    if masks is None or neighbours is None or margin_px <= 0 or not np.any(neighbours):
        return masks
    neighbours = np.asarray(neighbours, bool)
    grown = masks.copy()
    for k in np.flatnonzero(neighbours.any(axis=(1, 2))):  # one stamp at a time: nothing grows across the stack
        grown[k] |= ndimage.distance_transform_edt(~neighbours[k]) <= margin_px
    return grown


def usable_pixels(images: np.ndarray, masks) -> np.ndarray:
    """The pixels a fit uses: finite and not masked (``masks`` True = left out, or None)."""
    good = np.isfinite(images)
    if masks is not None:
        good &= ~np.asarray(masks, dtype=bool)
    return good


def fit_arguments(theta0: np.ndarray, sigma: np.ndarray, rms: np.ndarray, exposure_time_s,
                  settings: RefineSettings) -> dict:
    """The arguments of :func:`~galsurvey.refine.lm.fit_stamps` shared by the families: the start and the prior
    (the CNN's σ, unless ``settings.prior`` is off, and the sky's), the exposure times and the settings."""
    count = len(theta0)
    prior_weight = np.where(np.isfinite(sigma) & (sigma > 0), 1.0 / np.where(sigma > 0, sigma, 1.0) ** 2, 0.0)
    if not settings.prior:
        prior_weight[:] = 0.0
    if settings.sky:  # starts at 0, Gaussian prior of σ SKY_PRIOR_RMS x the noise
        theta0 = np.concatenate([theta0, np.zeros((count, 1))], axis=1)
        prior_weight = np.concatenate([prior_weight, 1.0 / (SKY_PRIOR_RMS * rms[:, None]) ** 2], axis=1)
    return {"theta0": theta0, "prior_weight": prior_weight, "rms": rms,
            "exposure_time_s": per_stamp_exposure(exposure_time_s, count),
            "sky": settings.sky, "max_iter": settings.max_iter, "batch_size": settings.batch_size}


def per_stamp_exposure(exposure_time_s, count: int):
    """The exposure time of each of ``count`` stamps as a (count,) float32 array (None stays None)."""
    return None if exposure_time_s is None else \
        np.broadcast_to(np.asarray(exposure_time_s, np.float32), (count,)).copy()


def _variance(model: torch.Tensor, rms2: torch.Tensor, exposure_time_s) -> torch.Tensor:
    """The per-pixel variance the fits weight by, ``rms² + model / t_exp`` (the source Poisson term only with an
    exposure time), of (B, S, S) models; ``rms2`` and ``exposure_time_s`` (B, 1, 1) or None."""
    return rms2 if exposure_time_s is None else rms2 + torch.clamp(model, min=0.0) / exposure_time_s


class _Batch:
    """One batch: the windows' pixels, the weights' ingredients, the prior, the model evaluation, and the
    results (``theta``, ``cov``, ``flux_snr``, ``chi2nu``) that :func:`_store` fills as stamps finish."""

    def __init__(self, family: Family, sky: bool, images, good, rms, exposure_time_s, psf_hat, length,
                 prior_mean, prior_weight):
        self.family, self.sky = family, sky
        self.lower, self.upper = family.bounds(sky)
        self.images, self.good, self.rms2 = images, good, (rms**2)[:, None, None]
        self.exposure_time_s = exposure_time_s
        self.psf_hat, self.length, self.size = psf_hat, length, images.shape[-1]
        # (B, P): the start, and the prior's mean where its weight (1/σ²) is not 0.
        self.prior_mean, self.prior_weight = prior_mean, prior_weight
        count, self.n_params = prior_mean.shape
        self.theta, self.cov = np.zeros((count, self.n_params)), np.zeros((count, self.n_params, self.n_params))
        self.flux_snr, self.chi2nu = np.zeros(count), np.zeros(count)

    def evaluate(self, theta):
        """Model images and their (B, P, S, S) derivatives at ``theta`` (the family's parameters, then the
        sky)."""
        p = len(self.family.lower)
        images = corner_images(self.family.spectra(theta[:, :p], self.psf_hat, self.length), self.length, self.size)
        if not self.sky:
            return images[:, 0], images  # d model / d ln flux = model
        return images[:, 0] + theta[:, p, None, None], torch.cat([images, torch.ones_like(images[:, :1])], 1)

    def weights(self, model, rows):
        t_exp = None if self.exposure_time_s is None else self.exposure_time_s[rows, None, None]
        return self.good[rows] / _variance(model, self.rms2[rows], t_exp)

    def prior_residual(self, theta, rows):
        d = theta - self.prior_mean[rows]
        for k in self.family.angles:  # PAs are defined modulo 180°
            d[:, k] = torch.remainder(d[:, k] + np.pi / 2, np.pi) - np.pi / 2
        return d

    def cost(self, theta, model, w, rows):
        resid = ((self.images[rows] - model) ** 2 * w).double()
        prior = (self.prior_residual(theta, rows) ** 2 * self.prior_weight[rows]).double()
        return resid.sum(dim=(1, 2)) + prior.sum(1)

    def clamp(self, theta: torch.Tensor) -> torch.Tensor:
        theta = torch.clamp(theta, self.lower.float(), self.upper.float())
        for k in self.family.angles:
            theta[:, k] = torch.remainder(theta[:, k], np.pi)
        return theta

    def freeze(self, theta, hess, grad):
        """The Newton system with some parameters held fixed (their rows and columns the identity, their gradient
        0): those that sit on a bound and are pushed beyond it, and those the data and the prior leave unmeasured
        (:data:`UNMEASURED`)."""
        t = theta.double()
        frozen = ((t <= self.lower + 1e-6) & (grad < 0)) | ((t >= self.upper - 1e-6) & (grad > 0))
        frozen |= torch.diagonal(hess, dim1=1, dim2=2) < UNMEASURED
        free = (~frozen).double()
        return hess * free[:, :, None] * free[:, None, :] + torch.diag_embed(frozen.double()), grad * free


def _fit_batch(batch: _Batch, max_iter: int):
    """LM on every stamp of the batch from its start (the prior's mean); the stamps that finish (converged, or
    stopped early) leave the active set."""
    count = len(batch.prior_mean)
    theta = batch.clamp(batch.prior_mean)
    status = np.full(count, "max_iter", dtype=object)
    iterations = np.zeros(count, dtype=np.int32)
    lam = torch.full((count,), 1e-3, dtype=torch.float64)
    rows = torch.arange(count)
    model, jac = batch.evaluate(theta)
    w = batch.weights(model, rows)
    cost = batch.cost(theta, model, w, rows)
    for _ in range(max_iter):
        if len(rows) == 0:
            break
        wj = jac * w[:, None]
        data_hess = torch.einsum("bipq,bjpq->bij", wj, jac).double()
        grad = torch.einsum("bipq,bpq->bi", wj, batch.images[rows] - model).double()
        pw = batch.prior_weight[rows].double()
        grad = grad - pw * batch.prior_residual(theta, rows).double()
        hess, grad = batch.freeze(theta, data_hess + torch.diag_embed(pw), grad)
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
        trial = batch.clamp(theta + step.float())
        t_model, t_jac = batch.evaluate(trial)
        t_cost = batch.cost(trial, t_model, w, rows)  # the current weights: one objective per iteration
        better = torch.isfinite(t_cost) & (t_cost < cost)
        iterations[rows.numpy()] += 1
        converged = (decrement < 0.01) | ((~better) & (lam[rows] > 1e8))
        done = converged | torch.from_numpy(faint | away)
        lam[rows] = torch.where(better, torch.clamp(lam[rows] / 3, min=1e-7), lam[rows] * 4)
        if bool(better.all()):  # the usual case: no copies of the Jacobian
            theta, model, jac = trial, t_model, t_jac
        else:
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
    cov = inverse @ (middle + prior) @ inverse
    unmeasured = torch.diagonal(data_hess + prior, dim1=1, dim2=2) < UNMEASURED
    cov.diagonal(dim1=1, dim2=2)[unmeasured] = np.nan
    batch.cov[idx] = cov.numpy()
    data_inverse = torch.linalg.pinv(data_hess)
    flux_var = (data_inverse @ middle @ data_inverse)[:, 0, 0]
    batch.flux_snr[idx] = (1.0 / torch.sqrt(torch.clamp(flux_var, min=1e-30))).numpy()
    dof = torch.clamp(good.sum(dim=(1, 2)) - batch.n_params, min=1)
    batch.chi2nu[idx] = ((resid**2).sum(dim=(1, 2)) / dof).double().numpy()


def fit_stamps(family: Family, images: np.ndarray, good: np.ndarray, *, rms: np.ndarray, exposure_time_s,
               psf: np.ndarray, theta0: np.ndarray, prior_weight: np.ndarray, sides: np.ndarray,
               grids: np.ndarray, sky: bool, max_iter: int, batch_size: int) -> Fitted:
    """Fit every stamp of a set, sharing one PSF, with ``family``.

    Parameters
    ----------
    family : Family
    images : (N, S, S) float32 array
        The stamps (non-finite pixels are left out).
    good : (N, S, S) bool array
        The pixels to use.
    rms : (N,) float array
        Background rms.
    exposure_time_s : (N,) float32 array or None
        For the source Poisson term.
    psf : 2-D float array
        The effective PSF.
    theta0 : (N, P) float array
        The start and the prior's mean, in stamp pixels (the sky last, with ``sky``).
    prior_weight : (N, P) float array
        1/σ² of the Gaussian prior (0: none).
    sides, grids : (N,) int arrays
        The side of the centred window each stamp is fitted on and of the periodic grid its model is drawn on
        (:func:`windows`).
    sky : bool
        ``theta0``'s last column is a constant sky.
    max_iter, batch_size : int
        Iterations at most; stamps per batch on a 192-px grid (more on smaller grids, fewer on larger).

    Returns
    -------
    Fitted
        Stamps whose start is not finite have status ``diverged`` and NaN parameters.
    """
    count, size = len(images), images.shape[-1]
    p = theta0.shape[1]
    out = Fitted(np.full((count, p), np.nan), np.full((count, p, p), np.nan), np.full(count, np.nan),
                 np.zeros(count), np.full(count, "diverged", dtype=object), np.zeros(count, dtype=np.int32),
                 sides, grids)
    for cut, length, psf_hat, batches in _window_groups(sides, grids, np.all(np.isfinite(theta0), axis=1), psf,
                                                        size, batch_size):
        origin = np.zeros(p)
        origin[1:3] = cut.start  # the window's corner in stamp pixels
        for k in batches:
            batch = _Batch(family, sky, torch.from_numpy(np.nan_to_num(images[k, cut, cut])),
                           torch.from_numpy(good[k, cut, cut].astype(np.float32)),
                           torch.as_tensor(rms[k], dtype=torch.float32),
                           None if exposure_time_s is None else torch.from_numpy(exposure_time_s[k].copy()),
                           psf_hat, length, torch.as_tensor(theta0[k] - origin, dtype=torch.float32),
                           torch.as_tensor(prior_weight[k], dtype=torch.float32))
            status, iterations = _fit_batch(batch, max_iter)
            out.theta[k], out.cov[k] = batch.theta + origin, batch.cov
            out.chi2nu[k], out.flux_snr[k] = batch.chi2nu, batch.flux_snr
            out.status[k], out.iterations[k] = status, iterations
    return out


def _window_groups(sides, grids, valid, psf, size: int, batch_size: int):
    """Per (window, grid) pair of the stamps: the window's slice of the stamp, the grid, the PSF's spectrum on it
    and the index arrays of the ``valid`` stamps' batches (``batch_size`` stamps on a 192-px grid, more on
    smaller grids, fewer on larger)."""
    for window, length in sorted(set(zip(sides.tolist(), grids.tolist(), strict=True))):
        members = np.flatnonzero((sides == window) & (grids == length) & valid)
        step = max(1, int(batch_size * (192 / length) ** 2))
        yield (slice((size - window) // 2, (size - window) // 2 + window), length, psf_spectrum(psf, length),
               [members[i:i + step] for i in range(0, len(members), step)])


def window_chi2(family: Family, theta: np.ndarray, images: np.ndarray, good: np.ndarray, *, rms: np.ndarray,
                exposure_time_s, psf: np.ndarray, sides: np.ndarray, grids: np.ndarray,
                batch_size: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """χ² of models fitted by :func:`fit_stamps` on given windows: to compare two families' fits of the same
    stamps on the same pixels.

    Parameters
    ----------
    family : Family
    theta : (N, P) float array
        As :attr:`Fitted.theta` (stamp pixels; a constant sky last, if P exceeds the family's parameters).
    images, good, rms, exposure_time_s, psf
        As for :func:`fit_stamps`.
    sides, grids : (N,) int arrays
        The centred window to sum over and the periodic grid to draw the model on.
    batch_size : int

    Returns
    -------
    chi2 : (N,) float array
        ``Σ w (image − model)²`` over the window's good pixels, with the fit's weights (``w = 1 / (rms² +
        model / t_exp)``), without the prior; NaN where ``theta`` is not finite.
    pixels : (N,) int array
        The good pixels summed over.
    """
    count, size = len(images), images.shape[-1]
    chi2, pixels = np.full(count, np.nan), np.zeros(count, dtype=np.int64)
    p = len(family.lower)
    for cut, length, psf_hat, batches in _window_groups(sides, grids, np.all(np.isfinite(theta), axis=1), psf,
                                                        size, batch_size):
        origin = np.zeros(theta.shape[1])
        origin[1:3] = cut.start
        for k in batches:
            t = torch.as_tensor(theta[k] - origin, dtype=torch.float32)
            model = corner_images(family.spectra(t[:, :p], psf_hat, length, derivatives=False), length,
                             cut.stop - cut.start)[:, 0]
            if theta.shape[1] > p:
                model = model + t[:, p, None, None]
            var = _variance(model, torch.as_tensor(rms[k], dtype=torch.float32)[:, None, None] ** 2,
                            None if exposure_time_s is None else torch.as_tensor(exposure_time_s[k])[:, None, None])
            use = torch.from_numpy(good[k, cut, cut])
            resid = torch.from_numpy(np.nan_to_num(images[k, cut, cut])) - model
            chi2[k] = torch.where(use, resid**2 / var, 0.0).double().sum((1, 2)).numpy()
            pixels[k] = use.sum((1, 2)).numpy()
    return chi2, pixels


def common_results(fitted: Fitted, theta0: np.ndarray, family: Family) -> tuple[dict, np.ndarray, np.ndarray]:
    """What every family's result dict holds: ``status`` (:func:`usable_status`), ``iterations``, ``chi2nu``,
    ``flux_snr`` (the flux over its error from the data alone: the calibration's groups), the
    centre ``x, y``, ``sky, sky_err`` (NaN without the sky), and to draw the model again (:func:`window_chi2`)
    ``theta`` (N, P) with the ``window`` and ``grid`` it was fitted on; and for the family's own columns each
    parameter's marginal σ (N, P) and the (N,) factor, 1 or NaN, that nulls the values of stamps without
    parameters."""
    theta = fitted.theta
    status = usable_status(fitted, theta0)
    usable = np.where((status == "converged") | (status == "max_iter"), 1.0, np.nan)
    err = np.sqrt(np.clip(np.diagonal(fitted.cov, axis1=1, axis2=2), 0, None))
    sky = theta.shape[1] > len(family.lower)
    nothing = np.full(len(theta), np.nan)
    out = {"status": status, "iterations": fitted.iterations, "chi2nu": fitted.chi2nu * usable,
           "flux_snr": fitted.flux_snr * usable,
           "x": theta[:, 1] * usable, "y": theta[:, 2] * usable,
           "sky": theta[:, -1] * usable if sky else nothing, "sky_err": err[:, -1] * usable if sky else nothing,
           "theta": theta * usable[:, None], "window": fitted.sides, "grid": fitted.grids}
    return out, err, usable


def usable_status(fitted: Fitted, theta0: np.ndarray) -> np.ndarray:
    """The final status of each stamp: the engine's, turned ``diverged`` where a value or the flux's error is not
    finite or the centre ran more than :data:`MAX_SHIFT_PX` from ``theta0``'s, and ``no_signal`` where the data
    alone measure the flux at less than :data:`MIN_FLUX_SNR` σ. Only ``converged`` and ``max_iter`` give
    parameters (an unmeasured one, :data:`UNMEASURED`, has a NaN error)."""
    finite = np.all(np.isfinite(fitted.theta), axis=1) & np.isfinite(fitted.cov[:, 0, 0])
    with np.errstate(invalid="ignore"):
        shifted = np.any(np.abs(fitted.theta[:, 1:3] - theta0[:, 1:3]) > MAX_SHIFT_PX, axis=1)
    return np.where(~finite, "diverged", np.where(fitted.flux_snr < MIN_FLUX_SNR, "no_signal",
                                                   np.where(shifted, "diverged", fitted.status))).astype(object)
