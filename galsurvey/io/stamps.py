"""The stamp store: a directory holding a Zarr v3 group of stamps and a Parquet truth table.

Layout (documented for users in docs/stamp-store.md)::

    OUT/
      stamps.zarr/        Zarr v3 group, attributes = instrument, noise, provenance
        images            (N, 128, 128) float32, e-/s, chunks of (chunk, 128, 128)
        masks             (N, 128, 128) uint8, a cutout set only: the pipeline's mask bits
                          (galsurvey.io.cutouts: NEIGHBOUR, BAD, OUTSIDE; those pixels of
                          ``images`` are noise-filled, as the CNN sees them)
        psf               (P, P) float64, effective PSF at the pixel scale, sum 1;
                          (F, P, P) in a cutout set: one PSF per field, truth ``psf_index``
      truth.parquet       one row per stamp, ``stamp_index`` = index along ``images``
      psf.fits            the same PSF(s) as a FITS image (for other tools)

Not for: mosaic cutouts of the survey pipeline (they have masks and noise maps).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from ..errors import InputError

__all__ = ["FORMAT", "FORMAT_VERSION", "StampSet", "create_stamp_store", "is_stamp_store", "open_format_group",
           "open_stamps", "write_psfs", "write_stamps"]

FORMAT = "galsurvey.stamps"
FORMAT_VERSION = 1
ZARR_NAME = "stamps.zarr"
TRUTH_NAME = "truth.parquet"
PSF_NAME = "psf.fits"


def create_stamp_store(directory: str | os.PathLike, *, n_stamps: int, stamp_size: int, chunk: int,
                       psf: np.ndarray | None, attrs: dict, masks: bool = False) -> None:
    """Create the Zarr group with its ``images`` array (all NaN until written), ``psf`` and ``masks``.

    Parameters
    ----------
    directory : path-like
        The stamp-store directory; ``stamps.zarr`` is created in it (it must not exist).
    n_stamps : int
    stamp_size : int
        Side of a stamp, pixels.
    chunk : int
        Stamps per chunk of ``images``.
    psf : (P, P) array or None
        Effective (pixel-convolved) PSF at the stamp pixel scale, sum 1 (None: written later with
        :func:`write_psfs`).
    attrs : dict
        Group attributes (instrument, noise, provenance), JSON-serializable; see docs/stamp-store.md.
    masks : bool
        Also a ``masks`` array (uint8, 0 = usable pixel), written with the images.
    """
    group = zarr.open_group(Path(directory) / ZARR_NAME, mode="w-", zarr_format=3)
    group.attrs.update({"format": FORMAT, "format_version": FORMAT_VERSION, **attrs})
    images = group.create_array(
        "images", shape=(n_stamps, stamp_size, stamp_size), chunks=(chunk, stamp_size, stamp_size),
        dtype="float32", fill_value=np.nan, dimension_names=("stamp", "y", "x"),
    )
    images.attrs.update({"unit": "electron/s", "description": "background-subtracted stamps"})
    if masks:
        m = group.create_array("masks", shape=images.shape, chunks=images.chunks, dtype="uint8", fill_value=0,
                               dimension_names=("stamp", "y", "x"))
        m.attrs.update({"description": "mask bits of galsurvey.io.cutouts (NEIGHBOUR 1, BAD 2, OUTSIDE 4), "
                                       "0 = usable; the masked pixels of images are noise-filled"})
    if psf is not None:
        write_psfs(directory, psf)


def write_psfs(directory: str | os.PathLike, psf: np.ndarray) -> None:
    """Write the store's ``psf`` array: one (P, P) PSF, or (F, P, P), one per field of a cutout set.

    Parameters
    ----------
    directory : path-like
        The stamp-store directory.
    psf : (P, P) or (F, P, P) float array
        Effective (pixel-convolved) PSF(s) at the stamp pixel scale, each of sum 1.
    """
    group = zarr.open_group(Path(directory) / ZARR_NAME, mode="r+")
    names = ("y", "x") if psf.ndim == 2 else ("field", "y", "x")
    p = group.create_array("psf", shape=psf.shape, dtype="float64", dimension_names=names)
    p[...] = psf
    p.attrs.update({"description": "effective (pixel-convolved) PSF at the stamp pixel scale, sum 1"
                                   + ("" if psf.ndim == 2 else "; one per field, truth psf_index")})


def write_stamps(directory: str | os.PathLike, start: int, images: np.ndarray, masks: np.ndarray | None = None
                 ) -> None:
    """Write ``images`` at ``start`` along the stamp axis; ``start`` must be chunk-aligned.

    Parameters
    ----------
    directory : path-like
        The stamp-store directory.
    start : int
        Index of the first stamp written.
    images : (M, S, S) float32 array, e-/s
        Whole chunks of stamps (the last one may end at the store's end).
    masks : (M, S, S) uint8 array, optional
        Their masks (a store created with ``masks=True``).

    Raises
    ------
    ValueError
        If the region does not start and end on chunk boundaries.
    """
    array = zarr.open_array(Path(directory) / ZARR_NAME / "images", mode="r+")
    chunk = array.chunks[0]
    if start % chunk or (len(images) % chunk and start + len(images) != array.shape[0]):
        raise ValueError(f"region [{start}, {start + len(images)}) is not aligned to chunks of {chunk}")
    array[start:start + len(images)] = images
    if masks is not None:
        zarr.open_array(Path(directory) / ZARR_NAME / "masks", mode="r+")[start:start + len(masks)] = masks


@dataclass(frozen=True)
class StampSet:
    """An opened stamp store.

    Attributes
    ----------
    images : zarr.Array
        (N, S, S) float32, e-/s; index it to read (``images[i]``, ``images[a:b]``).
    psf : (P, P) float64 array, or (F, P, P) for a cutout set (one per field; truth ``psf_index``)
    attrs : dict
        Instrument, noise and provenance (see docs/stamp-store.md).
    truth_path : pathlib.Path or None
        The truth table, when the store has one.
    masks : zarr.Array or None
        (N, S, S) uint8 mask bits (0 = usable), in cutout sets that have them.
    """

    images: zarr.Array
    psf: np.ndarray
    attrs: dict
    truth_path: Path | None
    masks: zarr.Array | None = None

    def __len__(self) -> int:
        return self.images.shape[0]

    @property
    def pixel_scale_arcsec(self) -> float:
        return float(self.attrs["instrument"]["pixel_scale_arcsec"])

    @property
    def zero_point(self) -> float:
        return float(self.attrs["instrument"]["zero_point_ab"])

    def truth(self):
        """The truth table as a pandas DataFrame, in ``stamp_index`` order."""
        import pandas as pd

        if self.truth_path is None:
            raise InputError(f"stamp store {self.images.store} has no {TRUTH_NAME}")
        return pd.read_parquet(self.truth_path).sort_values("stamp_index", ignore_index=True)


def open_format_group(path: str | os.PathLike, zarr_name: str, fmt: str, *, what: str,
                      make_with: str) -> tuple[Path, zarr.Group]:
    """Open the galsurvey Zarr group ``zarr_name`` (given itself, or the directory holding it) read-only,
    checking its ``format`` attribute is ``fmt``; returns the group's path and the group.

    Parameters
    ----------
    path : path-like
        The group, or the directory holding it.
    zarr_name : str
        The group's directory name (``stamps.zarr``, ``cutouts.zarr``).
    fmt : str
        The expected ``format`` attribute.
    what : str
        What the store is, for the error messages.
    make_with : str
        The command that makes one, for the error messages.

    Raises
    ------
    InputError
        If the path is not a Zarr group, or not one of this format (``what``, made by ``make_with``).
    """
    path = Path(path)
    if path.name != zarr_name and (path / zarr_name).exists():
        path = path / zarr_name
    try:
        group = zarr.open_group(path, mode="r")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError, ValueError):
        raise InputError(f"{path} is not a Zarr {what}; make one with '{make_with}'") from None
    if group.attrs.get("format") != fmt:
        raise InputError(f"{path} is a Zarr group but not a galsurvey {what} (no format={fmt!r})")
    return path, group


def is_stamp_store(path: str | os.PathLike) -> bool:
    """True if ``path`` is a stamp-store directory written by galsurvey.

    Parameters
    ----------
    path : path-like
        The store's directory (not its ``stamps.zarr``).
    """
    try:
        open_stamps(path)
    except InputError:
        return False
    return Path(path).is_dir() and (Path(path) / ZARR_NAME).is_dir()


def open_stamps(path: str | os.PathLike) -> StampSet:
    """Open a stamp store: its directory, or its ``stamps.zarr`` inside it.

    Parameters
    ----------
    path : path-like

    Raises
    ------
    InputError
        If the path is not a galsurvey stamp store.
    """
    path, group = open_format_group(path, ZARR_NAME, FORMAT, what="stamp store",
                                    make_with="galsurvey simulate stamps")
    attrs = dict(group.attrs)
    truth = path.parent / TRUTH_NAME
    return StampSet(group["images"], np.asarray(group["psf"][...]), attrs, truth if truth.exists() else None,
                    group["masks"] if "masks" in group else None)
