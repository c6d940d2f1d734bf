"""Cutout sets: training and test stamps made the way the survey pipeline makes its cutouts.

``simulate_cutouts(out, n, seed)`` draws one observing condition per simulated field (a
noise level and a PSF, :class:`~galsurvey.config.ConditionsConfig`), renders the field with
its galaxies (single Sérsic and bulge + disk), fainter neighbours and stars
(:mod:`galsurvey.sim.mosaic`), runs the pipeline's own background, detection, deblending,
centring, neighbour masking and noise fill on it (:func:`galsurvey.cutouts.find_sources`,
:func:`galsurvey.io.cutouts.fill_masked`), and matches every detection to the simulated
object whose light dominates it. Fields are simulated in parallel Dask processes, a round at
a time, until there are ``n`` matched cutouts; the set holds the first ``n`` in field order,
so the same seed and config give the same set on any number of workers.

The output is a stamp store (docs/stamp-store.md) whose ``psf`` array holds one PSF per
field, ``(F, P, P)``, and whose truth table gives each cutout its field, PSF index, the
background rms the pipeline measured for it (what the network is told) and its truth.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import dask
import numpy as np

from .. import __version__
from ..cluster import local_workers
from ..config import PipelineConfig
from ..conventions import STAMP_CENTER, STAMP_SIZE
from ..cutouts import find_sources
from ..errors import InputError
from ..io.cutouts import fill_masked
from ..io.outputs import atomic_output
from ..io.stamps import PSF_NAME, TRUTH_NAME, create_stamp_store, is_stamp_store, write_psfs, write_stamps
from ..io.tables import Column, write_table
from ..psf_image import psf_fwhm_arcsec
from .mosaic import _render_block, draw_objects, mosaic_truth_schema
from .noise import background_rms, correlation_function, noise_field
from .psf import build_psf

__all__ = ["CUTOUT_SET_MODEL", "FieldCondition", "condition_config", "cutout_truth_schema", "draw_condition",
           "fixed_condition", "simulate_cutouts", "simulate_training_sets"]

#: The ``model`` attribute of a cutout set (it mixes stars, single Sérsics and bulge + disks).
CUTOUT_SET_MODEL = "cutouts"
#: Largest distance between a detection's centroid and the object it is matched to, pixels.
MATCH_RADIUS_PX = 2.5
_CHUNK = 64


@dataclass(frozen=True)
class FieldCondition:
    """The observing condition of one simulated field."""

    noise_factor: float  # background rms / the noise section's
    psf_model: str  # "optical" or "moffat"
    psf_fwhm_arcsec: float  # target FWHM (psf_fwhm_arcsec of the realized PSF is recorded per cutout)
    moffat_beta: float  # NaN for the optical model
    broadening_fwhm_arcsec: float  # NaN for the Moffat model


def cutout_truth_schema() -> list[Column]:
    """Columns of a cutout set's truth table."""
    drop = {"object_id", "render_radius"}
    return [
        Column("stamp_index", "", "index along images, 0-based"),
        Column("model", "", "star, sersic or bulge-disk (as the stamp stores name them)"),
        Column("field", "", "simulated field the cutout was cut from, 0-based"),
        Column("psf_index", "", "index of the field's PSF along the store's psf array"),
        *[c for c in mosaic_truth_schema() if c.name not in drop],
        Column("total_re", "arcsec", "semi-major half-light radius of the summed light (bulge_disk only)"),
        Column("dx", "pixel", "truth centre minus the cutout's centre pixel, x"),
        Column("dy", "pixel", "truth centre minus the cutout's centre pixel, y"),
        Column("match_distance", "pixel", "distance between the detection's centroid and the truth centre"),
        Column("blend_flux_ratio", "", "flux of the brightest other object within the match radius / this one's"),
        Column("background_rms", "electron/s", "median of the cutout's noise map: the rms the pipeline measured"),
        Column("field_background_rms", "electron/s", "rms per pixel of the field's simulated background noise"),
        Column("noise_factor", "", "field background rms / the noise section's"),
        Column("psf_fwhm_arcsec", "arcsec", "FWHM of the field's PSF (galsurvey.psf_image.psf_fwhm_arcsec)"),
        Column("psf_model", "", "optical or moffat"),
        Column("exposure_time_s", "s", "the field's exposure time (source Poisson noise)"),
        Column("depth_5sigma_ab", "mag(AB)", "the field's 5-sigma point-source depth"),
    ]


def draw_condition(seed: int, field: int, config: PipelineConfig) -> FieldCondition:
    """The noise level and PSF of field ``field`` of a cutout set, from the seed alone.

    Parameters
    ----------
    seed : int
        The cutout set's seed.
    field : int
        The field's index.
    config : PipelineConfig
        Its ``conditions`` section gives the ranges.

    Returns
    -------
    FieldCondition
    """
    cond = config.conditions
    rng = np.random.default_rng([seed, 9, field])
    lo, hi = np.log(cond.noise_factor_range)
    factor = float(np.exp(rng.uniform(lo, hi)))
    fwhm = float(rng.uniform(*cond.psf_fwhm_range_arcsec))  # (a zero-width range gives that FWHM)
    if rng.uniform() < cond.moffat_fraction:
        return FieldCondition(factor, "moffat", fwhm, float(rng.uniform(*cond.moffat_beta_range)), np.nan)
    return FieldCondition(factor, "optical", fwhm, np.nan, _broadening_for(config.instrument, fwhm))


def _broadening_for(instrument, fwhm_arcsec: float) -> float:
    """The optical model's broadening that gives a PSF of ``fwhm_arcsec``; refuses FWHMs it cannot reach."""
    widths, fwhms = _broadening_table(instrument)
    if not fwhms[0] <= fwhm_arcsec <= fwhms[-1]:
        raise InputError(f"the optical PSF model reaches FWHMs of {fwhms[0]:.3f}-{fwhms[-1]:.3f}″ only, not "
                         f"{fwhm_arcsec:.3f}″; narrow conditions.psf_fwhm_range_arcsec or set "
                         f"conditions.moffat_fraction: 1", arguments=("config",))
    return float(np.interp(fwhm_arcsec, fwhms, widths))


@functools.lru_cache(maxsize=4)
def _broadening_table(instrument) -> tuple[np.ndarray, np.ndarray]:
    widths = np.linspace(0.005, 6.0 * instrument.broadening_fwhm_arcsec, 25)
    fwhms = np.array([psf_fwhm_arcsec(build_psf(replace(instrument, broadening_fwhm_arcsec=float(w))).image,
                                      instrument.pixel_scale_arcsec) for w in widths])
    keep = np.concatenate([[True], np.diff(fwhms) > 0])  # the FWHM grows with the broadening
    return widths[keep], fwhms[keep]


def condition_config(config: PipelineConfig, condition: FieldCondition) -> PipelineConfig:
    """``config`` observed in ``condition``: its instrument with the condition's PSF, its noise scaled to the
    condition's background rms (exposure time scaled as 1 / factor²). Priors and the rest are unchanged.

    Parameters
    ----------
    config : PipelineConfig
        The base instrument and noise (their rms is noise factor 1).
    condition : FieldCondition

    Returns
    -------
    PipelineConfig
    """
    inst = config.instrument
    if not np.isfinite(condition.psf_fwhm_arcsec):  # the instrument's own PSF
        field_inst = inst
    elif condition.psf_model == "moffat":
        field_inst = replace(inst, psf_model="moffat", psf_file=None, moffat_beta=condition.moffat_beta,
                             moffat_fwhm_arcsec=_moffat_fwhm_for(inst, condition))
    else:
        field_inst = replace(inst, psf_model="optical", psf_file=None,
                             broadening_fwhm_arcsec=condition.broadening_fwhm_arcsec)
    # The depth that gives the field's rms with the field's PSF (the rms scales as 10^(-0.4 depth)).
    target_rms = condition.noise_factor * background_rms(config.noise, inst)
    depth = config.noise.depth_5sigma_ab + 2.5 * np.log10(background_rms(config.noise, field_inst) / target_rms)
    noise = replace(config.noise, depth_5sigma_ab=float(np.clip(depth, 15, 35)),
                    exposure_time_s=config.noise.exposure_time_s / condition.noise_factor**2)
    return config.replace(instrument=field_inst, noise=noise)


def fixed_condition(config: PipelineConfig, noise_factor: float, psf_fwhm_arcsec: float | None = None,
                    moffat_beta: float | None = None) -> FieldCondition:
    """One condition, for test sets: a noise factor and a PSF FWHM (None: the instrument's own PSF), optical
    or (with ``moffat_beta``) Moffat.

    Parameters
    ----------
    config : PipelineConfig
        The instrument whose optical model is broadened.
    noise_factor : float
        Background rms relative to the config's noise.
    psf_fwhm_arcsec : float, optional
        The PSF's FWHM (:func:`galsurvey.psf_image.psf_fwhm_arcsec`).
    moffat_beta : float, optional
        Make the PSF a Moffat of this index.
    """
    inst = config.instrument
    if psf_fwhm_arcsec is None:  # NaN FWHM: condition_config keeps the instrument's PSF
        return FieldCondition(noise_factor, inst.psf_model, np.nan, inst.moffat_beta, inst.broadening_fwhm_arcsec)
    if moffat_beta is not None:
        return FieldCondition(noise_factor, "moffat", psf_fwhm_arcsec, moffat_beta, np.nan)
    return FieldCondition(noise_factor, "optical", psf_fwhm_arcsec, np.nan, _broadening_for(inst, psf_fwhm_arcsec))


def _field_config(config: PipelineConfig, condition: FieldCondition) -> PipelineConfig:
    """The pipeline config that simulates a field of ``condition``: its instrument and noise, and the
    conditions section's populations down to the field's depth."""
    observed = condition_config(config, condition)
    noise = observed.noise
    cond = config.conditions
    limit = float(np.clip(noise.depth_5sigma_ab - cond.limit_below_depth_mag, cond.bright_mag + 1, 34))
    mosaic = replace(config.mosaic, galaxy_density_per_arcmin2=cond.galaxy_density_per_arcmin2,
                     faint_density_per_arcmin2=cond.faint_density_per_arcmin2,
                     faint_mag_range=(limit, min(limit + 1.5, 35.0)),
                     star_density_per_arcmin2=cond.star_density_per_arcmin2,
                     star_mag_range=(cond.bright_mag, limit + 1.0),
                     bulge_disk_fraction=cond.bulge_disk_fraction, block_size_px=cond.field_size_px)
    return observed.replace(mosaic=mosaic, sersic=replace(config.sersic, mag_range=(cond.bright_mag, limit)),
                          bulge_disk=replace(config.bulge_disk, total_mag_range=(cond.bright_mag, limit)))


def _moffat_fwhm_for(instrument, condition: FieldCondition) -> float:
    """The Moffat FWHM whose pixel-convolved PSF has the condition's FWHM (one secant refinement)."""
    def realized(w):
        trial = replace(instrument, psf_model="moffat", psf_file=None, moffat_beta=condition.moffat_beta,
                        moffat_fwhm_arcsec=w)
        return psf_fwhm_arcsec(build_psf(trial).image, instrument.pixel_scale_arcsec)

    target = condition.psf_fwhm_arcsec
    w0 = max(target * 0.9, 0.3 * instrument.pixel_scale_arcsec)
    f0 = realized(w0)
    w1 = max(w0 + (target - f0), 0.3 * instrument.pixel_scale_arcsec)
    f1 = realized(w1)
    return float(max(w1 + (target - f1) * (w1 - w0) / (f1 - f0) if f1 != f0 else w1,
                     0.3 * instrument.pixel_scale_arcsec))


class _FieldImage:
    """An in-memory stand-in for the mosaic writer: the field's pixels."""

    def __init__(self, size: int):
        self.array = np.zeros((size, size), np.float32)

    def write(self, image, x0, y0):
        self.array[y0:y0 + image.shape[0], x0:x0 + image.shape[1]] = image


def _field_seed(seed: int, field: int) -> int:
    return int(np.random.default_rng([seed, 10, field]).integers(2**31))


def _simulate_field(seed: int, field: int, config: PipelineConfig) -> dict:
    """One field: its cutouts matched to the truth, the truth rows and the PSF."""
    condition = draw_condition(seed, field, config)
    field_cfg = _field_config(config, condition)
    size = config.conditions.field_size_px
    fseed = _field_seed(seed, field)
    objects = draw_objects(size, size, fseed, field_cfg)
    noise = noise_field(field_cfg.noise, field_cfg.instrument)
    pixels = _FieldImage(size)
    _render_block(pixels, 0, 0, size, size, objects, field_cfg, noise, fseed)
    data = pixels.array
    sources = find_sources(data, np.zeros(data.shape, bool), None, (0, 0), (size, size), config.detection,
                           field_cfg.noise.exposure_time_s)
    match, distance, blend = _match(sources.x, sources.y, objects)
    keep = np.flatnonzero(match >= 0)
    seeds = np.int64(fseed) * 100_000 + np.arange(len(sources.x))
    images = fill_masked(sources.cutouts, seeds)[keep]
    psf = build_psf(field_cfg.instrument).image
    m = match[keep]
    truth = {c.name: objects[c.name][m] for c in mosaic_truth_schema() if c.name not in ("object_id", "render_radius")}
    centre = sources.cutouts.origins[keep] + STAMP_CENTER
    types = truth["type"]
    truth.update({
        "model": np.where(types == "bulge_disk", "bulge-disk", types),
        "field": np.full(len(keep), field),
        "total_re": np.where(types == "bulge_disk", truth["re"], np.nan),
        "dx": truth["x"] - centre[:, 0], "dy": truth["y"] - centre[:, 1],
        "match_distance": distance[keep], "blend_flux_ratio": blend[keep],
        "background_rms": sources.cutouts.background_rms[keep],
        "field_background_rms": np.full(len(keep), noise.sigma),
        "noise_factor": np.full(len(keep), condition.noise_factor),
        "psf_fwhm_arcsec": np.full(len(keep), psf_fwhm_arcsec(psf, config.instrument.pixel_scale_arcsec)),
        "psf_model": np.full(len(keep), condition.psf_model),
        "exposure_time_s": np.full(len(keep), field_cfg.noise.exposure_time_s),
        "depth_5sigma_ab": np.full(len(keep), field_cfg.noise.depth_5sigma_ab),
    })
    return {"images": images.astype(np.float32), "masks": sources.cutouts.masks[keep], "truth": truth, "psf": psf}


def _match(x, y, objects) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per detection: the index of the brightest object within MATCH_RADIUS_PX (-1: none), its distance,
    and the flux ratio of the next brightest one there. An object claimed by several detections (a shred)
    keeps only the nearest."""
    from scipy.spatial import cKDTree

    n = len(x)
    match, distance, blend = np.full(n, -1), np.full(n, np.nan), np.zeros(n)
    if n == 0 or len(objects["x"]) == 0:
        return match, distance, blend
    tree = cKDTree(np.column_stack([objects["x"], objects["y"]]))
    flux = objects["flux"]
    for k, near in enumerate(tree.query_ball_point(np.column_stack([x, y]), MATCH_RADIUS_PX)):
        if not near:
            continue
        near = np.asarray(near)[np.argsort(-flux[near])]
        match[k] = near[0]
        distance[k] = np.hypot(objects["x"][near[0]] - x[k], objects["y"][near[0]] - y[k])
        blend[k] = flux[near[1]] / flux[near[0]] if len(near) > 1 else 0.0
    for obj in np.unique(match[match >= 0]):
        claims = np.flatnonzero(match == obj)
        if len(claims) > 1:
            match[claims[claims != claims[np.argmin(distance[claims])]]] = -1
    return match, distance, blend


def simulate_cutouts(out: str | os.PathLike, n: int, seed: int, *, config: PipelineConfig | None = None,
                     workers: int | None = None, overwrite: bool = False, progress: bool = True) -> Path:
    """Simulate a cutout set of ``n`` stamps into the stamp-store directory ``out``.

    Parameters
    ----------
    out : path-like
        Directory to create (``stamps.zarr``, ``truth.parquet``, ``psf.fits`` inside).
    n : int
        Number of cutouts, >= 1.
    seed : int
        Seed of everything random (>= 0); the same seed and config give the same set.
    config : PipelineConfig, optional
        Instrument, noise, priors, detection and the ``conditions`` ranges (default: CANDELS F160W,
        0.4–3× the Wide noise, PSF FWHM 0.15–0.24″, a quarter of the fields Moffat).
    workers : int, optional
        Processes to simulate fields in (default: all cores).
    overwrite : bool
        Replace an existing cutout set ``out``.
    progress : bool
        Print a line per round of fields (cutouts, fields, rate, time left) on stderr.

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    InputError
        For a bad ``n`` or ``seed``, or conditions the PSF model cannot reach.
    OutputExistsError
        If ``out`` exists and ``overwrite`` is False.
    """
    from astropy.io import fits

    config = config or PipelineConfig()
    if not isinstance(n, int) or n < 1:
        raise InputError(f"n must be a positive number of cutouts, got {n}", arguments=("n",))
    if not isinstance(seed, int) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed}", arguments=("seed",))
    if config.instrument.psf_file is not None:
        raise InputError("a cutout set draws its PSFs from the instrument's model; remove instrument.psf_file "
                         "(use conditions.psf_fwhm_range_arcsec and moffat_fraction)", arguments=("config",))
    workers = local_workers(workers)
    if config.conditions.moffat_fraction < 1:
        _broadening_table(config.instrument)  # refuses unreachable FWHMs before any work
        for end in config.conditions.psf_fwhm_range_arcsec:
            _broadening_for(config.instrument, end)
    inst = config.instrument
    with atomic_output(out, overwrite=overwrite, directory=True, replaceable=is_stamp_store) as tmp:
        attrs = {
            "galsurvey_version": __version__, "model": CUTOUT_SET_MODEL, "n_stamps": n, "seed": seed,
            "stamp_size": STAMP_SIZE, "stamp_center": STAMP_CENTER, "unit": "electron/s",
            "instrument": {"name": inst.name, "pixel_scale_arcsec": inst.pixel_scale_arcsec,
                           "zero_point_ab": inst.zero_point, "psf_source": "model, one per field"},
            "noise": {"background_rms": background_rms(config.noise, inst), "per_stamp": True,
                      "exposure_time_s": config.noise.exposure_time_s, "correlated": config.noise.correlated,
                      "correlation_radius_px": config.noise.correlation_radius_px,
                      "correlation": correlation_function(config.noise).tolist()},
            "config": config.to_dict(), "truth": TRUTH_NAME,
        }
        create_stamp_store(tmp, n_stamps=n, stamp_size=STAMP_SIZE, chunk=_CHUNK, psf=None, attrs=attrs, masks=True)
        truth, psfs = _simulate_fields(tmp, n, seed, config, workers, progress)
        write_psfs(tmp, np.stack(psfs))
        fits.PrimaryHDU(np.stack(psfs).astype(np.float32)).writeto(tmp / PSF_NAME)
        truth["stamp_index"] = np.arange(n)
        truth["psf_index"] = truth["field"].copy()
        write_table(truth, tmp / TRUTH_NAME, schema=cutout_truth_schema(),
                    metadata={"galsurvey_version": __version__, "model": CUTOUT_SET_MODEL, "seed": seed,
                              "n_stamps": n})
    return Path(out)


def _simulate_fields(directory: Path, n: int, seed: int, config: PipelineConfig, workers: int,
                     progress: bool) -> tuple[dict, list]:
    """Simulate fields a round at a time until ``n`` cutouts; write them in whole chunks as they come."""
    with _pool(workers) as pool:
        return _simulate_rounds(directory, n, seed, config, workers, progress, pool)


@contextlib.contextmanager
def _pool(workers: int):
    """Worker processes kept for the whole set, so GalSim's profile caches and the PSF tables persist."""
    if workers == 1:
        yield None
        return
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool


def _simulate_rounds(directory, n, seed, config, workers, progress, pool) -> tuple[dict, list]:
    buffer, truth_parts, psfs = [], [], []
    written, field, t0 = 0, 0, time.perf_counter()
    per_field = None
    while written + sum(len(b) for b, _ in buffer) < n:
        have = written + sum(len(b) for b, _ in buffer)
        need = n - have
        batch = max(workers, min(8 * workers, -(-need // per_field) if per_field else workers))
        tasks = [dask.delayed(_simulate_field)(seed, f, config) for f in range(field, field + batch)]
        results = (dask.compute(*tasks, scheduler="sync") if pool is None
                   else dask.compute(*tasks, scheduler="processes", pool=pool))
        field += batch
        for result in results:
            if have >= n:
                break
            take = min(len(result["images"]), n - have)
            psfs.append(result["psf"])
            buffer.append((result["images"][:take], result["masks"][:take]))
            truth_parts.append({k: v[:take] for k, v in result["truth"].items()})
            have += take
        per_field = max(1, have // field)
        written = _flush(directory, buffer, written, n)
        if progress:
            rate = have / (time.perf_counter() - t0)
            print(f"simulate cutouts: {have}/{n} cutouts from {field} fields, {rate:.0f} cutouts/s, "
                  f"{(n - have) / max(rate, 1e-9) / 60:.1f} min left", file=sys.stderr, flush=True)
    _flush(directory, buffer, written, n)
    truth = {k: np.concatenate([p[k] for p in truth_parts]) for k in truth_parts[0]}
    return truth, psfs


def _flush(directory: Path, buffer: list, written: int, n: int) -> int:
    """Write the whole chunks of ``buffer`` ((images, masks) pairs; all of it at the end); returns the new count
    written."""
    images = np.concatenate([b for b, _ in buffer]) if buffer else np.zeros((0, STAMP_SIZE, STAMP_SIZE), np.float32)
    masks = np.concatenate([m for _, m in buffer]) if buffer else np.zeros(images.shape, np.uint8)
    whole = len(images) if written + len(images) >= n else len(images) // _CHUNK * _CHUNK
    if whole:
        write_stamps(directory, written, images[:whole], masks[:whole])
    buffer[:] = [(images[whole:], masks[whole:])] if whole < len(images) else []
    return written + whole


def simulate_training_sets(training, base_dir: str | os.PathLike, config: PipelineConfig, *,
                           workers: int | None = None, progress: bool = True) -> list[Path]:
    """Simulate the cutout sets a ``survey`` training config asks for (``simulate_train``, ``simulate_val``)
    where its stores do not exist yet; what ``galsurvey train`` runs first, so that one command trains a
    model set for any instrument.

    Parameters
    ----------
    training : TrainingConfig
        Its ``train_store``/``val_store`` (relative to ``base_dir``), sizes and ``simulate_seed``.
    base_dir : path-like
        The training file's directory.
    config : PipelineConfig
        Instrument, noise, priors and conditions of the sets.
    workers : int, optional
        Processes (default: all cores).
    progress : bool
        Print progress lines.

    Returns
    -------
    list of pathlib.Path
        The sets simulated now (empty when both existed or none is asked for).
    """
    made = []
    for store, n, seed in ((training.train_store, training.simulate_train, training.simulate_seed),
                           (training.val_store, training.simulate_val, training.simulate_seed + 1)):
        path = Path(base_dir) / store
        if n and not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            if progress:
                print(f"simulating {n} training cutouts into {path} (seed {seed})", file=sys.stderr, flush=True)
            made.append(simulate_cutouts(path, n, seed, config=config, workers=workers, progress=progress))
    return made
