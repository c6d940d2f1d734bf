"""The point-spread function: the default HST F160W model, and user PSFs from FITS.

Not for: PSF fitting or PSF variation across a mosaic (one PSF per run).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import galsim
import numpy as np

from ..config import Instrument
from ..io.fits import read_psf_image

__all__ = ["Psf", "build_psf", "measure_fwhm_arcsec"]

#: Oversampling of the default PSF's internal image relative to the mosaic pixel.
_OVERSAMPLE = 2


@dataclass(frozen=True, eq=False)
class Psf:
    """A PSF ready for rendering and for fitters.

    Attributes
    ----------
    profile : galsim.GSObject
        What galaxies are convolved with before sampling.
    includes_pixel : bool
        True when ``profile`` already contains the pixel response (a user PSF image):
        render with ``method="no_pixel"``. False for the default model: ``method="auto"``.
    image : (P, P) float64 array
        The effective (pixel-convolved) PSF at the mosaic pixel scale, sum 1, centred on the
        middle pixel. This is what fitters and the CNN's renderer convolve with.
    pixel_scale_arcsec : float
    source : str
        ``"model"`` or the path of the FITS file it came from.
    """

    profile: galsim.GSObject
    includes_pixel: bool
    image: np.ndarray
    pixel_scale_arcsec: float
    source: str

    @property
    def draw_method(self) -> str:
        """The ``method`` for ``drawImage`` of a galaxy convolved with ``profile``."""
        return "no_pixel" if self.includes_pixel else "auto"

    @property
    def fwhm_arcsec(self) -> float:
        """FWHM of the effective PSF, arcsec (see :func:`measure_fwhm_arcsec`)."""
        return measure_fwhm_arcsec(self.image, self.pixel_scale_arcsec)


def measure_fwhm_arcsec(image: np.ndarray, pixel_scale_arcsec: float) -> float:
    """FWHM of a pixel-sampled PSF image, arcsec.

    The image is interpolated (GalSim's Quintic) onto a grid 10 times finer and the FWHM is
    read off the radial profile at half the peak (``galsim.Image.calculateFWHM``).

    Parameters
    ----------
    image : (P, P) float array
        The PSF image (any normalization), centred on its middle pixel.
    pixel_scale_arcsec : float
        Its pixel scale, arcsec/pixel.
    """
    ii = galsim.InterpolatedImage(galsim.ImageD(np.asarray(image, dtype=float), scale=pixel_scale_arcsec))
    fine = ii.drawImage(nx=10 * image.shape[1] + 1, ny=10 * image.shape[0] + 1,
                        scale=pixel_scale_arcsec / 10, method="no_pixel")
    return float(fine.calculateFWHM())


def _circular_taper(size: int, start: float = 0.6) -> np.ndarray:
    """1 inside ``start`` of the half-size, falling as cos² to 0 at the half-size, 0 beyond.

    Keeps the square edge of a truncated PSF image from printing boxes around bright sources.
    """
    c = (size - 1) / 2
    yy, xx = np.mgrid[:size, :size]
    r = np.hypot(xx - c, yy - c) / c
    ramp = np.clip((r - start) / (1 - start), 0, 1)
    return np.cos(0.5 * np.pi * ramp) ** 2


@functools.lru_cache(maxsize=8)
def build_psf(instrument: Instrument) -> Psf:
    """The PSF of an instrument: its ``psf_file`` if set, else its ``psf_model``.

    The ``optical`` model is ``galsim.OpticalPSF`` (HST aperture, obscuration, struts) at
    ``wavelength_nm`` convolved with a Gaussian of ``broadening_fwhm_arcsec``; the ``moffat``
    model is ``galsim.Moffat`` of ``moffat_beta`` and ``moffat_fwhm_arcsec``. Either is then
    held as an interpolated image sampled at half the pixel scale over
    ``psf_size_px`` pixels, which makes FFT rendering ~5x faster than the analytic
    profile while matching it to better than 1e-3 of the peak.

    Parameters
    ----------
    instrument : Instrument
        Pixel scale, ``psf_file`` or the optical model's parameters, and ``psf_size_px``.

    Returns
    -------
    Psf

    Raises
    ------
    InputError
        If ``psf_file`` is unreadable or not a valid PSF image.
    """
    scale = instrument.pixel_scale_arcsec
    if instrument.psf_file is not None:
        image = read_psf_image(instrument.psf_file)
        profile = galsim.InterpolatedImage(galsim.ImageD(image, scale=scale), flux=1.0)
        return Psf(profile, True, image, scale, str(instrument.psf_file))

    if instrument.psf_model == "moffat":
        continuous = galsim.Moffat(beta=instrument.moffat_beta, fwhm=instrument.moffat_fwhm_arcsec)
    else:
        continuous = galsim.Convolve(_optics(instrument), galsim.Gaussian(fwhm=instrument.broadening_fwhm_arcsec))
    n_fine = _OVERSAMPLE * instrument.psf_size_px + 1
    fine = continuous.drawImage(nx=n_fine, ny=n_fine, scale=scale / _OVERSAMPLE, method="no_pixel")
    fine.array[...] *= _circular_taper(n_fine)
    profile = galsim.InterpolatedImage(fine, flux=1.0)
    size = instrument.psf_size_px
    effective = profile.drawImage(nx=size, ny=size, scale=scale, method="auto").array.astype(float)
    effective /= effective.sum()
    return Psf(profile, False, effective, scale, "model")


def _optics(instrument: Instrument):
    """The instrument's diffraction-limited PSF, one object per set of optical parameters: building it (the
    aperture's FFT) is most of a PSF's cost, ~0.4 s, and PSFs that differ only in their broadening (a cutout
    set's fields, the table of FWHM against broadening) share it, their images unchanged to the last bit (that
    table of 25 PSFs: 11.1 -> 3.2 s on a 2-core AMD EPYC)."""
    return _optical_psf(instrument.wavelength_nm, instrument.diameter_m, instrument.obscuration, instrument.n_struts,
                        instrument.strut_thickness, instrument.strut_angle_deg)


@functools.lru_cache(maxsize=8)
def _optical_psf(wavelength_nm: float, diameter_m: float, obscuration: float, n_struts: int, strut_thickness: float,
                 strut_angle_deg: float) -> galsim.OpticalPSF:
    return galsim.OpticalPSF(lam=wavelength_nm, diam=diameter_m, obscuration=obscuration, nstruts=n_struts,
                             strut_thick=strut_thickness, strut_angle=strut_angle_deg * galsim.degrees,
                             scale_unit=galsim.arcsec)
