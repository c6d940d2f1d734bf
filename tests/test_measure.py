"""``measure`` and ``evaluate`` with the shipped model, on stamps simulated here."""

import numpy as np
import pyarrow.parquet as pq
import pytest
from astropy.io import fits

from galsurvey.conventions import wrap_pa_difference
from galsurvey.errors import InputError
from galsurvey.evaluate import evaluate
from galsurvey.io.tables import read_table_metadata
from galsurvey.measure import measure
from galsurvey.nets.predict import Predictor
from galsurvey.sim.stamps import render_stamp, simulate_stamps

BRIGHT = {"mag": 19.0, "re": 0.4, "n": 2.0, "q": 0.4, "pa": 60.0, "dx": 0.1, "dy": -0.2}


@pytest.fixture(scope="module")
def predictor():
    return Predictor.load()


def test_shipped_model_card(predictor):
    card = predictor.card
    assert card["stamp_size"] == 128 and card["pixel_scale_arcsec"] == 0.06
    assert card["data"]["train"]["n"] == 24000 and card["data"]["val"]["n"] == 6000
    assert len(card["sha256"]) == 64


def test_shipped_model_predicts_a_bright_galaxy(predictor, config):
    image = render_stamp("sersic", BRIGHT, config, rng=np.random.default_rng(3))
    p = predictor.predict(image[None], pixel_scale_arcsec=0.06)
    # Tolerances ~3x the validation dispersion of the shipped model at 19 mag (docs/results.md).
    assert p["mag"][0] == pytest.approx(19.0, abs=0.1)
    assert p["re"][0] == pytest.approx(0.4, rel=0.15)
    assert p["n"][0] == pytest.approx(2.0, rel=0.3)
    assert p["q"][0] == pytest.approx(0.4, abs=0.06)
    assert abs(wrap_pa_difference(p["pa"][0] - 60.0)) < 6.0
    assert all(p[f"{k}_err"][0] > 0 for k in ("mag", "re", "n", "q", "pa"))


def test_wrong_size_and_pixel_scale_are_refused(predictor):
    with pytest.raises(InputError, match=r"stamps of shape \(64, 64\) do not match the model's 128x128"):
        predictor.predict(np.zeros((2, 64, 64)))
    with pytest.raises(InputError, match=r"pixel scale 0.03″ does not match the model's 0.06″"):
        predictor.predict(np.zeros((1, 128, 128)), pixel_scale_arcsec=0.03)


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("measure") / "set"
    simulate_stamps(out, 6, seed=21, workers=1, progress=False)
    return out


def test_measure_store_with_baseline_and_evaluate(small_set, tmp_path):
    out = tmp_path / "pred.parquet"
    result = measure(small_set, out, baseline=True, workers=2, progress=False)
    assert result.n_stamps == 6 and result.fit_seconds > 0
    table = pq.read_table(out)
    units = {f.name: f.metadata[b"unit"].decode() for f in table.schema}
    assert units["cnn_re"] == "arcsec" and units["fit_pa"] == "deg" and units["fit_time_s"] == "s"
    df = table.to_pandas()
    assert list(df.stamp_index) == list(range(6))
    assert set(df.fit_status) <= {"converged", "hit_bound", "failed"}
    assert np.all(np.isfinite(df.cnn_chi2nu)) and (df.cnn_flags == 0).all()
    meta = read_table_metadata(out)
    assert meta["model_sha256"] == Predictor.load().card["sha256"] and meta["cnn_seconds_per_stamp"] > 0
    report = evaluate(out, small_set / "truth.parquet", tmp_path / "eval")
    assert report["n"] == 6 and report["methods"] == ["fit", "cnn"]
    assert (tmp_path / "eval" / "metrics.md").read_text().startswith("Stamps: 6 (6 with both methods).")
    assert (tmp_path / "eval" / "error_vs_mag.png").stat().st_size > 10_000


def test_measure_fits_inputs_and_nan_flags(config, tmp_path):
    image = render_stamp("sersic", BRIGHT, config, rng=np.random.default_rng(8)).astype(np.float32)
    cube = np.stack([image, image, np.full_like(image, np.nan)])
    cube[1, :10, :10] = np.nan
    header = fits.Header({"PIXSCALE": 0.06, "PHOTZP": 25.9463})
    path = tmp_path / "cube.fits"
    fits.PrimaryHDU(cube, header=header).writeto(path)
    measure(path, tmp_path / "cube.parquet", progress=False)
    df = pq.read_table(tmp_path / "cube.parquet").to_pandas()
    assert list(df.cnn_flags) == [0, 1, 3]
    assert np.isfinite(df.cnn_mag[1]) and np.isnan(df.cnn_mag[2])
    assert df.cnn_mag[1] == pytest.approx(df.cnn_mag[0], abs=0.05)
    single = tmp_path / "one.fits"
    fits.PrimaryHDU(image, header=header).writeto(single)
    measure(single, tmp_path / "one.parquet", progress=False)
    assert len(pq.read_table(tmp_path / "one.parquet")) == 1


def test_measure_bad_inputs(tmp_path):
    no_zp = tmp_path / "nozp.fits"
    fits.PrimaryHDU(np.zeros((128, 128), np.float32), header=fits.Header({"PIXSCALE": 0.06})).writeto(no_zp)
    with pytest.raises(InputError, match="no PHOTZP or MAGZERO.*give zero_point"):
        measure(no_zp, tmp_path / "x.parquet", progress=False)
    wrong = tmp_path / "wrong.fits"
    fits.PrimaryHDU(np.zeros((2, 100, 100), np.float32),
                    header=fits.Header({"PIXSCALE": 0.06, "PHOTZP": 25.0})).writeto(wrong)
    with pytest.raises(InputError, match=r"stamps of shape \(100, 100\)"):
        measure(wrong, tmp_path / "x.parquet", progress=False)
    with pytest.raises(InputError, match="does not exist"):
        measure(tmp_path / "missing.fits", tmp_path / "x.parquet", progress=False)
    assert not (tmp_path / "x.parquet").exists()


def test_fit_started_from_the_cnn(small_set, tmp_path):
    out = tmp_path / "cnn-init.parquet"
    measure(small_set, out, baseline=True, fit_init="cnn", workers=2, progress=False)
    df = pq.read_table(out).to_pandas()
    truth = pq.read_table(small_set / "truth.parquet").to_pandas()
    converged = df.fit_status == "converged"
    assert converged.sum() >= 4
    # Started near the answer, the fit lands on the truth within the S/N of these stamps.
    assert np.all(np.abs(df.fit_mag[converged] - truth.mag[converged]) < 0.3)
    assert read_table_metadata(out)["fit_init"] == "cnn"
    with pytest.raises(InputError, match="fit_init must be moments or cnn"):
        measure(small_set, tmp_path / "x.parquet", baseline=True, fit_init="truth", progress=False)


def test_fits_over_the_time_limit_are_stopped(small_set, tmp_path):
    out = tmp_path / "limited.parquet"
    measure(small_set, out, baseline=True, first=2, fit_time_limit_s=0.05, workers=1, progress=False)
    df = pq.read_table(out).to_pandas()
    assert list(df.fit_status) == ["timed_out"] * 2 and list(df.fit_bd_status) == ["timed_out"] * 2
    assert df.fit_mag.isna().all() and df.cnn_mag.notna().all()
    assert read_table_metadata(out)["fit_time_limit_s"] == 0.05
    with pytest.raises(InputError, match="fit_time_limit_s must be a positive"):
        measure(small_set, tmp_path / "x.parquet", baseline=True, fit_time_limit_s=0, progress=False)
