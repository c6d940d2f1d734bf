"""Image moments: centroid, flux, axis ratio and position angle of a source in a stamp.

Used for quick shape estimates and as the classical fit's default starting point. Not a
PSF-corrected shape measurement: the PSF rounds small galaxies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .conventions import galsim_beta_deg_to_pa

__all__ = ["Moments", "image_moments", "weighted_centroids"]


@dataclass(frozen=True)
class Moments:
    """Moments of the positive light in a window, in our conventions.

    Attributes
    ----------
    x, y : float
        Centroid, 0-based pixels.
    flux : float
        Sum of the pixels in the window, image units.
    q : float
        Axis ratio b/a from the eigenvalues of the second-moment matrix.
    pa_deg : float
        Position angle of the major axis, degrees counter-clockwise from +y, in [0, 180).
    sigma_px : float
        Geometric-mean rms radius sqrt(sqrt(det M)), pixels.
    """

    x: float
    y: float
    flux: float
    q: float
    pa_deg: float
    sigma_px: float


def image_moments(image: np.ndarray, *, mask: np.ndarray | None = None, radius_px: float | None = None,
                  center: tuple[float, float] | None = None, threshold: float = 0.0,
                  psf: np.ndarray | None = None) -> Moments:
    """First and second moments of the pixels of ``image`` above ``threshold`` inside a circular window.

    Parameters
    ----------
    image : (ny, nx) array
    mask : (ny, nx) bool array, optional
        True for pixels to ignore (neighbours, bad pixels).
    radius_px : float, optional
        Window radius around ``center`` (default: the whole image).
    center : (x, y), optional
        Window centre, 0-based (default: the image centre).
    threshold : float
        Pixels at or below it get no weight; a few times the noise rms keeps the noise
        from rounding the shape.
    psf : (P, P) array, optional
        PSF image: its unweighted second moments are subtracted (moments of a convolution
        add), which removes most of the rounding by the PSF's wide wings.
    """
    image = np.asarray(image, dtype=float)
    ny, nx = image.shape
    yy, xx = np.mgrid[:ny, :nx].astype(float)
    cx, cy = center if center is not None else ((nx - 1) / 2, (ny - 1) / 2)
    image = np.nan_to_num(image)
    weight = np.where(image > max(threshold, 0.0), image, 0.0)
    if radius_px is not None:
        weight = np.where((xx - cx) ** 2 + (yy - cy) ** 2 <= radius_px**2, weight, 0.0)
    if mask is not None:
        weight = np.where(mask, 0.0, weight)
    flux = weight.sum()
    if not flux > 0:
        return Moments(np.nan, np.nan, 0.0, np.nan, np.nan, np.nan)
    x = float(np.sum(weight * xx) / flux)
    y = float(np.sum(weight * yy) / flux)
    mxx = np.sum(weight * (xx - x) ** 2) / flux
    myy = np.sum(weight * (yy - y) ** 2) / flux
    mxy = np.sum(weight * (xx - x) * (yy - y)) / flux
    if psf is not None:
        pxx, pyy, pxy = _second_moments(np.asarray(psf, dtype=float))
        mxx, myy, mxy = max(mxx - pxx, 1e-6), max(myy - pyy, 1e-6), mxy - pxy
    half_trace, det = 0.5 * (mxx + myy), mxx * myy - mxy**2
    root = np.sqrt(max(half_trace**2 - det, 0.0))
    lam_max, lam_min = half_trace + root, max(half_trace - root, 0.0)
    beta = np.degrees(0.5 * np.arctan2(2 * mxy, mxx - myy))  # major axis, from +x
    return Moments(x, y, float(flux), float(np.sqrt(lam_min / lam_max)), float(galsim_beta_deg_to_pa(beta)),
                   float(det ** 0.25) if det > 0 else 0.0)


def _second_moments(image: np.ndarray) -> tuple[float, float, float]:
    """Unweighted (Mxx, Myy, Mxy) of a whole image about its centroid."""
    yy, xx = np.mgrid[:image.shape[0], :image.shape[1]].astype(float)
    total = image.sum()
    x, y = np.sum(image * xx) / total, np.sum(image * yy) / total
    return (float(np.sum(image * (xx - x) ** 2) / total), float(np.sum(image * (yy - y) ** 2) / total),
            float(np.sum(image * (xx - x) * (yy - y)) / total))


def weighted_centroids(images: np.ndarray, *, sigma_px: float = 3.0, iterations: int = 4,
                       max_shift_px: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian-weighted centroids (x, y) of (N, S, S) stamps near their centre pixel, 0-based.

    Iterates a Gaussian window of ``sigma_px`` on the positive pixels, starting at the
    stamp's centre pixel, and keeps the result within ``max_shift_px`` of it. Only the
    pixels within ``max_shift_px + 3 sigma_px`` of the centre are read. NaN pixels count as
    0; a stamp with no positive light gives the centre pixel.

    Parameters
    ----------
    images : (N, S, S) float array, e-/s
        Background-subtracted stamps (any flux unit does: only ratios matter).
    sigma_px : float
        Sigma of the Gaussian window, pixels.
    iterations : int
        Number of re-centrings of the window.
    max_shift_px : float
        Largest offset of a centroid from the centre pixel, pixels, per axis.

    Returns
    -------
    x, y : (N,) float arrays
        Centroids, 0-based stamp pixels.
    """
    images = np.asarray(images)
    n, ny, nx = images.shape
    cx, cy = nx // 2, ny // 2
    h = int(np.ceil(max_shift_px + 3 * sigma_px))
    crop = np.clip(np.nan_to_num(images[:, max(cy - h, 0):cy + h + 1, max(cx - h, 0):cx + h + 1]
                                 .astype(np.float64)), 0.0, None)
    gx = np.arange(max(cx - h, 0), min(cx + h + 1, nx), dtype=float)
    gy = np.arange(max(cy - h, 0), min(cy + h + 1, ny), dtype=float)
    x, y = np.full(n, float(cx)), np.full(n, float(cy))
    for _ in range(iterations):
        wx = np.exp(-0.5 * ((gx[None, :] - x[:, None]) / sigma_px) ** 2)
        wy = np.exp(-0.5 * ((gy[None, :] - y[:, None]) / sigma_px) ** 2)
        weight = crop * wy[:, :, None] * wx[:, None, :]
        total = weight.sum(axis=(1, 2))
        ok = total > 0
        safe = np.where(ok, total, 1.0)
        x = np.where(ok, np.einsum("nyx,x->n", weight, gx) / safe, cx)
        y = np.where(ok, np.einsum("nyx,y->n", weight, gy) / safe, cy)
        x = np.clip(x, cx - max_shift_px, cx + max_shift_px)
        y = np.clip(y, cy - max_shift_px, cy + max_shift_px)
    return x, y
