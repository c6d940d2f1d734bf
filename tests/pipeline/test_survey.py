"""A survey of four overlapping fields in one run: each object once, none lost, resume and a bad field."""

import numpy as np
import pandas as pd
import pytest
import yaml
from astropy.io import fits

from galsurvey.cli import main
from galsurvey.evaluate import isolated_galaxies, match_catalog
from galsurvey.pipeline.survey import FIELD_SHIFT, resolve_overlaps

from helpers import TILE

pytestmark = pytest.mark.e2e

FIELD = 576  # four 576² fields of the 1024² sky, overlapping by 128 px
ORIGINS = [(0, 0), (1024 - FIELD, 0), (0, 1024 - FIELD), (1024 - FIELD, 1024 - FIELD)]


def _cut(path, out, x0, y0, size=FIELD):
    """The size² section of a mosaic at (x0, y0), its WCS shifted to match."""
    with fits.open(path) as hdul:
        header = hdul[0].header.copy()
        header["CRPIX1"] -= x0
        header["CRPIX2"] -= y0
        fits.PrimaryHDU(hdul[0].data[y0:y0 + size, x0:x0 + size], header=header).writeto(out)


@pytest.fixture(scope="module")
def survey(sky):
    tmp, sim, pipeline = sky
    fields = []
    for k, (x0, y0) in enumerate(ORIGINS):
        _cut(sim.path, tmp / f"field{k}.fits", x0, y0)
        _cut(sim.noise_map_path, tmp / f"field{k}_wht.fits", x0, y0)
        fields.append({"name": f"f{k}", "mosaic": f"field{k}.fits", "weight": f"field{k}_wht.fits"})
    path = tmp / "survey.yaml"
    path.write_text(yaml.safe_dump({"fields": fields}))
    out = tmp / "run-survey"
    with_hats = tmp / "pipeline-hats.yaml"  # run writes catalog.hats (where galsurvey[hats] is installed)
    doc = yaml.safe_load(pipeline.read_text())
    doc["run"]["hats"] = True
    with_hats.write_text(yaml.safe_dump(doc))
    status = main(["run", str(path), "-o", str(out), "--config", str(with_hats), "--workers", "2", "--baseline",
                   "none", "--quiet"])
    assert status == 0
    return tmp, sim, pipeline, path, out


def test_overlaps_are_kept_once_and_nothing_is_lost(survey):
    _, sim, _, _, out = survey
    catalog = pd.read_parquet(out / "catalog.parquet")
    assert catalog.survey_object_id.is_unique and set(catalog.field) == {"f0", "f1", "f2", "f3"}
    # no two rows within 0.5 px on the sky (positions in the sky's own pixels: field origin + x)
    origin = np.array(ORIGINS, float)[catalog.field_index.to_numpy()]
    sky_xy = catalog[["x", "y"]].to_numpy() + origin
    from scipy.spatial import cKDTree

    assert not cKDTree(sky_xy).query_pairs(0.5)
    # the objects of the overlaps were seen twice or four times, and the kept row names a dropped one
    assert (catalog.duplicate_object_id.notna()).sum() >= 10
    dropped_fields = catalog.duplicate_object_id.dropna().to_numpy(np.int64) >> FIELD_SHIFT
    assert set(dropped_fields) <= {0, 1, 2, 3}
    # every isolated galaxy of the sky is found, overlaps included
    truth = pd.read_parquet(sim.truth_path)
    found = match_catalog(catalog.assign(x=sky_xy[:, 0], y=sky_xy[:, 1]),
                          truth[isolated_galaxies(truth, sim.nx, sim.ny, pixel_scale_arcsec=0.06)])
    assert len(found) >= 20 and found.matched.all()
    # each field's own catalog is a complete run of that field, with the duplicates still in it
    per_field = sum(len(pd.read_parquet(out / "fields" / f"f{k}" / "catalog.parquet")) for k in range(4))
    assert per_field > len(catalog)


def test_the_owner_is_the_field_where_the_object_lies_farthest_from_the_edge():
    # the same object in two fields: 3 px from the first field's edge, 50 px from the second's
    positions = [{"ra": np.array([10.0, 10.1]), "dec": np.array([0.0, 0.0]), "edge": np.array([3.0, 80.0])},
                 {"ra": np.array([10.0 + 1e-6]), "dec": np.array([0.0]), "edge": np.array([50.0])}]
    keep, other = resolve_overlaps(positions, 0.06)
    assert keep.tolist() == [False, True, True] and other.tolist() == [-1, -1, 0]


def test_a_bad_field_is_skipped_and_the_survey_resumes_once_it_is_fixed(sky, tmp_path, capsys):
    tmp, sim, pipeline = sky
    fields = []  # two fields of one tile each (what is tested is the bookkeeping, not the overlaps)
    for k, (x0, y0) in enumerate([(0, 0), (512, 512)]):
        for name, source in (("mosaic", sim.path), ("weight", sim.noise_map_path)):
            _cut(source, tmp_path / f"{name}{k}.fits", x0, y0, size=TILE)
        fields.append({"name": f"f{k}", "mosaic": str(tmp_path / f"mosaic{k}.fits"),
                       "weight": str(tmp_path / f"weight{k}.fits")})
    missing = tmp_path / "late.fits"
    survey_file = tmp_path / "survey.yaml"
    survey_file.write_text(yaml.safe_dump({"fields": [*fields, {"name": "late", "mosaic": str(missing)}]}))
    out = tmp_path / "out"
    args = ["run", str(survey_file), "-o", str(out), "--config", str(pipeline), "--workers", "1", "--baseline",
            "none", "--quiet"]
    assert main(args) == 3
    captured = capsys.readouterr()
    assert "field late skipped" in captured.out and "survey incomplete" in captured.err
    assert (out / "fields" / "f0" / "catalog.parquet").is_dir() and not (out / "catalog.parquet").exists()
    done = {p: p.stat().st_mtime_ns for p in (out / "fields").glob("*/catalog.parquet/part-*.parquet")}
    # the late mosaic arrives: --resume runs only its tiles and writes the survey catalog
    _cut(sim.path, missing, 768, 0, size=TILE)
    assert main([*args, "--resume"]) == 0
    assert all(p.stat().st_mtime_ns == t for p, t in done.items())
    catalog = pd.read_parquet(out / "catalog.parquet")
    assert set(catalog.field) == {"f0", "f1", "late"}
    # another field list is not a resume of this survey
    survey_file.write_text(yaml.safe_dump({"fields": fields}))
    assert main([*args, "--resume"]) == 2


def test_the_survey_catalog_converts_to_hats_with_each_object_once(survey):
    lsdb = pytest.importorskip("lsdb")
    out = survey[-1]
    catalog = pd.read_parquet(out / "catalog.parquet")
    assert len(lsdb.read_hats(out / "catalog.hats").compute()) == len(catalog)  # written by run
    assert main(["catalog", "hats", str(out)]) == 0  # replaces it
    rows = lsdb.read_hats(out / "catalog.hats").compute()
    assert len(rows) == len(catalog) and rows.survey_object_id.is_unique
    assert main(["catalog", "hats", str(out / "fields")]) == 2  # not a run: one line, exit 2


def _slurm_available() -> bool:
    import os
    import shutil

    return bool(os.environ.get("SLURM_CONF")) and shutil.which("sbatch") is not None


@pytest.mark.skipif(not _slurm_available() and not __import__("os").environ.get("GALSURVEY_REQUIRE_SLURM"),
                    reason="no SLURM here (.ci/run starts a single-node one with .ci/slurm-up.sh)")
def test_a_two_field_survey_on_two_slurm_worker_jobs(survey):
    """Dask workers started as two SLURM batch jobs (dask-jobqueue) run a two-field survey; each field's catalog is
    the one the local cluster made of it, and the survey catalog holds each object of their overlap once."""
    tmp, _, pipeline, path, local = survey
    config = yaml.safe_load(pipeline.read_text())
    config["cluster"].update(jobs=2, cores=1, processes=1, memory="3GB", walltime="00:20:00",
                             scheduler_host="127.0.0.1",
                             job_extra_directives=[f"--output={tmp}/slurm-%j.out"])  # not in the cwd
    slurm_pipeline = tmp / "slurm.yaml"
    slurm_pipeline.write_text(yaml.safe_dump(config))
    two = tmp / "survey-two.yaml"
    two.write_text(yaml.safe_dump({"fields": yaml.safe_load(path.read_text())["fields"][:2]}))
    out = tmp / "run-slurm"
    assert main(["run", str(two), "-o", str(out), "--config", str(slurm_pipeline), "--cluster", "slurm",
                 "--baseline", "none", "--quiet"]) == 0
    for name in ("f0", "f1"):
        pd.testing.assert_frame_equal(pd.read_parquet(local / "fields" / name / "catalog.parquet"),
                                      pd.read_parquet(out / "fields" / name / "catalog.parquet"))
    catalog = pd.read_parquet(out / "catalog.parquet")
    both = sum(len(pd.read_parquet(out / "fields" / n / "catalog.parquet")) for n in ("f0", "f1"))
    assert catalog.survey_object_id.is_unique and 0 < both - len(catalog) == catalog.duplicate_field.notna().sum()
