"""Faults, resume, bad input: a run survives them, or refuses cleanly, and never leaves half a catalog."""

import json
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import psutil
import pytest
from astropy.io import fits

from galsurvey.cli import main
from galsurvey.conventions import STAMP_CENTER
from galsurvey.sim.mosaic import simulate_mosaic
from galsurvey.sim.stamps import render_stamp

from helpers import dask_processes, pipeline_yaml

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A 256x256 mosaic (one tile) with a weight map, and its pipeline."""
    tmp = tmp_path_factory.mktemp("small")
    pipeline, config = pipeline_yaml(tmp / "pipeline.yaml", galaxy_density_per_arcmin2=30.0)
    sim = simulate_mosaic(tmp / "small.fits", 256, 256, seed=21, config=config, noise_map="weight", workers=1,
                          progress=False)
    return tmp, sim, pipeline


@pytest.fixture(scope="module")
def sixteen_tiles(sky, local_run):
    """The pipeline tests' 1024x1024 sky (16 tiles, a weight map), its pipeline, and the catalog and wall time of
    its undisturbed run on a local cluster."""
    tmp, sim, pipeline = sky
    reference, seconds = local_run
    return tmp, sim, pipeline, pd.read_parquet(reference / "catalog.parquet"), seconds


def _galsurvey(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "galsurvey.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def _completed_tiles(outdir) -> int:
    try:
        return len(json.loads((outdir / "manifest.json").read_text())["completed"])
    except (OSError, ValueError):
        return 0


# --------------------------------------------------------------------------------------
# Bad input: one line naming the file and what is wrong, exit 2, no output directory


def _variant(tmp_path, sim, name, data=None, header_edit=None, hdus=None):
    path = tmp_path / name
    with fits.open(sim.path) as hdul:
        header = hdul[0].header.copy()
        image = hdul[0].data.copy() if data is None else data
    if header_edit:
        header_edit(header)
    (fits.HDUList(hdus) if hdus else fits.PrimaryHDU(image, header)).writeto(path)
    return path


def _psf_file(tmp_path, name, image):
    path = tmp_path / name
    fits.PrimaryHDU(image).writeto(path)
    return path


def _strip_wcs(header):
    for key in list(header):
        if key[:5] in ("CTYPE", "CRVAL", "CRPIX", "CUNIT") or key.startswith("CD") or key == "RADESYS":
            del header[key]


def _bad_inputs(tmp_path, sim):
    """(arguments, text the error must contain) for each bad input."""
    not_fits = tmp_path / "notfits.fits"
    not_fits.write_text("this is not a FITS file\n")
    truncated = tmp_path / "truncated.fits"
    truncated.write_bytes(sim.path.read_bytes()[:100_000])
    table_only = _variant(tmp_path, sim, "table.fits", hdus=[fits.PrimaryHDU(), fits.BinTableHDU.from_columns(
        [fits.Column(name="a", format="E", array=np.zeros(3))])])
    cube = _variant(tmp_path, sim, "cube.fits", data=np.zeros((3, 64, 64), np.float32))
    nan = _variant(tmp_path, sim, "nan.fits", data=np.full((256, 256), np.nan, np.float32))
    no_wcs = _variant(tmp_path, sim, "nowcs.fits", header_edit=_strip_wcs)
    big_pixels = _variant(tmp_path, sim, "scale.fits", header_edit=lambda h: h.update(
        CD1_1=-0.1 / 3600, CD2_2=0.1 / 3600))
    bad_zp = _variant(tmp_path, sim, "zp.fits", header_edit=lambda h: h.update(PHOTZP="abc"))
    small_weight = tmp_path / "weight.fits"
    fits.PrimaryHDU(np.ones((128, 128), np.float32)).writeto(small_weight)
    psf = np.outer(np.hanning(11), np.hanning(11))[1:-1, 1:-1]
    even_psf = _psf_file(tmp_path, "even_psf.fits", np.ones((10, 10)))
    negative_psf = _psf_file(tmp_path, "negative_psf.fits", np.pad(psf, 1, constant_values=-0.2 * psf.max()))
    zero_psf = _psf_file(tmp_path, "zero_psf.fits", np.zeros((11, 11)))
    yy, xx = np.mgrid[:41, :41] - 20
    wide_psf = _psf_file(tmp_path, "wide_psf.fits", np.exp(-(xx**2 + yy**2) / (2 * 4.0**2)))  # FWHM 0.56″
    m = sim.path
    return [
        ([not_fits], "is not a readable FITS file"),
        ([truncated], "is truncated"),
        ([table_only], "has no image HDU"),
        ([cube], "is 3-D"),
        ([nan], "has no finite pixel"),
        ([no_wcs], "has no celestial WCS"),
        ([big_pixels], "does not match the model's"),
        ([bad_zp], "not a number"),
        ([m, "--zero-point", "abc"], "--zero-point"),
        ([m, "--weight", small_weight], "128x128 pixels but the mosaic"),
        ([m, "--psf", even_psf], "must have odd sizes"),
        ([m, "--psf", negative_psf], "negative pixels"),
        ([m, "--psf", zero_psf], "positive sum"),
        ([m, "--psf", wide_psf], "train models for these data (galsurvey train) or pass --force-domain"),
        ([tmp_path / "missing.fits"], "does not exist"),
    ]


def test_bad_inputs_give_one_line_and_no_output(small, tmp_path, capsys):
    _, sim, _ = small
    for args, text in _bad_inputs(tmp_path, sim):
        out = tmp_path / "out"
        status = main(["run", *map(str, args), "-o", str(out), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert status == 2, (args, err)
        assert len(err) == 1 and err[0].startswith("galsurvey: error: ") and text in err[0], (args, err)
        if args[0] != sim.path:
            assert str(args[0]) in err[0] or "--" in err[0], err  # names the file
        assert not out.exists(), args


def test_bad_input_on_the_command_line_exits_2(small, tmp_path):
    """The console script itself (a subprocess): usage errors and bad files are one line, exit 2."""
    _, sim, _ = small
    proc = _galsurvey("run", sim.path, "--zero-point", "abc", "-o", tmp_path / "out")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and len(err.strip().splitlines()) == 1 and "--zero-point" in err
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------------------
# Inputs that must simply work


def test_integer_image_with_bscale_and_nan_borders(small, tmp_path):
    tmp, sim, pipeline = small
    with fits.open(sim.path) as hdul:
        header, data = hdul[0].header.copy(), hdul[0].data.astype(np.float64)
    # 32-bit integers with BSCALE/BZERO (astropy will not memory-map these) and a BLANK border.
    scale = np.abs(data).max() / 2e9
    ints = np.round(data / scale - 1000).astype(np.int32)
    ints[:, :20] = -2**31
    hdu = fits.PrimaryHDU(ints, header)
    hdu.header["BSCALE"], hdu.header["BZERO"], hdu.header["BLANK"] = scale, 1000 * scale, -2**31
    path = tmp_path / "ints.fits"
    hdu.writeto(path)
    float64 = tmp_path / "f64.fits"  # 64-bit big-endian floats with a NaN border
    data[:, :20] = np.nan
    fits.PrimaryHDU(data.astype(">f8"), header).writeto(float64)
    for image in (path, float64):
        out = tmp_path / f"run-{image.stem}"
        assert main(["run", str(image), "-o", str(out), "--config", str(pipeline), "--workers", "1", "--quiet"]) == 0
    a = pd.read_parquet(tmp_path / "run-ints" / "catalog.parquet")
    b = pd.read_parquet(tmp_path / "run-f64" / "catalog.parquet")
    assert len(a) >= 3 and len(a) == len(b)
    # Positions identical; the CNN, in bf16, can move by one bf16 step of its output (~0.01 mag).
    assert np.allclose(a.x, b.x, atol=1e-3) and np.allclose(a.cnn_mag, b.cnn_mag, atol=0.02, equal_nan=True)
    assert (a["class"] == b["class"]).all()
    assert (a.x > 19.5).all()  # nothing detected in the blank border
    assert ((a["flags"] & 1) != 0).any()  # cutouts that reach into it are flagged


def test_zero_sources_give_an_empty_catalog_with_the_full_schema(tmp_path):
    from galsurvey.io.catalog import catalog_schema

    pipeline, config = pipeline_yaml(tmp_path / "p.yaml", galaxy_density_per_arcmin2=0.0,
                                       faint_density_per_arcmin2=0.0, star_density_per_arcmin2=0.0)
    sim = simulate_mosaic(tmp_path / "empty.fits", 512, 256, seed=4, config=config, workers=1, progress=False)
    out = tmp_path / "run"
    assert main(["run", str(sim.path), "-o", str(out), "--config", str(pipeline), "--workers", "1", "--quiet"]) == 0
    catalog = pd.read_parquet(out / "catalog.parquet")
    assert len(catalog) == 0 and list(catalog.columns) == [c.name for c in catalog_schema()]
    assert (out / "report.html").exists()


def test_a_huge_bright_galaxy_across_tiles(tmp_path):
    pipeline, config = pipeline_yaml(tmp_path / "p.yaml", galaxy_density_per_arcmin2=0.0,
                                       faint_density_per_arcmin2=0.0, star_density_per_arcmin2=0.0)
    sim = simulate_mosaic(tmp_path / "huge.fits", 768, 768, seed=5, config=config, workers=1, progress=False)
    # Centred at (384.3, 384.1): render_stamp puts the centre at (STAMP_CENTER + dx, STAMP_CENTER + dy).
    params = {"mag": 14.0, "re": 6.0, "n": 4.0, "q": 0.7, "pa": 20.0, "dx": 384.3 - STAMP_CENTER,
              "dy": 384.1 - STAMP_CENTER}
    galaxy = render_stamp("sersic", params, config, rng=None, size=768)
    with fits.open(sim.path, mode="update") as hdul:
        hdul[0].data += galaxy.astype(np.float32)
    out = tmp_path / "run"
    assert main(["run", str(sim.path), "-o", str(out), "--config", str(pipeline), "--workers", "2", "--quiet"]) == 0
    catalog = pd.read_parquet(out / "catalog.parquet")
    centre = catalog[np.hypot(catalog.x - 384.3, catalog.y - 384.1) < 3]
    assert len(centre) == 1  # once, although its light spans all nine tiles
    row = centre.iloc[0]
    assert row.mag_kron < 16 and row["flags"] & 64  # far brighter than the CNN's training range: flagged


# --------------------------------------------------------------------------------------
# Failures: a tile that cannot be done, a fit that runs away


def test_a_failing_tile_is_reported_and_the_others_finish(tmp_path, sixteen_tiles, capsys):
    _, sim, _, reference, _ = sixteen_tiles
    per_tile = reference.groupby("tile_id").size()
    limit = int(per_tile.median())  # tiles with more sources than this fail: a deterministic, per-tile error
    assert (per_tile > limit).any() and (per_tile <= limit).any()
    pipeline, _ = pipeline_yaml(tmp_path / "p.yaml", run={"max_sources_per_tile": limit, "cutout_chunk": 1,
                                                           "refine": True})  # as the reference run
    out = tmp_path / "run"
    status = main(["run", str(sim.path), "-o", str(out), "--weight", str(sim.noise_map_path), "--config",
                   str(pipeline), "--workers", "2", "--quiet"])
    err = capsys.readouterr().err
    assert status == 3, err
    failed = set(per_tile[per_tile > limit].index)
    for tile in failed:
        assert f"tile {tile} failed: TileError: tile-{tile:05d} has" in err
    assert "run incomplete" in err and "--resume" in err
    catalog = pd.read_parquet(out / "catalog.parquet")
    assert set(catalog.tile_id) == set(per_tile.index) - failed
    # The tiles that finished hold what they hold in an undisturbed run (cutout slots aside: fewer per tile here).
    done = reference[~reference.tile_id.isin(failed)].drop(columns="cutout_index").reset_index(drop=True)
    pd.testing.assert_frame_equal(catalog.drop(columns="cutout_index").reset_index(drop=True), done)
    assert not (out / "report.html").exists()


def test_a_runaway_fit_is_stopped_and_flagged(small, tmp_path):
    tmp, sim, _ = small
    pipeline, _ = pipeline_yaml(tmp_path / "p.yaml", galaxy_density_per_arcmin2=30.0,
                                  run={"fit_time_limit_s": 0.001})
    out = tmp_path / "run"
    t0 = time.perf_counter()
    assert main(["run", str(sim.path), "-o", str(out), "--config", str(pipeline), "--workers", "1",
                 "--baseline", "all", "--quiet"]) == 0
    catalog = pd.read_parquet(out / "catalog.parquet")
    galaxies = catalog[catalog["class"] != "star"]  # stars are never fitted
    assert len(galaxies) and (galaxies.fit_status == "timed_out").all()
    assert (galaxies.fit_bd_status == "timed_out").all()
    assert ((galaxies["flags"] & 128) != 0).all() and catalog.fit_mag.isna().all()
    assert time.perf_counter() - t0 < 60 + 5 * len(catalog)


# --------------------------------------------------------------------------------------
# Kills: the run process, a Dask worker


def test_resume_after_sigkill_gives_the_same_catalog(sixteen_tiles):
    tmp, sim, pipeline, reference, seconds = sixteen_tiles
    out = tmp / "killed"
    proc = _galsurvey("run", sim.path, "-o", out, "--weight", sim.noise_map_path, "--config", pipeline, "--workers",
                      "2", "--quiet", start_new_session=True)
    deadline = time.time() + 120
    while not (out / "run.json").exists() and time.time() < deadline:
        time.sleep(0.02)
    # A random moment of the run: while the cluster starts, tiles run, parts and the manifest are written.
    # Seeded and printed, so that a failure can be replayed: GALSURVEY_KILL_SEED=<seed> pytest -k sigkill -s
    seed = int(os.environ.get("GALSURVEY_KILL_SEED", random.SystemRandom().randrange(2**32)))
    delay = random.Random(seed).uniform(0.0, 0.9 * seconds)
    print(f"GALSURVEY_KILL_SEED={seed}: kill {delay:.1f} s after run.json appears")
    try:
        proc.wait(timeout=delay)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its worker processes, at once
        proc.wait()
    print(f"killed {delay:.1f} s after run.json appeared, with {_completed_tiles(out)} of 16 tiles done")
    assert main(["run", str(sim.path), "-o", str(out), "--weight", str(sim.noise_map_path), "--config", str(pipeline),
                 "--workers", "2", "--resume", "--quiet"]) == 0
    pd.testing.assert_frame_equal(pd.read_parquet(out / "catalog.parquet"), reference)
    assert not list((out / "catalog.parquet").glob(".*"))  # no partial part left


def test_a_worker_killed_mid_run_changes_nothing(sixteen_tiles):
    tmp, sim, pipeline, reference, _ = sixteen_tiles
    out = tmp / "worker-killed"
    with dask_processes(2) as (address, procs):
        run = _galsurvey("run", sim.path, "-o", out, "--weight", sim.noise_map_path, "--config", pipeline,
                         "--scheduler", address, "--quiet")
        deadline = time.time() + 120
        while _completed_tiles(out) < 2 and run.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        # The worker process itself (the nanny's child) dies; its nanny starts a new one.
        victim = next(c for c in psutil.Process(procs[1].pid).children() if "spawn_main" in " ".join(c.cmdline()))
        victim.kill()
        _, err = run.communicate(timeout=300)
        assert run.returncode == 0, err
    assert _completed_tiles(out) == 16
    pd.testing.assert_frame_equal(pd.read_parquet(out / "catalog.parquet"), reference)
