"""What a conditioned network is told besides the pixels: each stamp's noise and PSF, as four numbers.

A stamp's condition vector is::

    0  ln(background_rms / ASINH_SCALE)   the noise per pixel, against the input stretch's softening
    1  ln(fwhm_px / 3)                     the PSF's FWHM in pixels (3 px = 0.18″ at 0.06″)
    2  ln(r50_px / 3)                      its half-light radius in pixels
    3  ln(r90 / r50)                       how far its wings reach (a Moffat of small beta: large)

All in pixels, so the same network input works at any pixel scale. The FWHM is that of
:func:`galsurvey.psf_image.psf_fwhm_arcsec`; r50 and r90 enclose 50% and 90% of the PSF
image's flux in circles about its centre pixel, measured as :data:`PSF_RADII` says.

Models trained before 2026-12-24 measured them on whole pixels (``"pixel_shells"``): a pixel's flux at its
centre's radius, so that r50 took one of the radii of the pixel grid (√2, 2, √5 px) for 261 of the 300 PSFs of a
training set's fields, and an Airy core, a Moffat of β = 2.5 and that Moffat at another FWHM all had the same
r50 and r90 / r50. Since then (``"apertures"``) both come from the curve of growth of exact circular apertures
(each pixel's flux spread evenly over it), continuous in the PSF's width. A model card's ``psf_radii`` says which
its network was trained with (a card without it: ``"pixel_shells"``).
"""

from __future__ import annotations

import numpy as np

from ..conventions import ASINH_SCALE
from ..io.cutouts import SHARE_GROUPS, mask_share, share_group
from ..psf_image import psf_fwhm_arcsec

__all__ = ["N_CONDITIONS", "PSF_RADII", "PSF_RADII_METHODS", "bin_index", "card_psf_radii", "cell_sigma_scale",
           "centred_mask_share", "condition_cells", "condition_vectors", "enclosed_radii", "mask_share_group",
           "psf_fwhms", "psf_table", "signal_magnitude", "stamp_vectors"]

#: Length of the condition vector.
N_CONDITIONS = 4
#: How the PSF's r50 and r90 are measured for the models ``galsurvey train`` makes (see the module's text).
PSF_RADII = "apertures"
#: Every way a model card's ``psf_radii`` may name.
PSF_RADII_METHODS = ("apertures", "pixel_shells")
_APERTURE_STEP_PX = 0.25  # the coarse curve of growth's radii


def card_psf_radii(card: dict) -> str:
    """How a model card's network is told the PSF's radii: its ``psf_radii``, ``pixel_shells`` for a card
    without it (made before 2026-12-24)."""
    return card.get("psf_radii", "pixel_shells")


def enclosed_radii(psf: np.ndarray, fractions, method: str = PSF_RADII) -> np.ndarray:
    """Radii (pixels) of the circles about the centre pixel that hold ``fractions`` of the PSF's flux.

    Parameters
    ----------
    psf : (P, P) float array
        Centred on its middle pixel; negative pixels count as 0.
    fractions : sequence of float
    method : {"apertures", "pixel_shells"}
        The curve of growth of exact circular apertures (each pixel's flux spread evenly over it; photutils'
        ``method="exact"``), or each pixel's flux put at its centre's radius (models trained before 2026-12-24).
    """
    if method not in PSF_RADII_METHODS:
        raise ValueError(f"psf_radii must be one of {PSF_RADII_METHODS}, not {method!r}")
    flux = np.clip(np.asarray(psf, np.float64), 0, None)
    fractions = np.asarray(fractions, float)
    if method == "pixel_shells":
        c = (flux.shape[0] - 1) / 2
        yy, xx = np.mgrid[:flux.shape[0], :flux.shape[1]]
        r = np.hypot(xx - c, yy - c).ravel()
        order = np.argsort(r)
        ordered = flux.ravel()[order]
        return np.interp(fractions, np.cumsum(ordered) / ordered.sum(), r[order])
    grid = np.arange(_APERTURE_STEP_PX, (flux.shape[0] - 1) / 2 + 1e-9, _APERTURE_STEP_PX)
    radii = np.interp(fractions, _curve_of_growth(flux, grid), grid)
    # one secant step on the exact curve about each first guess (the grid's linear interpolation is off by
    # up to ~1% of the radius where the curve bends)
    low, high = _curve_of_growth(flux, radii - 0.01), _curve_of_growth(flux, radii + 0.01)
    return radii - 0.01 + 0.02 * (fractions - low) / np.maximum(high - low, 1e-12)


def _curve_of_growth(flux: np.ndarray, radii) -> np.ndarray:
    """The share of ``flux``'s sum within circles of ``radii`` (pixels) about its centre pixel (exact overlap)."""
    from photutils.aperture import CircularAperture, aperture_photometry

    c = (flux.shape[0] - 1) / 2
    table = aperture_photometry(flux, [CircularAperture((c, c), float(r)) for r in radii], method="exact")
    return np.array([table[f"aperture_sum_{i}"][0] for i in range(len(radii))]) / flux.sum()


def psf_fwhms(psf, pixel_scale_arcsec: float) -> np.ndarray:
    """(F,) :func:`galsurvey.psf_image.psf_fwhm_arcsec` of one PSF image (P, P) (F = 1) or of each of (F, P, P)."""
    return np.array([psf_fwhm_arcsec(p, pixel_scale_arcsec) for p in _stacked(psf)])


def psf_table(psf, pixel_scale_arcsec: float, psf_radii: str = PSF_RADII, fwhm_arcsec=None
              ) -> tuple[np.ndarray, np.ndarray]:
    """What the conditions need of each PSF, computed once: its FWHM and its part of the condition vector.

    Parameters
    ----------
    psf : (P, P) or (F, P, P) float array
        One PSF image, or one per field, each centred on its middle pixel.
    pixel_scale_arcsec : float
    psf_radii : {"apertures", "pixel_shells"}
        How r50 and r90 are measured (:func:`enclosed_radii`): as the model's card says.
    fwhm_arcsec : (F,) float array, optional
        The PSFs' :func:`psf_fwhms`, where already known.

    Returns
    -------
    fwhm_arcsec : (F,) float array
        :func:`galsurvey.psf_image.psf_fwhm_arcsec` of each PSF (F = 1 for one PSF).
    features : (F, 3) float32 array
        Entries 1-3 of the condition vector of each PSF.
    """
    psfs = _stacked(psf)
    fwhm = psf_fwhms(psfs, pixel_scale_arcsec) if fwhm_arcsec is None else np.asarray(fwhm_arcsec, float)
    features = np.zeros((len(psfs), N_CONDITIONS - 1), np.float32)
    for k, p in enumerate(psfs):
        r50, r90 = enclosed_radii(p, (0.5, 0.9), psf_radii)
        features[k] = np.log(fwhm[k] / pixel_scale_arcsec / 3.0), np.log(r50 / 3.0), np.log(r90 / r50)
    return fwhm, features


def _stacked(psf) -> np.ndarray:
    return np.asarray(psf, dtype=np.float64).reshape(-1, *np.shape(psf)[-2:])


def stamp_vectors(background_rms, features, psf_index=None) -> np.ndarray:
    """(N, N_CONDITIONS) float32 condition vectors from the stamps' rms and their PSFs' features.

    Parameters
    ----------
    background_rms : (N,) float array, e-/s
        Each stamp's background rms per pixel (non-finite: the median of the finite ones).
    features : (F, 3) float array
        The ``features`` of :func:`psf_table`.
    psf_index : (N,) int array, optional
        Each stamp's row of ``features`` (default: the first, for one PSF).
    """
    rms = np.asarray(background_rms, dtype=np.float64)
    finite = np.isfinite(rms) & (rms > 0)
    fill = np.median(rms[finite]) if finite.any() else ASINH_SCALE
    rms = np.where(finite, rms, fill)
    index = np.zeros(len(rms), np.int64) if psf_index is None else np.asarray(psf_index, dtype=np.int64)
    return np.column_stack([np.log(rms / ASINH_SCALE), np.asarray(features)[index]]).astype(np.float32)


def condition_vectors(background_rms, psf, pixel_scale_arcsec: float, psf_index=None,
                      psf_radii: str = PSF_RADII) -> np.ndarray:
    """(N, N_CONDITIONS) float32 condition vectors of N stamps.

    Parameters
    ----------
    background_rms : (N,) float array, e-/s
        Each stamp's background rms per pixel (non-finite: the median of the finite ones).
    psf : (P, P) or (F, P, P) float array
        The PSF of all stamps, or one per field.
    pixel_scale_arcsec : float
    psf_index : (N,) int array, optional
        Each stamp's PSF along ``psf``'s first axis (with a (F, P, P) ``psf``).
    psf_radii : {"apertures", "pixel_shells"}
        How the PSF's r50 and r90 are measured (:func:`psf_table`).

    Returns
    -------
    (N, 4) float32 array
    """
    return stamp_vectors(background_rms, psf_table(psf, pixel_scale_arcsec, psf_radii)[1], psf_index)


def bin_index(values, edges) -> np.ndarray:
    """(N,) index of the bin of each value among increasing ``edges`` (K + 1 for K bins); values beyond the
    edges go to the outermost bins."""
    edges = np.asarray(edges, float)
    return np.clip(np.searchsorted(edges, np.asarray(values, float), side="right") - 1, 0, len(edges) - 2)


def signal_magnitude(mag, background_rms) -> np.ndarray:
    """A stamp's (predicted) magnitude against its noise, ``mag + 2.5 log10(background_rms)``: it falls by
    one where the flux over the noise rms rises 2.5×. The third axis of the error calibration: on every
    instrument and at every depth, a faint galaxy has a large value, a bright one a small value.

    Parameters
    ----------
    mag : (N,) float array
        AB magnitudes (non-finite ones count as faint).
    background_rms : (N,) float array, e-/s per pixel
    """
    mag = np.nan_to_num(np.asarray(mag, float), nan=99.0, posinf=99.0, neginf=-99.0)
    return mag + 2.5 * np.log10(np.clip(np.nan_to_num(np.asarray(background_rms, float)), 1e-12, None))


def centred_mask_share(unusable, re_px) -> np.ndarray | None:
    """The share of unusable pixels near each stamp's galaxy (:func:`~galsurvey.io.cutouts.mask_share`, within
    3 re + 5 px) about the stamp's centre pixel, where cutouts put their source: the fourth axis of the error
    calibration.

    Parameters
    ----------
    unusable : (N, S, S) bool array or None
        Masked or non-finite pixels (None: not known, no share).
    re_px : (N,) float array
        The (predicted) semi-major half-light radii, pixels.
    """
    re_px = np.asarray(re_px, float)
    if unusable is None:
        return None
    centre = np.full(len(re_px), float(unusable.shape[-1] // 2))
    return mask_share(unusable, centre, centre, re_px)


def mask_share_group(share, groups=SHARE_GROUPS) -> np.ndarray:
    """The masking group of the error calibration for each :func:`centred_mask_share` (``share_group``'s index
    into ``groups``), a non-finite share counting as 0: the same in the calibration and in prediction.

    Parameters
    ----------
    share : (N,) float array
    groups : sequence of float
        The card's ``mask_share_groups`` (default :data:`~galsurvey.io.cutouts.SHARE_GROUPS`).
    """
    return share_group(np.nan_to_num(np.asarray(share, float), nan=0.0), groups)


def condition_cells(background_rms, psf_fwhm_arcsec, rms_edges, fwhm_edges) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the calibration cell of each stamp along the rms and FWHM axes (values beyond the edges
    go to the outermost cells).

    Parameters
    ----------
    background_rms, psf_fwhm_arcsec : (N,) float arrays
    rms_edges, fwhm_edges : sequences of float
        Increasing cell edges (K + 1 for K cells).

    Returns
    -------
    (N,) int array, (N,) int array
    """
    return bin_index(background_rms, rms_edges), bin_index(psf_fwhm_arcsec, fwhm_edges)


def cell_sigma_scale(cells: dict, background_rms, psf_fwhm_arcsec, predicted_mag=None, share=None) -> dict:
    """Each stamp's error factors from a model card's ``sigma_scale_cells``.

    Parameters
    ----------
    cells : dict
        ``background_rms_edges``, ``psf_fwhm_arcsec_edges`` and ``scales`` (parameter name -> K×L table);
        cards since the signal axis also ``signal_edges`` and ``signal_scales`` (parameter name -> M
        factors along :func:`signal_magnitude`), and since the masking axis ``mask_share_groups``,
        ``mask_scales`` (parameter name -> M×G factors: per signal bin, over the groups of
        :func:`centred_mask_share`) and ``mask_unknown_scales`` (-> M factors, for stamps whose masking is
        not known), which multiply the cell's.
    background_rms, psf_fwhm_arcsec : (N,) float arrays
        The stamps' conditions (a non-finite rms goes to the lowest cell).
    predicted_mag : (N,) float array, optional
        The model's magnitudes of the stamps, for the signal axis (required where the card has one).
    share : (N,) float array, optional
        :func:`centred_mask_share` of the stamps, for the masking axis (a non-finite share counts as 0;
        None: the masking is not known, the mix of the validation stamps').

    Returns
    -------
    dict of parameter name -> (N,) float array
    """
    rms = np.nan_to_num(np.asarray(background_rms, float), nan=0.0)
    fwhm = np.broadcast_to(np.asarray(psf_fwhm_arcsec, float), rms.shape)
    a, b = condition_cells(rms, fwhm, cells["background_rms_edges"], cells["psf_fwhm_arcsec_edges"])
    scales = {p: np.asarray(table)[a, b] for p, table in cells["scales"].items()}
    if "signal_edges" in cells:
        if predicted_mag is None:
            raise ValueError("this calibration has a signal axis: give the predicted magnitudes")
        k = bin_index(signal_magnitude(predicted_mag, rms), cells["signal_edges"])
        scales = {p: v * np.asarray(cells["signal_scales"][p])[k] for p, v in scales.items()}
        if "mask_scales" in cells and share is None:
            scales = {p: v * np.asarray(cells["mask_unknown_scales"][p])[k] for p, v in scales.items()}
        elif "mask_scales" in cells:
            g = mask_share_group(share, cells["mask_share_groups"])
            scales = {p: v * np.asarray(cells["mask_scales"][p])[k, g] for p, v in scales.items()}
    return scales
