"""The catalog columns that come from detection: positions, photometry and shape of a tile's sources, and the
``flags`` bits."""

from __future__ import annotations

import numpy as np

from ..conventions import STAMP_SIZE, flux_to_mag, wrap_pa
from ..io.catalog import RANGE_MARGIN_MAG, CatalogFlag, CnnFlag
from ..io.cutouts import BAD, NEIGHBOUR, OUTSIDE
from .inputs import RunInputs

__all__ = ["catalog_flags", "detection_columns"]


def detection_columns(tile, inputs: RunInputs, rows: dict, x, y, object_ids, cutouts, first_slot) -> dict:
    """The detection columns of a tile's sources (see :func:`~galsurvey.io.catalog.catalog_schema`).

    Parameters
    ----------
    tile : Tile
    inputs : RunInputs
    rows : dict of (N,) arrays
        The detection table's columns, in the tile's rank order.
    x, y : (N,) float arrays
        Centroids in mosaic pixels, 0-based.
    object_ids : (N,) int64 array
    cutouts : Cutouts
    first_slot : int
        The tile's first slot in cutouts.zarr.
    """
    n = len(object_ids)
    get = lambda key: rows.get(key, np.zeros(0))  # noqa: E731
    wcs = inputs.mosaic.wcs()
    ra, dec = wcs.pixel_to_world_values(x, y) if n else (np.zeros(0), np.zeros(0))
    kron, kron_err = get("kron_flux"), get("kron_flux_err")
    with np.errstate(all="ignore"):
        mag_kron = np.where(kron > 0, flux_to_mag(kron, inputs.zero_point), np.nan)
        mag_kron_err = np.where(kron > 0, 2.5 / np.log(10) * kron_err / kron, np.nan)
    return {
        "object_id": object_ids, "tile_id": np.full(n, tile.index, np.int32),
        "cutout_index": first_slot + np.arange(n, dtype=np.int64), "x": x, "y": y,
        "ra": np.asarray(ra, float), "dec": np.asarray(dec, float), "area": get("area"),
        "segment_flux": get("segment_flux"), "segment_flux_err": get("segment_flux_err"),
        "kron_flux": kron, "kron_flux_err": kron_err, "mag_kron": mag_kron, "mag_kron_err": mag_kron_err,
        "kron_radius": get("kron_radius"), "semimajor_sigma": get("semimajor_sigma"),
        "semiminor_sigma": get("semiminor_sigma"), "det_pa": wrap_pa(get("orientation") - 90.0),
        "max_value": get("max_value"), "background_rms": cutouts.background_rms,
    }


def in_measurement_range(mag_kron, mag_range: tuple[float, float]) -> np.ndarray:
    """(N,) bool: ``mag_kron`` within the measurement range ``sersic.mag_range``, ± :data:`RANGE_MARGIN_MAG` (the
    sources without :attr:`CatalogFlag.RANGE`; the ones refined and the ones ``run.baseline: sample`` draws from).

    Parameters
    ----------
    mag_kron : (N,) float array
    mag_range : (float, float)
        ``sersic.mag_range``.
    """
    lo, hi = mag_range
    with np.errstate(invalid="ignore"):
        return (np.asarray(mag_kron) >= lo - RANGE_MARGIN_MAG) & (np.asarray(mag_kron) <= hi + RANGE_MARGIN_MAG)


def catalog_flags(rows: dict, bboxes: list, cutouts, read_shape: tuple[int, int], tile, columns: dict,
           mag_range: tuple[float, float]) -> np.ndarray:
    """The ``flags`` bits (:class:`~galsurvey.io.catalog.CatalogFlag`) of a tile's sources.

    Parameters
    ----------
    rows : dict of (N,) arrays
        The detection table's columns (``deblended``, ``too_big_to_deblend``).
    bboxes : list of (slice, slice)
        Each segment's bounding box in the read region.
    cutouts : Cutouts
    read_shape : (int, int)
        Shape of the tile's read region.
    tile : Tile
    columns : dict of (N,) arrays
        The catalog columns so far (``mag_kron``, ``fit_status``, ``fit_bd_status``, ``class``, ``cnn_flags``).
    mag_range : (float, float)
        The measurement range, ``sersic.mag_range``.
    """
    n = len(bboxes)
    flags = np.zeros(n, np.int32)
    if n == 0:
        return flags
    c = STAMP_SIZE // 2
    near = (slice(c - 10, c + 11), slice(c - 10, c + 11))
    flags |= np.where((cutouts.masks & OUTSIDE).any(axis=(1, 2)), CatalogFlag.EDGE, 0)
    flags |= np.where((cutouts.masks[:, near[0], near[1]] & BAD).any(axis=(1, 2)), CatalogFlag.BAD, 0)
    flags |= np.where((cutouts.masks & NEIGHBOUR).any(axis=(1, 2)), CatalogFlag.NEIGHBOURS, 0)
    flags |= np.where(rows["deblended"], CatalogFlag.DEBLENDED, 0)
    flags |= np.where(rows["too_big_to_deblend"], CatalogFlag.NOT_DEBLENDED, 0)
    rx0, ry0, rx1, ry1 = tile.read_box
    h, w = read_shape
    for k, (sy, sx) in enumerate(bboxes):
        cut_x = (sx.start == 0 and rx0 > 0) or (sx.stop == w and rx1 < tile.nx)
        cut_y = (sy.start == 0 and ry0 > 0) or (sy.stop == h and ry1 < tile.ny)
        if cut_x or cut_y:
            flags[k] |= CatalogFlag.CUT
    flags |= np.where(in_measurement_range(columns["mag_kron"], mag_range), 0, CatalogFlag.RANGE)
    flags |= np.where((columns["fit_status"] == "timed_out") | (columns["fit_bd_status"] == "timed_out"),
                      CatalogFlag.TIMEOUT, 0)
    flags |= np.where(columns["class"] == "star", CatalogFlag.STAR, 0)
    flags |= np.where((columns["cnn_flags"] & CnnFlag.DOMAIN) != 0, CatalogFlag.DOMAIN, 0)
    return flags.astype(np.int32)
