"""CANDELS-like noise: drizzle-correlated background and source Poisson noise.

The background is white Gaussian noise convolved with a small kernel ``k`` whose
autocorrelation is the pixel-lag correlation function of GalSim's measured HST (COSMOS ACS)
drizzled noise, cut at ``correlation_radius_px`` (or a survey's own, measured by ``galsurvey
noise-correlation``: ``noise.correlation_file``). Because it is a convolution of white
noise, a large mosaic made block by block is seamless: each block convolves the white
noise of its own pixels plus a margin of the kernel's radius.
The per-pixel rms is set from the point-source depth (:func:`background_rms`).
"""

from __future__ import annotations

import functools

import galsim
import numpy as np
from scipy.signal import fftconvolve

from ..config import Instrument, NoiseModel
from ..conventions import mag_to_flux

__all__ = [
    "NoiseField",
    "add_source_poisson",
    "background_rms",
    "correlation_function",
    "correlation_kernel",
    "kernel_correlation",
    "noise_field",
    "realized_correlation",
]


@functools.lru_cache(maxsize=8)
def correlation_function(noise: NoiseModel) -> np.ndarray:
    """Correlation coefficients rho(dy, dx) of neighbouring pixels, shape (2R+1, 2R+1).

    The centre is 1. With ``noise.correlated`` False it is a lone 1 (white noise).

    Parameters
    ----------
    noise : NoiseModel
        Gives ``correlated`` and R = ``correlation_radius_px``, or ``correlation_file``.
    """
    if noise.correlation_file is not None:
        from ..io.fits import read_correlation_image

        return read_correlation_image(noise.correlation_file)
    r = noise.correlation_radius_px
    rho = np.zeros((2 * r + 1, 2 * r + 1))
    if not noise.correlated:
        rho[r, r] = 1.0
        return rho
    # The COSMOS correlation function is read in pixel lags: cosmos_scale = pixel scale.
    cn = galsim.getCOSMOSNoise(cosmos_scale=1.0)
    xi = galsim.ImageD(2 * r + 1, 2 * r + 1, scale=1.0)
    cn.drawImage(xi)
    rho = xi.array / xi.array[r, r]
    return 0.5 * (rho + rho[::-1, ::-1])  # exact point symmetry


@functools.lru_cache(maxsize=8)
def correlation_kernel(noise: NoiseModel) -> np.ndarray:
    """Kernel k (2R+1 square, sum of squares 1) with k ⋆ k ≈ :func:`correlation_function`.

    k is the inverse FFT of the square root of the power spectrum of rho, so white noise of
    unit variance convolved with k has unit variance and correlations rho.

    Parameters
    ----------
    noise : NoiseModel
        Gives ``correlated`` and R = ``correlation_radius_px``, or ``correlation_file``.

    Returns
    -------
    (2R+1, 2R+1) float64 array
    """
    rho = correlation_function(noise)
    r = rho.shape[0] // 2
    if not noise.correlated:
        return rho.copy()
    size = 64
    padded = np.zeros((size, size))
    padded[:2 * r + 1, :2 * r + 1] = rho
    padded = np.roll(padded, (-r, -r), axis=(0, 1))
    power = np.clip(np.fft.fft2(padded).real, 0.0, None)
    kernel = np.fft.fftshift(np.fft.ifft2(np.sqrt(power)).real)
    c = size // 2
    kernel = kernel[c - r:c + r + 1, c - r:c + r + 1]
    return kernel / np.sqrt(np.sum(kernel**2))


def realized_correlation(noise: NoiseModel) -> np.ndarray:
    """The correlation coefficients that :func:`correlation_kernel` actually produces.

    Parameters
    ----------
    noise : NoiseModel
        Gives ``correlated`` and R = ``correlation_radius_px``, or ``correlation_file``.

    Returns
    -------
    (2R+1, 2R+1) float64 array
        rho(dy, dx), 1 at the centre.
    """
    k = correlation_kernel(noise)
    acf = kernel_correlation(k)
    r = k.shape[0] // 2
    c = acf.shape[0] // 2
    return acf[c - r:c + r + 1, c - r:c + r + 1]


def kernel_correlation(kernel: np.ndarray) -> np.ndarray:
    """The pixel correlation of white noise convolved with ``kernel`` (2-D): its autocorrelation, 1 at the
    centre, at every lag it reaches (twice the kernel's size less one)."""
    acf = fftconvolve(kernel, kernel[::-1, ::-1], mode="full")
    c = acf.shape[0] // 2
    return acf / acf[c, c]


@functools.lru_cache(maxsize=8)
def background_rms(noise: NoiseModel, instrument: Instrument) -> float:
    """Per-pixel background rms (e-/s) that gives the model's point-source depth.

    A point source of ``depth_5sigma_ab`` centred on a pixel has S/N = 5 in a circular
    aperture of radius ``depth_aperture_radius_arcsec``: its aperture flux (total flux times
    the aperture fraction of the effective PSF) is 5 times the rms of the noise summed over
    the aperture pixels, correlations included.

    Parameters
    ----------
    noise : NoiseModel
        Depth, its aperture radius and the correlations.
    instrument : Instrument
        Zero point, pixel scale and PSF (:func:`~galsurvey.sim.psf.build_psf`).

    Raises
    ------
    ConfigError
        If the depth aperture does not fit inside the PSF image.
    """
    from .psf import build_psf

    psf = build_psf(instrument).image
    size = psf.shape[0]
    c = size // 2
    yy, xx = np.mgrid[:size, :size] - c
    radius_px = noise.depth_aperture_radius_arcsec / instrument.pixel_scale_arcsec
    if radius_px > c:
        from ..errors import ConfigError

        raise ConfigError("noise.depth_aperture_radius_arcsec", noise.depth_aperture_radius_arcsec,
                          f"the depth aperture must fit inside the {size}-pixel PSF image")
    aperture = (xx**2 + yy**2 <= radius_px**2).astype(float)
    aperture_fraction = float(np.sum(psf * aperture))
    # Var(sum over A) = sigma^2 * sum_d rho(d) * (number of pixel pairs in A at lag d).
    pairs = fftconvolve(aperture, aperture[::-1, ::-1], mode="full").round()
    rho = realized_correlation(noise)
    r = rho.shape[0] // 2
    cp = pairs.shape[0] // 2
    variance_factor = float(np.sum(pairs[cp - r:cp + r + 1, cp - r:cp + r + 1] * rho))
    sigma_aperture = mag_to_flux(noise.depth_5sigma_ab, instrument.zero_point) * aperture_fraction / 5.0
    return float(sigma_aperture / np.sqrt(variance_factor))


class NoiseField:
    """Correlated background noise of one noise model at a fixed rms.

    Parameters
    ----------
    noise : NoiseModel
    sigma : float
        Per-pixel background rms, e-/s.
    """

    def __init__(self, noise: NoiseModel, sigma: float):
        self.noise = noise
        self.sigma = float(sigma)
        self.kernel = correlation_kernel(noise)
        self.margin = self.kernel.shape[0] // 2

    def from_white(self, white: np.ndarray) -> np.ndarray:
        """Correlated noise (e-/s) from unit white noise with a ``margin`` on every side.

        ``white`` has shape (ny + 2m, nx + 2m); the result has shape (ny, nx).

        Parameters
        ----------
        white : (ny + 2m, nx + 2m) float array
            Unit-variance white noise, m = ``margin`` pixels wider than the result on every side.

        Returns
        -------
        (ny, nx) float64 array, e-/s
        """
        return self.sigma * fftconvolve(white, self.kernel, mode="valid")

    def draw(self, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
        """A fresh (ny, nx) float64 realization.

        Parameters
        ----------
        shape : (int, int)
            (ny, nx) of the result, pixels.
        rng : numpy.random.Generator
            Source of the white noise.

        Returns
        -------
        (ny, nx) float64 array, e-/s
        """
        m = self.margin
        white = rng.standard_normal((shape[0] + 2 * m, shape[1] + 2 * m))
        return self.from_white(white)


def noise_field(noise: NoiseModel, instrument: Instrument) -> NoiseField:
    """The background noise field of a noise model, at the rms its depth implies.

    Parameters
    ----------
    noise : NoiseModel
        Depth and correlations.
    instrument : Instrument
        Zero point, pixel scale and PSF that set the rms (:func:`background_rms`).

    Returns
    -------
    NoiseField
    """
    return NoiseField(noise, background_rms(noise, instrument))


def add_source_poisson(model: np.ndarray, exposure_time_s: float, rng: np.random.Generator) -> np.ndarray:
    """Poisson noise of the source electrons: returns ``Poisson(model * t) / t`` (e-/s).

    Negative model values (none for galaxies) are treated as zero.

    Parameters
    ----------
    model : float array, e-/s
        Noiseless model image, any shape.
    exposure_time_s : float
        Effective exposure time, s.
    rng : numpy.random.Generator
        Source of the Poisson draws.

    Returns
    -------
    float64 array, e-/s
        The model with source noise (not the noise alone), shaped like ``model``.
    """
    counts = np.clip(model, 0.0, None) * exposure_time_s
    return rng.poisson(counts).astype(np.float64) / exposure_time_s
