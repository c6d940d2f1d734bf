"""A survey: several mosaics (fields) in one run, one Dask graph over all their tiles, one catalog.

``galsurvey run survey.yaml -o OUTDIR`` (or ``galsurvey run a.fits b.fits -o OUTDIR``) runs every
field's tiles on one cluster. Each field is an ordinary run directory under ``OUTDIR/fields/<name>/``
(its own manifest, so ``--resume`` works per field and per tile). When every field is complete the
survey catalog ``OUTDIR/catalog.parquet/`` is written from the fields' catalogs, with each object
that lies in the overlap of two fields kept once.

The owner rule: detections of two fields within :data:`DUPLICATE_RADIUS_PX` pixels of each other on
the sky are one object, and it is kept from the field where it lies farthest from the mosaic's edge
(``edge_distance_px``; a tie goes to the field listed first). The kept row names the other detection
(``duplicate_field``, ``duplicate_object_id``). A field whose inputs are unusable is reported and
skipped; the others finish (exit status 3).

Survey file (paths relative to it)::

    fields:
      - name: gs-1              # optional: the mosaic's file stem
        mosaic: gs1_drz.fits
        weight: gs1_wht.fits    # or rms: (optional, as for run)
        psf: f160w_psf.fits     # optional
        zero_point: 25.9463     # optional
        hdu: 0                  # optional

Output directory::

    OUTDIR/
      survey.json             the fields (written first)
      fields/<name>/          a run directory per field (run.json, manifest.json, catalog.parquet/, cutouts.zarr/)
      catalog.parquet/        part-<field>-<tile>.parquet: the survey catalog (catalog columns + survey columns)
      catalog.hats/           the survey catalog as HATS (with galsurvey[hats])
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import yaml
from scipy.spatial import cKDTree

from ..cluster import connect, local_workers
from ..errors import GalSurveyError, InputError, OutputExistsError
from ..io.catalog import survey_catalog_schema
from ..io.hats import hats_available, write_hats
from ..io.tables import read_table_metadata, write_table
from .driver import (
    ReportsBeside,
    TileJob,
    _claim_outdir,
    _run_tiles,
    _tiles_of,
    _write_json,
    hats_on_fresh_workers,
    resolved_config,
)
from .inputs import RunInputs, input_warning, prepare_inputs

__all__ = ["DUPLICATE_RADIUS_PX", "FIELD_SHIFT", "SurveyField", "SurveyResult", "fields_of_mosaics", "load_survey",
           "resolve_overlaps", "run_survey", "write_survey_catalog"]

#: Detections of two fields closer than this (pixels of the finer field) are the same object.
DUPLICATE_RADIUS_PX = 1.0
#: survey_object_id = field_index * 2**FIELD_SHIFT + object_id (the field's own id).
FIELD_SHIFT = 44
SURVEY_FORMAT = "galsurvey-survey-1"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass(frozen=True)
class SurveyField:
    """One mosaic of a survey and its own maps, PSF, zero point and HDU (as for :func:`~galsurvey.pipeline.run`)."""

    name: str
    mosaic: Path
    weight: Path | None = None
    rms: Path | None = None
    psf: Path | None = None
    zero_point: float | None = None
    hdu: int | str | None = None


@dataclass(frozen=True)
class SurveyResult:
    """What a survey run did.

    Attributes
    ----------
    outdir : Path
    n_fields : int
        Fields in the survey file.
    n_objects : int
        Rows of the survey catalog (each object once); 0 until every field is complete.
    n_duplicates : int
        Detections dropped because another field owns them.
    seconds : float
    skipped_fields : dict
        Field name -> why its inputs were refused.
    failed_tiles : dict
        Field name -> {tile index: reason}.
    catalog : Path or None
        ``OUTDIR/catalog.parquet`` when written.
    """

    outdir: Path
    n_fields: int
    n_objects: int
    n_duplicates: int
    seconds: float
    skipped_fields: dict = field(default_factory=dict)
    failed_tiles: dict = field(default_factory=dict)
    catalog: Path | None = None

    @property
    def complete(self) -> bool:
        """Every field ran and every tile finished (the survey catalog is written)."""
        return not self.skipped_fields and not self.failed_tiles


def load_survey(path) -> list[SurveyField]:
    """The fields of a survey file (YAML, ``fields:``; paths relative to the file).

    Raises
    ------
    InputError
        If the file is not a survey file, a field lacks its mosaic, or two fields share a name.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"cannot read survey file {path}: {exc}") from None
    entries = doc.get("fields") if isinstance(doc, dict) else None
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{path} has no 'fields:' list; a survey file lists each field's mosaic (docs/pipeline.md)")
    known = {"name", "mosaic", "weight", "rms", "psf", "zero_point", "hdu"}
    fields = []
    for k, entry in enumerate(entries):
        if not isinstance(entry, dict) or "mosaic" not in entry:
            raise InputError(f"{path}: field {k + 1} has no 'mosaic:'; give each field's mosaic file")
        unknown = set(entry) - known
        if unknown:
            raise InputError(f"{path}: field {k + 1} has unknown keys {sorted(unknown)}; expected {sorted(known)}")

        def file(key, entry=entry):
            return None if entry.get(key) is None else (path.parent / str(entry[key])).resolve()

        fields.append(SurveyField(str(entry.get("name") or _stem(Path(entry["mosaic"]))), file("mosaic"),
                                  file("weight"), file("rms"), file("psf"), entry.get("zero_point"),
                                  entry.get("hdu")))
    return _checked(fields, str(path))


def fields_of_mosaics(paths) -> list[SurveyField]:
    """One field per mosaic, named by the file stems (``galsurvey run a.fits b.fits``)."""
    return _checked([SurveyField(_stem(Path(p)), Path(p)) for p in paths], "the mosaics")


def _stem(path: Path) -> str:
    return path.name[:-5] if path.name.endswith(".fits") else path.stem


def _checked(fields: list[SurveyField], where: str) -> list[SurveyField]:
    names = [f.name for f in fields]
    for name in names:
        if not _NAME.match(name):
            raise InputError(f"{where}: field name {name!r} is not a plain file name; use letters, digits, . _ -")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"{where}: field names {dupes} occur twice; give each field its own name")
    mosaics = [str(Path(f.mosaic).resolve()) for f in fields]
    twice = sorted({m for m in mosaics if mosaics.count(m) > 1})
    if twice:
        raise InputError(f"{where}: mosaic {twice[0]} is listed in two fields; list each mosaic once")
    return fields


def run_survey(fields: list[SurveyField], outdir, *, baseline=None, config=None, scheduler=None, cluster=None,
               workers=None, resume=False, overwrite=False, model_dir=None, bd_model_dir=None, force_domain=False,
               progress=True, report=True, echo=print) -> SurveyResult:
    """Run the pipeline on every field of a survey in one Dask graph and write the survey catalog.

    Parameters are those of :func:`~galsurvey.pipeline.run`, with ``fields`` in place of the mosaic and its
    maps. Each field's inputs are checked first: a field that is refused is reported through ``echo`` and
    skipped (``SurveyResult.skipped_fields``); if every field is refused nothing is written.

    Raises
    ------
    InputError, OutputExistsError
        Before anything is written: no usable field, or an output directory in the way.
    """
    config = resolved_config(config, baseline)
    outdir = Path(outdir)
    t0 = time.perf_counter()
    inputs, skipped = {}, {}
    for f in fields:
        try:
            inputs[f.name] = prepare_inputs(f.mosaic, outdir / "fields" / f.name, weight=f.weight, rms=f.rms,
                                            psf=f.psf, zero_point=f.zero_point, hdu=f.hdu, config=config,
                                            model_dir=model_dir, bd_model_dir=bd_model_dir,
                                            force_domain=force_domain)
            if (warning := input_warning(inputs[f.name])) is not None:
                print(f"warning: field {f.name}: {warning}", file=sys.stderr, flush=True)
        except GalSurveyError as exc:
            skipped[f.name] = str(exc)
            echo(f"galsurvey: field {f.name} skipped: {exc}")
    if not inputs:
        raise InputError("no field of the survey has usable inputs; fix them (each reason is above) and rerun")
    _claim_survey(outdir, fields, resume=resume, overwrite=overwrite)
    jobs = []
    for inp in inputs.values():
        inp = dataclasses.replace(inp, progress=progress)
        manifest = _claim_outdir(inp.outdir, inp, resume=resume, overwrite=False)
        todo = [t for t in _tiles_of(inp) if f"{t.index:05d}" not in manifest["completed"]]
        jobs.append(TileJob(inp, todo, manifest, inp.outdir))
    with ReportsBeside() as reports:
        with connect(scheduler=scheduler, cluster=cluster, workers=workers, config=config.cluster,
                     echo=echo) as client:
            _run_tiles(client, jobs, progress)
            failed = {job.inputs.outdir.name: {int(k): v for k, v in job.manifest["failed"].items()}
                      for job in jobs if job.manifest["failed"]}
            for job in jobs:
                if report and not job.manifest["failed"]:
                    reports.submit(job.outdir)
            n_objects = n_duplicates = 0
            catalog = None
            if not failed and not skipped:
                order = [f.name for f in fields]
                n_objects, n_duplicates = write_survey_catalog(outdir, [inputs[n] for n in order])
                catalog = outdir / "catalog.parquet"
            hats = catalog is not None and config.run.hats and hats_available()
            fresh = hats_on_fresh_workers(scheduler, cluster, n_objects)
            if hats and not fresh:
                echo(f"wrote {write_hats(outdir, client=client)}")
        if hats and fresh:
            echo(f"wrote {write_hats(outdir, workers=local_workers(workers))}")
    return SurveyResult(outdir, len(fields), n_objects, n_duplicates, time.perf_counter() - t0, skipped, failed,
                        catalog)


def _claim_survey(outdir: Path, fields: list[SurveyField], *, resume: bool, overwrite: bool) -> None:
    """Create, reuse (resume) or replace (overwrite) a survey's output directory."""
    doc = {"format": SURVEY_FORMAT, "fields": [{"name": f.name, "mosaic": str(f.mosaic)} for f in fields]}
    exists = outdir.exists() and (not outdir.is_dir() or any(outdir.iterdir()))
    is_survey = (outdir / "survey.json").is_file()
    if exists and resume:
        if not is_survey:
            raise OutputExistsError(f"{outdir} is not a galsurvey survey directory; resume needs the output "
                                    f"directory of the survey to continue", arguments=("resume",))
        if json.loads((outdir / "survey.json").read_text()).get("fields") != doc["fields"]:
            raise InputError(f"{outdir} was made for other fields; resume with the same survey file")
        return
    if exists and not overwrite:
        raise OutputExistsError(f"{outdir} is not empty; continue that survey with resume, replace it with "
                                f"overwrite, or choose another output directory", arguments=("resume", "overwrite"))
    if exists:
        if not is_survey:
            raise OutputExistsError(f"{outdir} is not a galsurvey survey directory; overwrite will not delete it: "
                                    f"choose another OUTDIR")
        shutil.rmtree(outdir)
    if not outdir.parent.is_dir():
        raise InputError(f"cannot write {outdir}: directory {outdir.parent} does not exist")
    (outdir / "fields").mkdir(parents=True, exist_ok=True)
    _write_json(outdir / "survey.json", doc)


def write_survey_catalog(outdir: Path, fields: list[RunInputs]) -> tuple[int, int]:
    """Write ``outdir/catalog.parquet/`` from the fields' catalogs with the overlaps resolved (the module's
    owner rule); returns (objects kept, duplicates dropped). Reads the positions of all objects, then one
    field part at a time."""
    positions = [_positions(inp) for inp in fields]
    owner, other = resolve_overlaps(positions, min(inp.pixel_scale_arcsec for inp in fields))
    target = outdir / "catalog.parquet"
    shutil.rmtree(target, ignore_errors=True)
    target.mkdir()
    schema = survey_catalog_schema()
    names = [inp.outdir.name for inp in fields]
    # every object's field and survey_object_id, over all fields in order (the indices of resolve_overlaps)
    field_of = np.concatenate([np.full(len(pos["ra"]), k) for k, pos in enumerate(positions)])
    survey_ids = np.concatenate([(np.int64(k) << FIELD_SHIFT) + pos["object_id"]
                                 for k, pos in enumerate(positions)])
    kept = dropped = offset = 0
    for index, (inp, pos) in enumerate(zip(fields, positions, strict=True)):
        for part in sorted((inp.outdir / "catalog.parquet").glob("part-*.parquet")):
            table = pq.read_table(part).to_pandas()
            rows = pos["row_of_part"][part.name]  # in this field
            keep = owner[offset + rows]
            kept, dropped = kept + int(keep.sum()), dropped + int((~keep).sum())
            columns = {c: table[c].to_numpy()[keep] for c in table.columns}
            dup = other[offset + rows][keep]
            has_dup = dup >= 0
            columns.update({
                "field": np.full(int(keep.sum()), names[index], dtype=object),
                "field_index": np.full(int(keep.sum()), index, np.int32),
                "survey_object_id": survey_ids[offset + rows][keep],
                "edge_distance_px": pos["edge"][rows][keep],
                "duplicate_field": np.where(has_dup, np.array(names, dtype=object)[field_of[dup]], None),
                "duplicate_object_id": np.where(has_dup, survey_ids[dup].astype(object), None),
            })
            meta = {**read_table_metadata(part), "survey": {"field": names[index], "field_index": index,
                                                            "fields": names}}
            write_table(columns, target / f"part-{index:04d}-{part.name.removeprefix('part-')}", schema=schema,
                        metadata=meta, nan_as_null=True)
        offset += len(pos["ra"])
    return kept, dropped


def _positions(inp: RunInputs) -> dict:
    """ra, dec, object ids and distance to the mosaic's edge of every object of a field, in part order."""
    ra, dec, ids, edge, row_of_part, start = [], [], [], [], {}, 0
    for part in sorted((inp.outdir / "catalog.parquet").glob("part-*.parquet")):
        t = pq.read_table(part, columns=["object_id", "x", "y", "ra", "dec"]).to_pandas()
        ra.append(t.ra.to_numpy(float))
        dec.append(t.dec.to_numpy(float))
        ids.append(t.object_id.to_numpy(np.int64))
        x, y = t.x.to_numpy(float), t.y.to_numpy(float)
        edge.append(np.minimum.reduce([x + 0.5, y + 0.5, inp.mosaic.nx - 0.5 - x, inp.mosaic.ny - 0.5 - y]))
        row_of_part[part.name] = np.arange(start, start + len(t))
        start += len(t)
    cat = lambda parts, dtype=float: np.concatenate(parts) if parts else np.zeros(0, dtype)  # noqa: E731
    return {"ra": cat(ra), "dec": cat(dec), "object_id": cat(ids, np.int64), "edge": cat(edge),
            "row_of_part": row_of_part}


def resolve_overlaps(positions: list[dict], pixel_scale_arcsec: float) -> tuple[np.ndarray, np.ndarray]:
    """Which detection of each overlap group to keep (the module's owner rule).

    Parameters
    ----------
    positions : list of dict
        Per field, ``ra``, ``dec`` (deg) and ``edge`` (pixels from the mosaic's edge) of its objects.
    pixel_scale_arcsec : float
        The finest field's pixel scale (the match radius is :data:`DUPLICATE_RADIUS_PX` of its pixels).

    Returns
    -------
    keep : (N,) bool array
        Over all fields' objects, field after field.
    other : (N,) int array
        For a kept object, the global index of the best other detection of its group (-1: none).
    """
    ra = np.concatenate([p["ra"] for p in positions])
    dec = np.concatenate([p["dec"] for p in positions])
    edge = np.concatenate([p["edge"] for p in positions])
    field_of = np.concatenate([np.full(len(p["ra"]), k) for k, p in enumerate(positions)])
    keep, other = np.ones(len(ra), bool), np.full(len(ra), -1, np.int64)
    ok = np.isfinite(ra) & np.isfinite(dec)
    if ok.sum() < 2 or len(positions) < 2:
        return keep, other
    r, d = np.radians(ra[ok]), np.radians(dec[ok])
    xyz = np.column_stack([np.cos(d) * np.cos(r), np.cos(d) * np.sin(r), np.sin(d)])
    chord = 2 * np.sin(np.radians(DUPLICATE_RADIUS_PX * pixel_scale_arcsec / 3600) / 2)
    index = np.flatnonzero(ok)
    pairs = [(index[a], index[b]) for a, b in cKDTree(xyz).query_pairs(chord)
             if field_of[index[a]] != field_of[index[b]]]
    parent = {}

    def root(i):
        while parent.get(i, i) != i:
            i = parent[i]
        return i

    for a, b in pairs:
        parent[root(a)] = root(b)
    groups = {}
    for i in {i for pair in pairs for i in pair}:
        groups.setdefault(root(i), []).append(i)
    for members in groups.values():
        ranked = sorted(members, key=lambda i: (-edge[i], field_of[i], i))
        keep[ranked[1:]] = False
        other[ranked[0]] = ranked[1]
    return keep, other
