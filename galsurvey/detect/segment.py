"""Background, detection and deblending of one tile, as photutils detects and deblends.

The background is estimated on a grid of boxes aligned to the *mosaic's* pixel grid
(sigma-clipped median and standard deviation per box), median filtered over boxes and
interpolated bilinearly between box centres. Every step is local, so two tiles that read
the same pixels compute bit-identical backgrounds there: a source near a tile border has
the same centroid in both tiles and the owner rule keeps it exactly once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..config import DetectionConfig
from .deblend import EIGHT_CONNECTED, deblend, peak_counts
from .photometry import source_photometry

__all__ = ["Detections", "background_maps", "background_subtracted", "detect", "clipped_std", "noise_differences",
           "noise_ratio_of", "second_differences", "smoothed_noise", "source_free_pixels", "windowed_centroids"]

#: A box needs this fraction of usable pixels for its own background estimate.
MIN_BOX_COVERAGE = 0.5
#: The background statistics of a box use every BOX_SAMPLING-th pixel.
BOX_SAMPLING = 4


def background_maps(data: np.ndarray, bad: np.ndarray, origin: tuple[int, int],
                    config: DetectionConfig) -> tuple[np.ndarray, np.ndarray]:
    """Background and background rms of ``data`` (e-/s per pixel), same shape.

    ``origin``, the (x0, y0) of ``data`` in the mosaic, must be a multiple of the box size,
    so that the boxes fall on the mosaic's grid (only the last row and column of boxes, at
    the mosaic's edge, may be partial). Boxes with too few usable pixels take the nearest
    good box's values.

    Parameters
    ----------
    data : (H, W) float array, e-/s
        The tile's read region of the mosaic.
    bad : (H, W) bool array
        Pixels left out of the statistics.
    origin : (int, int)
        Mosaic ``(x0, y0)`` of ``data``'s pixel (0, 0).
    config : DetectionConfig
        Its ``background_box_px`` and ``background_filter_size`` are used.

    Returns
    -------
    background, rms : (H, W) float32 arrays, e-/s
        Zero and NaN everywhere if no box has usable pixels.

    Raises
    ------
    ValueError
        If ``origin`` is not a multiple of the box size.
    """
    box = config.background_box_px
    if origin[0] % box or origin[1] % box:
        raise ValueError(f"origin {origin} is not on the {box}-pixel background grid")
    h, w = data.shape
    nby, nbx = -(-h // box), -(-w // box)
    level, rms, count = _clipped_median_std(_box_samples(data, bad, box))
    level[count < MIN_BOX_COVERAGE * box * box / BOX_SAMPLING] = np.nan
    good = np.isfinite(level) & np.isfinite(rms)
    if not good.any():
        return np.zeros(data.shape, np.float32), np.full(data.shape, np.nan, np.float32)
    if not good.all():
        nearest = ndimage.distance_transform_edt(~good, return_distances=False, return_indices=True)
        level, rms = level[tuple(nearest)], rms[tuple(nearest)]
    f = config.background_filter_size
    level = ndimage.median_filter(level, size=f, mode="nearest")
    rms = ndimage.median_filter(rms, size=f, mode="nearest")
    # Bilinear interpolation between box centres, in box-index units.
    yi = np.clip((np.arange(h) + 0.5) / box - 0.5, 0, nby - 1)
    xi = np.clip((np.arange(w) + 0.5) / box - 0.5, 0, nbx - 1)
    return _bilinear(level, yi, xi), _bilinear(rms, yi, xi)


def _box_samples(data: np.ndarray, bad: np.ndarray, box: int) -> np.ndarray:
    """(nby, nbx, box² / BOX_SAMPLING) float32: each box's pixels in every BOX_SAMPLING-th column (NaN where
    ``bad`` or beyond ``data``), row by row.

    Every BOX_SAMPLING-th pixel of a box is plenty for its median and rms, at a quarter of the cost; as the box
    size is a multiple of BOX_SAMPLING, they are the pixels of every BOX_SAMPLING-th column of ``data``, taken
    before the boxes are gathered so that only those are copied.
    """
    h, w = data.shape
    nby, nbx, width = -(-h // box), -(-w // box), box // BOX_SAMPLING
    columns, bad_columns = data[:, ::BOX_SAMPLING], bad[:, ::BOX_SAMPLING]
    padded = np.full((nby * box, nbx * width), np.nan, np.float32)
    padded[:h, :columns.shape[1]] = columns
    padded[:h, :columns.shape[1]][bad_columns] = np.nan
    return padded.reshape(nby, box, nbx, width).transpose(0, 2, 1, 3).reshape(nby, nbx, box * width)


def _bilinear_weights(idx: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation at fractional indices ``idx`` (within ``[0, n - 1]``) between ``n`` nodes: the
    lower and upper node of each index and their weights (the upper weighs 0 where the two are one node)."""
    lo = np.minimum(np.floor(idx).astype(int), n - 1)
    hi = np.minimum(lo + 1, n - 1)
    w_hi = np.where(hi > lo, idx - lo, 0.0)
    return lo, hi, 1 - w_hi, w_hi


def _bilinear(mesh: np.ndarray, yi: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """``mesh`` sampled at fractional indices ``yi`` (rows) x ``xi`` (columns), float32: ``Wy @ mesh @ Wx.T``
    for the bilinear weights ``Wy``, ``Wx``.

    A row of ``Wy`` or ``Wx`` holds two non-zero weights, so each product is two multiplications and an
    addition per value: along the rows for the (len(yi), nx) interpolated mesh, then along the columns, run by
    run of columns between the same two nodes, at full resolution. (As matrix products, the second would cost
    ``nx`` times more and, on a shared CPU, spend more yet in BLAS threads.) Each value is rounded as in a
    matrix product without fused multiply-adds, so the float32 maps may differ from the BLAS product's by one
    float32 unit at rare pixels (at none of 2e8 tested, nor of the benchmark tiles), and depend on no BLAS.
    """
    lo, hi, w_lo, w_hi = _bilinear_weights(yi, mesh.shape[0])
    rows = mesh[lo] * w_lo[:, None] + mesh[hi] * w_hi[:, None]
    lo, hi, w_lo, w_hi = _bilinear_weights(xi, mesh.shape[1])
    out = np.empty((len(yi), len(xi)), np.float32)
    starts = np.flatnonzero(np.diff(lo, prepend=-1))
    for start, stop in zip(starts, [*starts[1:], len(xi)], strict=True):
        run = slice(start, stop)
        out[:, run] = rows[:, lo[start], None] * w_lo[run] + rows[:, hi[start], None] * w_hi[run]
    return out


def _clipped_median_std(values: np.ndarray, sigma: float = 3.0, iterations: int = 5):
    """Sigma-clipped median and standard deviation along the last axis (NaN = missing), vectorized.

    Each row is sorted once; a clipped set is then a contiguous range of the sorted row, so
    its median is read off, its mean and variance come from cumulative sums, and its ends are
    found by bisection. Returns ``(median, std, n_kept)``.
    """
    v = np.sort(values, axis=-1).astype(np.float64)  # NaN sort last
    n_finite = np.count_nonzero(np.isfinite(v), axis=-1)
    v0 = np.nan_to_num(v)
    cs, cs2 = np.zeros((2, *v.shape[:-1], v.shape[-1] + 1))  # cumulative sums, with a 0 in front
    np.cumsum(v0, axis=-1, out=cs[..., 1:])
    np.cumsum(v0**2, axis=-1, out=cs2[..., 1:])
    lo, hi = np.zeros_like(n_finite), n_finite.copy()
    for _ in range(iterations):
        m = np.maximum(hi - lo, 1)
        a = np.take_along_axis(v0, np.clip((lo + hi - 1) // 2, 0, v.shape[-1] - 1)[..., None], -1)[..., 0]
        b = np.take_along_axis(v0, np.clip((lo + hi) // 2, 0, v.shape[-1] - 1)[..., None], -1)[..., 0]
        median = 0.5 * (a + b)
        s1 = np.take_along_axis(cs, hi[..., None], -1)[..., 0] - np.take_along_axis(cs, lo[..., None], -1)[..., 0]
        s2 = np.take_along_axis(cs2, hi[..., None], -1)[..., 0] - np.take_along_axis(cs2, lo[..., None], -1)[..., 0]
        std = np.sqrt(np.maximum(s2 / m - (s1 / m) ** 2, 0.0))
        new_lo = _count_below(v, median - sigma * std)
        new_hi = _count_below(v, median + sigma * std, inclusive=True)
        if np.array_equal(new_lo, lo) and np.array_equal(new_hi, hi):
            break
        lo, hi = new_lo, np.maximum(new_hi, new_lo)
    empty = n_finite == 0
    return np.where(empty, np.nan, median), np.where(empty, np.nan, std), hi - lo


def _count_below(v: np.ndarray, t: np.ndarray, *, inclusive: bool = False) -> np.ndarray:
    """``np.count_nonzero(v < t[..., None], axis=-1)`` (``<=`` if ``inclusive``) for rows ``v`` sorted in
    ascending order with NaN last: by bisection of all rows at once, a dozen gathers instead of a comparison
    of every value."""
    n = v.shape[-1]
    lo, hi = np.zeros(t.shape, np.intp), np.full(t.shape, n, np.intp)
    for _ in range(n.bit_length()):
        mid = (lo + hi) // 2
        value = np.take_along_axis(v, np.minimum(mid, n - 1)[..., None], -1)[..., 0]
        below = ((value <= t) if inclusive else (value < t)) & (mid < hi)
        lo, hi = np.where(below, mid + 1, lo), np.where(below, hi, mid)
    return lo


@dataclass
class Detections:
    """The segmentation of a tile's read region and the measured properties of the kept sources.

    ``table`` maps column names to arrays, one entry per kept source (see :func:`detect`),
    pixel coordinates local to the read region; it is empty when nothing is kept.
    """

    segmentation: np.ndarray  # int32 labels, 0 = background
    table: dict[str, np.ndarray]


def gaussian_kernel_1d(fwhm_px: float) -> np.ndarray:
    """A normalized 1-D Gaussian integrated over pixels, out to 1.5 FWHM each side."""
    from scipy.special import erf

    sigma = fwhm_px / 2.3548
    half = int(np.ceil(1.5 * fwhm_px))
    edges = (np.arange(-half, half + 2) - 0.5) / (np.sqrt(2) * sigma)
    k = np.diff(erf(edges)) / 2
    return k / k.sum()


#: Columns per strip of :func:`smooth`'s pass along the columns (a strip's copy stays in the cache).
SMOOTH_STRIP_PX = 64


def background_subtracted(data: np.ndarray, bad: np.ndarray, map_rms: np.ndarray | None, origin: tuple[int, int],
                          config: DetectionConfig) -> tuple[np.ndarray, np.ndarray]:
    """A read region less its background (float32, zero at bad pixels) and the rms in use: the map's, else the
    measured background rms. Pixels without a finite rms are added to ``bad`` (in place). What the detection
    (:func:`galsurvey.cutouts.find_sources`) and the threshold's unit (:mod:`galsurvey.detect.noise`) read."""
    bkg, bkg_rms = background_maps(data, bad, origin, config)
    rms = map_rms if map_rms is not None else bkg_rms
    del bkg_rms  # (a tile holds a dozen arrays of the read region's size: each one freed as soon as used)
    bad |= ~np.isfinite(rms)
    image = np.subtract(data, bkg, dtype=np.float32)
    del bkg
    image[bad] = 0.0
    return image, rms


def smooth(image: np.ndarray, fwhm_px: float) -> np.ndarray:
    """``image`` convolved with a pixel-integrated circular Gaussian (separable, zero beyond the edges), float32.

    The pass along the columns runs on contiguous strips of :data:`SMOOTH_STRIP_PX` columns: ``correlate1d``
    filters each column alone, so the result is the same to the bit as one call on the whole image (which reads
    its columns a full row apart), in half the time.
    """
    k = gaussian_kernel_1d(fwhm_px).astype(np.float32)
    image = np.asarray(image, np.float32)
    out = np.empty(image.shape, np.float32)
    for x0 in range(0, image.shape[1], SMOOTH_STRIP_PX):
        strip = np.ascontiguousarray(image[:, x0:x0 + SMOOTH_STRIP_PX])
        out[:, x0:x0 + SMOOTH_STRIP_PX] = ndimage.correlate1d(strip, k, axis=0, mode="constant", cval=0.0)
    return ndimage.correlate1d(out, k, axis=1, mode="constant", cval=0.0)


#: The smoothed noise is measured on at least this many usable, source-free pixels (about 200 independent
#: samples of the 3-px-smoothed noise: 5%).
MIN_NOISE_PIXELS = 4000
#: Smoothed pixels above this many of the (first-guess) smoothed noise, in groups of at least ``min_pixels``,
#: are sources; they are left out of the noise with a margin of twice the kernel's FWHM. (At 2 the masks of the
#: noise's own peaks bias the estimate low by 3-4%; at 3 by < 0.5%.)
SOURCE_MASK_SIGMA = 3.0


#: :func:`smoothed_noise` compares pixels this many kernel FWHMs apart (rounded), where the smoothed noise is no
#: longer correlated (the correlation there is ~1%) but the background's residuals and bright galaxies' wings
#: change little and nearly linearly.
NOISE_LAG_FWHM = 3


def smoothed_noise(image: np.ndarray, convolved: np.ndarray, rms: np.ndarray, bad: np.ndarray,
                   config: DetectionConfig) -> tuple[float, int]:
    """How much of the noise the smoothing leaves: the noise of ``convolved`` (``image`` smoothed) over that of
    ``image``, and the pixels it was measured on; the threshold's unit (:mod:`galsurvey.detect.noise`).

    A property of how the noise is correlated, measured so that nothing else moves it: the ratio of the
    3-sigma-clipped standard deviations (the background rms's estimator) of :func:`noise_differences`, which
    take out what varies slowly (the background's residuals and the wings of bright galaxies, which raise the
    smoothed image's plain standard deviation by 10-15% in a crowded field and by 8% on stamps of bright
    galaxies even with first differences) and the scale of ``rms``.

    Returns
    -------
    ratio : float
        NaN if fewer than :data:`MIN_NOISE_PIXELS` pixels are usable.
    n_pixels : int
    """
    smoothed, pixel, n_pixels = noise_differences(image, convolved, rms, bad, config)
    return noise_ratio_of(smoothed, pixel, n_pixels), n_pixels


def noise_ratio_of(smoothed: np.ndarray, pixel: np.ndarray, n_pixels: int) -> float:
    """The ratio of the clipped standard deviations of :func:`noise_differences`' two sets; NaN where fewer than
    :data:`MIN_NOISE_PIXELS` source-free pixels or differences went into them, or the pixels do not vary."""
    if min(n_pixels, smoothed.size) < MIN_NOISE_PIXELS:
        return float("nan")
    pixel_noise = clipped_std(pixel)
    return clipped_std(smoothed) / pixel_noise if pixel_noise > 0 else float("nan")


def noise_differences(image: np.ndarray, convolved: np.ndarray, rms: np.ndarray, bad: np.ndarray,
                      config: DetectionConfig, *, filled: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
    """The differences :func:`smoothed_noise` compares: the second differences ``a(x - L) - 2 a(x) + a(x + L)``
    of ``convolved`` and of ``image``, each divided by ``rms``, at a lag ``L`` of :data:`NOISE_LAG_FWHM` kernel
    FWHMs along each axis, where all three pixels are source-free (:func:`source_free_pixels`, ``filled`` passed
    on); 1-D, the same pixel triples in both. On noise uncorrelated at that lag each is sqrt(6) times the noise;
    a gradient cancels. Also the source-free pixels' number.
    """
    usable = ~bad & (rms > 0)
    smoothed = np.divide(convolved, rms, out=np.zeros(convolved.shape, np.float32), where=usable)
    free = source_free_pixels(smoothed, usable, config, filled=filled)
    pixel = np.divide(image, rms, out=np.zeros(image.shape, np.float32), where=usable)
    lag = _noise_lag(config)
    return _pooled_differences(smoothed, free, lag), _pooled_differences(pixel, free, lag), int(free.sum())


def second_differences(a: np.ndarray, free: np.ndarray, lag: int, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """``a(x - L) - 2 a(x) + a(x + L)`` at a lag ``L`` along ``axis`` (2-D, ``2 L`` shorter along it), and
    where all three pixels are ``free``. On noise of correlation rho, uncorrelated beyond ``L - |d|``, the
    covariance of two of them ``d`` apart is ``6 rho(d)``; a gradient cancels."""
    def part(start):
        index = [slice(None), slice(None)]
        index[axis] = slice(start, a.shape[axis] - 2 * lag + start)
        return a[tuple(index)], free[tuple(index)]

    (a0, f0), (a1, f1), (a2, f2) = part(0), part(lag), part(2 * lag)
    return a0 - 2 * a1 + a2, f0 & f1 & f2


def _pooled_differences(a: np.ndarray, free: np.ndarray, lag: int) -> np.ndarray:
    """The :func:`second_differences` of ``a`` along both axes where all three pixels are ``free``, 1-D."""
    return np.concatenate([d[valid] for d, valid in (second_differences(a, free, lag, axis) for axis in (1, 0))])


def source_free_pixels(smoothed: np.ndarray, usable: np.ndarray, config: DetectionConfig, *,
                       filled: bool = False) -> np.ndarray:
    """The pixels :func:`smoothed_noise` measures: ``usable`` ones not within the kernel's reach of an unusable
    pixel or of the image's edge (where the smoothing read zeros), nor of a source of the ``smoothed`` (over
    the rms) image (above :data:`SOURCE_MASK_SIGMA` times a first guess of its noise, the clipped standard
    deviation of its pixels, with a margin of twice the kernel's FWHM).

    ``filled``: the image is a stamp that one galaxy may fill (what ``measure`` is given), whose wings would
    otherwise pass for noise (32 stamps of a 16-mag galaxy of re 1'' gave a smoothed-noise ratio of 0.88 where
    the noise's is 0.50; 0.54 with what follows). The first guess is then the clipped deviation of the second
    differences at the noise lag over sqrt(6), in which the wings cancel, and each source's margin reaches at
    least :data:`WING_MARGIN` times its radius (that of a disc of its area).
    """
    reach = len(gaussian_kernel_1d(config.kernel_fwhm_px)) // 2
    unusable = ndimage.binary_dilation(~usable, np.ones((2 * reach + 1,) * 2, bool))
    unusable[:reach], unusable[-reach:], unusable[:, :reach], unusable[:, -reach:] = True, True, True, True
    first = _differenced_noise(smoothed, ~unusable, config) if filled else clipped_std(smoothed[~unusable])
    if not np.isfinite(first):
        return np.zeros(smoothed.shape, bool)
    groups, n = ndimage.label(smoothed > SOURCE_MASK_SIGMA * first, structure=EIGHT_CONNECTED)
    if n:
        areas = np.bincount(groups.ravel(), minlength=n + 1)
        kept = areas >= config.min_pixels
        kept[0] = False  # (the background)
        sources = kept[groups]
        margin = 2 * max(round(config.kernel_fwhm_px), 1)
        unusable |= ndimage.binary_dilation(sources, EIGHT_CONNECTED, iterations=margin)
        if filled:  # each source whose own margin reaches beyond the common one, masked out to it
            wings = WING_MARGIN * np.sqrt(areas / np.pi)
            for label in np.flatnonzero(kept & (wings > margin)):
                unusable |= ndimage.distance_transform_edt(groups != label) <= wings[label]
    return ~unusable


#: A filled stamp's sources (:func:`source_free_pixels`) are masked out to at least this many times their radius
#: beyond their edge. An exponential disc whose centre lies 5 scale lengths above the mask's threshold (its edge
#: 5 scale lengths out) falls to the 0.2 sigma at which its curvature over the noise lag no longer shows in the
#: second differences about 2.7 scale lengths beyond that edge. (On 32 stamps of one exponential galaxy of 16-19
#: mag and re 0.5-1'' on noise of ratio 0.504, the ratio comes out 0.507-0.544 with the filled stamps' mask and
#: 0.509-0.882 with a mosaic's; at 1 the larger galaxies' stamps are masked whole.)
WING_MARGIN = 0.5


def _differenced_noise(smoothed: np.ndarray, free: np.ndarray, config: DetectionConfig) -> float:
    """The noise of ``smoothed`` from the clipped deviation of its second differences at the noise lag (where
    all three pixels are ``free``), over sqrt(6): a galaxy's wings, which a plain deviation takes for noise,
    cancel in them."""
    return clipped_std(_pooled_differences(smoothed, free, _noise_lag(config))) / np.sqrt(6)


def _noise_lag(config: DetectionConfig) -> int:
    """The lag of the second differences, pixels: :data:`NOISE_LAG_FWHM` kernel FWHMs."""
    return max(round(NOISE_LAG_FWHM * config.kernel_fwhm_px), 1)


def clipped_std(values: np.ndarray) -> float:
    """3-sigma-clipped standard deviation of a 1-D array (NaN if empty)."""
    if not values.size:
        return float("nan")
    return float(_clipped_median_std(values[None, :])[1][0])


#: How far (in window sigmas) beyond its largest shift a windowed centroid reads the image.
WINDOW_EXTENT_SIGMA = 4.3
#: Windowed centroids iterate together the sources whose patch half-widths round up to the same multiple of this.
WINDOW_BATCH_STEP = 8


def windowed_centroids(image: np.ndarray, x: np.ndarray, y: np.ndarray, sigma: np.ndarray, *,
                       iterations: int = 16, max_shift_px: float = 3.0,
                       tolerance_px: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian-windowed centroids (SExtractor's XWIN/YWIN), iterated from ``x, y``.

    Each source has its own window ``sigma`` (pixels); the result stays within
    ``max_shift_px`` of the start. ``image`` has bad pixels set to 0. A source reads the
    pixels within ``max_shift_px`` + :data:`WINDOW_EXTENT_SIGMA` ``sigma`` of its start
    (beyond, its window is below 1e-4 of its peak, and taken as 0); the sources whose patch
    half-widths round up to the same multiple of :data:`WINDOW_BATCH_STEP` are iterated together,
    each until it moves by less than ``tolerance_px``.
    """
    xw, yw = x.astype(float).copy(), y.astype(float).copy()
    if len(x) == 0:
        return xw, yw
    halves = np.ceil(WINDOW_EXTENT_SIGMA * sigma + max_shift_px).astype(int) + 1
    batches = -(-halves // WINDOW_BATCH_STEP) * WINDOW_BATCH_STEP
    pad = int(batches.max())
    padded = np.pad(image, pad)
    for batch in np.unique(batches):
        rows = np.flatnonzero(batches == batch)
        xw[rows], yw[rows] = _windowed_centroids(padded, pad, xw[rows], yw[rows], sigma[rows], halves[rows], batch,
                                                 iterations, max_shift_px, tolerance_px)
    return xw, yw


def _windowed_centroids(padded, pad, x, y, sigma, halves, batch, iterations, max_shift_px, tolerance_px):
    """:func:`windowed_centroids` of sources whose patches are at most ``2 batch + 1`` pixels wide, read as wide
    (each source's window is 0 beyond its own patch, ``2 halves + 1`` pixels); ``padded`` is the image with
    ``pad`` pixels of zeros on every side."""
    cx, cy = np.floor(x + 0.5).astype(int), np.floor(y + 0.5).astype(int)
    offsets = np.arange(-batch, batch + 1)
    patches = padded[(cy + pad)[:, None, None] + offsets[None, :, None],
                     (cx + pad)[:, None, None] + offsets[None, None, :]].astype(np.float64)
    gx = cx[:, None] + offsets[None, :]
    gy = cy[:, None] + offsets[None, :]
    own = np.abs(offsets) <= halves[:, None]  # (N, 2 batch + 1): within each source's own patch
    xw, yw = x.copy(), y.copy()
    active = np.arange(len(x))  # the sources still moving
    for _ in range(iterations):
        xa, ya, sa, gxa, gya = xw[active], yw[active], sigma[active, None], gx[active], gy[active]
        wx = np.where(own[active], np.exp(-0.5 * ((gxa - xa[:, None]) / sa) ** 2), 0.0)
        wy = np.where(own[active], np.exp(-0.5 * ((gya - ya[:, None]) / sa) ** 2), 0.0)
        total, sum_x, sum_y = _window_sums(patches[active], wx, wy, gxa, gya)
        ok = total > 0
        safe = np.where(ok, total, 1.0)
        # SExtractor's step: twice the offset of the windowed mean (exact in one step for a Gaussian
        # source as wide as its window; plain fixed-point iteration only halves the error).
        xn = np.where(ok, xa + 2.0 * (sum_x / safe - xa), xa)
        yn = np.where(ok, ya + 2.0 * (sum_y / safe - ya), ya)
        xn = np.clip(xn, x[active] - max_shift_px, x[active] + max_shift_px)
        yn = np.clip(yn, y[active] - max_shift_px, y[active] + max_shift_px)
        xw[active], yw[active] = xn, yn
        active = active[np.maximum(np.abs(xn - xa), np.abs(yn - ya)) >= tolerance_px]
        if not len(active):
            break
    return xw, yw


def _window_sums(patches, wx, wy, gx, gy):
    """Sums of ``patches`` (N, P, P) under the separable windows ``wy[:, :, None] * wx[:, None, :]``: the total
    and its first moments in x and y (pixel coordinates ``gx``, ``gy``, (N, P)), each (N,).

    The window is a product, so each sum is taken along x first, for each row (one batched product with the two
    x weightings), then along y: two passes over the patches instead of the full window's five. The sums are
    added in another order than over the full window: they agree to rounding (about 1e-16 relative).
    """
    rows = np.matmul(patches, np.stack([wx, wx * gx], axis=-1))  # (N, P, 2): sums along x, row by row
    total = np.einsum("ny,ny->n", wy, rows[..., 0])
    return total, np.einsum("ny,ny->n", wy, rows[..., 1]), np.einsum("ny,ny->n", wy * gy, rows[..., 0])


def _segment_moments(values: np.ndarray, segm: np.ndarray, labels: np.ndarray):
    """Flux-weighted centroid and geometric-mean rms size of each segment (positive ``values`` only)."""
    flat = np.flatnonzero(segm)
    lab = segm.ravel()[flat]
    w = np.clip(values.ravel()[flat], 0, None).astype(np.float64)
    yy, xx = np.divmod(flat, segm.shape[1])
    n = int(labels.max()) + 1

    def total(v):
        return np.bincount(lab, weights=v, minlength=n)[labels]

    s0 = total(w)
    safe = np.where(s0 > 0, s0, 1.0)
    mx, my = total(w * xx) / safe, total(w * yy) / safe
    cxx = total(w * xx * xx) / safe - mx**2
    cyy = total(w * yy * yy) / safe - my**2
    cxy = total(w * xx * yy) / safe - mx * my
    return mx, my, np.sqrt(np.sqrt(np.clip(cxx * cyy - cxy**2, 0, None)))


def detect_segments(convolved: np.ndarray, threshold: np.ndarray, bad: np.ndarray, n_pixels: int):
    """photutils' ``detect_sources(convolved, threshold, n_pixels, mask=bad)`` (8-connected pixels above the
    threshold, groups of fewer than ``n_pixels`` dropped, numbered 1, 2, ... in ``ndimage.label``'s order).

    The same segmentation, with the slices of ``find_objects`` handed on (to the deblender and the bounding
    boxes) rather than found again.

    Returns
    -------
    (segmentation, slices, areas) or None
        The (H, W) int32 segmentation, ``ndimage.find_objects`` of it and each segment's pixel count; None if
        nothing is detected.
    """
    above = convolved > threshold
    above &= ~bad
    groups, n = ndimage.label(above, structure=EIGHT_CONNECTED)
    del above
    if n == 0:
        return None
    slices = ndimage.find_objects(groups)
    # Counted box by box: the boxes cover far fewer pixels than the image.
    areas = np.array([np.count_nonzero(groups[box] == label) for label, box in enumerate(slices, start=1)])
    kept = areas >= n_pixels
    if not kept.any():
        return None
    if not kept.all():
        relabel = np.zeros(n + 1, groups.dtype)
        relabel[1:][kept] = np.arange(1, np.count_nonzero(kept) + 1)
        groups = relabel[groups]
    return groups, [box for box, k in zip(slices, kept, strict=True) if k], areas[kept]


def _deblend_reaching(convolved, segm, slices, areas, too_big, config: DetectionConfig, core):
    """Deblend the segments that reach into ``core``, are neither too big nor too small, and hold several peaks.

    ``slices`` and ``areas`` are those of ``segm``'s labels 1, 2, ...; ``too_big`` flags each label. Returns the
    segmentation, its slices and the labels of the deblended parts.
    """
    reach = np.ones(len(slices), bool)
    if core is not None:
        x0, y0, x1, y1 = core
        for i, (sy, sx) in enumerate(slices):
            reach[i] = sx.stop > x0 - 1 and sx.start < x1 + 1 and sy.stop > y0 - 1 and sy.start < y1 + 1
    candidates = np.flatnonzero(~too_big & reach & (areas >= config.deblend_min_area_px)) + 1
    candidates = candidates[peak_counts(convolved, segm, candidates, slices) > 1]
    out, children = deblend(convolved, segm, candidates, slices, n_pixels=config.min_pixels,
                            n_levels=config.deblend_levels, contrast=config.deblend_contrast)
    if len(children):
        slices = ndimage.find_objects(out)
    return out, slices, children


def detect(image: np.ndarray, rms: np.ndarray, bad: np.ndarray, config: DetectionConfig,
           exposure_time_s: float | None = None, *, noise_ratio: float | None = None,
           core: tuple[int, int, int, int] | None = None, keep=None) -> Detections:
    """Detect, deblend and measure the sources of a background-subtracted image.

    Parameters
    ----------
    image : (H, W) float32
        Background-subtracted pixels, e-/s; bad pixels may hold anything.
    rms : (H, W) float32
        Background rms per pixel, e-/s.
    bad : (H, W) bool
        Pixels to ignore (NaN, zero weight, outside the mosaic): never detected.
    noise_ratio : float, optional
        The smoothed image's noise over ``rms`` (the threshold is ``config.threshold_smoothed_sigma`` of it).
        Default: ``config.smoothed_noise_ratio``, else measured on this image (:func:`smoothed_noise`); the
        survey pipeline measures it once per mosaic (:func:`galsurvey.detect.noise.smoothed_noise_ratio`).
    core : (x0, y0, x1, y1), optional
        Only segments that reach into this box (local pixels) are deblended: the others
        cannot hold a source the caller keeps.
    keep : callable, optional
        ``keep(x, y)`` (local pixels) -> bool array: the sources to measure, chosen by their
        windowed centroid (the owner rule). Default: all.

    Returns
    -------
    Detections
        The segmentation of the whole image and the table of the kept sources: label,
        windowed centroid, segment and Kron photometry, shape, and deblending flags.

    Raises
    ------
    ValueError
        If the ratio is to be measured and the image has too few source-free pixels.
    """
    empty = Detections(np.zeros(image.shape, np.int32), {})
    if bad.all():
        return empty
    # Zero at the bad pixels; the image itself when they are already (it is only read).
    zeroed = image.dtype == np.float32 and not image[bad].any()
    clean = image if zeroed else np.where(bad, 0.0, image).astype(np.float32)
    convolved = smooth(clean, config.kernel_fwhm_px)
    if noise_ratio is None:
        noise_ratio = config.smoothed_noise_ratio
    if noise_ratio is None:
        noise_ratio, n_pixels = smoothed_noise(clean, convolved, rms, bad, config)
        if not np.isfinite(noise_ratio):
            raise ValueError(f"only {n_pixels} source-free pixels to measure the smoothed noise on (at least "
                             f"{MIN_NOISE_PIXELS}); give noise_ratio or set detection.smoothed_noise_ratio")
    if not noise_ratio > 0:
        raise ValueError(f"noise_ratio must be > 0, not {noise_ratio}")
    found = detect_segments(convolved, config.threshold_smoothed_sigma * noise_ratio * rms, bad, config.min_pixels)
    if found is None:
        return empty
    segm, slices, areas = found
    n_labels = len(areas)
    too_big = np.concatenate([[False], areas > config.deblend_max_area_px])
    big_pixels = too_big[segm] if too_big.any() else None
    children = np.zeros(0, int)
    if config.deblend:
        segm, slices, children = _deblend_reaching(convolved, segm, slices, areas, too_big[1:], config, core)
        n_labels = len(slices)
    labels = np.arange(1, n_labels + 1, dtype=np.int32)  # the segmentation's own dtype, as photutils' labels
    # Windowed centroids, started from the isophotal ones, with a window of the segment's size.
    mx, my, size = _segment_moments(convolved, segm, labels)
    x, y = windowed_centroids(clean, mx, my, np.clip(size, 1.0, 8.0))
    chosen = np.ones(len(labels), bool) if keep is None else np.asarray(keep(x, y), bool)
    if not chosen.any():
        return Detections(segm.astype(np.int32, copy=False), {})
    if exposure_time_s:  # sqrt(rms² + source / t), in place
        error = np.clip(clean, 0, None)
        error /= exposure_time_s
        error += rms**2
        np.sqrt(error, out=error)
    else:
        error = np.asarray(rms, np.float32)
    # photutils' SourceCatalog(clean, segm, convolved_data=convolved, error=error, mask=bad) columns, vectorized.
    measured = source_photometry(clean, segm, labels[chosen], convolved=convolved, error=error, mask=bad)
    table = {"label": measured["label"], "x": x[chosen], "y": y[chosen]}
    for key, column in (("area", "area"), ("segment_flux", "segment_flux"), ("segment_flux_err", "segment_flux_err"),
                        ("kron_flux", "kron_flux"), ("kron_flux_err", "kron_flux_err"),
                        ("kron_radius", "kron_radius"), ("semimajor_sigma", "semimajor_axis"),
                        ("semiminor_sigma", "semiminor_axis"), ("orientation", "orientation"),
                        ("max_value", "max_value")):
        table[key] = np.asarray(measured[column], dtype=float)
    kept = table["label"]
    table["deblended"] = np.isin(kept, children)
    lab_big = np.zeros(n_labels + 1, bool)
    if big_pixels is not None:
        lab_big[segm[big_pixels]] = True
    table["too_big_to_deblend"] = lab_big[kept]
    table["bbox"] = [slices[int(k) - 1] for k in kept]
    return Detections(segm.astype(np.int32, copy=False), table)
