"""Mosaics in: open a survey image, check it, and read rectangular sections of it.

:func:`open_mosaic` validates the file once (an image HDU, 2-D, complete on disk, a
celestial WCS, a pixel scale, a zero point) and returns a small, picklable
:class:`MosaicImage` that a Dask task uses to read its section. Uncompressed images are
read with positioned reads of just the section's rows, raw bytes scaled by BSCALE/BZERO
with BLANK set to NaN, so no process ever holds the whole mosaic and integer images work
(astropy refuses to memory-map those). Tile-compressed images are read through astropy's
``section``. The file is only ever read.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from astropy.io import fits
from astropy.utils.exceptions import AstropyUserWarning
from astropy.wcs import WCS, FITSFixedWarning
from astropy.wcs.utils import proj_plane_pixel_scales

from ..errors import InputError

__all__ = ["ZERO_POINT_KEYS", "MosaicImage", "noise_map_rms", "open_mosaic", "pixel_scale_arcsec", "zero_point"]

_BITPIX = {8: "u1", 16: ">i2", 32: ">i4", 64: ">i8", -32: ">f4", -64: ">f8"}
ZERO_POINT_KEYS = ("PHOTZP", "MAGZERO", "MAGZPT", "ZEROPNT")


@dataclass(frozen=True)
class MosaicImage:
    """One 2-D image HDU of a FITS file, ready for section reads.

    Attributes
    ----------
    path : pathlib.Path
    hdu : int
        Index of the HDU in the file.
    nx, ny : int
        Width and height, pixels.
    header : str
        The HDU's header as text (for the WCS and the provenance).
    data_offset : int or None
        Byte offset of the data of an uncompressed image; None for a compressed one.
    bitpix : int
    bscale, bzero : float
    blank : int or None
    """

    path: Path
    hdu: int
    nx: int
    ny: int
    header: str
    data_offset: int | None
    bitpix: int
    bscale: float = 1.0
    bzero: float = 0.0
    blank: int | None = None

    def fits_header(self) -> fits.Header:
        return fits.Header.fromstring(self.header)

    def wcs(self) -> WCS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FITSFixedWarning)
            return WCS(self.fits_header(), naxis=2)

    def has_finite_pixels(self, rows_per_read: int = 256) -> bool:
        """True if any pixel is finite: every 32nd row first, then (if need be) the whole image, in bands.

        Parameters
        ----------
        rows_per_read : int
            Rows per band of the full scan.
        """
        for y in range(0, self.ny, 32):
            if np.isfinite(self.read(0, y, self.nx, y + 1)).any():
                return True
        return any(np.isfinite(self.read(0, y, self.nx, y + rows_per_read)).any()
                   for y in range(0, self.ny, rows_per_read))

    def read(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """Pixels [y0:y1, x0:x1] (0-based, clipped to the image) as native float32; BLANK is NaN.

        Parameters
        ----------
        x0, y0 : int
            First column and row, included.
        x1, y1 : int
            Last column and row, excluded.

        Returns
        -------
        (y1 - y0, x1 - x0) float32 array
            In the image's unit (BSCALE and BZERO applied), smaller where the box leaves the image.

        Raises
        ------
        InputError
            If the file is truncated before the rows read.
        """
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, self.nx), min(y1, self.ny)
        if x1 <= x0 or y1 <= y0:
            return np.zeros((max(y1 - y0, 0), max(x1 - x0, 0)), np.float32)
        if self.data_offset is None:
            with fits.open(self.path, memmap=False, lazy_load_hdus=True) as hdul:
                return np.asarray(hdul[self.hdu].section[y0:y1, x0:x1], dtype=np.float32)
        dtype = np.dtype(_BITPIX[self.bitpix])
        row_bytes, width = dtype.itemsize * (x1 - x0), x1 - x0
        raw = np.empty((y1 - y0, width), dtype=dtype)
        fd = os.open(self.path, os.O_RDONLY)
        try:
            for j, y in enumerate(range(y0, y1)):
                offset = self.data_offset + dtype.itemsize * (y * self.nx + x0)
                buf = os.pread(fd, row_bytes, offset)
                if len(buf) != row_bytes:
                    raise InputError(f"{self.path} is truncated: row {y} of the image is missing; "
                                     f"the file is incomplete (copy it again)")
                raw[j] = np.frombuffer(buf, dtype=dtype)
        finally:
            os.close(fd)
        data = raw.astype(np.float32)
        if self.blank is not None and self.bitpix > 0:
            data[raw == self.blank] = np.nan
        if self.bscale != 1.0 or self.bzero != 0.0:
            data = (data * np.float32(self.bscale) + np.float32(self.bzero)).astype(np.float32)
        return data


def _choose_hdu(hdul, path: Path, hdu: int | str | None):
    if hdu is not None:
        try:
            return hdul.index_of(hdu) if isinstance(hdu, str) else int(hdu), hdul[hdu]
        except (KeyError, IndexError):
            raise InputError(f"{path} has no HDU {hdu!r}; it has {len(hdul)} HDUs "
                             f"({', '.join(h.name or str(i) for i, h in enumerate(hdul))})") from None
    for i, h in enumerate(hdul):
        if isinstance(h, fits.PrimaryHDU | fits.ImageHDU | fits.CompImageHDU) and h.header.get("NAXIS", 0) >= 2:
            return i, h
    raise InputError(f"{path} has no image HDU (only tables or empty HDUs); give a FITS image, or hdu",
                     arguments=("hdu",))


def open_mosaic(path: str | os.PathLike, *, hdu: int | str | None = None, what: str = "mosaic") -> MosaicImage:
    """Open and check the 2-D image of a FITS file (the first image HDU, or ``hdu``).

    Parameters
    ----------
    path : path-like
    hdu : int or str, optional
        Index or name of the HDU (default: the first image HDU with at least 2 axes).
    what : str
        What the file is (``"mosaic"``, ``"weight map"``, ...), for the error messages.

    Raises
    ------
    InputError
        If the file is missing, not FITS, has no image, is not 2-D or is truncated.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {path} does not exist or is not a file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AstropyUserWarning)
            with fits.open(path, memmap=False, lazy_load_hdus=True, do_not_scale_image_data=True) as hdul:
                index, h = _choose_hdu(hdul, path, hdu)
                header = h.header.copy()
                compressed = isinstance(h, fits.CompImageHDU)
                info = None if compressed else h.fileinfo()
    except InputError:
        raise
    except (OSError, ValueError, TypeError, IndexError) as exc:
        raise InputError(f"{what} {path} is not a readable FITS file ({str(exc).splitlines()[0]})") from None
    naxis = header.get("ZNAXIS" if compressed else "NAXIS", 0)
    shape = [header.get(f"{'Z' if compressed else ''}NAXIS{i}", 0) for i in range(1, naxis + 1)]
    if naxis != 2:
        raise InputError(f"{what} {path} HDU {index} is {naxis}-D ({' x '.join(map(str, shape))}); "
                         f"give a 2-D image (one plane of a cube, e.g. with hdu or by slicing it)", arguments=("hdu",))
    nx, ny = shape
    bitpix = header.get("ZBITPIX" if compressed else "BITPIX")
    if bitpix not in _BITPIX:
        raise InputError(f"{what} {path} has BITPIX = {bitpix!r}; expected one of {sorted(_BITPIX)}")
    offset = None
    if not compressed:
        offset = int(info["datLoc"])
        need = offset + abs(bitpix) // 8 * nx * ny
        if os.path.getsize(path) < need:
            raise InputError(f"{what} {path} is truncated: it has {os.path.getsize(path)} bytes but its header "
                             f"needs {need}; the file is incomplete (copy it again)")
    bscale, bzero = float(header.get("BSCALE", 1.0)), float(header.get("BZERO", 0.0))
    blank = header.get("BLANK") if bitpix > 0 else None
    header_text = fits.Header(header.cards).tostring()
    return MosaicImage(path, index, int(nx), int(ny), header_text, offset, int(bitpix), bscale, bzero, blank)


def pixel_scale_arcsec(image: MosaicImage) -> float:
    """Pixel scale from the celestial WCS (geometric mean of the two axes), arcsec.

    Parameters
    ----------
    image : MosaicImage

    Raises
    ------
    InputError
        If the image has no celestial WCS.
    """
    wcs = image.wcs()
    if not wcs.has_celestial:
        raise InputError(f"{image.path} has no celestial WCS (CTYPE/CRVAL/CD cards); ra, dec and the pixel scale "
                         f"come from it: add the WCS of the mosaic to its header")
    scales = proj_plane_pixel_scales(wcs.celestial) * 3600.0
    return float(np.sqrt(scales[0] * scales[1]))


def noise_map_rms(values: np.ndarray, kind: str) -> np.ndarray:
    """The background rms (float32, e-/s) of a section of a noise map: ``kind`` ``"weight"`` (inverse variance)
    or ``"rms"``. NaN where the map has no usable value (not finite, or not positive).

    Parameters
    ----------
    values : (H, W) array
        A section of the map, as :meth:`MosaicImage.read` gives it.
    kind : {"weight", "rms"}
    """
    good = np.isfinite(values) & (values > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rms = np.where(good, 1.0 / np.sqrt(values) if kind == "weight" else values, np.nan)
    return rms.astype(np.float32)


def zero_point(image: MosaicImage, given: float | None) -> float:
    """The AB zero point: ``given`` if not None, else the header's PHOTZP, MAGZERO, MAGZPT or ZEROPNT.

    Parameters
    ----------
    image : MosaicImage
    given : float or None
        A zero point given by the user (AB magnitude of 1 e-/s), checked the same way.

    Raises
    ------
    InputError
        If there is none, or it is not a finite number.
    """
    if given is None:
        header = image.fits_header()
        key = next((k for k in ZERO_POINT_KEYS if k in header), None)
        if key is None:
            raise InputError(f"{image.path} has none of {', '.join(ZERO_POINT_KEYS)} in its header; "
                             f"give the AB zero point with zero_point", arguments=("zero_point",))
        given = header[key]
        source = f"{image.path} header {key}"
    else:
        source = "zero_point"
    try:
        value = float(given)
    except (TypeError, ValueError):
        raise InputError(f"zero point from {source} is {given!r}, not a number; give zero_point",
                         arguments=("zero_point",)) from None
    if not np.isfinite(value) or not 5 < value < 45:
        raise InputError(f"zero point from {source} is {value}; expected an AB zero point between 5 and 45",
                         arguments=("zero_point",))
    return value

