"""The CNN stage: stamps in, the CNN columns out, for ``measure`` and the survey pipeline alike.

:func:`infer` runs the model set (:class:`~galsurvey.nets.predict.ModelSet`: single Sérsic,
bulge + disk and the class) on a :class:`~galsurvey.io.stamp_inputs.StampInput` in batches,
renders each stamp's single-Sérsic answer with the PSF for the model-consistency check
``cnn_chi2nu``, optionally refines it by a batched model fit started from it
(:func:`~galsurvey.refine.sersic.refine_sersic`, and for bulge + disk galaxies
:func:`~galsurvey.refine.bulge_disk.refine_bulge_disk`: the ``ref_*`` columns), and sets
``cnn_flags``; stars and empty stamps get no galaxy parameters, and
stamps whose noise or PSF lie outside the models' training domain
(:class:`~galsurvey.nets.domain.TrainingDomain`) are flagged ``CnnFlag.DOMAIN``, as are galaxies measured
brighter, fainter for their noise, larger or smaller than the training galaxies
(:meth:`~galsurvey.nets.domain.TrainingDomain.galaxies_inside`) and all stamps of a PSF whose other galaxies'
refined fits disagree with the CNN too often (:func:`~galsurvey.nets.domain.disagreement`; without refinement,
a sample of each PSF's galaxies is refined for this).
The columns are those of :func:`~galsurvey.io.catalog.measure_schema`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .conventions import CLASSES, SERSIC_PARAMETERS, mag_to_flux
from .io.catalog import BULGE_DISK_COLUMNS, NO_GALAXY, REFINE_COLUMNS, CnnFlag, measure_schema
from .io.stamp_inputs import StampInput
from .moments import weighted_centroids
from .nets.domain import DISAGREEMENT_LIMIT, DISAGREEMENT_MIN_GALAXIES, disagreement
from .nets.predict import Conditions
from .nets.render import chi2nu, render_sersic
from .refine import RefineSettings, delta_bic, refine_bulge_disk, refine_sersic, refined_class
from .refine.lm import with_neighbour_margin

__all__ = ["Inference", "infer", "null_refine_columns"]


@dataclass(frozen=True)
class Inference:
    """The CNN columns of a set of stamps and the wall time they took.

    Attributes
    ----------
    columns : dict of (N,) arrays
        ``cnn_*`` (both models, with ``_err``), ``cnn_chi2nu``, ``class``, ``p_*``,
        ``cnn_flags`` and, when refined, ``ref_*``, in the names of
        :func:`~galsurvey.io.catalog.measure_schema`.
    seconds : float
        Wall time of the inference and the consistency check, s (the refinement not included).
    refine_seconds : float
        Wall time of the refinement (or, without, of the few refined to judge the PSF), s.
    disagreement : dict
        Per PSF (its index; 0 for a single PSF) that was judged: ``galaxies`` (refined ones), ``fraction`` (of
        them disagreeing with the CNN) and ``flagged`` (above ``DISAGREEMENT_LIMIT``: its stamps flagged
        ``CnnFlag.DOMAIN``).
    """

    columns: dict
    seconds: float
    refine_seconds: float = 0.0
    disagreement: dict = field(default_factory=dict)


def _predict_and_check(models, images, stamps: StampInput, conditions, rows: slice, masks) -> dict:
    """The network's answers for ``images`` (the stamps ``rows``), with ``x``, ``y`` where the consistency check
    drew the single Sérsic and its ``chi2nu``."""
    pred = models.predict(images, pixel_scale_arcsec=stamps.pixel_scale_arcsec, batch_size=len(images),
                          conditions=conditions[rows].with_unusable(masks))
    # The CNN does not predict the centre: the model sits at the light's weighted centroid.
    pred["x"], pred["y"] = weighted_centroids(images)
    rendered = _render_predictions(images, pred, stamps, rows, pred["x"], pred["y"])
    pred["chi2nu"] = chi2nu(images, rendered, background_rms=stamps.background_rms[rows],
                            exposure_time_s=stamps.exposure_times(rows), mask=masks)
    return pred


def _render_predictions(images, pred: dict, stamps: StampInput, rows: slice, x, y):
    """The single-Sérsic answers rendered with each stamp's PSF at ``x, y``, for ``cnn_chi2nu``."""
    rendered = torch.zeros(images.shape, dtype=torch.float32)
    for psf, k in stamps.psf_groups(rows):
        rendered[k] = render_sersic(x=x[k], y=y[k], flux=mag_to_flux(pred["mag"][k], stamps.zero_point),
                                    re_px=pred["re"][k] / stamps.pixel_scale_arcsec, n=pred["n"][k], q=pred["q"][k],
                                    pa_deg=pred["pa"][k], psf=psf, size=images.shape[-1])
    return rendered


def _refine(images, masks, neighbours, pred: dict, stamps: StampInput, rows: slice, x, y, fit: np.ndarray,
            settings: RefineSettings) -> dict:
    """The ``ref_*`` columns of a batch (its ``masks`` and ``neighbours`` None or bool, as
    :meth:`StampInput.mask_rows` gives them): the galaxies ``fit`` (a boolean mask) refined with a single Sérsic
    and, as ``settings.bulge_disk`` says, with a bulge + disk, the two compared on the same pixels where both ran
    (``ref_delta_bic``, ``ref_class``); the rest null."""
    out = null_refine_columns(len(images))
    masks = with_neighbour_margin(masks, neighbours, settings.neighbour_margin_px)
    bulge_disk = {"all": fit, "classified": fit & (pred["class"] == "bulge_disk"),
                  "none": np.zeros_like(fit)}[settings.bulge_disk]
    rms = np.asarray(stamps.background_rms[rows], dtype=float)
    exposures = stamps.exposure_times(rows)
    for psf, group in stamps.psf_groups(rows):
        results = {}
        for refine, members, keys, column in ((refine_sersic, fit, SERSIC_PARAMETERS, _sersic_column),
                                              (refine_bulge_disk, bulge_disk, BULGE_DISK_COLUMNS, _bulge_disk_column)):
            k = group[members[group]]
            if len(k) == 0:
                continue
            start = {key: pred[key][k] for key in (*keys, *(f"{p}_err" for p in keys))}
            start["x"], start["y"] = x[k], y[k]
            arguments = {"psf": psf, "background_rms": rms[k], "masks": None if masks is None else masks[k],
                         "exposure_time_s": exposures if exposures is None or np.ndim(exposures) == 0
                         else exposures[k]}
            result = refine(images[k], start, zero_point=stamps.zero_point,
                            pixel_scale_arcsec=stamps.pixel_scale_arcsec, settings=settings, **arguments)
            results[refine] = k, result, arguments
            for key, value in result.items():
                if key not in _NOT_IN_CATALOG:
                    out[column(key)][k] = value
        if refine_bulge_disk in results:  # the bulge + disks are among the single Sérsics (bulge_disk ⊆ fit)
            (k_one, one, _), (k_two, two, arguments) = results[refine_sersic], results[refine_bulge_disk]
            pick = np.searchsorted(k_one, k_two)
            out["ref_delta_bic"][k_two] = delta_bic(images[k_two], {key: one[key][pick] for key in _REDRAW}, two,
                                                    **arguments)
    out["ref_class"] = refined_class(pred["class"], np.isfinite(out["ref_mag"]), np.isfinite(out["ref_bd_mag"]),
                                     out["ref_delta_bic"])
    return out


#: Result keys of the refined fits without a catalog column: the centres (the detection's are the catalog's),
#: the sky's error, the bulge's PA (the CNN gives none to compare with) and what :func:`delta_bic` draws the
#: models again from.
_REDRAW = ("theta", "window", "grid")
_NOT_IN_CATALOG = {"x", "y", "sky_err", "bulge_pa", "bulge_pa_err", *_REDRAW}


def _sersic_column(key: str) -> str:
    """The catalog column of a :func:`~galsurvey.refine.sersic.refine_sersic` result key."""
    return f"ref_{key}"


def _bulge_disk_column(key: str) -> str:
    """The catalog column of a :func:`~galsurvey.refine.bulge_disk.refine_bulge_disk` result key: the bulge + disk
    parameters as the CNN's (``ref_bt``, ``ref_disk_re``), the fit's own with ``ref_bd_`` (``ref_bd_status``)."""
    return f"ref_{key}" if key.removesuffix("_err") in BULGE_DISK_COLUMNS else f"ref_bd_{key}"


def null_refine_columns(n: int) -> dict:
    """``ref_*`` columns of ``n`` objects that were not refined (null values, 0 iterations).

    Parameters
    ----------
    n : int
    """
    out = {name: np.full(n, np.nan) for name in REFINE_COLUMNS}
    for family in ("ref", "ref_bd"):
        out[f"{family}_status"] = np.full(n, None, dtype=object)
        out[f"{family}_iterations"] = np.zeros(n, dtype=np.int32)
    out["ref_class"] = np.full(n, None, dtype=object)
    return out


#: Stamps per forward pass of the network and its consistency check at most: on a CPU smaller passes keep their
#: arrays in cache (64 instead of 256 stamps: a tile's CNN stage ~10% faster and 0.1-0.2 GiB less at its peak,
#: docs/benchmarks.md, "Memory back under 3 GB").
FORWARD_BATCH = 64


def infer(models, stamps: StampInput, *, batch_size: int = 1024, refine: RefineSettings | None = None,
          refine_rows: np.ndarray | None = None) -> Inference:
    """Both CNNs' parameters and errors, the class, flags and cnn_chi2nu of every stamp, in batches.

    Parameters
    ----------
    models : ModelSet
        The networks (:meth:`galsurvey.nets.predict.ModelSet.load`).
    stamps : StampInput
        The stamps with their pixel scale, zero point, PSF, background rms and masks.
    batch_size : int
        Stamps per chunk: the refined fits take them together, the network and its consistency check in passes
        of at most :data:`FORWARD_BATCH`.
    refine : RefineSettings, optional
        Also refine the single-Sérsic answers of the galaxies (not stars or empty stamps) by a model fit started
        from them, and the bulge + disk answers of those ``refine.bulge_disk`` names: the ``ref_*`` columns
        (None: no refinement, no such columns).
    refine_rows : (N,) bool array, optional
        Refine only these stamps' galaxies (default: all); the others get null ``ref_*`` columns.

    Returns
    -------
    Inference
    """
    n = stamps.images.shape[0]
    columns: dict[str, list] = {}
    t0 = time.perf_counter()
    refine_seconds = 0.0
    conditions = Conditions(np.asarray(stamps.background_rms, float), stamps.psf, stamps.psf_index)
    inside = models.domain.inside(stamps.background_rms, conditions.psf_fwhm_arcsec(stamps.pixel_scale_arcsec))
    for i in range(0, n, batch_size):
        images = np.asarray(stamps.images[i:i + batch_size], dtype=np.float32)
        rows = slice(i, i + len(images))
        masks, neighbours = stamps.mask_rows(rows)
        parts = [_predict_and_check(models, images[j:j + FORWARD_BATCH], stamps, conditions,
                                    slice(i + j, min(i + j + FORWARD_BATCH, rows.stop)),
                                    None if masks is None else masks[j:j + FORWARD_BATCH])
                 for j in range(0, len(images), FORWARD_BATCH)]
        pred = {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
        x, y = pred.pop("x"), pred.pop("y")
        empty = pred["nan_fraction"] >= 1
        flags = (np.where(pred["nan_fraction"] > 0, CnnFlag.NAN_PIXELS, 0)
                 | np.where(empty, CnnFlag.EMPTY, 0)
                 | np.where(pred["class"] == "star", CnnFlag.STAR, 0)
                 | np.where(inside[i:i + batch_size] | empty, 0, CnnFlag.DOMAIN))  # an empty stamp has no numbers
        no_galaxy = (flags & NO_GALAXY) != 0
        for key in (*[f"{p}{e}" for p in SERSIC_PARAMETERS for e in ("", "_err")], "chi2nu",
                    *[f"{p}{e}" for p in BULGE_DISK_COLUMNS for e in ("", "_err")]):
            columns.setdefault(f"cnn_{key}", []).append(np.where(no_galaxy, np.nan, pred[key]))
        unusable = (flags & CnnFlag.EMPTY) != 0
        pred["class"] = np.where(unusable, None, pred["class"])
        columns.setdefault("class", []).append(pred["class"])
        for c in CLASSES:
            columns.setdefault(f"p_{c}", []).append(np.where(unusable, np.nan, pred[f"p_{c}"]))
        columns.setdefault("cnn_flags", []).append(flags.astype(np.int32))
        if refine is not None:
            t1 = time.perf_counter()
            fit = ~no_galaxy & np.isfinite(np.asarray(stamps.background_rms[rows], dtype=float))
            if refine_rows is not None:
                fit &= refine_rows[rows]
            for key, value in _refine(images, masks, neighbours, pred, stamps, rows, x, y, fit, refine).items():
                columns.setdefault(key, []).append(value)
            refine_seconds += time.perf_counter() - t1
    seconds = time.perf_counter() - t0 - refine_seconds
    if n == 0:
        return Inference({c.name: np.zeros(0, object if c.name in ("class", "ref_status", "ref_bd_status", "ref_class")
                                           else np.int32
                                           if c.name in ("cnn_flags", "ref_iterations", "ref_bd_iterations")
                                           else float)
                          for c in measure_schema(baseline=False, refine=refine is not None)
                          if c.name not in ("stamp_index", "background_rms")}, seconds)
    columns = {k: np.concatenate(v) for k, v in columns.items()}
    inside_ranges = _flag_galaxies_outside(columns, models.domain, stamps)
    t1 = time.perf_counter()
    judged = _judge_psfs(columns, stamps, refine,
                         inside_ranges if refine_rows is None else inside_ranges & refine_rows)
    return Inference(columns, seconds, refine_seconds + time.perf_counter() - t1, judged)


def _flag_galaxies_outside(columns: dict, domain, stamps: StampInput) -> np.ndarray:
    """Flag ``CnnFlag.DOMAIN`` on the galaxies whose magnitude or radius lies outside the training galaxies' by
    more than its error (:meth:`TrainingDomain.galaxies_inside`); returns where they lie inside, the galaxies the
    PSF may be judged on.

    A galaxy is judged on the answer of its class: a bulge + disk on its total magnitude and radius (those the
    card's ranges hold for the training bulge + disks; a single Sérsic fitted to a large disk with a bulge can
    reach several times its total radius), the others on the single-Sérsic ones; each the refined fit's where it
    converged, else the CNN's (a fit stopped at its iteration limit is not a measurement to judge by)."""
    n = len(columns["cnn_mag"])

    def best(status, ref, cnn):
        converged = np.asarray(columns.get(status, np.full(n, None)), object) == "converged"
        return np.where(converged, columns.get(ref, np.nan), columns[cnn])

    bulge_disk = np.asarray(columns["class"], object) == "bulge_disk"
    total = {"mag": "bd_mag", "re": "total_re"}  # the bulge + disk answer's name of each
    mag, re, mag_err, re_err = (np.where(bulge_disk, best("ref_bd_status", f"ref_{total[p]}{e}", f"cnn_{total[p]}{e}"),
                                         best("ref_status", f"ref_{p}{e}", f"cnn_{p}{e}"))
                                for e in ("", "_err") for p in ("mag", "re"))
    inside = domain.galaxies_inside(mag, re, stamps.background_rms, stamps.zero_point, mag_err, re_err)
    columns["cnn_flags"][~inside] |= CnnFlag.DOMAIN
    return inside


#: Without refinement, this many single Sérsics of each PSF (spread over the input) are refined only to judge it.
JUDGING_SAMPLE = 64


def _judge_psfs(columns: dict, stamps: StampInput, refine: RefineSettings | None, among: np.ndarray) -> dict:
    """Flag ``CnnFlag.DOMAIN`` on every non-empty stamp of each PSF whose refined galaxies disagree with the CNN
    more often than ``DISAGREEMENT_LIMIT`` (judged with at least ``DISAGREEMENT_MIN_GALAXIES`` of them): the
    refined single Sérsics ``among`` these stamps, or without refinement a sample of ``JUDGING_SAMPLE`` of them
    per PSF refined for this alone; returns :attr:`Inference.disagreement`."""
    flags = columns["cnn_flags"]
    n = len(flags)
    groups = np.zeros(n, np.int64) if stamps.psf_index is None else np.asarray(stamps.psf_index, np.int64)
    if refine is not None:
        rows, beyond = np.arange(n), np.where(among, disagreement(columns), np.nan)
    else:
        rows = _judging_sample(columns, stamps, groups, among)
        beyond = disagreement({**{key: columns[key][rows] for key in columns if key.startswith("cnn_")},
                               "class": columns["class"][rows], **_refine_rows(columns, stamps, rows)})
    judged = {}
    for group in np.unique(groups):
        refined = beyond[groups[rows] == group]
        refined = refined[np.isfinite(refined)]
        if len(refined) < DISAGREEMENT_MIN_GALAXIES:
            continue
        fraction = float(refined.mean())
        judged[int(group)] = {"galaxies": len(refined), "fraction": fraction, "flagged": fraction > DISAGREEMENT_LIMIT}
        if fraction > DISAGREEMENT_LIMIT:
            flags[(groups == group) & ((flags & CnnFlag.EMPTY) == 0)] |= CnnFlag.DOMAIN
    return judged


def _judging_sample(columns: dict, stamps: StampInput, groups: np.ndarray, among=None) -> np.ndarray:
    """Up to ``JUDGING_SAMPLE`` single Sérsics (by the CNN's class; not empty, of known noise, ``among`` these
    where given) of each PSF, evenly spread over the input's order; sorted row numbers."""
    eligible = (((columns["cnn_flags"] & NO_GALAXY) == 0) & (np.asarray(columns["class"], object) == "sersic")
                & np.isfinite(np.asarray(stamps.background_rms, dtype=float)))
    if among is not None:
        eligible &= np.asarray(among, bool)
    rows = []
    for group in np.unique(groups):
        members = np.flatnonzero(eligible & (groups == group))
        rows.append(members[np.unique(np.linspace(0, len(members) - 1, JUDGING_SAMPLE).astype(int))]
                    if len(members) > JUDGING_SAMPLE else members)
    return np.sort(np.concatenate(rows)) if rows else np.zeros(0, np.int64)


def _refine_rows(columns: dict, stamps: StampInput, rows: np.ndarray) -> dict:
    """The single-Sérsic ``ref_*`` columns of the stamps ``rows`` alone (read again), started from their CNN
    columns."""
    if len(rows) == 0:
        return null_refine_columns(0)
    images = np.stack([np.asarray(stamps.images[r], dtype=np.float32) for r in rows])
    masks, neighbours = stamps.mask_rows(rows)
    pred = {key.removeprefix("cnn_"): columns[key][rows] for key in columns if key.startswith("cnn_")}
    pred["class"] = columns["class"][rows]
    x, y = weighted_centroids(images)
    return _refine(images, masks, neighbours, pred, stamps, rows, x, y, np.ones(len(rows), bool),
                   RefineSettings(bulge_disk="none"))
