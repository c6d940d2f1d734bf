"""Operations on pixel-sampled PSF images that measuring needs, without GalSim.

The fitters and the torch renderer import this (not :mod:`galsurvey.sim.psf`), so that
measuring real data never loads the simulator.
"""

from __future__ import annotations

import numpy as np

__all__ = ["psf_fwhm_arcsec", "remove_pixel_response"]


def remove_pixel_response(psf: np.ndarray) -> np.ndarray:
    """An effective (pixel-convolved) PSF image with its pixel response taken out to second order.

    Renderers that integrate the model over pixels themselves (Imfit, the torch renderer)
    would otherwise count the pixel twice. A box pixel multiplies the spectrum by
    sinc ≈ 1 − k²/24 per axis, so convolving with δ − ∇²/24 (a 3×3 stencil) removes it.
    Returned as float64 with sum 1.

    Parameters
    ----------
    psf : (P, P) float array
        The effective PSF image at the data's pixel scale (any normalization).

    Returns
    -------
    (P, P) float64 array
        The pixel-deconvolved PSF, sum 1.
    """
    from scipy.signal import convolve2d

    stencil = np.array([[0.0, -1.0, 0.0], [-1.0, 28.0, -1.0], [0.0, -1.0, 0.0]]) / 24.0
    out = convolve2d(np.asarray(psf, dtype=np.float64), stencil, mode="same")
    return out / out.sum()


def psf_fwhm_arcsec(psf: np.ndarray, pixel_scale_arcsec: float, oversample: int = 10) -> float:
    """FWHM of a pixel-sampled PSF image, arcsec, without GalSim.

    The image is interpolated (cubic spline) onto a grid ``oversample`` times finer; the
    FWHM is the diameter of the circle whose area is that of the region above half the
    maximum (exact for a round profile, the area-weighted mean for an elongated one). It
    runs within ~2% of GalSim's ``calculateFWHM`` (used for the figures in
    docs/simulation.md); compare PSFs only with FWHMs measured by the same function.

    Parameters
    ----------
    psf : (P, P) float array
        The PSF image (any normalization), peak near the centre.
    pixel_scale_arcsec : float
        Its pixel scale.
    oversample : int
        Refinement of the interpolation grid.
    """
    from scipy import ndimage

    fine = ndimage.zoom(np.asarray(psf, dtype=np.float64), oversample, order=3)
    area_px = np.count_nonzero(fine >= fine.max() / 2.0) / oversample**2
    return float(2.0 * np.sqrt(area_px / np.pi) * pixel_scale_arcsec)
