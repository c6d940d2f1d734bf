"""The unit of the detection threshold: how much of the noise the detection's smoothing leaves.

Thresholding the smoothed image at k times the per-pixel rms (SExtractor's recipe, and the usual one
with photutils) makes the false-detection rate depend on how the noise is correlated: the 3-px
Gaussian keeps 0.22 of white noise's rms, 0.41 of galsurvey's CANDELS-like drizzled noise and 0.51
of noise smoothed by [¼, ½, ¼] along each axis, so 1.5 times the rms is 6.9, 3.7 or 3.0 standard
deviations of the smoothed noise. galsurvey thresholds in units of the smoothed image's own noise:
:func:`smoothed_noise_ratio` measures how much of the per-pixel noise the smoothing leaves
(:func:`~galsurvey.detect.segment.smoothed_noise`) on the source-free pixels of a few windows spread over the
mosaic, once per mosaic, so that every tile applies the same threshold; the threshold is then
``threshold_smoothed_sigma`` times the ratio times the per-pixel rms in use (the rms or weight map, or the
background rms).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import ndimage

from ..config import DetectionConfig
from .segment import (
    MIN_NOISE_PIXELS,
    NOISE_LAG_FWHM,
    background_subtracted,
    gaussian_kernel_1d,
    noise_differences,
    noise_ratio_of,
    second_differences,
    smooth,
    smoothed_noise,
    source_free_pixels,
)

__all__ = ["NOISE_STAMPS", "NOISE_WINDOWS", "NOISE_WINDOW_PX", "expected_ratio", "pixel_correlation",
           "smoothed_noise_ratio", "stamps_noise_ratio", "window_correlation", "window_noise"]

#: Side of the windows the ratio is measured in, pixels (their origins lie on the background box grid).
NOISE_WINDOW_PX = 512
#: At most this many windows, on an even grid over the mosaic (the ratio is their median).
NOISE_WINDOWS = 16


def window_noise(data: np.ndarray, bad: np.ndarray, map_rms: np.ndarray | None, origin: tuple[int, int],
                 config: DetectionConfig) -> tuple[float, int]:
    """The smoothed image's noise over the per-pixel rms in one window, and the pixels it was measured on.

    The window is background-subtracted and smoothed as :func:`galsurvey.cutouts.find_sources` and
    :func:`galsurvey.detect.segment.detect` do; :func:`galsurvey.detect.segment.smoothed_noise` measures it.

    Parameters
    ----------
    data : (H, W) float array, e-/s
    bad : (H, W) bool array
    map_rms : (H, W) float array or None
        The rms from a weight or rms map; None: the background rms measured in the window.
    origin : (int, int)
        Mosaic ``(x0, y0)`` of ``data``'s pixel (0, 0), on the background box grid.
    config : DetectionConfig

    Returns
    -------
    ratio : float
        NaN if too few pixels are usable.
    n_pixels : int
    """
    bad = bad.copy()  # (the caller's is left as it was)
    image, rms = background_subtracted(data, bad, map_rms, origin, config)
    return smoothed_noise(image, smooth(image, config.kernel_fwhm_px), rms, bad, config)


def smoothed_noise_ratio(read: Callable[[int, int, int, int], tuple[np.ndarray, np.ndarray, np.ndarray | None]],
                         shape: tuple[int, int], config: DetectionConfig) -> tuple[float, int]:
    """The smoothed image's noise over the per-pixel rms, measured on a mosaic.

    Up to :data:`NOISE_WINDOWS` windows of :data:`NOISE_WINDOW_PX` (the whole mosaic if it is smaller)
    on an even grid over the mosaic; the ratio is the median of the windows' (:func:`window_noise`).

    Parameters
    ----------
    read : callable
        ``read(x0, y0, x1, y1)`` -> ``(data, bad, map_rms)`` of a box of the mosaic (as
        :func:`galsurvey.pipeline.inputs.read_tile` gives a tile's).
    shape : (int, int)
        The mosaic's ``(ny, nx)``.
    config : DetectionConfig

    Returns
    -------
    ratio : float
        NaN if no window has enough source-free pixels.
    n_windows : int
        The windows that counted.
    """
    ratios = [r for window in _windows(read, shape, config)
              if np.isfinite(r := window_noise(*window, config)[0])]
    if not ratios:
        return float("nan"), 0
    return float(np.median(ratios)), len(ratios)


def window_correlation(data: np.ndarray, bad: np.ndarray, map_rms: np.ndarray | None, origin: tuple[int, int],
                       config: DetectionConfig, radius: int) -> tuple[np.ndarray, int]:
    """The pixel correlation of the noise in one window: rho(dy, dx) for lags up to ``radius``, and the pixels
    it was measured on.

    The window is prepared as for :func:`window_noise`. The background-subtracted image over the rms, ``a``, is
    second-differenced along each axis at a lag ``L`` of :data:`~galsurvey.detect.segment.NOISE_LAG_FWHM` kernel
    FWHMs (at least ``2 radius + 1``), where the three pixels are source-free
    (:func:`~galsurvey.detect.segment.source_free_pixels`): the faint wings of galaxies below the source mask
    and the background's residuals cancel, which would otherwise add to every lag (the ratio came out 2% high on
    the independent fields). Their mean products at each lag ``d`` (FFTs of the masked differences and of the
    masks, padded so that nothing wraps), over that at lag 0, are rho(d).

    Returns
    -------
    rho : (2 radius + 1, 2 radius + 1) float array
        NaN if fewer than ``MIN_NOISE_PIXELS`` pixels are usable.
    n_pixels : int
    """
    bad = bad.copy()  # (the caller's is left as it was)
    image, rms = background_subtracted(data, bad, map_rms, origin, config)
    usable = ~bad & (rms > 0)
    a = np.divide(image, rms, out=np.zeros(image.shape, np.float64), where=usable)
    free = source_free_pixels(smooth(image, config.kernel_fwhm_px) / np.where(usable, rms, 1.0), usable, config)
    n_pixels = int(free.sum())
    side = 2 * radius + 1
    if n_pixels < MIN_NOISE_PIXELS:
        return np.full((side, side), np.nan), n_pixels
    lag = max(round(NOISE_LAG_FWHM * config.kernel_fwhm_px), 2 * radius + 1)

    def autocorrelation(values):
        shape = (values.shape[0] + radius, values.shape[1] + radius)
        f = np.fft.rfft2(values, shape)
        lags = np.fft.irfft2(f * np.conj(f), shape)
        return np.roll(lags, (radius, radius), axis=(0, 1))[:side, :side]

    covariance, pairs = np.zeros((side, side)), np.zeros((side, side))
    for differences, valid in (second_differences(a, free, lag, axis) for axis in (0, 1)):  # 6 rho(d) each
        covariance += autocorrelation(np.where(valid, differences, 0.0))
        pairs += autocorrelation(valid.astype(np.float64)).round()
    covariance /= np.maximum(pairs, 1)
    return covariance / covariance[radius, radius], n_pixels


def pixel_correlation(read: Callable[[int, int, int, int], tuple[np.ndarray, np.ndarray, np.ndarray | None]],
                      shape: tuple[int, int], config: DetectionConfig, radius: int) -> tuple[np.ndarray, int]:
    """The noise's pixel correlation rho(dy, dx) measured on a mosaic, for lags up to ``radius``: the median over
    the windows of :func:`smoothed_noise_ratio` of :func:`window_correlation`, made point-symmetric, 1 at the
    centre. What ``noise.correlation_file`` takes (``galsurvey noise-correlation``).

    Parameters
    ----------
    read, shape, config
        As :func:`smoothed_noise_ratio`.
    radius : int
        Largest lag, pixels.

    Returns
    -------
    rho : (2 radius + 1, 2 radius + 1) float array
        NaN if no window has enough source-free pixels.
    n_windows : int
    """
    found = [rho for window in _windows(read, shape, config)
             if np.isfinite(rho := window_correlation(*window, config, radius)[0]).all()]
    if not found:
        return np.full((2 * radius + 1,) * 2, np.nan), 0
    rho = np.median(found, axis=0)
    rho = 0.5 * (rho + rho[::-1, ::-1])
    rho[radius, radius] = 1.0
    return rho, len(found)


#: :func:`stamps_noise_ratio` pools the source-free pixels of at most this many stamps (the first ones: ~800,000
#: pixels, 0.5 s).
NOISE_STAMPS = 64


def stamps_noise_ratio(images, masks, config: DetectionConfig) -> tuple[float, int]:
    """The smoothed-noise ratio of a set of stamps (what ``measure`` is given), pooled over their source-free
    pixels: a mosaic's :func:`smoothed_noise_ratio`, for stamps.

    Each of the first :data:`NOISE_STAMPS` stamps, less its median, is smoothed as a mosaic is; its masked and
    non-finite pixels are left out (the noise a pipeline fills masked neighbours with is not the image's), and
    the :func:`~galsurvey.detect.segment.noise_differences` of all of them give one ratio, their sources masked
    as in stamps that one galaxy may fill (``filled``: a bright galaxy's wings reach the stamp's edges). A
    stamp's own rms does not enter (the ratio does not depend on the noise's scale).

    Parameters
    ----------
    images : (N, S, S) array-like, e-/s
    masks : (N, S, S) array-like or None
        Non-zero where a pixel is not the stamp's own.
    config : DetectionConfig

    Returns
    -------
    ratio : float
        NaN if the stamps hold fewer than ``MIN_NOISE_PIXELS`` source-free pixels.
    n_pixels : int
    """
    stack = np.asarray(images[:NOISE_STAMPS], np.float32)
    bad = ~np.isfinite(stack)
    if masks is not None:
        bad |= np.asarray(masks[:NOISE_STAMPS]) != 0
    ones = np.ones(stack.shape[1:], np.float32)
    smoothed, pixel, n_pixels = [], [], 0
    for image, out in zip(stack, bad, strict=True):
        if out.all():
            continue
        clean = np.where(out, 0.0, image - np.median(image[~out])).astype(np.float32)
        s, p, n = noise_differences(clean, smooth(clean, config.kernel_fwhm_px), ones, out, config, filled=True)
        smoothed.append(s)
        pixel.append(p)
        n_pixels += n
    if not smoothed:
        return float("nan"), 0
    return noise_ratio_of(np.concatenate(smoothed), np.concatenate(pixel), n_pixels), n_pixels


def _windows(read, shape: tuple[int, int], config: DetectionConfig):
    """``(data, bad, map_rms, origin)`` of each window (:func:`_window_origins`), read with ``read``."""
    ny, nx = shape
    for y0, x0 in _window_origins(ny, nx, config.background_box_px):
        yield (*read(x0, y0, min(x0 + NOISE_WINDOW_PX, nx), min(y0 + NOISE_WINDOW_PX, ny)), (x0, y0))


def _window_origins(ny: int, nx: int, box: int) -> list[tuple[int, int]]:
    """(y0, x0) of the windows: an even grid of up to :data:`NOISE_WINDOWS`, on the background box grid."""
    per_axis = int(np.sqrt(NOISE_WINDOWS))

    def starts(n):
        last = max(n - NOISE_WINDOW_PX, 0)
        k = min(per_axis, -(-n // NOISE_WINDOW_PX))  # overlapping where the mosaic is not a multiple of them
        return sorted({int(round(last * i / max(k - 1, 1) / box)) * box for i in range(k)})

    return [(y0, x0) for y0 in starts(ny) for x0 in starts(nx)]


def expected_ratio(correlation: np.ndarray, fwhm_px: float) -> float:
    """The ratio for noise of known pixel correlation ``correlation`` (odd square, centre 1), smoothed by
    the detection's kernel: ``sqrt(sum over lags of rho(lag) (K ⋆ K)(lag))`` for the 2-D kernel ``K``."""
    k1 = gaussian_kernel_1d(fwhm_px)
    kernel = np.outer(k1, k1)
    auto = ndimage.correlate(np.pad(kernel, correlation.shape[0]), kernel, mode="constant")
    c = auto.shape[0] // 2
    r = correlation.shape[0] // 2
    return float(np.sqrt(np.sum(correlation * auto[c - r:c + r + 1, c - r:c + r + 1])))
