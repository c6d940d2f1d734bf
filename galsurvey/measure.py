"""``galsurvey measure``: CNN parameters (and optionally the classical fits) of a set of stamps.

Inputs: a Zarr stamp store, the cutouts.zarr of a ``galsurvey run`` (stamps in object_id
order), a FITS cube (N, S, S) or a single 2-D FITS stamp. Output: one Parquet row per
stamp with the columns of both galaxy models, each with its error: the single-Sérsic
``cnn_*`` and ``cnn_chi2nu`` (the model-consistency check), the bulge + disk ``cnn_bt``,
``cnn_bulge_*``, ``cnn_disk_*``, ``cnn_total_re``, and the class (``class``, ``p_star``,
``p_sersic``, ``p_bulge_disk``) that says which to trust; stars get no galaxy parameters.
With ``refine`` the ``ref_*`` columns: the single-Sérsic answer refined by a batched model fit
started from the CNN (:mod:`galsurvey.refine`). With ``baseline`` the ``fit_*`` twins of both
models and the fits' own choice between them (``fit_delta_bic``, ``fit_class``). Units are in
the Parquet field metadata; timings and provenance in the file metadata.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .cluster import local_workers
from .config import BULGE_DISK_CHOICES, PipelineConfig
from .detect.noise import stamps_noise_ratio
from .errors import InputError
from .fit.batch import fit_stamps
from .fit.dispatch import fit_columns, fit_starts
from .infer import infer
from .io.catalog import galaxy_rows, measure_schema
from .io.outputs import atomic_output
from .io.stamp_inputs import StampInput, read_stamp_input
from .io.tables import write_table
from .nets.device import set_threads
from .nets.predict import ModelSet
from .refine import RefineSettings

__all__ = ["MeasureResult", "fit_rows", "measure"]


@dataclass(frozen=True)
class MeasureResult:
    """What ``measure`` wrote and how long each method took (wall, seconds)."""

    path: Path
    n_stamps: int
    cnn_seconds: float
    fit_seconds: float | None
    refine_seconds: float | None = None
    disagreement: dict = field(default_factory=dict)
    """:attr:`Inference.disagreement <galsurvey.infer.Inference.disagreement>`: per PSF judged, how often the
    refined fits disagreed with the CNN and whether its stamps were flagged for it."""
    noise_correlation: dict = field(default_factory=dict)
    """:func:`~galsurvey.nets.domain.noise_correlation` of the stamps: their smoothed-noise ratio beside the
    training noise's, and a warning where the noise is correlated differently."""


def fit_rows(stamps: StampInput, rows, images, *, model: str, starts=None, masks=None, workers: int | None = None,
             progress: bool = False, time_limit_s: float | None = None) -> list[dict]:
    """Classical fits of the stamps ``rows`` of ``stamps``, each with its PSF (one, or its field's), in row order.

    Parameters
    ----------
    stamps : StampInput
    rows : (M,) int array
        The stamps to fit.
    images : (M, S, S) array
        Their images.
    model : {"sersic", "bulge_disk"}
    starts, masks : list of M, optional
        Start dicts and (S, S) bool masks (True = left out), as :func:`~galsurvey.fit.batch.fit_stamps` takes them.
    workers, progress, time_limit_s
        As :func:`~galsurvey.fit.batch.fit_stamps`.
    """
    fits = [None] * len(rows)
    exposures = stamps.exposure_times(rows)
    per_stamp = exposures is not None and np.ndim(exposures) > 0
    for psf, group in stamps.psf_groups(rows):
        # One fit_stamps call per PSF and exposure time (a cutout set's field has one of each).
        for t in np.unique(exposures[group]) if per_stamp else [exposures]:
            k = group[exposures[group] == t] if per_stamp else group
            results = fit_stamps(images[k], psf=psf, background_rms=stamps.background_rms[rows][k],
                                 zero_point=stamps.zero_point, pixel_scale_arcsec=stamps.pixel_scale_arcsec,
                                 exposure_time_s=None if t is None else float(t),
                                 starts=None if starts is None else [starts[j] for j in k],
                                 masks=None if masks is None else [masks[j] for j in k], workers=workers,
                                 progress=progress, model=model, time_limit_s=time_limit_s)
            for j, result in zip(k, results, strict=True):
                fits[j] = result
    return fits


def measure(stamps_path, out_path, *, baseline: bool = False, psf_path=None, pixel_scale_arcsec=None,
            zero_point=None, background_rms: float | None = None, config: PipelineConfig | None = None,
            model_dir=None, bd_model_dir=None,
            fit_init: str = "moments", first: int | None = None, fit_time_limit_s: float | None = 60.0,
            force_domain: bool = False, workers: int | None = None, overwrite: bool = False,
            progress: bool = True, refine: bool = True, refine_prior: bool = True,
            refine_bulge_disk: str = "classified", neighbour_margin_px: float | None = None) -> MeasureResult:
    """Measure every stamp of ``stamps_path`` (or its ``first`` ones) with both CNNs (and the classical fits)
    into the Parquet table ``out_path``.

    Parameters
    ----------
    stamps_path : path-like
        A stamp store, the cutouts.zarr of a run, a FITS cube or a 2-D FITS stamp.
    out_path : path-like
        The Parquet table to write (whole or not at all).
    baseline : bool
        Also run both classical fits (the ``fit_*`` columns).
    psf_path, pixel_scale_arcsec, zero_point, background_rms
        Override what the input says (see :func:`~galsurvey.io.stamp_inputs.read_stamp_input`); without a
        background rms from the store, a noise-map extension or ``background_rms``, each stamp's is estimated
        from its source-free outer pixels.
    config : PipelineConfig, optional
        Its instrument gives the PSF of FITS input without ``psf_path``, its detection the kernel of the noise
        correlation's check (:func:`~galsurvey.nets.domain.noise_correlation`) (default: built-in).
    model_dir, bd_model_dir : path-like, optional
        A one-pass survey model (``bd_model_dir`` None), or single-Sérsic and bulge + disk model directories
        (directories or shipped model names; default: the shipped ``sersic`` and ``bulge_disk``).
    fit_init : {"moments", "cnn"}
        Starting values of the classical fits.
    first : int, optional
        Measure only the first ``first`` stamps.
    fit_time_limit_s : float or None
        A classical fit longer than this is stopped and reported ``timed_out`` (None: no limit).
    force_domain : bool
        Measure stamps wholly outside the models' training domain (PSF, noise) instead of refusing them;
        they are flagged either way.
    workers : int, optional
        Processes for the fits and threads for the CNN (default: all cores).
    overwrite : bool
        Replace an existing ``out_path`` once the new one is complete.
    progress : bool
        Show the fits' progress.
    refine : bool
        Refine each galaxy's single-Sérsic answer by a model fit started from the CNN (default; the ``ref_*``
        columns).
    refine_prior : bool
        Use the CNN's estimate and σ as the refinement's Gaussian prior (False: the start only).
    refine_bulge_disk : {"classified", "all", "none"}
        Which refined galaxies are also refined with a bulge + disk model (:attr:`RefineSettings.bulge_disk`).
    neighbour_margin_px : float, optional
        Pixels about the masked neighbours of pipeline cutouts that the refined fits also leave out
        (:attr:`RefineSettings.neighbour_margin_px`; default: its default).

    Raises
    ------
    InputError
        For bad inputs, or stamps the models were not trained for (size, pixel scale; PSF or noise far outside
        their training domain, unless ``force_domain``).
    """
    if fit_init not in ("moments", "cnn"):
        raise InputError(f"fit_init must be moments or cnn, got {fit_init!r}", arguments=("fit_init",))
    if first is not None and first < 1:
        raise InputError(f"first must be a positive number of stamps, got {first}", arguments=("first",))
    if fit_time_limit_s is not None and not fit_time_limit_s > 0:
        raise InputError(f"fit_time_limit_s must be a positive number of seconds, got {fit_time_limit_s}",
                         arguments=("fit_time_limit_s",))
    if refine_bulge_disk not in BULGE_DISK_CHOICES:
        raise InputError(f"refine_bulge_disk must be one of {', '.join(BULGE_DISK_CHOICES)}, got "
                         f"{refine_bulge_disk!r}", arguments=("refine_bulge_disk",))
    if neighbour_margin_px is not None and not neighbour_margin_px >= 0:
        raise InputError(f"neighbour_margin_px must be a distance >= 0 in pixels, got {neighbour_margin_px}",
                         arguments=("neighbour_margin_px",))
    margin = {} if neighbour_margin_px is None else {"neighbour_margin_px": float(neighbour_margin_px)}
    refine_settings = RefineSettings(prior=refine_prior, bulge_disk=refine_bulge_disk, **margin) if refine else None
    with atomic_output(out_path, overwrite=overwrite) as tmp:  # claims the output before any work
        return _measure_into(tmp, Path(out_path), stamps_path, baseline=baseline, psf_path=psf_path,
                             pixel_scale_arcsec=pixel_scale_arcsec, zero_point=zero_point,
                             background_rms=background_rms, config=config or PipelineConfig(),
                             model_dir=model_dir, bd_model_dir=bd_model_dir, fit_init=fit_init, first=first,
                             fit_time_limit_s=fit_time_limit_s, force_domain=force_domain, workers=workers,
                             progress=progress, refine=refine_settings)


def _measure_into(tmp: Path, out_path: Path, stamps_path, *, baseline, psf_path, pixel_scale_arcsec, zero_point,
                  background_rms, config, model_dir, bd_model_dir, fit_init, first, fit_time_limit_s, force_domain,
                  workers, progress, refine) -> MeasureResult:
    stamps = read_stamp_input(stamps_path, psf_path=psf_path, pixel_scale_arcsec=pixel_scale_arcsec,
                              zero_point=zero_point, instrument=config.instrument, background_rms=background_rms)
    if first is not None:
        stamps = stamps.head(first)
    models = ModelSet.load(model_dir, bd_model_dir)
    models.check_stamps(tuple(stamps.images.shape), stamps.pixel_scale_arcsec)
    models.check_domain(stamps.psf, stamps.pixel_scale_arcsec, stamps.background_rms, force=force_domain)
    ratio, _ = stamps_noise_ratio(stamps.images, stamps.masks, config.detection)
    correlation = models.model_cards.noise_correlation(ratio, config.detection.kernel_fwhm_px)
    set_threads(workers or 0)
    inference = infer(models, stamps, refine=refine)
    columns, cnn_seconds = inference.columns, inference.seconds
    n = stamps.images.shape[0]
    columns["stamp_index"] = np.arange(n)
    columns["background_rms"] = np.asarray(stamps.background_rms, dtype=np.float64)
    fit_seconds = None
    if baseline:
        # Stars (by the CNN's class) and empty stamps are kept out of the galaxy fits.
        rows = galaxy_rows(columns["cnn_flags"])
        images = np.asarray(stamps.images[:])[rows]
        masks = None if stamps.masks is None else list(np.asarray(stamps.masks[:])[rows] != 0)
        t0 = time.perf_counter()
        fits = {}
        for model in ("sersic", "bulge_disk"):
            fits[model] = fit_rows(stamps, rows, images, model=model, masks=masks, workers=workers,
                                   progress=progress, time_limit_s=fit_time_limit_s,
                                   starts=fit_starts(columns, model, rows) if fit_init == "cnn" else None)
        fit_seconds = time.perf_counter() - t0
        columns.update(fit_columns(fits["sersic"], fits["bulge_disk"], n, rows))
    meta = {"galsurvey_version": __version__, "input": stamps.source, "n_stamps": n, **models.provenance(),
            "cnn_seconds": cnn_seconds, "cnn_seconds_per_stamp": cnn_seconds / max(n, 1),
            "fit_seconds": fit_seconds, "refine_seconds": inference.refine_seconds if refine else None,
            "refine_seconds_per_stamp": inference.refine_seconds / max(n, 1) if refine else None,
            "refine_prior": refine.prior if refine else None,
            "fit_seconds_per_stamp": None if fit_seconds is None else fit_seconds / max(len(rows), 1),
            "fit_init": fit_init if baseline else None, "fit_time_limit_s": fit_time_limit_s if baseline else None,
            "workers": local_workers(workers), "training_domain": models.domain.to_dict(),
            "pixel_scale_arcsec": stamps.pixel_scale_arcsec, "zero_point": stamps.zero_point,
            "cnn_ref_disagreement": {str(k): v for k, v in inference.disagreement.items()},
            "noise_correlation": correlation}
    write_table(columns, tmp, schema=measure_schema(baseline, refine=refine is not None), metadata=meta)
    return MeasureResult(out_path, n, cnn_seconds, fit_seconds, inference.refine_seconds if refine else None,
                         inference.disagreement, correlation)
