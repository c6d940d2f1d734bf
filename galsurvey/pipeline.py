"""``galsurvey run``: a mosaic in, a Parquet catalog (and cutouts, and a report) out, on Dask.

One Dask task per tile does the whole chain for the sources the tile owns: read the
tile's section (core + halo), background, detection and deblending, cutouts into
``cutouts.zarr``, CNN inference, the classical baseline fit, and the tile's catalog part.
Tiles are independent, so the graph is flat, memory per worker is one tile, and a tile is
the unit of resumption: the driver records each finished tile with the checksum of its
part in ``manifest.json``.

Output directory::

    OUTDIR/
      run.json            inputs, resolved configuration, model, fingerprint (written first)
      manifest.json       finished and failed tiles (rewritten atomically as tiles finish)
      catalog.parquet/    part-<tile>.parquet, schema catalogs/galsurvey-catalog-v1.yaml
      cutouts.zarr/       images, mask, noise, object_id, origin, psf (galsurvey/cutouts.py)
      report.html, report/*.png
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .config import SimulationConfig, load_config
from .conventions import STAMP_SIZE, flux_to_mag, wrap_pa
from .errors import GalSurveyError, InputError, OutputExistsError
from .io.catalog import SCHEMA_VERSION, part_name, write_catalog_part
from .io.mosaic import MosaicImage, open_mosaic, pixel_scale_arcsec, zero_point
from .io.outputs import sha256_file

__all__ = ["EXIT_INCOMPLETE", "RunInputs", "RunResult", "TileError", "prepare_inputs", "process_tile", "run"]

#: Exit status of a run that finished with some tiles failed (rerun with --resume).
EXIT_INCOMPLETE = 3
#: object_id = tile_id * 2**ID_SHIFT + rank within the tile.
ID_SHIFT = 20
RUN_FORMAT = "galsurvey.run"
(FLAG_EDGE, FLAG_BAD, FLAG_NEIGHBOURS, FLAG_DEBLENDED, FLAG_NOT_DEBLENDED, FLAG_CUT, FLAG_RANGE, FLAG_TIMEOUT,
 FLAG_STAR) = (1, 2, 4, 8, 16, 32, 64, 128, 256)
#: Margin around the model's training magnitudes before FLAG_RANGE, mag.
RANGE_MARGIN_MAG = 0.5


class TileError(GalSurveyError):
    """A tile that cannot be processed (the message names the tile and the reason)."""


@dataclass(frozen=True)
class RunInputs:
    """Everything a tile task needs: checked inputs, configuration and where to write (picklable)."""

    mosaic: MosaicImage
    noise_map: MosaicImage | None
    noise_kind: str | None  # "rms" or "weight"
    psf: np.ndarray
    zero_point: float
    pixel_scale_arcsec: float
    exposure_time_s: float | None
    config: SimulationConfig
    model_dir: str | None
    bd_model_dir: str | None
    outdir: Path
    provenance: dict = field(default_factory=dict)

    @property
    def slots_per_tile(self) -> int:
        return self.config.run.max_sources_per_tile


def _file_identity(path: Path) -> dict:
    st = path.stat()
    return {"path": str(path.resolve()), "bytes": st.st_size, "mtime_ns": st.st_mtime_ns}


def prepare_inputs(mosaic_path, outdir, *, weight=None, rms=None, psf=None, zeropoint=None, hdu=None,
                   config: SimulationConfig | None = None, model_dir=None, bd_model_dir=None) -> RunInputs:
    """Open and check every input of a run; nothing is written.

    Raises
    ------
    InputError
        Naming the file and what is wrong with it.
    """
    from .io.fits import read_psf_image
    from .nets.predict import ModelSet
    from .sim.psf import build_psf

    config = config or SimulationConfig()
    if weight is not None and rms is not None:
        raise InputError("give either --weight or --rms, not both")
    mosaic = open_mosaic(mosaic_path, hdu=hdu)
    scale = pixel_scale_arcsec(mosaic)
    if not mosaic.has_finite_pixels():
        raise InputError(f"{mosaic.path} HDU {mosaic.hdu} has no finite pixel (all NaN or infinite); "
                         f"check the file or choose another HDU with --hdu")
    zp = zero_point(mosaic, zeropoint)
    noise_map, kind = None, None
    if weight is not None or rms is not None:
        kind = "weight" if weight is not None else "rms"
        noise_map = open_mosaic(weight if weight is not None else rms, what=f"{kind} map")
        if (noise_map.nx, noise_map.ny) != (mosaic.nx, mosaic.ny):
            raise InputError(f"{kind} map {noise_map.path} is {noise_map.nx}x{noise_map.ny} pixels but the mosaic "
                             f"{mosaic.path} is {mosaic.nx}x{mosaic.ny}; give the map made for this mosaic")
    models = ModelSet.load(model_dir, bd_model_dir)
    try:
        models.check_stamps((1, STAMP_SIZE, STAMP_SIZE), scale)
    except InputError as exc:
        raise InputError(f"{mosaic.path}: {exc}") from None
    if psf is not None:
        psf_image = read_psf_image(psf)
    else:
        if not np.isclose(scale, config.instrument.pixel_scale_arcsec, rtol=1e-3):
            raise InputError(f"{mosaic.path} has {scale:.4f}″ pixels but the configured PSF is for "
                             f"{config.instrument.pixel_scale_arcsec}″; give --psf")
        psf_image = build_psf(config.instrument).image
    header = mosaic.fits_header()
    exptime = header.get("EXPTIME")
    exptime = float(exptime) if isinstance(exptime, int | float) and exptime > 0 else None
    det, run_cfg = config.detection, config.run
    box = det.background_box_px
    if run_cfg.tile_size_px % box or run_cfg.halo_px % box:
        raise InputError(f"run.tile_size_px ({run_cfg.tile_size_px}) and run.halo_px ({run_cfg.halo_px}) must be "
                         f"multiples of detection.background_box_px ({box})")
    provenance = {
        "galsurvey_version": __version__,
        "input": {"mosaic": {**_file_identity(mosaic.path), "hdu": mosaic.hdu, "nx": mosaic.nx, "ny": mosaic.ny},
                  "noise_map": None if noise_map is None else {**_file_identity(noise_map.path), "kind": kind},
                  "psf": "configured model" if psf is None else _file_identity(Path(psf)),
                  "zero_point": zp, "pixel_scale_arcsec": scale, "exposure_time_s": exptime},
        "model": models.sersic.card["name"], "model_sha256": models.sersic.card["sha256"],
        "bd_model": models.bulge_disk.card["name"], "bd_model_sha256": models.bulge_disk.card["sha256"],
        "config": config.to_dict(),
    }
    return RunInputs(mosaic, noise_map, kind, psf_image, zp, scale, exptime, config,
                     None if model_dir is None else str(model_dir),
                     None if bd_model_dir is None else str(bd_model_dir), Path(outdir), provenance)


# --------------------------------------------------------------------------------------
# The tile task


_MODELS: dict = {}


def _models(model_dir, bd_model_dir):
    """The CNNs, loaded once per worker process."""
    from .nets.predict import ModelSet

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


def _read_tile(tile, inputs: RunInputs):
    """Pixels, bad-pixel mask and (when a map was given) rms of a tile's read region."""
    box = tile.read_box
    data = inputs.mosaic.read(*box)
    bad = ~np.isfinite(data)
    map_rms = None
    if inputs.noise_map is not None:
        values = inputs.noise_map.read(*box)
        good = np.isfinite(values) & (values > 0)
        bad |= ~good
        with np.errstate(divide="ignore", invalid="ignore"):
            map_rms = np.where(good, 1.0 / np.sqrt(values) if inputs.noise_kind == "weight" else values, np.nan)
        map_rms = map_rms.astype(np.float32)
    return data, bad, map_rms


def in_baseline(object_ids: np.ndarray, mode: str, fraction: float, seed: int) -> np.ndarray:
    """Which objects get the classical fit: all, none, or a sample chosen by a hash of (seed, object_id)."""
    if mode == "all":
        return np.ones(len(object_ids), bool)
    if mode == "none":
        return np.zeros(len(object_ids), bool)
    u = np.array([int.from_bytes(hashlib.blake2b(f"{seed}:{int(i)}".encode(), digest_size=8).digest(), "little")
                  for i in object_ids], dtype=np.float64) / 2.0**64
    return u < fraction


def process_tile(tile, inputs: RunInputs) -> dict:
    """Detect, cut out, measure and fit the sources a tile owns; write its cutouts and catalog part.

    Returns a summary: ``tile``, ``n_objects``, ``part`` (file name), ``sha256`` (of the part),
    ``seconds`` per stage.

    Raises
    ------
    TileError
        If the tile holds more sources than ``run.max_sources_per_tile``.
    """
    from .cutouts import extract_cutouts, write_cutouts
    from .detect.segment import background_maps, detect

    cfg = inputs.config
    t = {"start": time.perf_counter()}
    data, bad, map_rms = _read_tile(tile, inputs)
    rx0, ry0, rx1, ry1 = tile.read_box
    t["read"] = time.perf_counter()
    bkg, bkg_rms = background_maps(data, bad, (rx0, ry0), cfg.detection)
    rms = map_rms if map_rms is not None else bkg_rms
    bad |= ~np.isfinite(rms)
    image = np.where(bad, np.nan, data - bkg).astype(np.float32)
    core = (tile.x0 - rx0, tile.y0 - ry0, tile.x1 - rx0, tile.y1 - ry0)
    det = detect(image, rms, bad, cfg.detection, inputs.exposure_time_s, core=core,
                 keep=lambda x, y: tile.owns(x + rx0, y + ry0) & np.isfinite(x) & np.isfinite(y))
    t["detect"] = time.perf_counter()

    table = det.table
    x = table["x"] + rx0 if table else np.zeros(0)
    y = table["y"] + ry0 if table else np.zeros(0)
    order = np.lexsort((x, y))  # rank in the tile: by y, then x
    n = len(order)
    if n > inputs.slots_per_tile:
        raise TileError(f"{tile.name} has {n} sources, more than run.max_sources_per_tile = "
                        f"{inputs.slots_per_tile}; raise it or lower run.tile_size_px")
    object_ids = (np.int64(tile.index) << ID_SHIFT) + np.arange(n, dtype=np.int64)
    x, y = x[order], y[order]
    rows = {k: np.asarray(v)[order] for k, v in table.items() if k != "bbox"} if n else {}
    bboxes = [table["bbox"][i] for i in order] if n else []
    cutouts = extract_cutouts(image, rms, bad, det.segmentation, rows.get("label", np.zeros(0, int)), x, y,
                              (rx0, ry0), (tile.ny, tile.nx))
    first_slot = tile.index * inputs.slots_per_tile
    write_cutouts(inputs.outdir / "cutouts.zarr", first_slot, cutouts, object_ids)
    t["cutouts"] = time.perf_counter()

    columns = _cnn_columns(cutouts, object_ids, inputs)
    t["cnn"] = time.perf_counter()
    columns.update(_fit_columns(cutouts, object_ids, columns, inputs))
    t["fit"] = time.perf_counter()

    columns.update(_detection_columns(tile, inputs, rows, x, y, object_ids, cutouts, first_slot))
    columns["flags"] = _flags(rows, bboxes, cutouts, data.shape, tile, columns, cfg.sersic.mag_range)
    part = inputs.outdir / "catalog.parquet" / part_name(tile.index)
    write_catalog_part(columns, part, {**inputs.provenance, "tile": _tile_meta(tile)})
    t["write"] = time.perf_counter()
    stages = ("read", "detect", "cutouts", "cnn", "fit", "write")
    previous = ["start", *stages[:-1]]
    return {"tile": tile.index, "n_objects": n, "part": part.name, "sha256": sha256_file(part),
            "n_fitted": int(np.count_nonzero(columns["fit_status"] != None)),  # noqa: E711
            "seconds": {s: round(t[s] - t[p], 4) for s, p in zip(stages, previous, strict=True)}}


def _tile_meta(tile) -> dict:
    return {"index": tile.index, "core": [tile.x0, tile.y0, tile.x1, tile.y1], "read": list(tile.read_box)}


def _cnn_columns(cutouts, object_ids, inputs: RunInputs) -> dict:
    from .cutouts import fill_masked
    from .measure import StampInput, cnn_measure
    from .nets.device import set_threads

    set_threads(_worker_threads())
    stamps = StampInput(fill_masked(cutouts, object_ids), inputs.pixel_scale_arcsec, inputs.zero_point,
                        inputs.psf, cutouts.background_rms, inputs.exposure_time_s, str(inputs.mosaic.path),
                        masks=cutouts.masks != 0)
    columns, _ = cnn_measure(_models(inputs.model_dir, inputs.bd_model_dir), stamps,
                             batch_size=inputs.config.run.batch_size)
    return columns


def _fit_columns(cutouts, object_ids, cnn: dict, inputs: RunInputs) -> dict:
    """The fit_* columns: both classical fits for the galaxies in the baseline (not the stars), null for the
    others."""
    from .fit.guarded import shared_fitter
    from .measure import FLAG_STAR, fit_columns, galaxy_rows

    run_cfg = inputs.config.run
    chosen = in_baseline(object_ids, run_cfg.baseline, run_cfg.baseline_fraction, run_cfg.baseline_seed)
    galaxy = np.zeros(len(object_ids), bool)
    galaxy[galaxy_rows(cnn["cnn_flags"])] = True
    fittable = galaxy & np.isfinite(cutouts.background_rms)
    rows = np.flatnonzero(chosen & fittable)
    fits = {"sersic": [], "bulge_disk": []}
    for k in rows:
        for model, results in fits.items():
            results.append(shared_fitter(run_cfg.fit_time_limit_s).fit(
                cutouts.images[k], model=model, mask=cutouts.masks[k] != 0, psf=inputs.psf,
                background_rms=float(cutouts.background_rms[k]), zero_point=inputs.zero_point,
                pixel_scale_arcsec=inputs.pixel_scale_arcsec, exposure_time_s=inputs.exposure_time_s))
    cols = fit_columns(fits["sersic"], fits["bulge_disk"], len(object_ids), rows)
    # Chosen galaxies that cannot be fitted (an empty stamp, no noise estimate) are failed fits; stars are not fitted.
    unfittable = np.flatnonzero(chosen & ~fittable & ((cnn["cnn_flags"] & FLAG_STAR) == 0))
    cols["fit_status"][unfittable] = cols["fit_bd_status"][unfittable] = "failed"
    return cols


def _detection_columns(tile, inputs: RunInputs, rows: dict, x, y, object_ids, cutouts, first_slot) -> dict:
    n = len(object_ids)
    get = lambda key: rows.get(key, np.zeros(0))  # noqa: E731
    wcs = inputs.mosaic.wcs()
    ra, dec = wcs.pixel_to_world_values(x, y) if n else (np.zeros(0), np.zeros(0))
    kron, kron_err = get("kron_flux"), get("kron_flux_err")
    with np.errstate(all="ignore"):
        mag_kron = np.where(kron > 0, flux_to_mag(kron, inputs.zero_point), np.nan)
        mag_kron_err = np.where(kron > 0, 2.5 / np.log(10) * kron_err / kron, np.nan)
    return {
        "object_id": object_ids, "tile_id": np.full(n, tile.index, np.int32),
        "cutout_index": first_slot + np.arange(n, dtype=np.int64), "x": x, "y": y,
        "ra": np.asarray(ra, float), "dec": np.asarray(dec, float), "area": get("area"),
        "segment_flux": get("segment_flux"), "segment_flux_err": get("segment_flux_err"),
        "kron_flux": kron, "kron_flux_err": kron_err, "mag_kron": mag_kron, "mag_kron_err": mag_kron_err,
        "kron_radius": get("kron_radius"), "semimajor_sigma": get("semimajor_sigma"),
        "semiminor_sigma": get("semiminor_sigma"), "det_pa": wrap_pa(get("orientation") - 90.0),
        "max_value": get("max_value"), "background_rms": cutouts.background_rms,
    }


def _flags(rows: dict, bboxes: list, cutouts, read_shape: tuple[int, int], tile, columns: dict,
           mag_range: tuple[float, float]) -> np.ndarray:
    """The ``flags`` bits (CATALOG_FLAGS) of a tile's sources; ``mag_range`` is the CNN's training range."""
    from .cutouts import BAD, NEIGHBOUR, OUTSIDE

    n = len(bboxes)
    flags = np.zeros(n, np.int32)
    if n == 0:
        return flags
    c = STAMP_SIZE // 2
    near = (slice(c - 10, c + 11), slice(c - 10, c + 11))
    flags |= np.where((cutouts.masks & OUTSIDE).any(axis=(1, 2)), FLAG_EDGE, 0)
    flags |= np.where((cutouts.masks[:, near[0], near[1]] & BAD).any(axis=(1, 2)), FLAG_BAD, 0)
    flags |= np.where((cutouts.masks & NEIGHBOUR).any(axis=(1, 2)), FLAG_NEIGHBOURS, 0)
    flags |= np.where(rows["deblended"], FLAG_DEBLENDED, 0)
    flags |= np.where(rows["too_big_to_deblend"], FLAG_NOT_DEBLENDED, 0)
    rx0, ry0, rx1, ry1 = tile.read_box
    h, w = read_shape
    for k, (sy, sx) in enumerate(bboxes):
        cut_x = (sx.start == 0 and rx0 > 0) or (sx.stop == w and rx1 < tile.nx)
        cut_y = (sy.start == 0 and ry0 > 0) or (sy.stop == h and ry1 < tile.ny)
        if cut_x or cut_y:
            flags[k] |= FLAG_CUT
    lo, hi = mag_range
    with np.errstate(invalid="ignore"):
        inside = (columns["mag_kron"] >= lo - RANGE_MARGIN_MAG) & (columns["mag_kron"] <= hi + RANGE_MARGIN_MAG)
    flags |= np.where(inside, 0, FLAG_RANGE)
    flags |= np.where((columns["fit_status"] == "timed_out") | (columns["fit_bd_status"] == "timed_out"),
                      FLAG_TIMEOUT, 0)
    flags |= np.where(columns["class"] == "star", FLAG_STAR, 0)
    return flags.astype(np.int32)


# --------------------------------------------------------------------------------------
# The driver


@dataclass(frozen=True)
class RunResult:
    """What a run did."""

    outdir: Path
    n_tiles: int
    n_objects: int
    n_fitted: int
    seconds: float
    failed: dict  # tile index -> reason
    skipped: int  # tiles already done (resume)
    report: Path | None

    @property
    def complete(self) -> bool:
        return not self.failed

    @property
    def catalog(self) -> Path:
        return self.outdir / "catalog.parquet"


def _fingerprint(inputs: RunInputs) -> str:
    text = json.dumps(inputs.provenance, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _is_run_dir(path: Path) -> bool:
    try:
        return json.loads((path / "run.json").read_text()).get("format") == RUN_FORMAT
    except (OSError, ValueError):
        return False


def _write_json(path: Path, doc: dict) -> None:
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(json.dumps(doc, indent=1, default=str))
    os.replace(tmp, path)


def _claim_outdir(outdir: Path, inputs: RunInputs, *, resume: bool, overwrite: bool) -> dict:
    """Create, reuse (resume) or replace (overwrite) the output directory; returns the manifest."""
    fingerprint = _fingerprint(inputs)
    exists = outdir.exists() and (not outdir.is_dir() or any(outdir.iterdir()))
    if exists and resume:
        if not _is_run_dir(outdir):
            raise OutputExistsError(f"{outdir} is not a galsurvey run directory; --resume needs the OUTDIR of the "
                                    f"run to continue")
        run_doc = json.loads((outdir / "run.json").read_text())
        if run_doc.get("fingerprint") != fingerprint:
            raise InputError(f"{outdir} was made from other inputs or another configuration; resume with the same "
                             f"mosaic, maps, PSF, pipeline and model, or choose another OUTDIR")
        if (outdir / "manifest.json").exists():
            return _verified(outdir, json.loads((outdir / "manifest.json").read_text()))
        return _new_stores(outdir, inputs)  # killed while the stores were being created
    if exists and not overwrite:
        raise OutputExistsError(f"{outdir} is not empty; continue that run with --resume, replace it with --overwrite, "
                                f"or choose another OUTDIR")
    if exists:
        if not _is_run_dir(outdir):
            raise OutputExistsError(f"{outdir} is not a galsurvey run directory; --overwrite will not delete it: "
                                    f"choose another OUTDIR")
        shutil.rmtree(outdir)
    if not outdir.parent.is_dir():
        raise InputError(f"cannot write {outdir}: directory {outdir.parent} does not exist")
    outdir.mkdir(exist_ok=True)
    # run.json first: from here on the directory is recognisably a run (for --resume and --overwrite).
    _write_json(outdir / "run.json", {"format": RUN_FORMAT, "fingerprint": fingerprint,
                                      "schema_version": SCHEMA_VERSION, **inputs.provenance})
    return _new_stores(outdir, inputs)


def _new_stores(outdir: Path, inputs: RunInputs) -> dict:
    """Create the catalog directory, cutouts.zarr and, last, an empty manifest."""
    from .cutouts import create_cutout_store

    shutil.rmtree(outdir / "cutouts.zarr", ignore_errors=True)
    (outdir / "catalog.parquet").mkdir(exist_ok=True)
    tiles = _tiles_of(inputs)
    create_cutout_store(outdir / "cutouts.zarr", n_slots=len(tiles) * inputs.slots_per_tile,
                        chunk=inputs.config.run.cutout_chunk, slots_per_tile=inputs.slots_per_tile, psf=inputs.psf,
                        attrs={"pixel_scale_arcsec": inputs.pixel_scale_arcsec, "zero_point_ab": inputs.zero_point,
                               "exposure_time_s": inputs.exposure_time_s, "slots_per_tile": inputs.slots_per_tile,
                               "mosaic": str(inputs.mosaic.path)})
    manifest = {"format": RUN_FORMAT, "n_tiles": len(tiles), "completed": {}, "failed": {}}
    _write_json(outdir / "manifest.json", manifest)
    return manifest


def _verified(outdir: Path, manifest: dict) -> dict:
    """The manifest without the tiles whose part is missing or does not match its checksum."""
    done = {}
    for key, entry in manifest.get("completed", {}).items():
        part = outdir / "catalog.parquet" / entry["part"]
        if part.exists() and sha256_file(part) == entry["sha256"]:
            done[key] = entry
    return {**manifest, "completed": done, "failed": {}}


def _tiles_of(inputs: RunInputs):
    from .detect.tiles import make_tiles

    r = inputs.config.run
    return make_tiles(inputs.mosaic.nx, inputs.mosaic.ny, r.tile_size_px, r.halo_px)


def run(mosaic_path, outdir, *, weight=None, rms=None, psf=None, zeropoint=None, hdu=None, baseline=None,
        pipeline=None, scheduler=None, cluster=None, workers=None, resume=False, overwrite=False, model_dir=None,
        bd_model_dir=None, progress=True, report=True, echo=print) -> RunResult:
    """Run the survey pipeline on a mosaic (see the module docstring and docs/pipeline.md).

    Raises
    ------
    InputError, ConfigError, OutputExistsError
        Before anything is written, for unusable inputs or an OUTDIR in the way.
    """
    import dataclasses

    from .cluster import connect

    config = load_config(pipeline)
    if baseline is not None:
        config = config.replace(run=dataclasses.replace(config.run, baseline=baseline))
    outdir = Path(outdir)
    inputs = prepare_inputs(mosaic_path, outdir, weight=weight, rms=rms, psf=psf, zeropoint=zeropoint, hdu=hdu,
                            config=config, model_dir=model_dir, bd_model_dir=bd_model_dir)
    t0 = time.perf_counter()
    manifest = _claim_outdir(outdir, inputs, resume=resume, overwrite=overwrite)
    tiles = _tiles_of(inputs)
    todo = [t for t in tiles if f"{t.index:05d}" not in manifest["completed"]]
    skipped = len(tiles) - len(todo)
    with connect(scheduler=scheduler, cluster=cluster, workers=workers, config=config.cluster, echo=echo) as client:
        _run_tiles(client, todo, inputs, manifest, outdir, progress)
    done = manifest["completed"].values()
    n_objects = sum(e["n_objects"] for e in done)
    report_path = None
    if report and not manifest["failed"]:
        from .report import write_report

        report_path = write_report(outdir)
    return RunResult(outdir, len(tiles), n_objects, sum(e["n_fitted"] for e in done), time.perf_counter() - t0,
                     {int(k): v for k, v in manifest["failed"].items()}, skipped, report_path)


def _run_tiles(client, todo, inputs: RunInputs, manifest: dict, outdir: Path, progress: bool) -> None:
    """Submit the tiles, record each as it finishes (manifest.json), keep going past failed tiles."""
    from distributed import as_completed
    from tqdm import tqdm

    token = _fingerprint(inputs)[:12]
    futures = [client.submit(process_tile, tile, inputs, key=f"{tile.name}-{token}", pure=False) for tile in todo]
    bar = tqdm(total=len(todo), unit="tile", disable=not progress, dynamic_ncols=True)
    objects = 0
    try:
        for future in as_completed(futures):
            key = future.key.split("-")[1]
            if future.status == "finished":
                summary = future.result()
                manifest["completed"][key] = summary
                objects += summary["n_objects"]
            else:
                exc = future.exception()
                manifest["failed"][key] = f"{type(exc).__name__}: {exc}"
            future.release()
            _write_json(outdir / "manifest.json", manifest)
            bar.update(1)
            bar.set_postfix(objects=objects, failed=len(manifest["failed"]))
    finally:
        bar.close()
