"""The faster detection pieces against the plain implementations they replace: the same numbers, to the bit."""

import numpy as np
from scipy import ndimage

from galsurvey.config import DetectionConfig
from galsurvey.detect import deblend, segment
from galsurvey.detect.segment import _clipped_median_std, background_maps, gaussian_kernel_1d, smooth


def reference_smooth(image, fwhm_px):
    """:func:`smooth` as two ``correlate1d`` calls on the whole image."""
    k = gaussian_kernel_1d(fwhm_px).astype(np.float32)
    out = ndimage.correlate1d(image.astype(np.float32), k, axis=0, mode="constant", cval=0.0)
    return ndimage.correlate1d(out, k, axis=1, mode="constant", cval=0.0)


def test_smooth_in_strips_is_smooth_in_one_call():
    rng = np.random.default_rng(4)
    image = rng.normal(0, 1, (150, 3 * segment.SMOOTH_STRIP_PX + 11)).astype(np.float32)
    image[40:44, 60:70] += 500.0  # a bright source across a strip border
    for fwhm in (3.0, 4.5):
        assert np.array_equal(smooth(image, fwhm), reference_smooth(image, fwhm))
    assert np.array_equal(smooth(image.astype(np.float64), 3.0), reference_smooth(image, 3.0))


def reference_background_maps(data, bad, origin, config):
    """:func:`background_maps` as first written: every box gathered whole, a dense ``Wy @ mesh @ Wx.T``."""
    box = config.background_box_px
    h, w = data.shape
    nby, nbx = -(-h // box), -(-w // box)
    padded = np.full((nby * box, nbx * box), np.nan, np.float32)
    padded[:h, :w] = data
    padded[:h, :w][bad] = np.nan
    boxes = padded.reshape(nby, box, nbx, box).transpose(0, 2, 1, 3).reshape(nby, nbx, box * box)
    level, rms, count = _clipped_median_std(boxes[..., ::segment.BOX_SAMPLING])
    level[count < segment.MIN_BOX_COVERAGE * box * box / segment.BOX_SAMPLING] = np.nan
    good = np.isfinite(level) & np.isfinite(rms)
    if not good.all():
        nearest = ndimage.distance_transform_edt(~good, return_distances=False, return_indices=True)
        level, rms = level[tuple(nearest)], rms[tuple(nearest)]
    level = ndimage.median_filter(level, size=config.background_filter_size, mode="nearest")
    rms = ndimage.median_filter(rms, size=config.background_filter_size, mode="nearest")

    def weights(idx, n):
        lo = np.minimum(np.floor(idx).astype(int), n - 1)
        hi = np.minimum(lo + 1, n - 1)
        wt = np.zeros((len(idx), n))
        np.add.at(wt, (np.arange(len(idx)), lo), 1 - (idx - lo))
        np.add.at(wt, (np.arange(len(idx)), hi), idx - lo)
        return wt

    wy = weights(np.clip((np.arange(h) + 0.5) / box - 0.5, 0, nby - 1), nby)
    wx = weights(np.clip((np.arange(w) + 0.5) / box - 0.5, 0, nbx - 1), nbx)
    return (wy @ level @ wx.T).astype(np.float32), (wy @ rms @ wx.T).astype(np.float32)


def test_background_maps_are_the_dense_interpolation_of_all_gathered_boxes():
    """Partial boxes at the edges, a masked corner (nearest good box), sources, a sky gradient; two box columns.
    Within one float32 unit of the BLAS product (its fused multiply-adds round once less), at few pixels."""
    rng = np.random.default_rng(8)
    for (h, w), box in (((300, 470), 64), ((256, 200), 32), ((200, 40), 32)):
        yy, xx = np.mgrid[:h, :w]
        data = (rng.normal(1.0, 0.3, (h, w)) + 1e-3 * xx - 2e-3 * yy).astype(np.float32)
        data[rng.integers(0, h, 40), rng.integers(0, w, 40)] += 50.0
        bad = np.zeros((h, w), bool)
        bad[: h // 3, : w // 3] = True
        bad[rng.integers(0, h, 300), rng.integers(0, w, 300)] = True
        config = DetectionConfig(background_box_px=box)
        ours, theirs = background_maps(data, bad, (box, 2 * box), config), reference_background_maps(
            data, bad, (box, 2 * box), config)
        for a, b in zip(ours, theirs, strict=True):
            assert a.dtype == np.float32
            assert np.all(np.abs(a - b) <= np.spacing(np.abs(b))) and np.count_nonzero(a != b) <= 1e-4 * a.size


def full_window_sums(patches, wx, wy, gx, gy):
    """``segment._window_sums`` over the full (N, P, P) window, as windowed_centroids first summed."""
    weight = patches * wy[:, :, None] * wx[:, None, :]
    return weight.sum(axis=(1, 2)), np.einsum("nyx,nx->n", weight, gx), np.einsum("nyx,ny->n", weight, gy)


def test_windowed_centroids_with_separable_sums_are_those_of_the_full_window(monkeypatch):
    """Sources of several sizes (several patch widths), some near the edges and overlapping: the same centroids
    to 1e-12 px as with each patch width iterated alone, to 1e-9 px as with the sums over each full window."""
    rng = np.random.default_rng(6)
    yy, xx = np.mgrid[:160, :200]
    n = 40
    x0, y0, size = rng.uniform(-2, 201, n), rng.uniform(-2, 161, n), rng.uniform(0.8, 6.0, n)
    image = rng.normal(0, 0.02, xx.shape)
    for x, y, s in zip(x0, y0, size, strict=True):
        image += rng.uniform(0.5, 3) * np.exp(-0.5 * ((xx - x) ** 2 + (yy - y) ** 2) / s**2)
    start = (x0 + rng.normal(0, 0.7, n), y0 + rng.normal(0, 0.7, n), np.clip(size, 1.0, 8.0))
    ours = segment.windowed_centroids(image, *start)
    # Each patch width on its own and read as wide as its own, with the sums over the full window.
    monkeypatch.setattr(segment, "WINDOW_BATCH_STEP", 1)
    alone = segment.windowed_centroids(image, *start)
    monkeypatch.setattr(segment, "_window_sums", full_window_sums)
    theirs = segment.windowed_centroids(image, *start)
    np.testing.assert_allclose(np.concatenate(ours), np.concatenate(alone), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.concatenate(ours), np.concatenate(theirs), rtol=0, atol=1e-9)
    assert np.any(np.abs(ours[0] - start[0]) > 0.1)


def test_detect_segments_is_photutils_detect_sources():
    """Noise peaks of every size around the ``n_pixels`` cut, sources, masked pixels, a threshold map."""
    from photutils.segmentation import detect_sources

    rng = np.random.default_rng(9)
    image = smooth(rng.normal(0, 1, (300, 400)).astype(np.float32), 3.0)
    image[100:110, 50:300] += 2.0
    rms = np.full(image.shape, 0.3, np.float32)
    rms[:, 200:] = 0.4
    bad = np.zeros(image.shape, bool)
    bad[150:170, :] = True
    bad[rng.integers(0, 300, 500), rng.integers(0, 400, 500)] = True
    threshold = 1.5 * rms
    for n_pixels in (1, 5, 10):
        segm, slices, areas = segment.detect_segments(image, threshold, bad, n_pixels)
        theirs = detect_sources(image, np.where(bad, np.inf, threshold), n_pixels=n_pixels, mask=bad)
        assert segm.dtype == theirs.data.dtype and np.array_equal(segm, theirs.data)
        assert slices == theirs.slices and np.array_equal(areas, theirs.areas)
    assert segment.detect_segments(image, threshold + 100, bad, 5) is None


def reference_watershed(data, markers, inside, total, contrast):
    """``deblend._watershed`` as photutils' ``apply_watershed`` runs it: each round over the whole segment."""
    from skimage.segmentation import watershed

    while True:
        markers = watershed(-data, markers, mask=inside, connectivity=deblend.EIGHT_CONNECTED)
        labels = deblend._labels_in(markers)
        if labels.size == 1:
            return markers
        flux_fraction = ndimage.sum_labels(data, markers, index=labels) / total
        if not np.any(flux_fraction < contrast):
            return markers
        markers[markers == labels[np.argmin(flux_fraction)]] = 0


def test_watershed_regrowing_the_dropped_part_in_its_box_is_the_whole_segments_watershed(monkeypatch):
    """Blends of 2-6 blobs of all brightnesses with noise (and one with a plateau: equal values beside a dropped
    part), their markers from the levels as deblend makes them, at contrasts that drop none to most parts."""
    rng = np.random.default_rng(10)
    yy, xx = np.mgrid[:70, :90]
    regrown, whole, regrow = [], [], deblend._regrow
    monkeypatch.setattr(deblend, "_regrow", lambda *args: (regrown.append(1), regrow(*args)))
    for k in range(40):
        image = np.zeros(xx.shape)
        for _ in range(rng.integers(2, 7)):
            cx, cy, s = rng.uniform(20, 70), rng.uniform(15, 55), rng.uniform(2, 5)
            image += rng.uniform(0.05, 3) * np.exp(-0.5 * ((xx - cx) ** 2 + (yy - cy) ** 2) / s**2)
        image = smooth((image + rng.normal(0, 0.03, image.shape)).astype(np.float32), 3.0)
        if k == 0:
            image[30:40, 40:50] = image[35, 45]  # a plateau
        inside = image > 0.1
        labelled, _ = ndimage.label(inside, deblend.EIGHT_CONNECTED)
        inside = labelled == np.argmax(np.bincount(labelled.ravel())[1:]) + 1
        values = image[inside]
        levels = deblend.thresholds(values.min(), values.max(), 32)
        markers = deblend._markers(deblend._level_segments(image, inside, levels, 10))
        if markers is None:
            continue
        for contrast in (0.0, 0.01, 0.05, 0.2, 0.45):
            ours = deblend._watershed(image, markers.copy(), inside, np.nansum(values), contrast)
            theirs = reference_watershed(image, markers.copy(), inside, np.nansum(values), contrast)
            assert np.array_equal(ours, theirs)
            whole.append(len(deblend._labels_in(markers)))
    assert len(regrown) > 25 and len(whole) > 50  # the regrowing path taken often


def test_regrow_floods_the_whole_segment_where_values_beside_the_dropped_part_tie():
    """Values of 0, 1, 2, 3 only: the labelled pixels beside a dropped part tie, and the heap's order between them
    (which part takes a pixel) would depend on the rest of the segment."""
    from skimage.segmentation import watershed

    rng = np.random.default_rng(11)
    for _ in range(200):
        data = np.round(rng.uniform(0, 3, (30, 40))).astype(np.float32)
        inside = np.ones(data.shape, bool)
        markers = np.zeros(data.shape, np.int32)
        markers[rng.integers(0, 30, 4), rng.integers(0, 40, 4)] = [1, 2, 3, 4]
        parts = watershed(-data, markers, mask=inside, connectivity=deblend.EIGHT_CONNECTED)
        dropped = parts == 2
        parts[dropped] = 0
        theirs = watershed(-data, parts, mask=inside, connectivity=deblend.EIGHT_CONNECTED)
        deblend._regrow(data, parts, dropped, inside)
        assert np.array_equal(parts, theirs)


def reference_extract_cutouts(image, rms, bad, segmentation, labels, x, y, size=128):
    """``extract_cutouts`` of a read region that is the whole mosaic, as first written (each mask and stamp made
    with ``np.where`` and copied in)."""
    from galsurvey.io.cutouts import BAD, NEIGHBOUR, OUTSIDE

    n, (h, w) = len(labels), image.shape
    images, masks = np.full((n, size, size), np.nan, np.float32), np.full((n, size, size), OUTSIDE, np.uint8)
    noise = np.full((n, size, size), np.nan, np.float32)
    for k in range(n):
        sx, sy = int(np.floor(x[k] + 0.5)) - size // 2, int(np.floor(y[k] + 0.5)) - size // 2
        ax0, ay0, ax1, ay1 = max(sx, 0), max(sy, 0), min(sx + size, w), min(sy + size, h)
        dst = (slice(ay0 - sy, ay1 - sy), slice(ax0 - sx, ax1 - sx))
        src = (slice(ay0, ay1), slice(ax0, ax1))
        seg = segmentation[src]
        mask = np.where((seg != 0) & (seg != labels[k]), NEIGHBOUR, 0).astype(np.uint8)
        mask |= np.where(bad[src], BAD, 0).astype(np.uint8)
        masks[k][dst] = mask
        images[k][dst] = np.where(bad[src], np.nan, image[src])
        noise[k][dst] = rms[src]
    return images, masks, noise


def test_extract_cutouts_fills_the_stamps_as_first_written():
    """Stamps inside the mosaic and across all four of its edges; neighbours, own segment and bad pixels."""
    from galsurvey.cutouts import extract_cutouts

    rng = np.random.default_rng(12)
    h, w, n = 300, 260, 60
    image = rng.normal(size=(h, w)).astype(np.float32)
    rms = rng.uniform(1, 2, (h, w)).astype(np.float32)
    bad = rng.uniform(size=(h, w)) < 0.05
    segmentation = rng.integers(0, 6, (h, w)).astype(np.int32)
    x, y, labels = rng.uniform(-0.5, w - 0.5, n), rng.uniform(-0.5, h - 0.5, n), rng.integers(1, 6, n)
    ours = extract_cutouts(image, rms, bad, segmentation, labels, x, y, (0, 0), (h, w))
    for a, b in zip((ours.images, ours.masks, ours.noise), reference_extract_cutouts(image, rms, bad, segmentation,
                                                                                   labels, x, y), strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)


def test_count_below_by_bisection_is_the_count_of_every_comparison():
    """Rows with ties, NaN tails, all NaN, thresholds on, between and beyond the values; several row lengths."""
    rng = np.random.default_rng(13)
    for n in (1, 7, 64, 1024):
        v = np.round(rng.normal(0, 2, (30, n)), 1)
        v[:10, n // 2:] = np.nan
        v[10] = np.nan
        v = np.sort(v, axis=-1)
        t = np.concatenate([v[:15, rng.integers(0, n)], rng.normal(0, 3, 12), [-np.inf, np.inf, 50.0]])
        t = np.nan_to_num(t)[:30]
        for inclusive in (False, True):
            expected = np.count_nonzero((v <= t[:, None]) if inclusive else (v < t[:, None]), axis=-1)
            assert np.array_equal(segment._count_below(v, t, inclusive=inclusive), expected)
