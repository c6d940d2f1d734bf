"""Multi-threshold deblending: photutils' ``deblend_sources``, with a segment's levels labelled in one call.

photutils (exponential thresholds, 8-connected pixels, watershed from the markers, the contrast criterion)
labels each of a segment's levels with a call of its own and finds each marker's children with a scan of
the whole cutout per marker. :func:`deblend` takes the same steps on the same numbers, but stacks a
segment's levels and labels them in one ``ndimage.label`` call, and matches the markers of two levels
with one ``np.unique`` of label pairs: the segmentation comes out the same, label for label (tested
against photutils), in less than half the time. A segment that no level splits into two groups of
``n_pixels`` is left as it is before any watershed is run.

:func:`peak_counts` is the cheaper screen in front of it: a segment with one local maximum cannot split.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["deblend", "peak_counts"]

#: photutils' footprint for 8-connected pixels (``_make_binary_structure(2, 8)``).
EIGHT_CONNECTED = np.ones((3, 3), dtype=int)
#: Stacked levels: 8-connected within a level, never across levels.
_LEVELWISE = np.zeros((3, 3, 3), bool)
_LEVELWISE[1] = True
#: Pixels of the stacked levels labelled in one call at most (a long thin segment's bounding box is large).
MAX_STACKED_PIXELS = 1 << 23
#: photutils gives up exponential levels for linear ones when they make more markers than this.
MAX_MARKERS = 200


def peak_counts(convolved: np.ndarray, segm: np.ndarray, labels: np.ndarray, slices: list) -> np.ndarray:
    """(len(labels),) the number of local maxima (pixels not lower than any of their 8 neighbours in the
    segment) of ``convolved`` in each segment of ``labels``; ``slices`` are ``ndimage.find_objects(segm)``.

    Multi-threshold deblending cannot split a segment with one: each component above any threshold
    holds at least one such pixel (its brightest), so two components need two. Most faint segments have one.
    """
    counts = np.zeros(len(labels), int)
    for i, label in enumerate(labels):
        box = slices[label - 1]
        inside = segm[box] == label
        values = np.where(inside, convolved[box], -np.inf)  # other pixels (masked ones too) never outshine
        peaks = (values >= ndimage.maximum_filter(values, size=3, mode="constant", cval=-np.inf)) & inside
        counts[i] = np.count_nonzero(peaks)
    return counts


def deblend(convolved: np.ndarray, segm: np.ndarray, labels: np.ndarray, slices: list, *, n_pixels: int,
            n_levels: int, contrast: float) -> tuple[np.ndarray, np.ndarray]:
    """Deblend the segments ``labels`` of ``segm`` as photutils' ``deblend_sources`` does.

    The same as ``deblend_sources(convolved, SegmentationImage(segm), n_pixels, labels=labels,
    n_levels=n_levels, contrast=contrast, mode="exponential", connectivity=8, relabel=True)``: segments of
    fewer than ``2 n_pixels`` pixels are left alone, a split segment's parts take new labels after the
    largest, in the order of ``labels``, and the result is relabelled 1, 2, ... in label order. The sums of
    the contrast criterion are numpy's, as photutils' for float32 data (for float64 it uses bottleneck where
    installed): give float32 ``convolved`` for the same result to the last digit.

    Parameters
    ----------
    convolved : (H, W) float array
        The smoothed image the segments were detected on.
    segm : (H, W) int array
        The segmentation, 0 = background.
    labels : (N,) int array
        The segments to deblend (their new labels follow this order).
    slices : list
        ``ndimage.find_objects(segm)``.
    n_pixels, n_levels, contrast
        As for ``deblend_sources``.

    Returns
    -------
    segmentation : (H, W) int array
        The deblended segmentation (``segm`` itself when nothing splits and it is numbered 1, 2, ...).
    children : (M,) int array
        The labels, in ``segmentation``, of the parts of split segments.

    Raises
    ------
    ValueError
        If a label of ``labels`` is not in ``segm``.
    """
    present = [label for label, box in enumerate(slices, start=1) if box is not None]
    out, max_label, split_labels, children = None, present[-1] if present else 0, [], []
    for label in labels:
        box = slices[label - 1] if 0 < label <= len(slices) else None
        if box is None:
            raise ValueError(f"label {label} is not in the segmentation")
        inside = segm[box] == label
        if np.count_nonzero(inside) < 2 * n_pixels:
            continue
        parts = _deblend_segment(convolved[box], inside, n_pixels, n_levels, contrast)
        if parts is None:
            continue
        if out is None:
            out = segm.copy()
        split = parts > 0
        out[box][split] = parts[split] + max_label
        n = int(parts.max())
        split_labels.append(label)
        children.append(np.arange(max_label + 1, max_label + n + 1))
        max_label += n
    if out is None:
        if len(present) == max_label:  # 1, 2, ... already: nothing to renumber
            return segm, np.zeros(0, int)
        out = segm  # renumbered below, as photutils renumbers a segmentation with gaps
    remaining = np.concatenate([np.setdiff1d(present, split_labels), *children])  # ascending
    relabel = np.zeros(max_label + 1, out.dtype)
    relabel[remaining] = np.arange(1, len(remaining) + 1)
    return relabel[out], relabel[np.concatenate(children)] if children else np.zeros(0, int)


def _deblend_segment(data, inside, n_pixels: int, n_levels: int, contrast: float):
    """One segment's parts, labelled 1, 2, ... (photutils' ``_SingleSourceDeblender.deblend_source``), or None."""
    values = data[inside]
    lo, hi = np.nanmin(values), np.nanmax(values)
    if lo == hi:
        return None
    markers = _markers(_level_segments(data, inside, thresholds(lo, hi, n_levels), n_pixels))
    if markers is None:
        return None
    if lo > 0 and len(_labels_in(markers)) > MAX_MARKERS:  # photutils falls back to linear levels
        markers = _markers(_level_segments(data, inside, thresholds(lo, hi, n_levels, linear=True), n_pixels))
        if markers is None:
            return None
    parts = _watershed(data, markers, inside, np.nansum(values), contrast)
    if not np.array_equal(inside, parts.astype(bool)):
        raise ValueError("deblending lost pixels of a segment: its segmentation was not 8-connected")
    labels = _labels_in(parts)
    if len(labels) == 1:
        return None
    if labels[0] != 1 or labels[-1] != len(labels):
        relabel = np.zeros(labels.max() + 1, parts.dtype)
        relabel[labels] = np.arange(1, len(labels) + 1)
        parts = relabel[parts]
    return parts


def thresholds(lo, hi, n_levels: int, *, linear: bool = False) -> np.ndarray:
    """The ``n_levels`` thresholds between a segment's lowest and highest value, as photutils'
    ``_SingleSourceDeblender.compute_thresholds`` computes them (same operations, so the same numbers):
    exponential, linear where the lowest is not positive or where asked."""
    levels = np.linspace(lo, hi, n_levels + 2)
    if linear or lo <= 0:
        return levels[1:-1]
    return (lo * (hi / lo) ** ((levels - lo) / (hi - lo)))[1:-1]


def _level_segments(data, inside, levels: np.ndarray, n_pixels: int) -> list:
    """Each level's segmentation as photutils' ``_detect_sources(..., relabel=False, return_segmimg=False)``
    makes it: the pixels ``inside`` above the level, 8-connected groups numbered as ``ndimage.label``
    numbers them alone, those of fewer than ``n_pixels`` set to 0; None where fewer than two groups remain."""
    step = max(1, MAX_STACKED_PIXELS // data.size)
    segments = []
    for k in range(0, len(levels), step):
        # One comparison per level with the level as a scalar, as photutils makes it (the same dtype rules).
        above = np.stack([data > t for t in levels[k:k + step]]) & inside
        groups, n = ndimage.label(above, _LEVELWISE)
        big = np.bincount(groups.ravel(), minlength=n + 1) >= n_pixels
        big[0] = False
        # ndimage.label numbers the groups by their first pixel in raster order, so level by level (a level's
        # groups are numbered as ndimage.label numbers them alone, plus an offset): level j holds first[j]+1 .. last[j].
        last = np.maximum.accumulate(groups.reshape(len(above), -1).max(axis=1))
        first = np.concatenate([[0], last[:-1]])
        n_big = np.cumsum(big)
        for j, level in enumerate(groups):
            if n_big[last[j]] - n_big[first[j]] < 2:
                segments.append(None)
            else:
                segments.append(np.where(big[level], level - first[j], 0).astype(level.dtype))
    return segments


def _markers(segments: list):
    """The watershed's markers from the levels' segmentations, lowest level first (photutils' ``make_markers``):
    a marker is replaced by its children on the next level where it has two or more."""
    lower = None
    for upper in segments:
        if upper is not None:
            lower = upper if lower is None else _split_markers(lower, upper)
    return lower


def _split_markers(lower, upper):
    """photutils' ``make_marker_segment``: each marker of ``lower`` with two or more groups of ``upper``
    inside it becomes those groups; relabelled (``ndimage.label``) if any did, else ``lower`` itself."""
    both = (lower > 0) & (upper > 0)
    stride = np.int64(upper.max()) + 1
    pairs = np.unique(lower[both].astype(np.int64) * stride + upper[both])
    parents, n_children = np.unique(pairs // stride, return_counts=True)
    split = parents[n_children >= 2]
    if not len(split):
        return lower
    markers = lower > 0
    in_split = np.isin(lower, split)
    markers[in_split] = upper[in_split] > 0
    return ndimage.label(markers, structure=EIGHT_CONNECTED)[0]


def _watershed(data, markers, inside, total: float, contrast: float):
    """photutils' ``apply_watershed``: grow the markers over the segment; while a part holds less than
    ``contrast`` of the segment's flux, drop the faintest and grow the others over it again."""
    from skimage.segmentation import watershed

    parts = watershed(-data, markers, mask=inside, connectivity=EIGHT_CONNECTED)
    while True:
        labels = _labels_in(parts)
        if labels.size == 1:
            return parts
        flux_fraction = ndimage.sum_labels(data, parts, index=labels) / total
        if not np.any(flux_fraction < contrast):
            return parts
        dropped = parts == labels[np.argmin(flux_fraction)]
        parts[dropped] = 0
        _regrow(data, parts, dropped, inside)


def _regrow(data, parts, dropped, inside) -> None:
    """``parts = watershed(-data, parts, mask=inside)`` (in place) where only the pixels ``dropped`` are not
    labelled, run on the box around them (one pixel wider) instead of the whole segment.

    The same labels: the watershed floods from every labelled pixel at once, in the order of a heap of (value,
    age) (the labelled pixels all of age 0), and only the labelled pixels beside ``dropped`` label anything:
    the others come off the heap without effect, and the pixels it labels are the dropped ones, all in the box.
    Where two labelled pixels beside them have the same value, the heap's order between them depends on the
    others in it: the whole segment is flooded then, as photutils floods it.
    """
    from skimage.segmentation import watershed

    rows, cols = np.nonzero(dropped)
    box = (slice(max(rows.min() - 1, 0), rows.max() + 2), slice(max(cols.min() - 1, 0), cols.max() + 2))
    seeds = parts[box]
    beside = ndimage.binary_dilation(dropped[box], EIGHT_CONNECTED) & (seeds > 0)
    values = data[box][beside]
    if len(np.unique(values)) < len(values):
        parts[...] = watershed(-data, parts, mask=inside, connectivity=EIGHT_CONNECTED)
    else:
        parts[box] = watershed(-data[box], seeds, mask=inside[box], connectivity=EIGHT_CONNECTED)


def _labels_in(array) -> np.ndarray:
    labels = np.unique(array)
    return labels[labels != 0]
