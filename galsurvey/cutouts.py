"""Sources of an image region and their cutouts: 128x128 stamps with neighbour, bad-pixel and outside masks.

:func:`find_sources` is what the survey pipeline does to a tile's pixels before the CNN
(background, detection, deblending, cutouts); the cutout-set simulator runs the same
function on simulated fields, so that training cutouts are made exactly like survey ones.

Each source gets a stamp centred on the pixel nearest its centroid (so the source sits
within half a pixel of pixel (64, 64), as in training), background-subtracted, with a mask
and a noise map (:class:`~galsurvey.io.cutouts.Cutouts`). Storing them, and the noise fill of
their masked pixels that the CNN sees (:func:`~galsurvey.io.cutouts.fill_masked`), is
:mod:`galsurvey.io.cutouts`' job.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .conventions import STAMP_SIZE
from .detect.segment import background_subtracted, detect
from .io.cutouts import BAD, NEIGHBOUR, OUTSIDE, Cutouts

__all__ = ["Sources", "extract_cutouts", "find_sources"]


@dataclass(frozen=True)
class Sources:
    """The sources of a read region, in tile order (by y, then x), with their cutouts.

    Attributes
    ----------
    rows : dict of (N,) arrays
        The detection table's columns (read-region pixels), without ``bbox``.
    bboxes : list of N tuples
        Each source's segment bounding box.
    x, y : (N,) float arrays
        Windowed centroids, 0-based mosaic pixels.
    cutouts : Cutouts
        Their stamps, masks and noise maps (before the noise fill of masked pixels).
    """

    rows: dict
    bboxes: list
    x: np.ndarray
    y: np.ndarray
    cutouts: Cutouts


def find_sources(data, bad, map_rms, origin: tuple[int, int], mosaic_shape: tuple[int, int], detection,
                 exposure_time_s: float | None, *, noise_ratio: float | None = None, core=None,
                 owns=None) -> Sources:
    """Background, detection, deblending and cutouts of a read region: what the survey pipeline does to its
    pixels before the CNN (also what :func:`galsurvey.sim.cutouts.simulate_cutouts` runs on simulated fields).

    Parameters
    ----------
    data : (H, W) float array, e-/s
        The read region; its pixel (0, 0) is mosaic pixel ``origin``.
    bad : (H, W) bool array
        Unusable pixels (changed in place: pixels without a finite noise are added).
    map_rms : (H, W) float array or None
        The rms from a weight or rms map; None: the measured background rms.
    origin : (int, int)
        Mosaic ``(x0, y0)`` of the region's pixel (0, 0).
    mosaic_shape : (int, int)
        ``(ny, nx)`` of the whole mosaic.
    detection : DetectionConfig
    exposure_time_s : float or None
        For the source Poisson term of the detection's errors.
    noise_ratio : float, optional
        The detection threshold's unit (:func:`galsurvey.detect.segment.detect`): the run's, measured once per
        mosaic; default: the configured one, else measured on this region.
    core : (x0, y0, x1, y1), optional
        Only segments reaching into this box (region pixels) are deblended.
    owns : callable, optional
        ``owns(x, y)`` (mosaic pixels) -> bool array: the sources kept (default: all).

    Returns
    -------
    Sources
    """
    rx0, ry0 = origin
    image, rms = background_subtracted(data, bad, map_rms, origin, detection)  # bad pixels 0: NaN in the stamps

    def keep(x, y):
        inside = np.isfinite(x) & np.isfinite(y)
        return inside if owns is None else owns(x + rx0, y + ry0) & inside

    det = detect(image, rms, bad, detection, exposure_time_s, noise_ratio=noise_ratio, core=core, keep=keep)
    table = det.table
    x = table["x"] + rx0 if table else np.zeros(0)
    y = table["y"] + ry0 if table else np.zeros(0)
    order = np.lexsort((x, y))  # rank in the tile: by y, then x
    x, y = x[order], y[order]
    rows = {k: np.asarray(v)[order] for k, v in table.items() if k != "bbox"} if len(order) else {}
    bboxes = [table["bbox"][i] for i in order] if len(order) else []
    cutouts = extract_cutouts(image, rms, bad, det.segmentation, rows.get("label", np.zeros(0, int)), x, y,
                              origin, mosaic_shape)
    return Sources(rows, bboxes, x, y, cutouts)


def extract_cutouts(image: np.ndarray, rms: np.ndarray, bad: np.ndarray, segmentation: np.ndarray,
                    labels: np.ndarray, x: np.ndarray, y: np.ndarray, origin: tuple[int, int],
                    mosaic_shape: tuple[int, int], size: int = STAMP_SIZE) -> Cutouts:
    """Cut ``size``-pixel stamps around centroids ``x, y`` (mosaic pixels) from a tile's read region.

    ``image``, ``rms``, ``bad`` and ``segmentation`` cover the read region whose pixel
    (0, 0) is mosaic pixel ``origin``; ``labels`` are the sources' own segment labels.
    Parts of a stamp beyond the read region must be beyond the mosaic (the halo covers the
    rest) and are padded: NaN image, ``OUTSIDE`` mask.

    Parameters
    ----------
    image : (H, W) float32 array, e-/s
        Background-subtracted read region; bad pixels may hold anything (NaN in the stamps).
    rms : (H, W) float32 array, e-/s
        Background rms of each pixel (the stamps' noise maps).
    bad : (H, W) bool array
        Unusable pixels (``BAD`` in the mask, NaN in the stamp).
    segmentation : (H, W) int array
        Segment labels of the read region, 0 = background; other sources' segments are masked ``NEIGHBOUR``.
    labels : (N,) int array
        Each source's own segment label.
    x, y : (N,) float arrays
        Centroids, 0-based mosaic pixels.
    origin : (int, int)
        Mosaic ``(x0, y0)`` of the read region's pixel (0, 0).
    mosaic_shape : (int, int)
        ``(ny, nx)`` of the whole mosaic.
    size : int
        Side of the stamps, pixels.

    Returns
    -------
    Cutouts
        ``(N, size, size)`` images, masks and noise maps, and the ``(N, 2)`` mosaic origins of the stamps.
    """
    n = len(labels)
    half = size // 2
    out = Cutouts(np.full((n, size, size), np.nan, np.float32), np.full((n, size, size), OUTSIDE, np.uint8),
                  np.full((n, size, size), np.nan, np.float32), np.zeros((n, 2), np.int64))
    h, w = image.shape
    ny, nx = mosaic_shape
    for k in range(n):
        # The stamp's pixel (64, 64) is the pixel nearest the centroid.
        sx = int(np.floor(x[k] + 0.5)) - half
        sy = int(np.floor(y[k] + 0.5)) - half
        out.origins[k] = sx, sy
        # Intersection of the stamp with the read region, in read-region coordinates.
        ax0, ay0 = max(sx - origin[0], 0), max(sy - origin[1], 0)
        ax1, ay1 = min(sx + size - origin[0], w), min(sy + size - origin[1], h)
        if (ax0 > 0 and sx < 0) or (ax1 < w and sx + size > nx) or (ay0 > 0 and sy < 0) or \
                (ay1 < h and sy + size > ny):
            raise AssertionError("stamp beyond the read region but inside the mosaic: the halo is too small")
        bx0, by0 = ax0 - (sx - origin[0]), ay0 - (sy - origin[1])
        dst = (slice(by0, by0 + ay1 - ay0), slice(bx0, bx0 + ax1 - ax0))
        src = (slice(ay0, ay1), slice(ax0, ax1))
        seg, is_bad = segmentation[src], bad[src]
        mask, stamp = out.masks[k][dst], out.images[k][dst]  # views, filled in place
        np.multiply((seg != 0) & (seg != labels[k]), NEIGHBOUR, out=mask, dtype=np.uint8)
        mask[is_bad] |= BAD
        stamp[...] = image[src]
        stamp[is_bad] = np.nan
        out.noise[k][dst] = rms[src]
    return out
