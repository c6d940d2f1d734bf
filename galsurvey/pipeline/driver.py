"""The driver of a run: the output directory, the manifest of finished tiles, resume, and the tile tasks
submitted to a Dask cluster."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from distributed import as_completed

from ..cluster import connect, local_workers
from ..config import PipelineConfig, load_config
from ..detect.tiles import Tile, make_tiles
from ..errors import InputError, OutputExistsError
from ..io.catalog import SCHEMA_VERSION
from ..io.cutouts import create_cutout_store
from ..io.hats import PIXEL_THRESHOLD, hats_available, write_hats
from ..io.outputs import sha256_file, sha256_json
from ..progress import Progress
from ..report import write_report
from .inputs import RunInputs, input_warning, prepare_inputs

__all__ = ["EXIT_INCOMPLETE", "RunResult", "run"]

#: Exit status of a run that finished with some tiles failed (rerun with --resume).
EXIT_INCOMPLETE = 3
RUN_FORMAT = "galsurvey.run"
#: Seconds between two writes of a mosaic's manifest.json while its tiles finish (and once at the end): a
#: manifest of 10,000 tiles takes ~0.5 s to write. A run killed in between redoes those tiles on --resume.
MANIFEST_INTERVAL_S = 5.0


@dataclass(frozen=True)
class RunResult:
    """What a run did.

    Attributes
    ----------
    outdir : pathlib.Path
    n_tiles : int
    n_objects : int
        Rows of the catalog (all finished tiles, this run's and a resumed run's).
    n_fitted : int
        Objects with a classical fit.
    seconds : float
        Wall time of this run.
    failed : dict
        Tile index -> reason, for the tiles that failed.
    skipped : int
        Tiles already done by the run that was resumed.
    report : pathlib.Path or None
        report.html, when written (only for a complete run).
    """

    outdir: Path
    n_tiles: int
    n_objects: int
    n_fitted: int
    seconds: float
    failed: dict
    skipped: int
    report: Path | None

    @property
    def complete(self) -> bool:
        """True if every tile finished."""
        return not self.failed

    @property
    def catalog(self) -> Path:
        """The catalog's Parquet dataset directory."""
        return self.outdir / "catalog.parquet"


def _fingerprint(inputs: RunInputs) -> str:
    return sha256_json(inputs.provenance)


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
            raise OutputExistsError(f"{outdir} is not a galsurvey run directory; resume needs the output directory "
                                    f"of the run to continue", arguments=("resume",))
        run_doc = json.loads((outdir / "run.json").read_text())
        if run_doc.get("fingerprint") != fingerprint:
            raise InputError(f"{outdir} was made from other inputs or another configuration; resume with the same "
                             f"mosaic, maps, PSF, pipeline and model, or choose another OUTDIR")
        if (outdir / "manifest.json").exists():
            return _verified(outdir, json.loads((outdir / "manifest.json").read_text()))
        return _new_stores(outdir, inputs)  # killed while the stores were being created
    if exists and not overwrite:
        raise OutputExistsError(f"{outdir} is not empty; continue that run with resume, replace it with overwrite, "
                                f"or choose another output directory", arguments=("resume", "overwrite"))
    if exists:
        if not _is_run_dir(outdir):
            raise OutputExistsError(f"{outdir} is not a galsurvey run directory; overwrite will not delete it: "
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


def _tiles_of(inputs: RunInputs) -> list[Tile]:
    r = inputs.config.run
    return make_tiles(inputs.mosaic.nx, inputs.mosaic.ny, r.tile_size_px, r.halo_px)


def resolved_config(config, baseline: str | None) -> PipelineConfig:
    """The run's configuration: ``config`` (a PipelineConfig, a YAML path, or None for the built-in one) with
    ``baseline`` (when given) in place of its ``run.baseline``."""
    if not isinstance(config, PipelineConfig):
        config = load_config(config)
    if baseline is not None:
        config = config.replace(run=dataclasses.replace(config.run, baseline=baseline))
    return config


def run(mosaic_path, outdir, *, weight=None, rms=None, psf=None, zero_point=None, hdu=None, baseline=None,
        config=None, scheduler=None, cluster=None, workers=None, resume=False, overwrite=False, model_dir=None,
        bd_model_dir=None, force_domain=False, progress=True, report=True, echo=print) -> RunResult:
    """Run the survey pipeline on a mosaic (see :mod:`galsurvey.pipeline` and docs/pipeline.md).

    Parameters
    ----------
    mosaic_path : path-like
        The FITS mosaic (only ever read).
    outdir : path-like
        The run's output directory.
    weight, rms : path-like, optional
        An inverse-variance weight map or a background rms map of the mosaic (not both);
        default: the noise is measured from the mosaic.
    psf : path-like, optional
        A FITS PSF image at the mosaic's pixel scale (default: the configured instrument's).
    zero_point : float, optional
        AB zero point (default: the header's PHOTZP, MAGZERO, MAGZPT or ZEROPNT).
    hdu : int or str, optional
        The image HDU (default: the first 2-D image).
    baseline : {"none", "sample", "all"}, optional
        Overrides the configuration's ``run.baseline``.
    config : PipelineConfig or path-like, optional
        The pipeline configuration, or a YAML file of it (default: built-in).
    scheduler : str, optional
        Address of a running Dask scheduler.
    cluster : {"slurm", "pbs"}, optional
        Start workers as batch jobs (the configuration's ``cluster`` section).
    workers : int, optional
        Worker processes of the local cluster (default: all cores).
    resume, overwrite : bool
        Continue the run in ``outdir``, or replace it.
    model_dir, bd_model_dir : path-like, optional
        The models, as for ``measure`` (default: the shipped single-Sérsic and bulge + disk models).
    force_domain : bool
        Run although the PSF lies far outside the models' training domain (every object is flagged).
    progress : bool
        Show progress (a bar on a terminal, a line every few seconds in a log).
    report : bool
        Write report.html when the run is complete.
    echo : callable
        Where to say what cluster is used.

    Returns
    -------
    RunResult

    Raises
    ------
    InputError, ConfigError, OutputExistsError
        Before anything is written, for unusable inputs or an output directory in the way.
    """
    config = resolved_config(config, baseline)
    outdir = Path(outdir)
    inputs = prepare_inputs(mosaic_path, outdir, weight=weight, rms=rms, psf=psf, zero_point=zero_point, hdu=hdu,
                            config=config, model_dir=model_dir, bd_model_dir=bd_model_dir, force_domain=force_domain)
    inputs = dataclasses.replace(inputs, progress=progress)
    if (warning := input_warning(inputs)) is not None:
        print(f"warning: {warning}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    manifest = _claim_outdir(outdir, inputs, resume=resume, overwrite=overwrite)
    tiles = _tiles_of(inputs)
    todo = [t for t in tiles if f"{t.index:05d}" not in manifest["completed"]]
    skipped = len(tiles) - len(todo)
    with ReportsBeside() as reports:
        with connect(scheduler=scheduler, cluster=cluster, workers=workers, config=config.cluster,
                     echo=echo) as client:
            _run_tiles(client, [TileJob(inputs, todo, manifest, outdir)], progress)
            done = manifest["completed"].values()
            n_objects = sum(e["n_objects"] for e in done)
            if report and not manifest["failed"]:
                reports.submit(outdir)
            hats = not manifest["failed"] and config.run.hats and hats_available()
            fresh = hats_on_fresh_workers(scheduler, cluster, n_objects)
            if hats and not fresh:
                echo(f"wrote {write_hats(outdir, client=client)}")
        if hats and fresh:
            echo(f"wrote {write_hats(outdir, workers=local_workers(workers))}")
    return RunResult(outdir, len(tiles), n_objects, sum(e["n_fitted"] for e in done), time.perf_counter() - t0,
                     {int(k): v for k, v in manifest["failed"].items()}, skipped, next(iter(reports.paths), None))


class ReportsBeside:
    """Writes the ``report.html`` of finished runs on a thread of its own, beside what the driver does next (the
    HATS build, whose work runs on Dask workers): the report's ~8 s at 16384² (torch imported for the gallery's
    model images, the figures) no longer add to the run's wall time. Leaving the ``with`` block waits for
    them (after an error in the block, only the one being written); ``paths`` then holds the reports written, in
    the order submitted, and an exception of one is raised."""

    def __enter__(self) -> ReportsBeside:
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="galsurvey-report")
        self._futures = []
        self.paths: list[Path] = []
        return self

    def submit(self, outdir: Path) -> None:
        """Start writing ``outdir``'s report (after any submitted before)."""
        self._futures.append(self._pool.submit(write_report, outdir))

    def __exit__(self, exc_type, exc, tb) -> None:
        self._pool.shutdown(wait=True, cancel_futures=exc_type is not None)  # after an error, no report not begun
        if exc_type is None:
            self.paths = [future.result() for future in self._futures]


@dataclass
class TileJob:
    """The tiles of one mosaic still to do, with the manifest and output directory they are recorded in."""

    inputs: RunInputs
    todo: list
    manifest: dict
    outdir: Path


def _tile_task(tile: Tile, inputs: RunInputs) -> dict:
    """:func:`galsurvey.pipeline.tile.process_tile`, imported where it runs, and its summary as a plain dict (the
    manifest's entry): the driver never imports the tile module, so it never loads torch and the detection
    libraries (~0.2 GiB)."""
    from .tile import process_tile

    return dataclasses.asdict(process_tile(tile, inputs))


def hats_on_fresh_workers(scheduler, cluster, n_objects: int) -> bool:
    """Whether ``catalog.hats/`` is built on fresh local workers once the tile cluster is closed: for the run's
    own local cluster (neither a scheduler nor a batch cluster given) and a catalog of more than
    :data:`~galsurvey.io.hats.PIXEL_THRESHOLD` rows.

    The tile workers hold the networks and what the tiles left in their heaps (~1 GiB each), and a HATS pixel
    task up to that many rows (~0.3 GiB), so a large catalog gets workers of its own. A smaller one (a few MiB)
    is built where the tiles ran, which saves starting a cluster (the demo), as is any catalog on a
    scheduler's or batch cluster's workers.
    """
    return scheduler is None and cluster is None and n_objects > PIXEL_THRESHOLD


def _run_tiles(client, jobs: list[TileJob], progress: bool) -> None:
    """Submit the tiles of every job at once (one graph over all mosaics), record each as it finishes (its
    mosaic's manifest.json), keep going past failed tiles."""
    job_of = {}
    for job in jobs:
        token = _fingerprint(job.inputs)[:12]
        futures = client.map(_tile_task, job.todo, [job.inputs] * len(job.todo),
                             key=[f"{tile.name}-{token}" for tile in job.todo], pure=False)
        job_of.update((future, (job, tile)) for future, tile in zip(futures, job.todo, strict=True))
    bar = Progress("run", len(job_of), "tiles", enabled=progress)
    objects = failed = 0
    written = {id(job): time.monotonic() for job in jobs}  # when each manifest was last written
    try:
        for future in as_completed(list(job_of)):
            job, tile = job_of.pop(future)
            key = f"{tile.index:05d}"
            if future.status == "finished":
                summary = future.result()
                job.manifest["completed"][key] = summary
                objects += summary["n_objects"]
            else:
                exc = future.exception()
                job.manifest["failed"][key] = f"{type(exc).__name__}: {exc}"
                failed += 1
            future.release()
            if time.monotonic() - written[id(job)] >= MANIFEST_INTERVAL_S:
                _write_json(job.outdir / "manifest.json", job.manifest)
                written[id(job)] = time.monotonic()
            bar.update(1, objects=objects, failed=failed)
    finally:
        for job in jobs:
            _write_json(job.outdir / "manifest.json", job.manifest)
        bar.close()
