"""The tile task: the whole chain for the sources one tile owns, from its pixels to its catalog part.

Read the tile's section (core + halo), background, detection and deblending, cutouts into
``cutouts.zarr``, the CNN stage (:func:`galsurvey.infer.infer`), the classical baseline fits
and the catalog part. Runs in a Dask worker; everything it needs travels in
:class:`~galsurvey.pipeline.inputs.RunInputs`.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from ..cluster import trim_heap
from ..cutouts import find_sources
from ..detect.tiles import Tile
from ..errors import TileError
from ..fit.dispatch import baseline_sample, fit_columns
from ..fit.guarded import shared_fitter
from ..infer import infer, null_refine_columns
from ..io.catalog import ID_SHIFT, CnnFlag, galaxy_rows, part_name, write_catalog_part
from ..io.cutouts import NEIGHBOUR, fill_masked, write_cutouts
from ..io.outputs import sha256_file
from ..io.stamp_inputs import StampInput
from ..nets.device import set_threads
from ..nets.predict import ModelSet
from ..progress import Progress
from ..refine import RefineSettings
from .columns import catalog_flags, detection_columns, in_measurement_range
from .inputs import RunInputs, read_tile

__all__ = ["TileError", "TileSummary", "process_tile"]


@dataclass(frozen=True)
class TileSummary:
    """What a tile task did: the manifest's entry for the tile.

    Attributes
    ----------
    tile : int
        The tile's index.
    n_objects : int
        Sources the tile owns (rows of its part).
    part : str
        File name of its catalog part.
    sha256 : str
        Checksum of the part (resume trusts a part only if it matches).
    n_fitted : int
        Objects with a classical fit.
    seconds : dict
        Wall time per stage: read, detect (background, detection and cutting the stamps), cutouts (writing
        them; the detection columns), cnn, fit, write.
    """

    tile: int
    n_objects: int
    part: str
    sha256: str
    n_fitted: int
    seconds: dict


_MODELS: dict = {}


def _models(model_dir, bd_model_dir):
    """The CNNs, loaded once per worker process."""
    if (model_dir, bd_model_dir) not in _MODELS:
        _MODELS[model_dir, bd_model_dir] = ModelSet.load(model_dir, bd_model_dir)
    return _MODELS[model_dir, bd_model_dir]


def _worker_threads() -> int:
    """Cores of the Dask worker running this task (its thread count), else this process's cores."""
    try:
        from distributed import get_worker

        return get_worker().state.nthreads
    except ValueError:
        return len(os.sched_getaffinity(0))


def process_tile(tile: Tile, inputs: RunInputs) -> TileSummary:
    """Detect, cut out, measure and fit the sources a tile owns; write its cutouts and catalog part.

    Parameters
    ----------
    tile : Tile
    inputs : RunInputs

    Returns
    -------
    TileSummary

    Raises
    ------
    TileError
        If the tile holds more sources than ``run.max_sources_per_tile``.
    """
    try:
        return _process_tile(tile, inputs)
    finally:
        trim_heap()  # the tile's arrays are freed by now (unless an exception's traceback still holds them)


def _process_tile(tile: Tile, inputs: RunInputs) -> TileSummary:
    cfg = inputs.config
    t = {"start": time.perf_counter()}
    data, bad, map_rms = read_tile(tile, inputs)
    rx0, ry0, rx1, ry1 = tile.read_box
    t["read"] = time.perf_counter()
    core = (tile.x0 - rx0, tile.y0 - ry0, tile.x1 - rx0, tile.y1 - ry0)
    sources = find_sources(data, bad, map_rms, (rx0, ry0), (tile.ny, tile.nx), cfg.detection,
                           inputs.exposure_time_s, noise_ratio=inputs.noise_ratio, core=core, owns=tile.owns)
    t["detect"] = time.perf_counter()
    n = len(sources.x)
    if n > inputs.slots_per_tile:
        raise TileError(f"{tile.name} has {n} sources, more than run.max_sources_per_tile = "
                        f"{inputs.slots_per_tile}; raise it or lower run.tile_size_px")
    object_ids = (np.int64(tile.index) << ID_SHIFT) + np.arange(n, dtype=np.int64)
    rows, bboxes, x, y, cutouts = sources.rows, sources.bboxes, sources.x, sources.y, sources.cutouts
    first_slot = tile.index * inputs.slots_per_tile
    write_cutouts(inputs.outdir / "cutouts.zarr", first_slot, cutouts, object_ids)
    detected = detection_columns(tile, inputs, rows, x, y, object_ids, cutouts, first_slot)
    t["cutouts"] = time.perf_counter()

    columns = {**_cnn_columns(cutouts, object_ids, inputs, in_measurement_range(detected["mag_kron"],
                                                                                cfg.sersic.mag_range)),
               **detected}
    t["cnn"] = time.perf_counter()
    columns.update(_fit_columns(cutouts, object_ids, columns, inputs, tile))
    t["fit"] = time.perf_counter()

    columns["flags"] = catalog_flags(rows, bboxes, cutouts, data.shape, tile, columns, cfg.sersic.mag_range)
    part = inputs.outdir / "catalog.parquet" / part_name(tile.index)
    write_catalog_part(columns, part, {**inputs.provenance, "tile": _tile_meta(tile)})
    t["write"] = time.perf_counter()
    stages = ("read", "detect", "cutouts", "cnn", "fit", "write")
    previous = ["start", *stages[:-1]]
    return TileSummary(tile.index, n, part.name, sha256_file(part),
                       int(np.count_nonzero(columns["fit_status"] != None)),  # noqa: E711
                       {s: round(t[s] - t[p], 4) for s, p in zip(stages, previous, strict=True)})


def _tile_meta(tile) -> dict:
    return {"index": tile.index, "core": [tile.x0, tile.y0, tile.x1, tile.y1], "read": list(tile.read_box)}


def _cnn_columns(cutouts, object_ids, inputs: RunInputs, in_range: np.ndarray) -> dict:
    """The CNN's columns, and with ``run.refine`` the ``ref_*`` columns of the galaxies ``in_range`` (the
    measurement range: fainter sources outnumber them and their refinements would say little)."""
    set_threads(_worker_threads())
    stamps = StampInput(fill_masked(cutouts, object_ids), inputs.pixel_scale_arcsec, inputs.zero_point,
                        inputs.psf, cutouts.background_rms, inputs.exposure_time_s, str(inputs.mosaic.path),
                        masks=cutouts.masks, neighbour_bit=NEIGHBOUR)
    models = _models(inputs.model_dir, inputs.bd_model_dir)
    run_cfg = inputs.config.run
    refine = RefineSettings(prior=run_cfg.refine_prior, bulge_disk=run_cfg.refine_bulge_disk,
                            neighbour_margin_px=run_cfg.refine_neighbour_margin_px) if run_cfg.refine else None
    columns = infer(models, stamps, batch_size=run_cfg.batch_size, refine=refine, refine_rows=in_range).columns
    return columns if refine else {**columns, **null_refine_columns(len(object_ids))}


def _fit_columns(cutouts, object_ids, cnn: dict, inputs: RunInputs, tile: Tile) -> dict:
    """The fit_* columns: both classical fits for the galaxies in the baseline (not the stars), null for the
    others. A ``sample`` draws only from the sources in the measurement range (``mag_kron``, no RANGE flag):
    fainter ones take the longest to fit and compare with nothing."""
    run_cfg = inputs.config.run
    chosen = baseline_sample(object_ids, run_cfg.baseline, run_cfg.baseline_fraction, run_cfg.baseline_seed)
    if run_cfg.baseline == "sample":
        chosen &= in_measurement_range(cnn["mag_kron"], inputs.config.sersic.mag_range)
    galaxy = np.zeros(len(object_ids), bool)
    galaxy[galaxy_rows(cnn["cnn_flags"])] = True
    fittable = galaxy & np.isfinite(cutouts.background_rms)
    rows = np.flatnonzero(chosen & fittable)
    common = {"psf": inputs.psf, "zero_point": inputs.zero_point, "pixel_scale_arcsec": inputs.pixel_scale_arcsec,
              "exposure_time_s": inputs.exposure_time_s}
    jobs = [(model, cutouts.images[k], {**common, "mask": cutouts.masks[k] != 0,
                                        "background_rms": float(cutouts.background_rms[k])})
            for k in rows for model in FIT_MODELS]
    results = _run_fits(jobs, run_cfg.fit_time_limit_s, f"{tile.name}: fit", inputs.progress)
    cols = fit_columns(results[0::2], results[1::2], len(object_ids), rows)
    # Chosen galaxies that cannot be fitted (an empty stamp, no noise estimate) are failed fits; stars are not fitted.
    unfittable = np.flatnonzero(chosen & ~fittable & ((cnn["cnn_flags"] & CnnFlag.STAR) == 0))
    cols["fit_status"][unfittable] = cols["fit_bd_status"][unfittable] = "failed"
    return cols


#: The classical fits of each baseline galaxy, in the order of their results.
FIT_MODELS = ("sersic", "bulge_disk")
#: Priority of the fit tasks over tiles waiting to start (a tile's fits finish before another tile is read).
FIT_PRIORITY = 10


def _fit_one(job, time_limit_s: float) -> dict:
    model, image, kwargs = job
    return shared_fitter(time_limit_s).fit(image, model=model, **kwargs)


def _run_fits(jobs: list, time_limit_s: float, label: str, progress: bool) -> list[dict]:
    """Run the fits: in a Dask worker as tasks of their own, so that one tile's fits spread over every worker
    of the cluster (the tile task gives up its thread while it waits); elsewhere one after another. A line
    every few seconds says how many are done (``label``)."""
    try:
        from distributed import get_worker, worker_client

        get_worker()
    except (ImportError, ValueError):
        return [_fit_one(job, time_limit_s) for job in jobs]
    if not jobs:
        return []
    from distributed import as_completed

    with worker_client() as client, Progress(label, len(jobs), "fits", enabled=progress, bar=False) as shown:
        futures = client.map(_fit_one, jobs, time_limit_s=time_limit_s, pure=False, priority=FIT_PRIORITY)
        for _ in as_completed(futures):
            shown.update(1)
        return client.gather(futures)
