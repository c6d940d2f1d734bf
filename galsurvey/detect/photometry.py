"""Segment and Kron photometry of segmented sources, as photutils' ``SourceCatalog`` measures them.

:func:`source_photometry` gives the columns that :func:`galsurvey.detect.segment.detect` took from
photutils' ``SourceCatalog``: the unmasked area, flux, flux error and peak of each segment; the moment ellipse
of the convolved image (centroid, 1-sigma semi-axes, orientation); the Kron radius and the flux and flux error
in the Kron aperture. It follows the definitions of photutils 3.0.0 (``photutils/segmentation/catalog.py``)
with ``SourceCatalog``'s defaults ``local_bkg_width=0``, ``aperture_mask_method='correct'`` and
``kron_params=(2.5, 1.4, 0.0)``:

* the centroid and the moment ellipse come from ``convolved`` within the segment, with masked, non-finite and
  negative pixels set to 0 (``_moment_data_cutouts``), and SourceExtractor's 1/12 increment of the diagonal of
  a thin source's covariance (``_covariance``);
* the unscaled Kron radius is the first moment of ``data`` over the pixels whose centres fall within 6 times
  that ellipse, centred on the centroid (``_measured_kron_radius``): ``kron_params[1]`` where a sum is not
  positive, at least ``kron_params[1]``, NaN above 6 (``_calc_kron_radius``);
* the Kron aperture is the ellipse scaled by ``kron_params[0]`` times the Kron radius (the circle of radius
  ``kron_params[2]`` where ``kron_params[0]`` r_K sqrt(a b) is not larger), each pixel weighted by its exact
  area of overlap (``_calc_kron_photometry``, photutils' ``elliptical_overlap_grid`` with ``use_exact=1``);
* both read the bounding box of their ellipse, cut to the image: the pixels of other segments take the value
  of the pixel mirrored through the centroid, or 0 where that pixel is outside the box, masked or of another
  segment (``'correct'``, ``photutils.segmentation.utils._mask_to_mirrored_value``); masked and non-finite
  pixels are left out, and a source without one good pixel gets NaN.

photutils measures source after source in Python; here each step runs over the pixels of all sources at once,
as flat arrays grouped by source, and reads of a bounding box only the pixels near its ellipse. The values
summed are photutils' (the same operations in the same order), and so are the sums: numpy's
``np.add.reduceat`` for the segment columns, numpy's pairwise ``np.sum`` for the Kron sums. The segment
columns come out identical; the second moments differ in the last bits (photutils sums them with matrix
products, whose order is BLAS's) and so, through them, do the shape and Kron columns (relative differences of
1e-15 to 1e-14); the Kron weights come from the closed-form area within the disk of each edge's triangle
(:func:`pixel_overlap`), photutils' from its own decomposition into triangles, equal to about 1e-13.
``tests/detect/test_photometry.py`` compares every column with photutils; ``benchmarks/bench_kron.py`` times both.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["KRON_PARAMS", "pixel_overlap", "source_photometry"]

#: The measured columns of :func:`source_photometry` (besides ``label``).
_COLUMNS = ("x_centroid", "y_centroid", "area", "segment_flux", "segment_flux_err", "max_value", "semimajor_axis",
            "semiminor_axis", "orientation", "kron_radius", "kron_flux", "kron_flux_err")
#: photutils' ``SourceCatalog`` default: Kron scale, minimum unscaled Kron radius, minimum circular radius (pixels).
KRON_PARAMS = (2.5, 1.4, 0.0)
#: photutils measures the Kron radius within this many times the moment ellipse, and rejects a larger radius.
KRON_MEASURE_SCALE = 6.0
#: SourceExtractor's increment of the diagonal of a thin source's covariance (photutils' ``_covariance``).
THIN_DELTA = 1.0 / 12
#: Pixels this close to an ellipse (far more than the rounding of its edges) are tested exactly.
EDGE_TOLERANCE_PX = 1e-6
#: Sources are measured in batches whose bounding boxes hold about this many pixels.
BATCH_PIXELS = 1 << 21


@dataclass
class _Image:
    """The arrays read, raveled, and the image's width and size."""

    data: np.ndarray
    segm: np.ndarray
    convolved: np.ndarray
    error: np.ndarray | None
    mask: np.ndarray | None
    width: int
    size: int

    def bad(self, flat: np.ndarray) -> np.ndarray:
        """photutils' data mask at the pixels ``flat``: non-finite ``data`` or ``mask``."""
        bad = ~np.isfinite(self.data[flat])
        if self.mask is not None:
            bad |= self.mask[flat]
        return bad


@dataclass
class _Pixels:
    """Pixels of a batch of sources, source after source, each source's in raster order."""

    src: np.ndarray  # index of the source in the batch
    y: np.ndarray
    x: np.ndarray
    flat: np.ndarray
    partial: np.ndarray | None = None  # not wholly within the aperture


def source_photometry(data: np.ndarray, segm: np.ndarray, labels: np.ndarray, *, convolved: np.ndarray,
                      error: np.ndarray | None = None, mask: np.ndarray | None = None,
                      kron_params: tuple[float, float, float] = KRON_PARAMS) -> dict[str, np.ndarray]:
    """The segment, shape and Kron columns of photutils' ``SourceCatalog`` for the segments ``labels``.

    The same numbers as ``SourceCatalog(data, SegmentationImage(segm), convolved_data=convolved, error=error,
    mask=mask, kron_params=kron_params)`` gives for these labels, to float rounding (see the module docstring).

    Parameters
    ----------
    data : (H, W) float array
        Background-subtracted image.
    segm : (H, W) int array
        Segmentation, 0 = background.
    labels : (N,) int array
        The segments to measure (each must be in ``segm``).
    convolved : (H, W) float array
        The smoothed image: the centroid and moment ellipse are its.
    error : (H, W) float array, optional
        Per-pixel 1-sigma error of ``data``; the error columns are NaN without it.
    mask : (H, W) bool array, optional
        Pixels left out.
    kron_params : (float, float, float)
        As for ``SourceCatalog``.

    Returns
    -------
    dict of (N,) arrays
        ``label``, ``x_centroid``, ``y_centroid``, ``area`` (unmasked pixels), ``segment_flux``,
        ``segment_flux_err``, ``max_value``, ``semimajor_axis``, ``semiminor_axis`` (pixels),
        ``orientation`` (degrees, [0, 360)), ``kron_radius`` (unscaled), ``kron_flux``, ``kron_flux_err``.
    """
    labels = np.asarray(labels)
    if not len(labels):
        return {"label": labels, **{c: np.zeros(0) for c in _COLUMNS}}
    image = _Image(data.ravel(), segm.ravel(), convolved.ravel(), None if error is None else error.ravel(),
                   None if mask is None else mask.ravel(), data.shape[1], data.size)
    flat, counts = _segment_pixels(image.segm, labels)
    out = {"label": labels, **segment_statistics(image, flat, counts)}
    x, y, covariance = _moment_centroid_covariance(image, flat, counts)
    a, b, orientation = ellipse_shape(covariance)
    out.update(x_centroid=x, y_centroid=y, semimajor_axis=a, semiminor_axis=b, orientation=orientation)
    measurable = np.isfinite(out["area"]) & np.isfinite(x) & np.isfinite(y) & np.isfinite(a) & np.isfinite(b)
    measurable &= np.isfinite(orientation)
    measured = measured_kron_radius(image, labels, x, y, a, b, orientation, measurable, kron_params[1])
    radius = _limit_kron_radius(measured, a, b, kron_params)
    out["kron_radius"] = radius
    out["kron_flux"], out["kron_flux_err"] = kron_photometry(image, labels, x, y, a, b, orientation, radius,
                                                             measurable, kron_params)
    return out


# --- the segments -------------------------------------------------------------------------------------------


def _segment_pixels(segm: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of the pixels of the segments ``labels`` of the raveled ``segm``, segment after segment in
    the order of ``labels``, each in raster order; and the number of each."""
    index = np.full(int(segm.max()) + 1, -1, np.int64)
    index[labels] = np.arange(len(labels))
    flat = np.flatnonzero(segm != 0)
    src = index[segm[flat]]
    keep = src >= 0
    flat, src = flat[keep], src[keep]
    order = np.argsort(src, kind="stable")
    return flat[order], np.bincount(src, minlength=len(labels))


def segment_statistics(image: _Image, flat: np.ndarray, counts: np.ndarray) -> dict[str, np.ndarray]:
    """``area``, ``segment_flux``, ``segment_flux_err`` and ``max_value`` of the segments whose pixels are
    ``flat`` (``counts`` each).

    photutils (``_data_values``, ``_reduceat``) concatenates each segment's good ``data`` values as float64 (its
    good ``error`` values in their own dtype), a single NaN for a segment without any, and reduces them with
    ``np.add.reduceat`` and ``np.maximum.reduceat``: so are they here, so the numbers are photutils' own.
    """
    good = ~image.bad(flat)
    src = np.repeat(np.arange(len(counts)), counts)
    n_good = np.bincount(src[good], minlength=len(counts))
    starts, placed = _nan_padded(n_good, src[good])
    values = np.full(int(np.maximum(n_good, 1).sum()), np.nan)
    values[placed] = image.data[flat[good]]
    area = n_good.astype(float)
    area[n_good == 0] = np.nan
    out = {"area": area, "segment_flux": np.add.reduceat(values, starts),
           "max_value": np.maximum.reduceat(values, starts)}
    if image.error is None:
        out["segment_flux_err"] = np.full(len(counts), np.nan)
    else:
        err = np.full(len(values), np.nan, image.error.dtype)
        err[placed] = image.error[flat[good]]
        out["segment_flux_err"] = np.sqrt(np.add.reduceat(np.square(err), starts)).astype(float)
    return out


def _nan_padded(counts: np.ndarray, src: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each group starts, and where each of its ``counts`` values goes (``src``: the group of each value,
    sorted), in a concatenation that gives an empty group one NaN."""
    sizes = np.maximum(counts, 1)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return starts, starts[src] + (np.arange(len(src)) - first[src])


# --- the moment ellipse -------------------------------------------------------------------------------------


def _moment_centroid_covariance(image: _Image, flat: np.ndarray, counts: np.ndarray):
    """Centroid ``x, y`` and (N, 2, 2) covariance of each segment's ``convolved`` pixels (photutils' ``moments``,
    ``moments_central``, ``centroid``, ``_covariance``), the positions counted from the segment's bounding box."""
    n = len(counts)
    src = np.repeat(np.arange(n), counts)
    y, x = np.divmod(flat, image.width)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    x0, y0 = np.minimum.reduceat(x, starts), np.minimum.reduceat(y, starts)
    w = image.convolved[flat].astype(np.float64)
    w[~(np.isfinite(w) & (w >= 0)) | (False if image.mask is None else image.mask[flat])] = 0.0
    xl, yl = (x - x0[src]).astype(float), (y - y0[src]).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        m00, m10, m01 = _sums(src, n, w, w * xl, w * yl)
        xc, yc = m10 / m00, m01 / m00
        dx, dy = xl - xc[src], yl - yc[src]
        cxx, cxy, cyy = (m / m00 for m in _sums(src, n, w * dx * dx, w * dx * dy, w * dy * dy))
    return xc + x0, yc + y0, _thin_guarded(np.stack([cxx, cxy, cxy, cyy], axis=-1).reshape(n, 2, 2))


def _thin_guarded(covar: np.ndarray) -> np.ndarray:
    """photutils' ``_covariance`` guard: NaN where not positive semidefinite, and SourceExtractor's increments of
    1/12 on the diagonal until the determinant is at least 1/144."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        det = np.linalg.det(covar)
        covar[det < 0] = np.nan
        thin = np.flatnonzero(det < THIN_DELTA**2)
        while thin.size:
            covar[thin, 0, 0] += THIN_DELTA
            covar[thin, 1, 1] += THIN_DELTA
            thin = np.flatnonzero(np.linalg.det(covar) < THIN_DELTA**2)
    return covar


def ellipse_shape(covar: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Semimajor and semiminor 1-sigma axes and orientation (degrees in [0, 360), counter-clockwise from x) of the
    (N, 2, 2) covariances, as photutils' ``covariance_eigvals``, ``semimajor_axis`` and ``orientation``."""
    eigvals = np.full((len(covar), 2), np.nan)
    finite = np.unique(np.nonzero(np.isfinite(covar))[0])
    eigvals[finite] = np.linalg.eigvalsh(covar[finite])
    eigvals[np.unique(np.nonzero(eigvals < 0)[0])] = np.nan
    eigvals = np.fliplr(eigvals)
    theta = 0.5 * np.arctan2(2.0 * covar[:, 0, 1], covar[:, 0, 0] - covar[:, 1, 1])
    return np.sqrt(eigvals[:, 0]), np.sqrt(eigvals[:, 1]), np.rad2deg(theta) % 360


def _ellipse_coefficients(a, b, theta):
    """``cxx, cxy, cyy`` of ``cxx x² + cxy x y + cyy y² = 1`` for semi-axes ``a, b`` at ``theta`` (radians), in
    the operations of photutils' ``ellipse_cxx``, ``ellipse_cxy``, ``ellipse_cyy``."""
    cos, sin = np.cos(theta), np.sin(theta)
    return ((cos / a) ** 2 + (sin / b) ** 2, 2.0 * cos * sin * ((1.0 / a**2) - (1.0 / b**2)),
            (sin / a) ** 2 + (cos / b) ** 2)


# --- the Kron radius ----------------------------------------------------------------------------------------


def measured_kron_radius(image: _Image, labels, x, y, a, b, orientation, measurable, kron_min: float) -> np.ndarray:
    """photutils' ``_measured_kron_radius``: sum(r I) / sum(I) over the good pixels whose centres have an
    elliptical radius r of at most 6 (in units of the moment ellipse's axes), ``data`` corrected for the
    neighbouring segments over the ellipse's bounding box; NaN where not ``measurable`` or the box is too large
    or outside the image, ``kron_min`` where a sum is not positive."""
    theta = np.deg2rad(orientation)
    cxx, cxy, cyy = _ellipse_coefficients(a, b, theta)
    a6, b6 = a * KRON_MEASURE_SCALE, b * KRON_MEASURE_SCALE
    cos, sin = np.cos(theta), np.sin(theta)
    half_w = np.sqrt(a6 * a6 * cos * cos + b6 * b6 * sin * sin)
    half_h = np.sqrt(a6 * a6 * sin * sin + b6 * b6 * cos * cos)
    box, ok = _boxes(image, y - half_h + 0.5, y + half_h + 0.5, x - half_w + 0.5, x + half_w + 0.5, measurable,
                     stop_offset=1)
    radius = np.full(len(x), np.nan)
    for rows in _batches(box, ok):
        pixels = _ellipse_pixels(image, box[rows], x[rows], y[rows], cxx[rows], cxy[rows], cyy[rows],
                                 KRON_MEASURE_SCALE**2, centres=True)
        values, _ = _corrected(image, pixels, labels[rows], box[rows], x[rows], y[rows], with_error=False)
        s, (x0, y0) = pixels.src, (box[rows, 2], box[rows, 0])
        xx = (pixels.x - x0[s]) - (x[rows] - x0)[s]  # photutils' arange(nx) - (xc - ixmin)
        yy = (pixels.y - y0[s]) - (y[rows] - y0)[s]
        rr = np.sqrt(np.maximum(cxx[rows][s] * xx * xx + cxy[rows][s] * xx * yy + cyy[rows][s] * yy * yy, 0.0))
        sel = (rr <= KRON_MEASURE_SCALE) & ~image.bad(pixels.flat)
        values, rr = values[sel], rr[sel]
        numer, denom = _sums(s[sel], len(rows), values * rr, values)
        with np.errstate(invalid="ignore", divide="ignore"):
            radius[rows] = np.where((numer <= 0) | (denom <= 0), kron_min, numer / denom)
    return radius


def _limit_kron_radius(measured, a, b, kron_params) -> np.ndarray:
    """photutils' ``_calc_kron_radius``: NaN above 6, at least ``kron_params[1]``, 0 where the aperture would be
    no larger than the minimum circle."""
    radius = measured.copy()
    with np.errstate(invalid="ignore"):
        radius[radius > KRON_MEASURE_SCALE] = np.nan
        radius[radius < kron_params[1]] = kron_params[1]
        if len(kron_params) == 3:
            radius[kron_params[0] * radius * np.sqrt(a * b) <= kron_params[2]] = 0.0
    return radius


# --- the Kron flux ------------------------------------------------------------------------------------------


def kron_photometry(image: _Image, labels, x, y, a, b, orientation, radius, measurable,
                    kron_params) -> tuple[np.ndarray, np.ndarray]:
    """photutils' ``_calc_kron_photometry``: the flux and its error in the Kron aperture, each pixel of the
    aperture's bounding box weighted by its area of overlap with it, ``data`` and ``error`` corrected for the
    neighbouring segments; NaN where the aperture is undefined, too large, off the image or without a good pixel.
    """
    scale = radius * kron_params[0]
    major, minor, theta = a * scale, b * scale, np.deg2rad(orientation)
    ok = measurable & np.isfinite(major) & np.isfinite(minor)
    circle = ok & (major == 0) & (minor == 0)  # photutils' CircularAperture of radius kron_params[2]
    major, minor = np.where(circle, kron_params[2], major), np.where(circle, kron_params[2], minor)
    theta = np.where(circle, 0.0, theta)
    cos, sin = np.cos(theta), np.sin(theta)
    x_ext = np.where(circle, major, np.sqrt(_pow2(major * cos) + _pow2(minor * sin)))
    y_ext = np.where(circle, major, np.sqrt(_pow2(major * sin) + _pow2(minor * cos)))
    box, ok = _boxes(image, y - y_ext + 0.5, y + y_ext + 1.5, x - x_ext + 0.5, x + x_ext + 1.5, ok, stop_offset=0)
    cxx, cxy, cyy = _ellipse_coefficients(major, minor, theta)
    flux, flux_err = np.full(len(x), np.nan), np.full(len(x), np.nan)
    for rows in _batches(box, ok):
        pixels = _ellipse_pixels(image, box[rows], x[rows], y[rows], cxx[rows], cxy[rows], cyy[rows], 1.0,
                                 centres=False)
        s, part = pixels.src, pixels.partial
        weight = np.ones(len(s))
        edge = s[part]
        weight[part] = pixel_overlap(pixels.x[part] - x[rows][edge], pixels.y[part] - y[rows][edge],
                                     major[rows][edge], minor[rows][edge], theta[rows][edge])
        values, error = _corrected(image, pixels, labels[rows], box[rows], x[rows], y[rows],
                                   with_error=image.error is not None)
        sel = (weight > 0) & ~image.bad(pixels.flat)
        empty = np.bincount(s[sel], minlength=len(rows)) == 0
        if error is None:
            (total,) = _sums(s[sel], len(rows), (weight * values)[sel])
        else:
            total, variance = _sums(s[sel], len(rows), (weight * values)[sel], (weight * np.square(error))[sel])
            flux_err[rows] = np.where(empty, np.nan, np.sqrt(variance))
        flux[rows] = np.where(empty, np.nan, total)
    return flux, flux_err


def _pow2(value: np.ndarray) -> np.ndarray:
    """``value ** 2`` as Python's float power (libm's ``pow``, which photutils calls on each source), not numpy's
    ``value * value``: the two differ in the last bit for about 1 value in 1000."""
    return np.power(value, np.full_like(value, 2.0))


def pixel_overlap(dx, dy, a, b, theta) -> np.ndarray:
    """Exact area of overlap of unit pixels centred at ``(dx, dy)`` with the ellipse of semi-axes ``a, b`` at
    angle ``theta`` (radians, counter-clockwise from x) centred at the origin (arrays of one shape, or scalars).

    What photutils' ``elliptical_overlap_grid(..., use_exact=1, ...)`` gives, to float rounding. In the frame
    where the ellipse is the unit disk, a pixel is a parallelogram: its area there within the disk
    (:func:`_disk_polygon_area`) times ``a b``.
    """
    a, b, theta = (np.asarray(v, float)[..., None] for v in (a, b, theta))
    corners = np.array([-0.5 - 0.5j, 0.5 - 0.5j, 0.5 + 0.5j, -0.5 + 0.5j])  # counter-clockwise
    z = (np.asarray(dx, float)[..., None] + 1j * np.asarray(dy, float)[..., None] + corners) * np.exp(-1j * theta)
    return (a * b)[..., 0] * _disk_polygon_area(z.real / a + 1j * (z.imag / b))


def _disk_polygon_area(z: np.ndarray) -> np.ndarray:
    """Area within the unit disk of the convex polygons of (..., K) counter-clockwise vertices ``z`` (complex):
    the sum, over the edges p -> q, of the signed area within the disk of the triangle (0, p, q), that is of the
    triangle (0, p1, p2) over the part p1 p2 of the edge inside the disk plus the circular sectors over the rest
    (p to p1 and p2 to q, together less than half a turn: one angle)."""
    p, q = z, np.roll(z, -1, axis=-1)
    d = q - p
    aa, bb, cc = d.real**2 + d.imag**2, (p.conj() * d).real, p.real**2 + p.imag**2 - 1.0
    disc = bb * bb - aa * cc
    root = np.sqrt(np.maximum(disc, 0.0))
    crosses = disc > 0
    p1 = p + np.where(crosses, np.clip((-bb - root) / aa, 0.0, 1.0), 0.0) * d
    p2 = p + np.where(crosses, np.clip((-bb + root) / aa, 0.0, 1.0), 0.0) * d
    area = (p1.conj() * p2).imag + np.angle(p.conj() * p1 * p2.conj() * q)
    return 0.5 * area.sum(axis=-1)


# --- pixels of the boxes ------------------------------------------------------------------------------------


def _boxes(image: _Image, y_lo, y_hi, x_lo, x_hi, ok, *, stop_offset: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) boxes ``y0, y1, x0, x1`` (cut to the image) of photutils' bounding boxes: rows ``floor(y_lo)`` to
    ``floor(y_hi) + stop_offset`` (excluded), and columns alike; and ``ok`` less the boxes larger than photutils'
    limit (the image's size or 10⁶ pixels) or off the image."""
    height = image.size // image.width
    with np.errstate(invalid="ignore"):
        edges = np.floor(np.stack([y_lo, y_hi, x_lo, x_hi], axis=-1))
    edges[~ok] = 0
    box = edges.astype(np.int64)
    box[:, [1, 3]] += stop_offset
    too_big = (box[:, 1] - box[:, 0]) * (box[:, 3] - box[:, 2]) > max(image.size, 1_000_000)
    box = np.clip(box, 0, [height, height, image.width, image.width])
    ok = ok & ~too_big & (box[:, 0] < box[:, 1]) & (box[:, 2] < box[:, 3])
    return box, ok


def _batches(box: np.ndarray, ok: np.ndarray):
    """Index arrays of the ``ok`` sources, in order, in batches of about :data:`BATCH_PIXELS` box pixels."""
    rows = np.flatnonzero(ok)
    if not len(rows):
        return
    size = np.cumsum((box[rows, 1] - box[rows, 0]) * (box[rows, 3] - box[rows, 2]))
    cuts = np.flatnonzero(np.diff(size // BATCH_PIXELS)) + 1
    yield from np.split(rows, cuts)


def _ellipse_pixels(image: _Image, box, x, y, cxx, cxy, cyy, r2: float, *, centres: bool) -> _Pixels:
    """The pixels of each ``box`` (``y0, y1, x0, x1``) that may lie in the ellipse ``cxx dx² + cxy dx dy +
    cyy dy² <= r2`` about ``(x, y)``: with their centre (``centres``) or any part, give or take
    :data:`EDGE_TOLERANCE_PX`, so that the exact test that follows keeps the pixels photutils keeps of the whole
    box. Without
    ``centres``, ``partial`` marks the pixels not wholly inside the ellipse."""
    det = 4.0 * cxx * cyy - cxy * cxy
    x_ext, y_ext = np.sqrt(4.0 * cyy * r2 / det), np.sqrt(4.0 * cxx * r2 / det)
    y_right = -cxy * x_ext / (2.0 * cyy)  # dy of the ellipse's rightmost point (its leftmost is at -y_right)
    heights = box[:, 1] - box[:, 0]
    row_src = np.repeat(np.arange(len(box)), heights)
    row_y = box[row_src, 0] + _ranks(heights)
    dy, top, x0, x1 = row_y - y[row_src], y_ext[row_src], box[row_src, 2], box[row_src, 3]
    half = 0.0 if centres else 0.5
    lo, hi = np.maximum(dy - half, -top), np.minimum(dy + half, top)
    cxx_, cxy_, cyy_ = cxx[row_src], cxy[row_src], cyy[row_src]

    def x_edge(at, sign):
        disc = (cxy_ * at) ** 2 - 4.0 * cxx_ * (cyy_ * at * at - r2)
        return x[row_src] + (-cxy_ * at + sign * np.sqrt(np.maximum(disc, 0.0))) / (2.0 * cxx_)

    # The ellipse's x range over the row: its right edge is concave in dy, highest at y_right; its left edge is
    # convex, lowest at -y_right. So its narrowest is at one end of the row.
    x_min, x_max = x_edge(np.clip(-y_right[row_src], lo, hi), -1.0), x_edge(np.clip(y_right[row_src], lo, hi), 1.0)
    # Columns whose centre (or pixel) reaches the range, give or take EDGE_TOLERANCE_PX.
    start = np.clip(np.ceil(x_min - half - EDGE_TOLERANCE_PX), x0, x1).astype(np.int64)
    stop = np.clip(np.floor(x_max + half + EDGE_TOLERANCE_PX) + 1, x0, x1).astype(np.int64)
    widths = np.where(lo <= hi + EDGE_TOLERANCE_PX, np.maximum(stop - start, 0), 0)
    pix_row = np.repeat(np.arange(len(row_y)), widths)
    px = start[pix_row] + _ranks(widths)
    py = row_y[pix_row]
    pixels = _Pixels(row_src[pix_row], py, px, py * image.width + px)
    if not centres:
        # Wholly inside: within the narrowest range, on a row wholly within the ellipse's height.
        inner_lo = np.maximum(x_edge(dy - 0.5, -1.0), x_edge(dy + 0.5, -1.0))
        inner_hi = np.minimum(x_edge(dy - 0.5, 1.0), x_edge(dy + 0.5, 1.0))
        inner = (dy - 0.5 > -top) & (dy + 0.5 < top)
        first = np.where(inner, np.ceil(inner_lo + 0.5 + EDGE_TOLERANCE_PX), x1)
        last = np.where(inner, np.floor(inner_hi - 0.5 - EDGE_TOLERANCE_PX), x0 - 1)
        pixels.partial = (px < first[pix_row]) | (px > last[pix_row])
    return pixels


def _ranks(counts: np.ndarray) -> np.ndarray:
    """0, 1, ..., counts[0] - 1, 0, 1, ..., counts[1] - 1, ..."""
    starts = np.cumsum(counts) - counts
    return np.arange(int(counts.sum())) - np.repeat(starts, counts)


def _corrected(image: _Image, pixels: _Pixels, labels, box, x, y, *, with_error: bool):
    """``data`` (float64) and ``error`` (its dtype, or None) at ``pixels``, those of other segments replaced as
    photutils' ``_mask_to_mirrored_value`` replaces them in the box's cutout: by the pixel mirrored through
    ``int(centroid - box corner + 0.5)``, or by 0 where that pixel is off the box, bad or of another segment."""
    s = pixels.src
    values = image.data[pixels.flat].astype(np.float64)
    error = image.error[pixels.flat] if with_error else None
    seg = image.segm[pixels.flat]
    other = np.flatnonzero((seg != 0) & (seg != labels[s]))
    if not len(other):
        return values, error
    s = s[other]
    y0, x0 = box[s, 0], box[s, 2]
    # int() as photutils: the cutout centroid is never below -0.5, so truncation is floor here.
    my = 2 * (y[s] - y0 + 0.5).astype(np.int64) - (pixels.y[other] - y0)
    mx = 2 * (x[s] - x0 + 0.5).astype(np.int64) - (pixels.x[other] - x0)
    on_box = (my >= 0) & (my < box[s, 1] - y0) & (mx >= 0) & (mx < box[s, 3] - x0)
    mirror = np.where(on_box, (y0 + my) * image.width + (x0 + mx), 0)
    mirror_seg = image.segm[mirror]
    usable = on_box & ((mirror_seg == 0) | (mirror_seg == labels[s])) & ~image.bad(mirror)
    values[other] = np.where(usable, image.data[mirror], 0.0)
    if error is not None:
        error[other] = np.where(usable, image.error[mirror], 0)
    return values, error


def _sums(groups: np.ndarray, n: int, *values: np.ndarray) -> list[np.ndarray]:
    """(n,) ``np.sum`` of each of ``values`` over each group (``groups``: sorted group indices), 0 for an empty group.

    numpy's ``np.sum`` of an array is ``np.add.reduceat`` of it behind a 0 (pairwise summation from the
    identity, where ``reduceat`` starts from the first value): so the groups are summed, bit for bit, as
    photutils sums each source's pixels.
    """
    counts = np.bincount(groups, minlength=n)
    starts = np.cumsum(counts + 1) - (counts + 1)
    where = np.arange(len(groups)) + groups + 1
    out = []
    for v in values:
        padded = np.zeros(len(groups) + n, v.dtype)
        padded[where] = v
        out.append(np.add.reduceat(padded, starts) if n else np.zeros(0, v.dtype))
    return out
