"""A survey run's catalog against the truth of its simulated mosaic: matching, completeness, positions and the
CNN's errors on isolated galaxies."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from .metrics import SERSIC_EVALUATED, binned_stats

__all__ = ["BRIGHT_GALAXY_MAG", "WING_RADII", "isolated_galaxies", "match_catalog", "mosaic_accuracy",
           "spurious_detections"]

#: :func:`spurious_detections` counts those within :data:`WING_RADII` half-light radii of a true galaxy brighter
#: than this: where the deblender cuts fragments from a bright galaxy's wings.
BRIGHT_GALAXY_MAG = 22.0
WING_RADII = 10.0


def isolated_galaxies(truth: pd.DataFrame, nx: int, ny: int, *, pixel_scale_arcsec: float,
                      separation_px: float = 40.0, size_factor: float = 3.0, neighbour_mag: float = 25.0,
                      edge_px: float = 64.0) -> np.ndarray:
    """Single-Sérsic truth galaxies of the measurement range (``population == "main"``) that are isolated.

    Isolated: no other object brighter than ``neighbour_mag`` closer than ``separation_px`` or
    than ``size_factor`` times the sum of the two half-light radii, and at least ``edge_px``
    from the mosaic's edges.

    Parameters
    ----------
    truth : DataFrame
        The mosaic's truth catalog (``x, y`` in pixels, ``re`` in arcsec, ``mag``, ``type``,
        ``population``).
    nx, ny : int
        The mosaic's size, pixels.
    pixel_scale_arcsec : float
        The mosaic's pixel scale (turns ``re`` into pixels).

    Returns
    -------
    (N,) bool array
    """
    xy = truth[["x", "y"]].to_numpy()
    re_px = np.nan_to_num(truth.re.to_numpy(float)) / pixel_scale_arcsec
    visible = (truth.mag < neighbour_mag).to_numpy()
    crowded = np.zeros(len(truth), bool)
    others, others_re = xy[visible], re_px[visible]
    for k in range(len(truth)):
        d = np.hypot(*(others - xy[k]).T)
        limit = np.maximum(separation_px, size_factor * (re_px[k] + others_re))
        crowded[k] = np.count_nonzero(d < limit) > int(visible[k])  # an object does not crowd itself
    inside = ((truth.x >= edge_px) & (truth.x < nx - edge_px) & (truth.y >= edge_px) & (truth.y < ny - edge_px))
    return ((truth.type == "sersic") & (truth.population == "main") & inside).to_numpy() & ~crowded


def match_catalog(catalog: pd.DataFrame, truth: pd.DataFrame, radius_px: float = 2.0) -> pd.DataFrame:
    """``truth`` with the columns of its nearest detection within ``radius_px`` (suffix ``_det``).

    A detection matches at most one truth object (the nearest); ``matched`` and
    ``separation_px`` say what was found.

    Parameters
    ----------
    catalog, truth : DataFrame
        Both with ``x, y`` in the same pixel frame.
    radius_px : float
    """
    out = truth.reset_index(drop=True).copy()
    out["matched"], out["separation_px"], out["det_row"] = False, np.nan, -1
    if len(catalog) and len(truth):
        d, i = cKDTree(catalog[["x", "y"]].to_numpy()).query(out[["x", "y"]].to_numpy(), distance_upper_bound=radius_px)
        ok = np.isfinite(d)
        # Keep the nearest truth per detection.
        order = np.argsort(np.where(ok, d, np.inf), kind="stable")
        taken = set()
        for k in order[: int(ok.sum())]:
            if i[k] not in taken:
                taken.add(i[k])
                out.loc[k, ["matched", "separation_px", "det_row"]] = True, d[k], i[k]
    det = catalog.reset_index(drop=True).add_suffix("_det")
    rows = out.det_row.to_numpy()
    joined = det.reindex(np.where(rows >= 0, rows, -1)).reset_index(drop=True) if len(det) else None
    if joined is not None:
        joined.loc[rows < 0] = np.nan
        out = pd.concat([out, joined], axis=1)
    return out


def mosaic_accuracy(catalog: pd.DataFrame, truth: pd.DataFrame, nx: int, ny: int, *,
                    pixel_scale_arcsec: float) -> dict:
    """Completeness, positions and CNN (and refined-fit) errors for the isolated measurement-range galaxies of a
    mosaic.

    Parameters
    ----------
    catalog : DataFrame
        The run's catalog.
    truth : DataFrame
        The mosaic's truth catalog.
    nx, ny : int
        The mosaic's size, pixels.
    pixel_scale_arcsec : float
        The mosaic's pixel scale.
    """
    sample = truth[isolated_galaxies(truth, nx, ny, pixel_scale_arcsec=pixel_scale_arcsec)]
    m = match_catalog(catalog, sample)
    found = m[m.matched]
    result = {"n_isolated": int(len(sample)), "completeness": float(m.matched.mean()) if len(m) else np.nan,
              "position_offset_p99_px": float(np.percentile(found.separation_px, 99)) if len(found) else np.nan,
              "position_offset_max_px": float(found.separation_px.max()) if len(found) else np.nan,
              "within_half_px": float((found.separation_px < 0.5).mean()) if len(found) else np.nan,
              "overall": {}, "per_bin": {}}
    for method in ("cnn", "ref"):  # the refined fit where the run made it
        for spec in SERSIC_EVALUATED:
            column = f"{method}_{spec.name}_det"
            if column in found and found[column].notna().any():
                binned_stats(result, f"{method}_{spec.name}", found[column], found, spec)
    return result


def spurious_detections(catalog: pd.DataFrame, truth: pd.DataFrame, nx: int, ny: int, *, pixel_scale_arcsec: float,
                        mag_range: tuple[float, float], radius_px: float = 15.0) -> dict:
    """Detections with no true object (of any type or magnitude) within ``radius_px``: noise peaks and
    fragments of a galaxy split by the deblender.

    Parameters
    ----------
    catalog, truth : DataFrame
        ``x, y`` in the same pixel frame; the catalog's ``mag_kron``.
    nx, ny : int
        The mosaic's size, pixels.
    pixel_scale_arcsec : float
    mag_range : (float, float)
        ``sersic.mag_range``: how many of them the CNN measures
        (:func:`galsurvey.pipeline.columns.in_measurement_range`).

    Returns
    -------
    dict
        ``n`` and ``per_arcmin2`` of all of them, ``n_in_range`` and ``in_range_per_arcmin2`` of those whose
        Kron magnitude is in the measurement range, their median Kron magnitude, ``near_bright_galaxy``: the
        share within :data:`WING_RADII` half-light radii (truth ``re``, arcsec) of a true galaxy brighter than
        :data:`BRIGHT_GALAXY_MAG` (NaN if there are none), ``median_bright_distance_px``: their median
        distance to the nearest such galaxy, and ``near_bright_galaxy_by_chance``: the share of the mosaic's
        area that lies so near one (on a 100 x 100 grid), what the share would be if they were not fragments.
    """
    from ..pipeline.columns import in_measurement_range

    area = nx * ny * (pixel_scale_arcsec / 60.0) ** 2
    if len(catalog) and len(truth):
        d, _ = cKDTree(truth[["x", "y"]].to_numpy()).query(catalog[["x", "y"]].to_numpy(),
                                                           distance_upper_bound=radius_px)
        alone = ~np.isfinite(d)
    else:
        alone = np.ones(len(catalog), bool)
    mag = catalog["mag_kron"].to_numpy(float)[alone]
    in_range = in_measurement_range(mag, mag_range)
    near, nearest = _near_bright_galaxies(catalog[alone], truth, pixel_scale_arcsec)
    gx, gy = np.meshgrid(np.linspace(0, nx - 1, 100), np.linspace(0, ny - 1, 100))
    chance, _ = _near_bright_galaxies(pd.DataFrame({"x": gx.ravel(), "y": gy.ravel()}), truth, pixel_scale_arcsec)
    return {"n": int(alone.sum()), "per_arcmin2": float(alone.sum() / area), "n_in_range": int(in_range.sum()),
            "in_range_per_arcmin2": float(in_range.sum() / area),
            "median_mag_kron": float(np.nanmedian(mag)) if len(mag) else np.nan,
            "near_bright_galaxy": float(near.mean()) if len(near) else np.nan,
            "median_bright_distance_px": float(np.median(nearest)) if len(nearest) else np.nan,
            "near_bright_galaxy_by_chance": float(chance.mean()) if len(chance) else np.nan}


def _near_bright_galaxies(detections: pd.DataFrame, truth: pd.DataFrame,
                          pixel_scale_arcsec: float) -> tuple[np.ndarray, np.ndarray]:
    """Per detection, whether it lies within :data:`WING_RADII` half-light radii of a true galaxy brighter than
    :data:`BRIGHT_GALAXY_MAG`, and its distance to the nearest such galaxy, pixels (empty if there are none)."""
    bright = truth[(truth["type"] != "star") & (truth["mag"] < BRIGHT_GALAXY_MAG)]
    if not len(detections) or not len(bright):
        return np.zeros(0, bool), np.zeros(0)
    bx, by = bright["x"].to_numpy(float), bright["y"].to_numpy(float)
    reach = WING_RADII * bright["re"].to_numpy(float) / pixel_scale_arcsec
    near, nearest = [], []
    xy = detections[["x", "y"]].to_numpy(float)
    for chunk in np.array_split(xy, -(-len(xy) // 1024)):  # (1024, bright) distances at a time
        distance = np.hypot(chunk[:, :1] - bx, chunk[:, 1:] - by)
        near.append((distance < reach).any(axis=1))
        nearest.append(distance.min(axis=1))
    return np.concatenate(near), np.concatenate(nearest)
