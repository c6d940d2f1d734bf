"""``galsurvey measure``: CNN parameters (and optionally the classical fits) of a set of stamps.

Inputs: a Zarr stamp store, the cutouts.zarr of a ``galsurvey run`` (stamps in object_id
order), a FITS cube (N, S, S) or a single 2-D FITS stamp. Output: one Parquet row per
stamp with the columns of both galaxy models, each with its error: the single-Sérsic
``cnn_*`` and ``cnn_chi2nu`` (the model-consistency check), the bulge + disk ``cnn_bt``,
``cnn_bulge_*``, ``cnn_disk_*``, ``cnn_total_re``, and the class (``class``, ``p_star``,
``p_sersic``, ``p_bulge_disk``) that says which to trust; stars get no galaxy parameters.
With ``baseline`` the ``fit_*`` twins of both models and the fits' own choice between them
(``fit_delta_bic``, ``fit_class``). Units are in the Parquet field metadata; timings and
provenance in the file metadata.
"""

from __future__ import annotations

import dataclasses
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .conventions import CLASSES, SERSIC_PARAMETERS, mag_to_flux
from .errors import InputError
from .io.outputs import atomic_output
from .io.tables import Column, write_table

__all__ = ["BULGE_DISK_COLUMNS", "CNN_FLAGS", "NO_GALAXY", "MeasureResult", "StampInput", "cnn_measure", "fit_columns",
           "galaxy_rows", "measure", "measure_schema", "read_stamp_input"]

#: Bits of ``cnn_flags``.
CNN_FLAGS = {
    1: "stamp has non-finite pixels (set to 0 for the CNN, left out of cnn_chi2nu)",
    2: "stamp has no finite pixel: no CNN parameters",
    4: "classified as a star (class = star): no galaxy parameters, no classical fit",
}
FLAG_NAN_PIXELS, FLAG_EMPTY, FLAG_STAR = 1, 2, 4
#: ``cnn_flags`` bits of the stamps that get no galaxy parameters and no classical fit.
NO_GALAXY = FLAG_EMPTY | FLAG_STAR


def galaxy_rows(cnn_flags) -> np.ndarray:
    """Indices of the stamps with galaxy parameters (not empty, not classified as stars): the ones fitted."""
    return np.flatnonzero((np.asarray(cnn_flags) & NO_GALAXY) == 0)

#: A bulge + disk fit is preferred over the single Sérsic (``fit_class``) when it lowers the BIC by more.
DELTA_BIC_BULGE_DISK = 10.0

_UNITS = dict(zip(SERSIC_PARAMETERS, ("mag(AB)", "arcsec", "", "", "deg"), strict=True))
_WHAT = {"mag": "total magnitude", "re": "semi-major half-light radius", "n": "Sérsic index",
         "q": "axis ratio b/a", "pa": "position angle from +y, counter-clockwise"}


def _method_columns(prefix: str, who: str) -> list[Column]:
    cols = []
    for p in _UNITS:
        cols.append(Column(f"{prefix}_{p}", _UNITS[p], f"{who}: {_WHAT[p]}"))
        cols.append(Column(f"{prefix}_{p}_err", _UNITS[p], f"{who}: 1-sigma uncertainty of {prefix}_{p}"))
    cols.append(Column(f"{prefix}_chi2nu", "", f"{who}: reduced chi² of the PSF-convolved model against the stamp"))
    return cols


_BULGE_DISK = (
    ("bd_mag", "mag(AB)", "total magnitude of the bulge + disk model"),
    ("bt", "", "bulge-to-total flux ratio B/T"),
    ("bulge_mag", "mag(AB)", "bulge magnitude (inf where B/T = 0)"),
    ("bulge_re", "arcsec", "bulge semi-major half-light radius"),
    ("bulge_n", "", "bulge Sérsic index (the bulge is the component with n > 1)"),
    ("bulge_q", "", "bulge axis ratio b/a"),
    ("disk_mag", "mag(AB)", "disk magnitude (inf where B/T = 1)"),
    ("disk_re", "arcsec", "disk (n = 1) semi-major half-light radius"),
    ("disk_q", "", "disk axis ratio b/a"),
    ("disk_pa", "deg", "disk position angle from +y, counter-clockwise"),
    ("total_re", "arcsec", "semi-major half-light radius of the summed light, in ellipses of the disk's q and PA"),
)
#: The bulge + disk parameters of a ``measure`` table or catalog (each also with ``_err``), without prefix.
BULGE_DISK_COLUMNS = tuple(name for name, _, _ in _BULGE_DISK)


def _bulge_disk_columns(prefix: str, who: str) -> list[Column]:
    cols = []
    for name, unit, what in _BULGE_DISK:
        cols.append(Column(f"{prefix}_{name}", unit, f"{who}: {what}"))
        cols.append(Column(f"{prefix}_{name}_err", unit, f"{who}: 1-sigma uncertainty of {prefix}_{name}"))
    return cols


def measure_schema(baseline: bool) -> list[Column]:
    """Columns of a ``measure`` table."""
    flags = "; ".join(f"{bit} = {text}" for bit, text in CNN_FLAGS.items())
    cols = [Column("stamp_index", "", "index of the stamp in the input"), *_method_columns("cnn", "CNN"),
            *_bulge_disk_columns("cnn", "bulge + disk CNN"),
            Column("class", "", "CNN classification: star, sersic (one component) or bulge_disk; says which "
                   "model's columns to trust"),
            *[Column(f"p_{c}", "", f"CNN probability that the source is {c} (the three sum to 1)") for c in CLASSES],
            Column("cnn_flags", "", f"bit flags: {flags}")]
    if baseline:
        cols += [*_method_columns("fit", "classical Sérsic fit (pyimfit)"),
                 Column("fit_status", "", "converged, hit_bound, failed or timed_out"),
                 Column("fit_time_s", "s", "wall time of this fit on one core"),
                 *_bulge_disk_columns("fit", "classical bulge + disk fit (pyimfit)"),
                 Column("fit_bd_chi2nu", "", "classical bulge + disk fit: reduced chi²"),
                 Column("fit_bd_status", "", "bulge + disk fit: converged, hit_bound, failed or timed_out"),
                 Column("fit_bd_time_s", "s", "wall time of the bulge + disk fit on one core"),
                 Column("fit_delta_bic", "", "BIC of the Sérsic fit minus BIC of the bulge + disk fit "
                        "(> 0 favours bulge + disk)"),
                 Column("fit_class", "", f"the fits' choice: bulge_disk where fit_delta_bic > "
                        f"{DELTA_BIC_BULGE_DISK:g}, else sersic")]
    return cols


@dataclass(frozen=True)
class StampInput:
    """Stamps to measure and what is known about them."""

    images: object  # (N, S, S) array-like (a zarr array reads lazily)
    pixel_scale_arcsec: float
    zero_point: float
    psf: np.ndarray
    background_rms: np.ndarray  # (N,)
    exposure_time_s: float | None
    source: str
    masks: np.ndarray | None = None  # (N, S, S) bool, True = left out of cnn_chi2nu (e.g. neighbours)

    def head(self, n: int) -> StampInput:
        """The first ``n`` stamps."""
        return dataclasses.replace(self, images=self.images[:n], background_rms=self.background_rms[:n],
                                   masks=None if self.masks is None else self.masks[:n])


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


def read_stamp_input(path, *, psf_path=None, pixel_scale_arcsec=None, zero_point=None) -> StampInput:
    """Open the input of ``measure``: a stamp store, a FITS cube or a 2-D FITS stamp.

    Raises
    ------
    InputError
        For unreadable files, wrong dimensions, missing pixel scale or zero point, bad PSF.
    """
    from .io.fits import read_psf_image

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path} does not exist")
    psf = read_psf_image(psf_path) if psf_path is not None else None
    if path.is_dir():
        from .cutouts import is_cutout_store

        if is_cutout_store(path):
            return _read_cutouts(path, psf)
        from .io.stamps import open_stamps

        stamps = open_stamps(path)
        noise = stamps.attrs.get("noise", {})
        n = len(stamps)
        rms = np.full(n, float(noise["background_rms"])) if "background_rms" in noise else None
        return StampInput(stamps.images, pixel_scale_arcsec or stamps.pixel_scale_arcsec,
                          zero_point if zero_point is not None else stamps.zero_point_ab,
                          psf if psf is not None else stamps.psf,
                          rms if rms is not None else _estimate_rms(np.asarray(stamps.images[:])),
                          noise.get("exposure_time_s"), str(path))
    return _read_fits_stamps(path, psf, pixel_scale_arcsec, zero_point)


def _read_cutouts(path: Path, psf) -> StampInput:
    """The cutouts of a ``galsurvey run`` (in object_id order), as the CNN saw them: masked pixels noise-filled."""
    from .cutouts import fill_masked, open_cutouts

    store = open_cutouts(path)
    cutouts, ids = store.read()
    attrs = store.attrs
    psf = psf if psf is not None else np.asarray(store.group["psf"][...])
    return StampInput(fill_masked(cutouts, ids), float(attrs["pixel_scale_arcsec"]), float(attrs["zero_point_ab"]),
                      psf, cutouts.background_rms, attrs.get("exposure_time_s"), str(path), masks=cutouts.masks != 0)


def _read_fits_stamps(path: Path, psf, pixel_scale_arcsec, zero_point) -> StampInput:
    from astropy.io import fits
    from astropy.wcs import WCS
    from astropy.wcs.utils import proj_plane_pixel_scales

    try:
        with fits.open(path, memmap=False) as hdul:
            hdu = next((h for h in hdul if h.data is not None), None)
            if hdu is None:
                raise InputError(f"{path} has no image data; give a FITS cube (N, 128, 128) or a 2-D stamp")
            data = np.asarray(hdu.data, dtype=np.float32)
            header = hdu.header
    except InputError:
        raise
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{path} is not a readable FITS file ({exc})") from None
    if data.ndim == 2:
        data = data[None]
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
        raise InputError(f"{path} has neither PIXSCALE nor a celestial WCS; give --pixel-scale")
    if zero_point is None:
        for key in ("PHOTZP", "MAGZERO", "MAGZPT"):
            if key in header:
                zero_point = float(header[key])
                break
    if zero_point is None:
        raise InputError(f"{path} has no PHOTZP or MAGZERO in its header; give --zeropoint")
    if psf is None:
        from .config import Instrument
        from .sim.psf import build_psf

        inst = Instrument()
        if not np.isclose(pixel_scale_arcsec, inst.pixel_scale_arcsec, rtol=1e-3):
            raise InputError(f"{path} has {pixel_scale_arcsec}″ pixels and no --psf was given; the default "
                             f"F160W PSF is for {inst.pixel_scale_arcsec}″ pixels")
        psf = build_psf(inst).image
    exptime = float(header["EXPTIME"]) if "EXPTIME" in header else None
    return StampInput(data, pixel_scale_arcsec, zero_point, psf, _estimate_rms(data), exptime, str(path))


@dataclass(frozen=True)
class MeasureResult:
    """What ``measure`` wrote and how long each method took (wall, seconds)."""

    path: Path
    n_stamps: int
    cnn_seconds: float
    fit_seconds: float | None


def cnn_measure(models, stamps: StampInput, *, batch_size: int = 1024) -> tuple[dict, float]:
    """Both CNNs' parameters and errors, the class, flags and cnn_chi2nu of every stamp, in batches; and the
    wall time. ``models`` is a :class:`~galsurvey.nets.predict.ModelSet`."""
    from .moments import weighted_centroids
    from .nets.render import chi2nu, render_sersic

    n = stamps.images.shape[0]
    columns: dict[str, list] = {}
    t0 = time.perf_counter()
    for i in range(0, n, batch_size):
        images = np.asarray(stamps.images[i:i + batch_size], dtype=np.float32)
        pred = models.predict(images, pixel_scale_arcsec=stamps.pixel_scale_arcsec, batch_size=batch_size)
        s = images.shape[-1]
        # The CNN does not predict the centre: the model sits at the light's weighted centroid.
        x, y = weighted_centroids(images)
        rendered = render_sersic(x=x, y=y,
                                 flux=mag_to_flux(pred["mag"], stamps.zero_point),
                                 re_px=pred["re"] / stamps.pixel_scale_arcsec, n=pred["n"], q=pred["q"],
                                 pa_deg=pred["pa"], psf=stamps.psf, size=s)
        chi2 = chi2nu(images, rendered, background_rms=stamps.background_rms[i:i + batch_size],
                      exposure_time_s=stamps.exposure_time_s,
                      mask=None if stamps.masks is None else stamps.masks[i:i + batch_size])
        flags = (np.where(pred["nan_fraction"] > 0, FLAG_NAN_PIXELS, 0)
                 | np.where(pred["nan_fraction"] >= 1, FLAG_EMPTY, 0) | np.where(pred["class"] == "star", FLAG_STAR, 0))
        no_galaxy = (flags & NO_GALAXY) != 0
        pred["chi2nu"] = chi2
        for key in (*[f"{p}{e}" for p in _UNITS for e in ("", "_err")], "chi2nu",
                    *[f"{p}{e}" for p in BULGE_DISK_COLUMNS for e in ("", "_err")]):
            columns.setdefault(f"cnn_{key}", []).append(np.where(no_galaxy, np.nan, pred[key]))
        unusable = (flags & FLAG_EMPTY) != 0
        columns.setdefault("class", []).append(np.where(unusable, None, pred["class"]))
        for c in CLASSES:
            columns.setdefault(f"p_{c}", []).append(np.where(unusable, np.nan, pred[f"p_{c}"]))
        columns.setdefault("cnn_flags", []).append(flags.astype(np.int32))
    seconds = time.perf_counter() - t0
    if n == 0:
        return {c.name: np.zeros(0, object if c.name == "class" else np.int32 if c.name == "cnn_flags" else float)
                for c in measure_schema(baseline=False) if c.name != "stamp_index"}, seconds
    return {k: np.concatenate(v) for k, v in columns.items()}, seconds


def measure(stamps_path, out_path, *, baseline: bool = False, psf_path=None, pixel_scale_arcsec=None,
            zero_point=None, model_dir=None, bd_model_dir=None, fit_init: str = "moments", first: int | None = None,
            fit_time_limit_s: float | None = 60.0, workers: int | None = None, overwrite: bool = False,
            progress: bool = True) -> MeasureResult:
    """Measure every stamp of ``stamps_path`` (or its ``first`` ones) with both CNNs (and the classical fits)
    into ``out_path``. A classical fit longer than ``fit_time_limit_s`` (None: no limit) is stopped
    and reported ``timed_out``.

    Raises
    ------
    InputError
        For bad inputs, or stamps the models were not trained for (size, pixel scale).
    """
    if fit_init not in ("moments", "cnn"):
        raise InputError(f"--fit-init must be moments or cnn, got {fit_init!r}")
    if first is not None and first < 1:
        raise InputError(f"--first must be a positive number of stamps, got {first}")
    if fit_time_limit_s is not None and not fit_time_limit_s > 0:
        raise InputError(f"--fit-time-limit must be a positive number of seconds, got {fit_time_limit_s}")
    with atomic_output(out_path, overwrite=overwrite) as tmp:  # claims the output before any work
        return _measure_into(tmp, Path(out_path), stamps_path, baseline=baseline, psf_path=psf_path,
                             pixel_scale_arcsec=pixel_scale_arcsec, zero_point=zero_point, model_dir=model_dir,
                             bd_model_dir=bd_model_dir, fit_init=fit_init, first=first,
                             fit_time_limit_s=fit_time_limit_s, workers=workers, progress=progress)


def _fit_starts(columns: dict, model: str, rows) -> list:
    """Starting values of the classical fits of the stamps ``rows`` from the CNN's columns (None where the CNN
    gave none)."""
    starts = []
    for i in rows:
        if model == "sersic":
            start = {"x": 64.0, "y": 64.0, **{p: float(columns[f"cnn_{p}"][i]) for p in _UNITS}}
        else:
            start = {"x": 64.0, "y": 64.0, "mag": float(columns["cnn_bd_mag"][i]),
                     "bulge_pa": float(columns["cnn_disk_pa"][i]),
                     **{k: float(columns[f"cnn_{k}"][i]) for k in ("bt", "bulge_re", "bulge_n", "bulge_q", "disk_re",
                                                                  "disk_q", "disk_pa")}}
        starts.append(start if np.isfinite(list(start.values())).all() else None)
    return starts


def fit_columns(fits_sersic: list[dict], fits_bd: list[dict], n: int, rows) -> dict:
    """The ``fit_*`` columns of ``n`` stamps from the fits of the stamps ``rows`` (null for the others)."""
    def spread(values, dtype=float):
        column = np.full(n, np.nan if dtype is float else None, dtype=dtype)
        column[rows] = values
        return column

    sersic = {f"fit_{key}": key for key in [f"{p}{e}" for p in _UNITS for e in ("", "_err")] + ["chi2nu", "time_s"]}
    bd = {f"fit_{p}{e}": ("mag" if p == "bd_mag" else p) + e for p in BULGE_DISK_COLUMNS for e in ("", "_err")}
    bd.update({"fit_bd_chi2nu": "chi2nu", "fit_bd_time_s": "time_s"})
    cols = {column: spread([f[key] for f in fits]) for names, fits in ((sersic, fits_sersic), (bd, fits_bd))
            for column, key in names.items()}
    cols["fit_status"] = spread([f["status"] for f in fits_sersic], object)
    cols["fit_bd_status"] = spread([f["status"] for f in fits_bd], object)
    delta = np.array([fs["bic"] - fb["bic"] for fs, fb in zip(fits_sersic, fits_bd, strict=True)], dtype=float)
    cols["fit_delta_bic"] = spread(delta)
    cols["fit_class"] = spread(np.where(np.isfinite(delta), np.where(delta > DELTA_BIC_BULGE_DISK, "bulge_disk",
                                                                     "sersic"), None), object)
    return cols


def _measure_into(tmp: Path, out_path: Path, stamps_path, *, baseline, psf_path, pixel_scale_arcsec, zero_point,
                  model_dir, bd_model_dir, fit_init, first, fit_time_limit_s, workers, progress) -> MeasureResult:
    from .fit.sersic import fit_stamps
    from .nets.device import set_threads
    from .nets.predict import ModelSet

    stamps = read_stamp_input(stamps_path, psf_path=psf_path, pixel_scale_arcsec=pixel_scale_arcsec,
                              zero_point=zero_point)
    if first is not None:
        stamps = stamps.head(first)
    models = ModelSet.load(model_dir, bd_model_dir)
    models.check_stamps(tuple(stamps.images.shape), stamps.pixel_scale_arcsec)
    set_threads(workers or 0)
    columns, cnn_seconds = cnn_measure(models, stamps)
    n = stamps.images.shape[0]
    columns["stamp_index"] = np.arange(n)
    fit_seconds = None
    if baseline:
        # Stars (by the CNN's class) and empty stamps are kept out of the galaxy fits.
        rows = galaxy_rows(columns["cnn_flags"])
        images = np.asarray(stamps.images[:])[rows]
        t0 = time.perf_counter()
        fits = {}
        for model in ("sersic", "bulge_disk"):
            starts = _fit_starts(columns, model, rows) if fit_init == "cnn" else None
            fits[model] = fit_stamps(images, psf=stamps.psf, background_rms=stamps.background_rms[rows],
                                     zero_point=stamps.zero_point, pixel_scale_arcsec=stamps.pixel_scale_arcsec,
                                     exposure_time_s=stamps.exposure_time_s, starts=starts, workers=workers,
                                     progress=progress, model=model, time_limit_s=fit_time_limit_s)
        fit_seconds = time.perf_counter() - t0
        columns.update(fit_columns(fits["sersic"], fits["bulge_disk"], n, rows))
    cards = models.cards
    meta = {"galsurvey_version": __version__, "input": stamps.source, "n_stamps": n,
            "model": cards["sersic"]["name"], "model_sha256": cards["sersic"]["sha256"],
            "bd_model": cards["bulge_disk"]["name"], "bd_model_sha256": cards["bulge_disk"]["sha256"],
            "cnn_seconds": cnn_seconds, "cnn_seconds_per_stamp": cnn_seconds / max(n, 1),
            "fit_seconds": fit_seconds,
            "fit_seconds_per_stamp": None if fit_seconds is None else fit_seconds / max(len(rows), 1),
            "fit_init": fit_init if baseline else None, "fit_time_limit_s": fit_time_limit_s if baseline else None,
            "workers": workers or len(os.sched_getaffinity(0)),
            "pixel_scale_arcsec": stamps.pixel_scale_arcsec, "zero_point": stamps.zero_point}
    write_table(columns, tmp, schema=measure_schema(baseline), metadata=meta)
    return MeasureResult(out_path, n, cnn_seconds, fit_seconds)
