"""The ``cutouts.zarr`` store of a survey run, and the in-memory :class:`Cutouts` of one tile.

Each source has a 128x128 stamp with a mask and a noise map:

``mask`` bits (uint8)
    1 = pixel of another source's segment, 2 = bad pixel (NaN, infinite, zero weight),
    4 = outside the mosaic.
``noise``
    background rms per pixel, e-/s.

The store is a Zarr v3 group whose arrays are created up front with
``run.max_sources_per_tile`` slots per tile: tile ``t`` writes its ``k`` cutouts at slots
``[t * slots, t * slots + k)``, a region that starts on a chunk boundary and whose chunks no
other tile touches. Unwritten slots take no disk space and have ``object_id`` -1. The
catalog's ``cutout_index`` is the slot of each object. Making the cutouts is
:mod:`galsurvey.cutouts`' job.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import zarr

from ..conventions import STAMP_SIZE
from ..errors import InputError
from .stamps import open_format_group

__all__ = ["BAD", "CUTOUT_MASK_BITS", "FORMAT", "MASK_SHARE_RADIUS", "NEIGHBOUR", "OUTSIDE", "SHARE_GROUPS",
           "CutoutStore", "Cutouts", "create_cutout_store", "fill_masked", "is_cutout_store", "mask_share",
           "open_cutouts", "share_group", "write_cutouts"]

FORMAT = "galsurvey.cutouts"
FORMAT_VERSION = 1
NEIGHBOUR, BAD, OUTSIDE = 1, 2, 4
CUTOUT_MASK_BITS = {NEIGHBOUR: "pixel of another source's segment", BAD: "bad pixel (NaN, infinite or zero weight)",
                    OUTSIDE: "outside the mosaic"}
#: The galaxy's neighbourhood for :func:`mask_share`: ``a re + b`` pixels of its centre.
MASK_SHARE_RADIUS = (3.0, 5.0)
#: Upper edges of the :func:`mask_share` groups (:func:`share_group`): none masked, up to 5%, up to 20%, more.
SHARE_GROUPS = (0.0, 0.05, 0.2, 1.0)


@dataclass
class Cutouts:
    """Stamps of the sources of one tile, in memory."""

    images: np.ndarray  # (N, S, S) float32, background-subtracted, NaN where bad or outside
    masks: np.ndarray  # (N, S, S) uint8, CUTOUT_MASK_BITS
    noise: np.ndarray  # (N, S, S) float32, background rms
    origins: np.ndarray  # (N, 2) int: mosaic (x, y) of each stamp's pixel (0, 0)

    @cached_property
    def background_rms(self) -> np.ndarray:
        """(N,) median background rms of each stamp, e-/s; NaN for a stamp without a finite noise pixel."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN noise maps
            return np.nanmedian(self.noise.reshape(len(self.noise), -1), axis=1) if len(self.noise) else np.zeros(0)


def mask_share(unusable: np.ndarray, x, y, re_px) -> np.ndarray:
    """Per stamp the share of unusable (masked or non-finite) pixels within :data:`MASK_SHARE_RADIUS` of the
    galaxy (``3 re + 5`` px of its centre; NaN where the centre or the radius is not finite).

    The neighbourhood in which a masked neighbour disturbs the measurement of a galaxy: the refined fits'
    ``ref_mask_share`` and the CNN's error calibration by masking (``nets.conditions.cell_sigma_scale``).

    Parameters
    ----------
    unusable : (N, S, S) bool array
    x, y, re_px : (N,) float arrays
        Centre (0-based stamp pixels) and semi-major half-light radius (pixels).
    """
    size = unusable.shape[-1]
    coords = np.arange(size, dtype=np.float32)
    out = np.full(len(unusable), np.nan)
    for k in np.flatnonzero(np.isfinite(x) & np.isfinite(y) & np.isfinite(re_px)):
        radius = MASK_SHARE_RADIUS[0] * re_px[k] + MASK_SHARE_RADIUS[1]
        inside = (coords[None, :] - x[k]) ** 2 + (coords[:, None] - y[k]) ** 2 < radius**2
        out[k] = unusable[k][inside].mean() if inside.any() else 0.0
    return out


def share_group(share, groups=SHARE_GROUPS) -> np.ndarray:
    """Index into ``groups`` (upper edges, default :data:`SHARE_GROUPS`) of each :func:`mask_share` (NaN: -1).

    Parameters
    ----------
    share : (N,) float array
    groups : sequence of float
        Increasing upper edges of the groups, the last 1.
    """
    share = np.asarray(share, dtype=float)
    group = np.searchsorted(np.asarray(groups, dtype=float), np.clip(share, 0.0, 1.0), side="left")
    return np.where(np.isfinite(share), group, -1)


def fill_masked(cutouts: Cutouts, seeds: np.ndarray) -> np.ndarray:
    """The stamps with every masked pixel (neighbour, bad, outside) replaced by Gaussian noise of the stamp's
    median background rms; each stamp's noise is seeded by its ``seeds`` entry (the object id), so it is
    reproducible. This is what the CNN sees.

    Parameters
    ----------
    cutouts : Cutouts
        The stamps, their masks and noise maps.
    seeds : (N,) int array
        One seed per stamp (the object ids).

    Returns
    -------
    (N, S, S) float32 array, e-/s
        A copy of ``cutouts.images``; pixels with a zero mask keep their values.
    """
    out = cutouts.images.copy()
    for k, seed in enumerate(seeds):
        masked = cutouts.masks[k] != 0
        if masked.any():
            rng = np.random.default_rng([int(seed), 17])
            rms = float(np.nan_to_num(cutouts.background_rms[k]))
            out[k][masked] = rng.normal(0.0, rms, int(masked.sum()))
    return out


def create_cutout_store(path: str | os.PathLike, *, n_slots: int, chunk: int, slots_per_tile: int, psf: np.ndarray,
                        attrs: dict, size: int = STAMP_SIZE) -> None:
    """Create ``cutouts.zarr`` with its arrays (``images``, ``mask``, ``noise``, ``object_id``, ``origin``, ``psf``).

    The stamp arrays have chunks of ``chunk`` slots; ``object_id`` and ``origin`` one chunk
    per tile (``slots_per_tile``), so listing the used slots reads one chunk per tile.

    Parameters
    ----------
    path : path-like
        The ``cutouts.zarr`` directory to create (it must not exist).
    n_slots : int
        Number of slots: tiles times ``slots_per_tile``.
    chunk : int
        Slots per chunk of the stamp arrays; should divide ``slots_per_tile`` so tiles share no chunk.
    slots_per_tile : int
        Slots reserved for each tile (``run.max_sources_per_tile``).
    psf : (P, P) array
        Effective (pixel-convolved) PSF at the mosaic pixel scale, sum 1.
    attrs : dict
        Group attributes (``pixel_scale_arcsec``, ``zero_point_ab``, ``exposure_time_s``, ...), JSON-serializable.
    size : int
        Side of a stamp, pixels.
    """
    group = zarr.open_group(path, mode="w-", zarr_format=3)
    group.attrs.update({"format": FORMAT, "format_version": FORMAT_VERSION,
                        "mask_bits": {str(k): v for k, v in CUTOUT_MASK_BITS.items()}, **attrs})
    stamp = dict(shape=(n_slots, size, size), chunks=(chunk, size, size), dimension_names=("slot", "y", "x"))
    images = group.create_array("images", dtype="float32", fill_value=np.nan, **stamp)
    images.attrs.update({"unit": "electron/s", "description": "background-subtracted cutouts, NaN where bad"})
    mask = group.create_array("mask", dtype="uint8", fill_value=OUTSIDE, **stamp)
    mask.attrs.update({"description": "bit mask: " + "; ".join(f"{k} = {v}" for k, v in CUTOUT_MASK_BITS.items())})
    noise = group.create_array("noise", dtype="float32", fill_value=np.nan, **stamp)
    noise.attrs.update({"unit": "electron/s", "description": "background rms per pixel"})
    ids = group.create_array("object_id", shape=(n_slots,), chunks=(slots_per_tile,), dtype="int64", fill_value=-1,
                             dimension_names=("slot",))
    ids.attrs.update({"description": "catalog object_id of each slot; -1 = unused slot"})
    origin = group.create_array("origin", shape=(n_slots, 2), chunks=(slots_per_tile, 2), dtype="int64", fill_value=-1,
                                dimension_names=("slot", "axis"))
    origin.attrs.update({"description": "mosaic (x, y) of the cutout's pixel (0, 0), 0-based"})
    p = group.create_array("psf", shape=psf.shape, dtype="float64", dimension_names=("y", "x"))
    p[...] = psf
    p.attrs.update({"description": "effective (pixel-convolved) PSF at the mosaic pixel scale, sum 1"})


def write_cutouts(path: str | os.PathLike, start: int, cutouts: Cutouts, object_ids: np.ndarray) -> None:
    """Write one tile's cutouts at its first slot ``start`` (aligned; the tile owns the chunks it writes).

    Parameters
    ----------
    path : path-like
        The ``cutouts.zarr`` of the run.
    start : int
        The tile's first slot, ``tile_index * slots_per_tile``.
    cutouts : Cutouts
        The tile's N cutouts, in object_id order.
    object_ids : (N,) int64 array
        Their catalog ids, written last (a slot with an id is complete).

    Raises
    ------
    ValueError
        If ``start`` is not a multiple of the stamp arrays' chunk.
    """
    group = zarr.open_group(path, mode="r+")
    chunk = group["images"].chunks[0]
    if start % chunk:
        raise ValueError(f"slot {start} is not aligned to chunks of {chunk}")
    stop = start + len(object_ids)
    if not len(object_ids):
        return
    group["images"][start:stop] = cutouts.images
    group["mask"][start:stop] = cutouts.masks
    group["noise"][start:stop] = cutouts.noise
    group["origin"][start:stop] = cutouts.origins
    group["object_id"][start:stop] = object_ids  # last: a slot with an id is complete


@dataclass(frozen=True)
class CutoutStore:
    """An opened ``cutouts.zarr``: its arrays, attributes and the slots in use."""

    group: zarr.Group
    slots: np.ndarray  # indices of the used slots, in catalog (object_id) order

    @property
    def attrs(self) -> dict:
        return dict(self.group.attrs)

    def __len__(self) -> int:
        return len(self.slots)

    def read(self) -> tuple[Cutouts, np.ndarray]:
        """All used slots in object_id order (in memory), and their object ids."""
        g, slots = self.group, self.slots
        if not len(slots):
            size = g["images"].shape[-1]
            empty = np.zeros((0, size, size), np.float32)
            return Cutouts(empty, empty.astype(np.uint8), empty, np.zeros((0, 2), np.int64)), np.zeros(0, np.int64)
        cut = Cutouts(np.stack([g["images"][int(i)] for i in slots]), np.stack([g["mask"][int(i)] for i in slots]),
                      np.stack([g["noise"][int(i)] for i in slots]), np.asarray(g["origin"][:])[slots])
        return cut, np.asarray(g["object_id"][:])[slots]


def open_cutouts(path: str | os.PathLike) -> CutoutStore:
    """Open ``cutouts.zarr`` (or the run directory holding it).

    Parameters
    ----------
    path : path-like

    Raises
    ------
    InputError
        If the path is not a galsurvey cutout store.
    """
    _, group = open_format_group(path, "cutouts.zarr", FORMAT, what="cutout store", make_with="galsurvey run")
    ids = np.asarray(group["object_id"][:])
    used = np.flatnonzero(ids >= 0)
    return CutoutStore(group, used[np.argsort(ids[used], kind="stable")])


def is_cutout_store(path: str | os.PathLike) -> bool:
    """True if ``path`` is a cutout store (or a run directory holding one).

    Parameters
    ----------
    path : path-like
    """
    try:
        open_cutouts(path)
    except InputError:
        return False
    return True

