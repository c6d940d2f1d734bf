"""The inputs of ``measure``: stamps and what is known about them (:class:`StampInput`), read from a stamp
store, the cutouts.zarr of a survey run, a FITS cube or a single FITS stamp.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from astropy.io import fits
from astropy.wcs import WCS
from astropy.wcs.utils import proj_plane_pixel_scales

from ..config import Instrument
from ..errors import InputError
from .cutouts import NEIGHBOUR, fill_masked, is_cutout_store, open_cutouts
from .fits import read_psf_image
from .stamps import open_stamps

__all__ = ["StampInput", "read_stamp_input"]


@dataclass(frozen=True)
class StampInput:
    """Stamps to measure and what is known about them.

    Attributes
    ----------
    images : (N, S, S) array-like, e-/s
        The stamps (a zarr array reads lazily), source at pixel (S/2, S/2).
    pixel_scale_arcsec : float
    zero_point : float
        AB magnitude of 1 e-/s.
    psf : (P, P) or (F, P, P) float array
        The effective (pixel-convolved) PSF at the stamps' pixel scale, sum 1; or one per field
        (a cutout set), each stamp's given by ``psf_index``.
    background_rms : (N,) float array, e-/s
        Background rms per pixel of each stamp.
    exposure_time_s : float, (N,) float array or None
        For the source Poisson term of the per-pixel variance: one for all stamps, or each stamp's own (a
        cutout set, whose fields differ in depth); None leaves it out.
    source : str
        Where the stamps came from (a path), for provenance.
    masks : (N, S, S) bool array (or array-like of mask bits), optional
        True (non-zero) = pixel left out of ``cnn_chi2nu``, the refinement and the fits (e.g. neighbours); a
        cutout set's stay a lazy zarr array of mask bits.
    psf_index : (N,) int array, optional
        Each stamp's PSF along ``psf``'s first axis, with a (F, P, P) ``psf``.
    neighbour_bit : int
        With ``masks`` of mask bits, the bit of other sources' segments (pipeline cutouts:
        :data:`~galsurvey.io.cutouts.NEIGHBOUR`), near which the refined fits leave out a margin more; 0: the
        masks do not say.
    """

    images: object
    pixel_scale_arcsec: float
    zero_point: float
    psf: np.ndarray
    background_rms: np.ndarray
    exposure_time_s: float | np.ndarray | None
    source: str
    masks: np.ndarray | None = None
    psf_index: np.ndarray | None = None
    neighbour_bit: int = 0

    def psf_groups(self, rows=slice(None)):
        """``(psf, positions)`` for each PSF among the stamps ``rows``: positions index into ``rows``.

        Parameters
        ----------
        rows : slice or int array
            The stamps (default: all).
        """
        if self.psf_index is None:
            yield self.psf, np.arange(len(np.asarray(self.background_rms)[rows]))
            return
        index = np.asarray(self.psf_index)[rows]
        for k in np.unique(index):
            yield self.psf[k], np.flatnonzero(index == k)

    def exposure_times(self, rows=slice(None)):
        """The exposure time of the stamps ``rows``: None, one float for all, or an array (M,).

        Parameters
        ----------
        rows : slice or int array
        """
        t = self.exposure_time_s
        return t if t is None or np.ndim(t) == 0 else np.asarray(t, dtype=float)[rows]

    def mask_rows(self, rows) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The masks of the stamps ``rows`` (True = left out) and, where the masks say, which of their pixels are
        other sources' segments: two (M, S, S) bool arrays, or None where not known.

        Parameters
        ----------
        rows : slice or int array
        """
        if self.masks is None:
            return None, None
        bits = (np.asarray(self.masks[rows]) if isinstance(rows, slice)
                else np.stack([np.asarray(self.masks[r]) for r in rows]))
        return bits != 0, (bits & self.neighbour_bit) != 0 if self.neighbour_bit else None

    def head(self, n: int) -> StampInput:
        """The first ``n`` stamps.

        Parameters
        ----------
        n : int
            How many stamps to keep (images, rms and masks); the rest is unchanged.
        """
        return dataclasses.replace(self, images=self.images[:n], background_rms=self.background_rms[:n],
                                   exposure_time_s=self.exposure_times(slice(0, n)),
                                   masks=None if self.masks is None else self.masks[:n],
                                   psf_index=None if self.psf_index is None else self.psf_index[:n])


def _estimate_rms(images: np.ndarray) -> np.ndarray:
    """Background rms per stamp from its outer pixels (beyond 48 px of the centre), 3-sigma clipped MAD."""
    from astropy.stats import sigma_clipped_stats

    n, s, _ = images.shape
    yy, xx = np.mgrid[:s, :s] - s // 2
    outer = xx**2 + yy**2 > (0.375 * s) ** 2
    rms = np.empty(n)
    for i in range(n):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rms[i] = sigma_clipped_stats(images[i][outer], sigma=3.0, stdfunc="mad_std")[2]
    return rms


def read_stamp_input(path, *, psf_path=None, pixel_scale_arcsec=None, zero_point=None,
                     instrument: Instrument | None = None, background_rms: float | None = None) -> StampInput:
    """Open the input of ``measure``: a stamp store, the cutouts.zarr of a run, a FITS cube or a 2-D FITS stamp.

    Parameters
    ----------
    path : path-like
    psf_path : path-like, optional
        A FITS PSF image; default: the store's PSF, or ``instrument``'s for FITS input.
    pixel_scale_arcsec, zero_point : float, optional
        Override what the input says (and give them where a FITS file lacks them).
    instrument : Instrument, optional
        Whose PSF model FITS input without ``psf_path`` gets (default: the built-in F160W).
    background_rms : float, optional
        The stamps' background rms per pixel, e-/s (default: the store's, or else estimated from each stamp's
        source-free outer pixels).

    Raises
    ------
    InputError
        For unreadable files, wrong dimensions, missing pixel scale or zero point, bad PSF.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path} does not exist")
    psf = read_psf_image(psf_path) if psf_path is not None else None
    if path.is_dir():
        if is_cutout_store(path):
            return _read_cutouts(path, psf)
        stamps = open_stamps(path)
        if stamps.psf.ndim == 3:
            return _read_cutout_set(path, stamps, psf, pixel_scale_arcsec, zero_point, background_rms)
        noise = stamps.attrs.get("noise", {})
        n = len(stamps)
        rms = np.full(n, float(noise["background_rms"])) if "background_rms" in noise else None
        if background_rms is not None:
            rms = np.full(n, float(background_rms))
        return StampInput(stamps.images, pixel_scale_arcsec or stamps.pixel_scale_arcsec,
                          zero_point if zero_point is not None else stamps.zero_point,
                          psf if psf is not None else stamps.psf,
                          rms if rms is not None else _estimate_rms(np.asarray(stamps.images[:])),
                          noise.get("exposure_time_s"), str(path))
    return _read_fits_stamps(path, psf, pixel_scale_arcsec, zero_point, instrument or Instrument(), background_rms)


def _read_cutout_set(path: Path, stamps, psf, pixel_scale_arcsec, zero_point, background_rms) -> StampInput:
    """A simulated cutout set: each stamp with its field's PSF, exposure time and mask and the background rms the
    pipeline measured for it."""
    truth = stamps.truth()
    n = len(stamps)
    rms = np.full(n, float(background_rms)) if background_rms is not None else truth["background_rms"].to_numpy(float)
    own_psfs = psf is None
    return StampInput(stamps.images, pixel_scale_arcsec or stamps.pixel_scale_arcsec,
                      zero_point if zero_point is not None else stamps.zero_point, stamps.psf if own_psfs else psf,
                      rms, truth["exposure_time_s"].to_numpy(float), str(path),
                      masks=stamps.masks, psf_index=truth["psf_index"].to_numpy(np.int64) if own_psfs else None,
                      neighbour_bit=NEIGHBOUR)


def _read_cutouts(path: Path, psf) -> StampInput:
    """The cutouts of a ``galsurvey run`` (in object_id order), as the CNN saw them: masked pixels noise-filled."""
    store = open_cutouts(path)
    cutouts, ids = store.read()
    attrs = store.attrs
    psf = psf if psf is not None else np.asarray(store.group["psf"][...])
    return StampInput(fill_masked(cutouts, ids), float(attrs["pixel_scale_arcsec"]), float(attrs["zero_point_ab"]),
                      psf, cutouts.background_rms, attrs.get("exposure_time_s"), str(path), masks=cutouts.masks,
                      neighbour_bit=NEIGHBOUR)


#: Names of a FITS extension holding the stamps' noise maps (rms per pixel, e-/s), in the order looked for.
NOISE_HDU_NAMES = ("RMS", "NOISE", "ERR")


def _read_fits_stamps(path: Path, psf, pixel_scale_arcsec, zero_point, instrument: Instrument,
                      background_rms=None) -> StampInput:
    noise_map = None
    try:
        with fits.open(path, memmap=False) as hdul:
            hdu = next((h for h in hdul if h.data is not None and h.name not in NOISE_HDU_NAMES), None)
            if hdu is None:
                raise InputError(f"{path} has no image data; give a FITS cube (N, 128, 128) or a 2-D stamp")
            data = np.asarray(hdu.data, dtype=np.float32)
            header = hdu.header
            names = [h.name for h in hdul]
            noise_hdu = next((name for name in NOISE_HDU_NAMES if name in names), None)
            if noise_hdu is not None:
                noise_map = np.asarray(hdul[noise_hdu].data, dtype=np.float32)
    except InputError:
        raise
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{path} is not a readable FITS file ({exc})") from None
    if data.ndim == 2:
        data = data[None]
    if noise_map is not None:
        noise_map = noise_map[None] if noise_map.ndim == 2 else noise_map
        if noise_map.shape != data.shape:
            raise InputError(f"{path}: the noise-map extension has shape {noise_map.shape}, the stamps "
                             f"{data.shape}; give one rms map per stamp")
    if data.ndim != 3:
        raise InputError(f"{path} holds a {data.ndim}-D array; give a 2-D stamp or an (N, S, S) cube")
    if data.shape[1] != data.shape[2]:
        raise InputError(f"{path} holds {data.shape[2]}x{data.shape[1]}-pixel images; stamps must be square "
                         f"(cut 128x128 stamps centred on the sources)")
    if pixel_scale_arcsec is None:
        if "PIXSCALE" in header:
            pixel_scale_arcsec = float(header["PIXSCALE"])
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                wcs = WCS(header, naxis=2)
            if wcs.has_celestial:
                pixel_scale_arcsec = float(np.mean(proj_plane_pixel_scales(wcs.celestial)) * 3600.0)
    if pixel_scale_arcsec is None:
        raise InputError(f"{path} has neither PIXSCALE nor a celestial WCS; give pixel_scale_arcsec",
                         arguments=("pixel_scale_arcsec",))
    if zero_point is None:
        for key in ("PHOTZP", "MAGZERO", "MAGZPT"):
            if key in header:
                zero_point = float(header[key])
                break
    if zero_point is None:
        raise InputError(f"{path} has no PHOTZP or MAGZERO in its header; give zero_point", arguments=("zero_point",))
    if psf is None:
        from ..sim.psf import build_psf  # the instrument's PSF model (GalSim) only where no PSF was given

        if not np.isclose(pixel_scale_arcsec, instrument.pixel_scale_arcsec, rtol=1e-3):
            raise InputError(f"{path} has {pixel_scale_arcsec}″ pixels and no psf_path was given; the configured "
                             f"PSF model ({instrument.name}) is for {instrument.pixel_scale_arcsec}″ pixels",
                             arguments=("psf_path",))
        psf = build_psf(instrument).image
    exptime = float(header["EXPTIME"]) if "EXPTIME" in header else None
    if background_rms is not None:
        rms = np.full(len(data), float(background_rms))
    elif noise_map is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            rms = np.nanmedian(noise_map.reshape(len(data), -1), axis=1).astype(float)
    else:
        rms = _estimate_rms(data)
    return StampInput(data, pixel_scale_arcsec, zero_point, psf, rms, exptime, str(path))
