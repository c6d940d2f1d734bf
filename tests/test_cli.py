"""The console script, run for real as a subprocess: help, version, one-line errors, exit 2."""

import json
import subprocess
import sys

import numpy as np
import pytest
from astropy.io import fits

from galsurvey import __version__
from galsurvey.demo import DEMO_MARKER
from galsurvey.pipeline.driver import RUN_FORMAT


def galsurvey(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "galsurvey.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def test_version():
    result = galsurvey("--version")
    assert result.returncode == 0 and __version__ in result.stdout


@pytest.mark.parametrize("command", [[], ["simulate"], ["simulate", "stamps"], ["simulate", "mosaic"], ["config"],
                                     ["demo"], ["train"], ["measure"], ["evaluate"], ["run"]])
def test_help_on_every_command(command):
    result = galsurvey(*command, "--help")
    assert result.returncode == 0 and "Usage: galsurvey" in result.stdout


def _assert_one_line_error(result, pattern):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("galsurvey: error: ")
    assert pattern in lines[0]
    assert "Traceback" not in result.stderr


def test_negative_n(tmp_path):
    result = galsurvey("simulate", "stamps", str(tmp_path / "out"), "--n", "-5", "--seed", "1")
    _assert_one_line_error(result, "--n must be a positive number of stamps, got -5")
    assert not (tmp_path / "out").exists()


def test_sersic_n_outside_galsim_range_in_a_config(tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text("sersic:\n  n_range: [0.3, 8.0]\n")
    result = galsurvey("simulate", "stamps", str(tmp_path / "out"), "--n", "2", "--seed", "1", "--config", str(config))
    _assert_one_line_error(result, "sersic.n_range = (0.3, 8.0)")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("content", "message"), [(b"not a fits file at all" * 200, "is not a readable FITS file"),
                                                  (None, "does not exist")])
def test_unreadable_psf(tmp_path, content, message):
    psf = tmp_path / "psf.fits"
    if content is not None:
        psf.write_bytes(content)
    config = tmp_path / "c.yaml"
    config.write_text(f"instrument:\n  psf_file: {psf}\n")
    result = galsurvey("simulate", "mosaic", str(tmp_path / "m.fits"), "--size", "256", "256", "--seed", "1",
                       "--config", str(config))
    _assert_one_line_error(result, message)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["c.yaml"] + (["psf.fits"] if content else []))


def test_usage_errors_are_one_line_too(tmp_path):
    _assert_one_line_error(galsurvey("simulate", "stamps", str(tmp_path / "o"), "--n", "3"), "Missing option '--seed'")
    _assert_one_line_error(galsurvey("simulate", "stamps", str(tmp_path / "o"), "--n", "x", "--seed", "1"),
                           "'x' is not a valid integer")


def test_existing_output_is_not_touched(tmp_path):
    out = tmp_path / "mine.fits"
    fits.PrimaryHDU(np.arange(4.0)).writeto(out)
    before = out.read_bytes()
    result = galsurvey("simulate", "mosaic", str(out), "--size", "256", "256", "--seed", "1")
    _assert_one_line_error(result, "already exists; choose another output or pass --overwrite")
    assert out.read_bytes() == before


@pytest.mark.e2e
def test_simulate_stamps_and_demo_end_to_end(tmp_path):
    result = galsurvey("simulate", "stamps", str(tmp_path / "set"), "--n", "3", "--seed", "9", "--workers", "1",
                       "--quiet", "--depth", "deep")
    assert result.returncode == 0, result.stderr
    assert "wrote 3 sersic stamps" in result.stdout
    # An earlier demo's directory (its marker, a mosaic and a run of its own) is replaced.
    earlier = tmp_path / "galsurvey-demo"
    (earlier / "run").mkdir(parents=True)
    (earlier / DEMO_MARKER).write_text("{}")
    (earlier / "mosaic.fits").write_bytes(b"an earlier demo's mosaic")
    (earlier / "run" / "run.json").write_text(json.dumps({"format": RUN_FORMAT}))
    (earlier / "run" / "stale.txt").write_text("from the earlier run")
    demo = galsurvey("demo", "--size", "512", "--workers", "1", "--quiet", cwd=tmp_path)
    assert demo.returncode == 0, demo.stderr
    assert fits.getdata(earlier / "mosaic.fits").shape == (512, 512)
    assert (earlier / "mosaic_truth.parquet").exists()
    assert (earlier / "run" / "report.html").exists() and not (earlier / "run" / "stale.txt").exists()
    assert "catalog: galsurvey-demo/run/catalog.parquet" in demo.stdout and "against the truth" in demo.stdout
    assert "  CNN: mag " in demo.stdout and "  refined fit: mag " in demo.stdout  # the refinement is on by default
    # A foreign directory of that name is refused.
    (tmp_path / "elsewhere").mkdir()
    _assert_one_line_error(galsurvey("demo", "-o", "elsewhere", "--quiet", cwd=tmp_path), "is not a galsurvey demo")


@pytest.mark.e2e
def test_measure_and_evaluate_commands(tmp_path):
    assert galsurvey("simulate", "stamps", str(tmp_path / "s"), "--n", "2", "--seed", "3", "--workers", "1",
                     "--quiet").returncode == 0
    result = galsurvey("measure", str(tmp_path / "s"), "-o", str(tmp_path / "p.parquet"), "--quiet")
    assert result.returncode == 0, result.stderr
    assert "measured 2 stamps" in result.stdout
    _assert_one_line_error(galsurvey("measure", str(tmp_path / "s"), "-o", str(tmp_path / "p.parquet")),
                           "already exists")
    result = galsurvey("evaluate", str(tmp_path / "p.parquet"), "--truth", str(tmp_path / "s" / "truth.parquet"),
                       "-o", str(tmp_path / "ev"))
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "ev" / "metrics.md").exists()
    _assert_one_line_error(galsurvey("measure", str(tmp_path / "nothing"), "-o", str(tmp_path / "q.parquet")),
                           "does not exist")


def test_simulate_cutouts_refuses_bad_requests_with_one_line(tmp_path):
    result = galsurvey("simulate", "cutouts", str(tmp_path / "x"), "--n", "0", "--seed", "1")
    _assert_one_line_error(result, "--n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("conditions:\n  psf_fwhm_range_arcsec: [0.05, 0.24]\n  moffat_fraction: 0\n")
    result = galsurvey("simulate", "cutouts", str(tmp_path / "y"), "--n", "5", "--seed", "1", "--config", str(bad))
    _assert_one_line_error(result, "reaches FWHMs")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
