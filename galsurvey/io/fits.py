"""FITS at the edges: PSF images in, mosaics out (written block by block, never whole).

Not for: reading mosaic sections for the survey pipeline (that is the pipeline's reader).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
from astropy.io import fits
from astropy.utils.exceptions import AstropyUserWarning
from astropy.wcs import WCS

from ..errors import InputError

__all__ = ["MAX_CORRELATION_RADIUS", "MosaicWriter", "mosaic_wcs", "read_correlation_image", "read_psf_image",
           "wcs_header"]

_FITS_BLOCK = 2880
#: A PSF pixel may be negative (noise in an empirical PSF) down to this fraction of the peak.
NEGATIVE_PSF_TOLERANCE = 0.05


def read_psf_image(path: str | os.PathLike) -> np.ndarray:
    """Read a PSF image from the first HDU of a FITS file that holds a 2-D image.

    The image must be 2-D, odd-sized on both axes, finite, with a positive sum and no
    pixel below -5% of the peak; it is returned as float64 normalized to sum 1. The file
    is only read.

    Parameters
    ----------
    path : path-like
        A FITS file; the first HDU with data is used.

    Returns
    -------
    (P, P) float64 array
        The PSF image, sum 1.

    Raises
    ------
    InputError
        Naming the file and what is wrong with it.
    """
    path = Path(path)
    data = _odd_finite_image(path, "PSF file", "a PSF")
    total = data.sum()
    if not total > 0:
        raise InputError(f"PSF file {path} has a pixel sum of {total:g}; a PSF must have a positive sum")
    if data.min() < -NEGATIVE_PSF_TOLERANCE * data.max():
        raise InputError(f"PSF file {path} has negative pixels down to {data.min() / data.max():.1%} of its peak; "
                         f"a PSF must be (nearly) non-negative")
    return data / total


#: The largest half-size of a correlation image (lags up to 10 px, as ``noise.correlation_radius_px``).
MAX_CORRELATION_RADIUS = 10


def read_correlation_image(path: str | os.PathLike) -> np.ndarray:
    """Read a pixel correlation rho(dy, dx) from the first HDU of a FITS file that holds a 2-D image
    (``noise.correlation_file``, as ``galsurvey noise-correlation`` writes it).

    The image must be square, odd-sized, at most ``2 * MAX_CORRELATION_RADIUS + 1`` pixels, finite, 1 at the
    centre and no pixel beyond [-1, 1]; it is returned as float64, made point-symmetric. The file is only read.

    Raises
    ------
    InputError
        Naming the file and what is wrong with it.
    """
    path = Path(path)
    data = _odd_finite_image(path, "correlation file", "a correlation")
    r = data.shape[0] // 2
    if data.shape[0] != data.shape[1] or r > MAX_CORRELATION_RADIUS:
        raise InputError(f"correlation file {path} is {data.shape[0]}x{data.shape[1]} pixels; a correlation must "
                         f"be square, at most {2 * MAX_CORRELATION_RADIUS + 1} pixels (lags up to "
                         f"{MAX_CORRELATION_RADIUS})")
    if not np.isclose(data[r, r], 1.0, atol=1e-6) or np.abs(data).max() > 1 + 1e-6:
        raise InputError(f"correlation file {path} is not a correlation (centre {data[r, r]:g}, largest "
                         f"|value| {np.abs(data).max():g}); it must be 1 at the centre and within [-1, 1] elsewhere")
    return 0.5 * (data + data[::-1, ::-1])


def _odd_finite_image(path: Path, what: str, one: str) -> np.ndarray:
    """The first 2-D image of a FITS file, float64, odd-sized and finite; else an InputError naming ``what``."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AstropyUserWarning)
            with fits.open(path, memmap=False) as hdul:
                data = next((h.data for h in hdul if h.data is not None and h.data.ndim >= 1), None)
                data = None if data is None else np.array(data, dtype=float)
    except FileNotFoundError:
        raise InputError(f"{what} {path} does not exist") from None
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{what} {path} is not a readable FITS file ({exc})") from None
    if data is None:
        raise InputError(f"{what} {path} has no image data; give a FITS file with a 2-D image")
    if data.ndim != 2:
        raise InputError(f"{what} {path} holds a {data.ndim}-D array; {one} must be a 2-D image")
    ny, nx = data.shape
    if nx % 2 == 0 or ny % 2 == 0:
        raise InputError(f"{what} {path} is {ny}x{nx} pixels; {one} must have odd sizes so it has a centre pixel")
    if not np.all(np.isfinite(data)):
        raise InputError(f"{what} {path} contains NaN or infinite pixels; replace them before use")
    return data


def mosaic_wcs(nx: int, ny: int, *, ra_deg: float, dec_deg: float, pixel_scale_arcsec: float) -> WCS:
    """A north-up, east-left TAN WCS with its reference point at the mosaic centre.

    The CD matrix is ``[[-s, 0], [0, s]]`` with ``s`` the pixel scale in degrees, so RA grows
    towards -x (east left) and Dec towards +y (north up).

    Parameters
    ----------
    nx, ny : int
        Width and height of the mosaic, pixels.
    ra_deg, dec_deg : float
        Sky position of the mosaic centre (ICRS), degrees.
    pixel_scale_arcsec : float
    """
    wcs = WCS(naxis=2)
    wcs.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    wcs.wcs.crval = [ra_deg, dec_deg]
    wcs.wcs.crpix = [(nx + 1) / 2.0, (ny + 1) / 2.0]  # 1-based FITS pixels
    s = pixel_scale_arcsec / 3600.0
    wcs.wcs.cd = [[-s, 0.0], [0.0, s]]
    wcs.wcs.radesys = "ICRS"
    return wcs


def wcs_header(wcs: WCS) -> fits.Header:
    """FITS cards of a celestial WCS with the CD matrix written as CDi_j (astropy writes PC + CDELT).

    Parameters
    ----------
    wcs : astropy.wcs.WCS
        A 2-D celestial WCS with a CD matrix, e.g. from :func:`mosaic_wcs`.
    """
    header = fits.Header()
    for i, key in enumerate(("1", "2")):
        header[f"CTYPE{key}"] = wcs.wcs.ctype[i]
        header[f"CRVAL{key}"] = (wcs.wcs.crval[i], "[deg] sky coordinate of the reference pixel")
        header[f"CRPIX{key}"] = (wcs.wcs.crpix[i], "reference pixel, 1-based FITS")
        header[f"CUNIT{key}"] = "deg"
    cd = wcs.wcs.cd
    for i in range(2):
        for j in range(2):
            header[f"CD{i + 1}_{j + 1}"] = (cd[i][j], "[deg/pixel] linear transformation matrix")
    header["RADESYS"] = wcs.wcs.radesys
    return header


class MosaicWriter:
    """Writes a float32 FITS image of (ny, nx) region by region, never holding it whole.

    The file is created with its header and its data area allocated (sparse, zero-filled);
    :meth:`write` puts a 2-D block at (x0, y0) with plain positioned writes, so several
    processes may write disjoint regions of one file at once.

    Parameters
    ----------
    path : path
        The file to create (it must not exist).
    header : astropy.io.fits.Header
        Extra cards (WCS, BUNIT, PHOTZP, ...) for the primary header.
    """

    def __init__(self, path, nx: int, ny: int, header: fits.Header | None = None):
        self.path = Path(path)
        self.nx, self.ny = int(nx), int(ny)
        hdr = fits.Header()
        hdr["SIMPLE"] = True
        hdr["BITPIX"] = -32
        hdr["NAXIS"] = 2
        hdr["NAXIS1"] = self.nx
        hdr["NAXIS2"] = self.ny
        if header is not None:
            hdr.extend(header, unique=True)
        text = hdr.tostring(endcard=True, padding=True).encode("ascii")
        self.data_offset = len(text)
        data_bytes = 4 * self.nx * self.ny
        total = self.data_offset + -(-data_bytes // _FITS_BLOCK) * _FITS_BLOCK
        with open(self.path, "xb") as fh:
            fh.write(text)
            fh.truncate(total)

    def write(self, block: np.ndarray, x0: int, y0: int) -> None:
        """Write ``block`` (2-D) with its [0, 0] pixel at mosaic pixel (x0, y0), 0-based.

        Parameters
        ----------
        block : (h, w) array
            The pixels, written as big-endian float32.
        x0, y0 : int
            Column and row of the mosaic that the block's [0, 0] pixel goes to.

        Raises
        ------
        ValueError
            If the block does not lie wholly inside the mosaic.
        """
        block = np.asarray(block, dtype=">f4")
        h, w = block.shape
        if x0 < 0 or y0 < 0 or x0 + w > self.nx or y0 + h > self.ny:
            raise ValueError(f"block {w}x{h} at ({x0}, {y0}) falls outside the {self.nx}x{self.ny} mosaic")
        fd = os.open(self.path, os.O_WRONLY)
        try:
            for j in range(h):
                offset = self.data_offset + 4 * ((y0 + j) * self.nx + x0)
                os.pwrite(fd, block[j].tobytes(), offset)
        finally:
            os.close(fd)
