"""``galsurvey run`` end to end on small simulated mosaics, on real Dask clusters."""

import json

import numpy as np
import pandas as pd
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest
import zarr
from astropy import units as u
from astropy.io import fits
from astropy.table import Table

from galsurvey.cli import main
from galsurvey.config import DetectionConfig
from galsurvey.conventions import STAMP_CENTER, wrap_pa_difference
from galsurvey.detect.tiles import make_tiles
from galsurvey.evaluate import isolated_galaxies, match_catalog, mosaic_accuracy
from galsurvey.io.catalog import SCHEMA_VERSION, CatalogFlag, catalog_schema
from galsurvey.io.tables import read_table, read_table_metadata
from galsurvey.sim.mosaic import simulate_mosaic
from galsurvey.sim.stamps import render_stamp

from helpers import BULGE_DISK, TILE, dask_processes, pipeline_yaml

pytestmark = pytest.mark.e2e


def _assert_same_catalog(a, b):
    """The catalogs of two run directories are equal, row for row."""
    pd.testing.assert_frame_equal(pd.read_parquet(a / "catalog.parquet"), pd.read_parquet(b / "catalog.parquet"))


@pytest.fixture(scope="module")
def dask_cluster():
    """A real ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1."""
    with dask_processes(2) as (address, _):
        yield address


@pytest.fixture(scope="module")
def scheduler_run(sky, dask_cluster):
    tmp, sim, pipeline = sky
    out = tmp / "run-scheduler"
    status = main(["run", str(sim.path), "-o", str(out), "--weight", str(sim.noise_map_path), "--config",
                   str(pipeline), "--scheduler", dask_cluster, "--baseline", "none", "--quiet"])
    assert status == 0
    return out


def test_catalog_matches_the_truth(sky, scheduler_run):
    _, sim, _ = sky
    catalog = pd.read_parquet(scheduler_run / "catalog.parquet")
    truth = pd.read_parquet(sim.truth_path)
    result = mosaic_accuracy(catalog, truth, sim.nx, sim.ny, pixel_scale_arcsec=0.06)
    assert result["n_isolated"] >= 20
    assert result["completeness"] >= 0.98
    # Within 0.5 px: all but the odd galaxy blended with a neighbour fainter than the isolation cut.
    assert result["within_half_px"] >= 0.95
    found = match_catalog(catalog, truth[isolated_galaxies(truth, sim.nx, sim.ny, pixel_scale_arcsec=0.06)])
    single = found[found.matched & (found.flags_det.astype(int) & 8 == 0)]
    assert len(single) >= 10 and single.separation_px.max() < 0.5
    # The CNN on isolated mosaic galaxies: roughly as on stamps (loose bounds for a handful of objects).
    assert abs(result["overall"]["cnn_mag"]["bias"]) < 0.1
    assert result["overall"]["cnn_re"]["dispersion"] < 0.15
    # The refined fit on the same galaxies: at least as precise in magnitude, and it converged on nearly all
    # galaxies of the measurement range (the fainter ones, down to 26.5 mag, end mostly no_signal or diverged).
    assert abs(result["overall"]["ref_mag"]["bias"]) < 0.1
    assert result["overall"]["ref_mag"]["dispersion"] <= result["overall"]["cnn_mag"]["dispersion"]
    galaxies = catalog[(catalog["class"] != "star") & (catalog.mag_kron < 23)]
    assert len(galaxies) >= 30 and (galaxies.ref_status == "converged").mean() >= 0.9
    assert catalog.object_id.is_unique and (catalog.tile_id.nunique() > 1)
    # Every object sits in the core of the tile that owns it.
    col, row = np.floor(catalog.x + 0.5) // TILE, np.floor(catalog.y + 0.5) // TILE
    assert np.array_equal(catalog.tile_id, (row * 4 + col).astype(int))


def test_stars_are_classified_and_get_no_galaxy_parameters(sky, scheduler_run):
    _, sim, _ = sky
    catalog = pd.read_parquet(scheduler_run / "catalog.parquet")
    truth = pd.read_parquet(sim.truth_path)
    inside = truth.x.between(64, sim.nx - 64) & truth.y.between(64, sim.ny - 64)
    stars = match_catalog(catalog, truth[(truth.type == "star") & (truth.mag < 23.5) & inside])
    stars = stars[stars.matched]
    assert len(stars) >= 4
    assert (stars.class_det == "star").mean() >= 0.9
    called = stars[stars.class_det == "star"]
    assert (called.flags_det.astype(int) & 256 != 0).all() and called.cnn_mag_det.isna().all()
    assert called.cnn_bt_det.isna().all() and called.fit_status_det.isna().all()
    isolated = isolated_galaxies(truth, sim.nx, sim.ny, pixel_scale_arcsec=0.06)
    galaxies = match_catalog(catalog, truth[isolated & (truth.re > 0.15)])
    galaxies = galaxies[galaxies.matched]
    # Resolved galaxies are galaxies; the odd bright one whose deblended core looks like the PSF is not.
    assert len(galaxies) >= 10 and (galaxies.class_det != "star").mean() >= 0.9
    assert galaxies[galaxies.class_det != "star"].cnn_total_re_det.notna().all()


def test_schema_units_and_provenance(scheduler_run):
    parts = sorted((scheduler_run / "catalog.parquet").glob("part-*.parquet"))
    assert len(parts) == 16
    schema = pq.read_schema(parts[0])
    expected = catalog_schema()
    assert schema.names == [c.name for c in expected]
    for col in expected:
        field = schema.field(col.name)
        assert str(field.type) == {"float64": "double", "int32": "int32", "int64": "int64",
                                   "string": "string"}[col.dtype]
        assert field.metadata[b"unit"].decode() == col.unit
        assert field.metadata[b"description"].decode() == col.description
        assert field.metadata[b"ucd"].decode() == col.ucd
    meta = read_table_metadata(parts[0])
    assert meta["schema_version"] == SCHEMA_VERSION and meta["galsurvey_version"]
    assert len(meta["model_sha256"]) == 64 and meta["input"]["mosaic"]["path"].endswith("sky.fits")
    assert meta["config"]["run"]["tile_size_px"] == TILE
    # The detection threshold's unit, measured on the mosaic against its weight map: the CANDELS-like noise's.
    detection = meta["detection"]
    assert detection["measured"] and abs(detection["smoothed_noise_ratio"] - 0.410) < 0.02
    assert detection["threshold_per_pixel_rms"] == pytest.approx(3.66 * detection["smoothed_noise_ratio"])
    # The dataset reads whole with pyarrow.dataset too; without a baseline every fit_* is null.
    table = ds.dataset(scheduler_run / "catalog.parquet").to_table().to_pandas()
    assert len(table) > 100 and table.fit_status.isna().all() and table.fit_mag.isna().all()
    # ... and with astropy, units and UCDs included (a part with Table.read, the whole with read_table).
    part = Table.read(parts[0])
    assert part["cnn_re"].unit == u.arcsec and part["ra"].meta["ucd"] == "pos.eq.ra;meta.main"
    whole = read_table(scheduler_run / "catalog.parquet")
    assert len(whole) == len(table) and whole["fit_status"].mask.all() and whole["x"].unit == u.pix


def test_hats_catalog_opens_in_lsdb_for_cone_searches_and_crossmatches(sky, scheduler_run):
    """catalog.hats (made by galsurvey catalog hats from a run) holds every row with its units; a cone search gives
    the rows of the flat catalog within the radius, a cross-match the truth's counterparts."""
    lsdb = pytest.importorskip("lsdb")
    from astropy.coordinates import SkyCoord

    _, sim, _ = sky
    flat = pd.read_parquet(scheduler_run / "catalog.parquet")
    assert not (scheduler_run / "catalog.hats").exists()  # the test pipeline has run.hats: false
    assert main(["catalog", "hats", str(scheduler_run)]) == 0
    hats = lsdb.read_hats(scheduler_run / "catalog.hats")
    rows = hats.compute()
    assert len(rows) == len(flat) and set(rows.object_id) == set(flat.object_id)
    common = pq.read_schema(scheduler_run / "catalog.hats" / "dataset" / "_common_metadata")
    assert common.field("cnn_re").metadata[b"unit"] == b"arcsec" and b"model_sha256" in common.metadata
    assert json.loads(common.metadata[b"schema_version"]) == SCHEMA_VERSION

    centre = flat.iloc[len(flat) // 2]
    radius = 10.0  # arcsec
    cone = hats.cone_search(centre.ra, centre.dec, radius).compute()
    sep = SkyCoord(flat.ra, flat.dec, unit="deg").separation(SkyCoord(centre.ra, centre.dec, unit="deg")).arcsec
    assert set(cone.object_id) == set(flat.object_id[sep < radius]) and len(cone) > 1

    truth = pd.read_parquet(sim.truth_path)
    truth_hats = lsdb.from_dataframe(truth[["object_id", "ra", "dec", "mag"]], ra_column="ra", dec_column="dec")
    matched = hats.crossmatch(truth_hats, radius_arcsec=0.15, n_neighbors=1, suffixes=("_cat", "_truth"),
                              suffix_method="all_columns").compute()
    pairs = set(zip(matched.object_id_cat, matched.object_id_truth, strict=True))
    found = match_catalog(flat, truth[isolated_galaxies(truth, sim.nx, sim.ny, pixel_scale_arcsec=0.06)])
    expected = {(int(r.object_id_det), int(r.object_id)) for r in found[found.matched].itertuples()}
    assert len(expected) >= 20 and expected <= pairs


def test_a_catalog_too_dense_for_its_finest_pixels_is_built_one_order_finer(scheduler_run, dask_cluster, tmp_path):
    """Two parts moved into sibling HEALPix pixels of one order (one pixel of the order above), with a pixel threshold
    that only the finer pixels meet: hats-import refuses the coarser order, and write_hats builds the catalog again
    at the finer, every row in it. (Orders 5 and 6 rather than the default 9 and 10: hats-import takes a minute
    to bin pixels kept at order 10.)"""
    pytest.importorskip("hats_import")
    import pyarrow as pa
    from distributed import Client
    from hats.pixel_math.healpix_shim import radec2pix

    from galsurvey.io.hats import DENSE_ORDER, HIGHEST_ORDER, write_hats

    assert DENSE_ORDER == HIGHEST_ORDER + 1
    coarse, fine = 5, 6
    parts = sorted((scheduler_run / "catalog.parquet").glob("part-*.parquet"))[:2]
    first = pq.read_table(parts[0])
    ra0, dec0 = float(np.median(first["ra"])), float(np.median(first["dec"]))
    home = int(radec2pix(fine, np.array([ra0]), np.array([dec0]))[0])
    ra, dec = (a.ravel() for a in np.meshgrid(ra0 + np.linspace(-2, 2, 41), dec0 + np.linspace(-2, 2, 41)))
    pixels = radec2pix(fine, ra, dec)
    sibling = np.flatnonzero((pixels != home) & (pixels >> 2 == home >> 2))[0]  # nested: the parent is pixel >> 2
    (tmp_path / "catalog.parquet").mkdir()
    rows = []
    for part, position in zip(parts, ((ra0, dec0), (ra[sibling], dec[sibling])), strict=True):
        table = pq.read_table(part)
        for name, value in zip(("ra", "dec"), position, strict=True):
            k = table.schema.get_field_index(name)
            table = table.set_column(k, table.schema.field(k), pa.array(np.full(len(table), value)))
        pq.write_table(table, tmp_path / "catalog.parquet" / part.name)
        rows.append(len(table))
    with Client(dask_cluster) as client:
        hats = write_hats(tmp_path, client=client, pixel_threshold=max(rows), orders=(coarse, fine))
    info = pd.read_csv(hats / "partition_info.csv")
    assert list(info.Norder) == [fine] * 2 and sorted(info.Npix) == sorted({home, int(pixels[sibling])})
    assert sum(pq.read_metadata(f).num_rows for f in (hats / "dataset").rglob("Npix=*.parquet")) == sum(rows)
    # Denser than the threshold at both orders: the error, no half-built catalog, the one built before kept.
    with pytest.raises(ValueError, match="exceeds threshold"), Client(dask_cluster) as client:
        write_hats(tmp_path, client=client, pixel_threshold=1, orders=(coarse, fine))
    assert not (tmp_path / ".hats-build").exists() and (hats / "partition_info.csv").exists()


def test_cutouts_are_centred_and_readable_with_zarr(scheduler_run):
    catalog = pd.read_parquet(scheduler_run / "catalog.parquet")
    group = zarr.open_group(scheduler_run / "cutouts.zarr", mode="r")
    bright = catalog[(catalog.mag_kron < 21) & (catalog["flags"] & 1 == 0)].head(5)
    assert len(bright)
    for row in bright.itertuples():
        image = group["images"][row.cutout_index]
        assert group["object_id"][row.cutout_index] == row.object_id
        peak = np.unravel_index(np.nanargmax(np.where(group["mask"][row.cutout_index] == 0, image, -np.inf)),
                                image.shape)
        assert abs(peak[0] - STAMP_CENTER) <= 2 and abs(peak[1] - STAMP_CENTER) <= 2
        origin = group["origin"][row.cutout_index]
        assert np.allclose(origin + STAMP_CENTER, np.floor([row.x + 0.5, row.y + 0.5]))
    assert (group["object_id"][:] >= 0).sum() == len(catalog)


def test_galsurvey_measure_reads_the_cutouts(scheduler_run, tmp_path):
    """``galsurvey measure OUTDIR/cutouts.zarr`` sees what the run's CNN saw, in object_id order."""
    assert main(["measure", str(scheduler_run / "cutouts.zarr"), "-o", str(tmp_path / "m.parquet"), "--quiet"]) == 0
    measured = pd.read_parquet(tmp_path / "m.parquet")
    catalog = pd.read_parquet(scheduler_run / "catalog.parquet").sort_values("object_id")
    assert len(measured) == len(catalog)
    np.testing.assert_allclose(measured.cnn_mag, catalog.cnn_mag, atol=0.02)
    np.testing.assert_allclose(measured.cnn_re, catalog.cnn_re, rtol=0.02)


def test_same_input_same_catalog_on_a_local_cluster(scheduler_run, local_run):
    out, _ = local_run
    _assert_same_catalog(scheduler_run, out)
    assert (out / "report.html").exists() and (out / "report" / "detections.png").exists()
    outside = int(((pd.read_parquet(out / "catalog.parquet")["flags"] & int(CatalogFlag.DOMAIN)) != 0).sum())
    text = (out / "report.html").read_text()
    assert "outside the CNN&#x27;s training domain" in text and f"<td>{outside} (" in text
    assert "3.66 × the smoothed image&#x27;s noise" in text and "measured on the mosaic" in text


def test_the_baseline_fits_the_galaxies_and_not_the_stars(tmp_path):
    """Both classical fits and their model choice for every galaxy (``--baseline all``), none for a star."""
    pipeline, config = pipeline_yaml(tmp_path / "pipeline.yaml", galaxy_density_per_arcmin2=0.0,
                                     faint_density_per_arcmin2=0.0, star_density_per_arcmin2=0.0)
    sim = simulate_mosaic(tmp_path / "three.fits", 512, 256, seed=6, config=config, workers=1, progress=False)
    objects = [("sersic", {"mag": 19.0, "re": 0.3, "n": 1.5, "q": 0.6, "pa": 40.0}, (128.3, 128.2)),
               ("bulge-disk", BULGE_DISK, (384.1, 90.4)),
               ("star", {"mag": 19.0}, (384.4, 180.3))]
    with fits.open(sim.path, mode="update") as hdul:
        for model, params, (x, y) in objects:
            cx, cy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
            stamp = render_stamp(model, {**params, "dx": x - cx, "dy": y - cy}, config, rng=None)
            hdul[0].data[cy - STAMP_CENTER:cy + STAMP_CENTER, cx - STAMP_CENTER:cx + STAMP_CENTER] += stamp
    out = tmp_path / "run"
    assert main(["run", str(sim.path), "-o", str(out), "--config", str(pipeline), "--workers", "2",
                 "--baseline", "all", "--quiet"]) == 0
    catalog = pd.read_parquet(out / "catalog.parquet")
    rows = [catalog[np.hypot(catalog.x - x, catalog.y - y) < 1.0] for _, _, (x, y) in objects]
    assert [len(r) for r in rows] == [1, 1, 1]
    galaxies, star = pd.concat(rows[:2]), rows[2].iloc[0]
    assert (galaxies["class"] != "star").all()
    assert set(galaxies.fit_status) <= {"converged", "hit_bound"} and set(galaxies.fit_bd_status) <= {
        "converged", "hit_bound"}
    assert galaxies[["fit_mag", "fit_re", "fit_bt", "fit_total_re", "fit_delta_bic"]].notna().all().all()
    assert set(galaxies.fit_class) <= {"sersic", "bulge_disk"}
    true_mag = [params["mag"] for _, params, _ in objects[:2]]
    assert np.allclose(galaxies.fit_mag, true_mag, atol=0.2) and np.allclose(galaxies.fit_bd_mag, true_mag, atol=0.2)
    assert star["class"] == "star" and star["flags"] & CatalogFlag.STAR
    assert pd.isna(star.fit_status) and pd.isna(star.fit_mag) and pd.isna(star.cnn_mag)


def test_galaxy_across_a_tile_border_appears_once(tmp_path):
    pipeline, config = pipeline_yaml(tmp_path / "pipeline.yaml", galaxy_density_per_arcmin2=0.0,
                                     faint_density_per_arcmin2=0.0, star_density_per_arcmin2=0.0)
    sim = simulate_mosaic(tmp_path / "empty.fits", 512, 256, seed=3, config=config, workers=1, progress=False)
    truth = {"mag": 19.5, "re": 0.5, "n": 1.5, "q": 0.6, "pa": 60.0, "dx": 0.7, "dy": 0.2}
    stamp = render_stamp("sersic", truth, config, rng=None)
    with fits.open(sim.path, mode="update") as hdul:
        x0, y0 = TILE - 1 - STAMP_CENTER, 128 - STAMP_CENTER  # centre at x = 255.7, astride the border at 255.5
        hdul[0].data[y0:y0 + 128, x0:x0 + 128] += stamp.astype(np.float32)
    out = tmp_path / "run"
    assert main(["run", str(sim.path), "-o", str(out), "--config", str(pipeline), "--workers", "1",
                 "--quiet"]) == 0
    catalog = pd.read_parquet(out / "catalog.parquet")
    near = catalog[np.hypot(catalog.x - 255.7, catalog.y - 128.2) < 20]
    assert len(near) == 1, near[["x", "y", "tile_id"]]
    row = near.iloc[0]
    assert row.tile_id == 1 and abs(row.x - 255.7) < 0.3
    assert abs(row.cnn_mag - truth["mag"]) < 0.15
    assert abs(row.cnn_re / truth["re"] - 1) < 0.15 and abs(row.cnn_q - truth["q"]) < 0.1
    # Position angles from +y, counter-clockwise, for the detection moments and the CNN alike.
    assert abs(wrap_pa_difference(row.det_pa - truth["pa"])) < 5
    assert abs(wrap_pa_difference(row.cnn_pa - truth["pa"])) < 5


def test_background_is_identical_where_tiles_overlap(sky):
    """Two neighbouring tiles compute the same background in the pixels they share (so the same centroids)."""
    from galsurvey.detect.segment import background_maps
    from galsurvey.io.mosaic import open_mosaic

    _, sim, _ = sky
    image = open_mosaic(sim.path)
    a, b = make_tiles(image.nx, image.ny, TILE, 128)[:2]
    maps = []
    for t in (a, b):
        data = image.read(*t.read_box)
        maps.append((t.read_box, background_maps(data, ~np.isfinite(data), t.read_box[:2],
                                                 DetectionConfig(background_box_px=64))))
    (ra, (bkg_a, rms_a)), (rb, (bkg_b, rms_b)) = maps
    # Shared pixels at least 1.5 boxes (96 px) inside both read regions: bit-identical.
    x0, x1 = rb[0] + 96, ra[2] - 96
    assert x1 > x0
    sa = (slice(0, 200), slice(x0 - ra[0], x1 - ra[0]))
    sb = (slice(0, 200), slice(x0 - rb[0], x1 - rb[0]))
    assert np.array_equal(bkg_a[sa], bkg_b[sb]) and np.array_equal(rms_a[sa], rms_b[sb])


def test_refuses_a_non_empty_outdir_and_resumes_a_finished_run(sky, scheduler_run, capsys):
    tmp, sim, pipeline = sky
    args = ["run", str(sim.path), "-o", str(scheduler_run), "--weight", str(sim.noise_map_path), "--config",
            str(pipeline), "--workers", "1", "--baseline", "none", "--quiet"]
    before = pd.read_parquet(scheduler_run / "catalog.parquet")
    assert main(args) == 2
    assert "--resume" in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0
    assert "16 from the previous run" in capsys.readouterr().out
    pd.testing.assert_frame_equal(before, pd.read_parquet(scheduler_run / "catalog.parquet"))
