"""``measure`` with the shipped models (and the classical fits), on stamps simulated here."""

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from astropy.io import fits

from galsurvey.errors import InputError
from galsurvey.evaluate import evaluate
from galsurvey.io.tables import read_table_metadata
from galsurvey.measure import measure
from galsurvey.nets.predict import ModelSet
from galsurvey.sim.noise import background_rms
from galsurvey.sim.stamps import render_stamp, simulate_stamps

from helpers import BRIGHT


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("measure") / "set"
    simulate_stamps(out, 6, seed=21, workers=1, progress=False)
    return out


@pytest.mark.e2e
def test_measure_store_with_baseline_and_evaluate(measured, mixed_stores, tmp_path):
    out = measured["sersic_val"]  # the first 2 stamps of a single-Sérsic store, with both classical fits
    table = pq.read_table(out)
    units = {f.name: f.metadata[b"unit"].decode() for f in table.schema}
    assert units["cnn_re"] == "arcsec" and units["fit_pa"] == "deg" and units["fit_time_s"] == "s"
    df = table.to_pandas()
    assert list(df.stamp_index) == list(range(2))
    truth = pd.read_parquet(mixed_stores / "sersic_val" / "truth.parquet")
    assert np.allclose(df.background_rms, truth.background_rms[:2])  # the noise the CNN was told: the store's
    assert set(df.fit_status) <= {"converged", "hit_bound", "failed"}
    assert np.all(np.isfinite(df.cnn_chi2nu)) and (df.cnn_flags == 0).all()
    meta = read_table_metadata(out)
    assert meta["n_stamps"] == 2 and meta["fit_seconds"] > 0
    assert meta["model_sha256"] == ModelSet.load().sersic.card["sha256"] and meta["cnn_seconds_per_stamp"] > 0
    report = evaluate(out, mixed_stores / "sersic_val" / "truth.parquet", tmp_path / "eval")
    assert report["n"] == 2 and report["methods"] == ["fit", "cnn", "ref"]  # the refined fit by default
    assert (tmp_path / "eval" / "metrics.md").read_text().startswith("Stamps: 2 (2 with both methods).")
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
    wide_rms = background_rms(config.noise, config.instrument)  # no noise map: estimated from the stamp itself
    assert df.background_rms[0] == pytest.approx(wide_rms, rel=0.15) == df.background_rms[1]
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
    with pytest.raises(InputError, match="refine_bulge_disk must be one of classified, all, none"):
        measure(wrong, tmp_path / "x.parquet", refine_bulge_disk="some", progress=False)
    assert not (tmp_path / "x.parquet").exists()


@pytest.mark.e2e
def test_fit_started_from_the_cnn(measured, mixed_stores, tmp_path):
    out = measured["sersic_val"]  # its classical fits started from the CNN
    df = pq.read_table(out).to_pandas()
    truth = pq.read_table(mixed_stores / "sersic_val" / "truth.parquet").to_pandas()[:2]
    converged = df.fit_status == "converged"
    assert converged.all()
    # Started near the answer, the fit lands on the truth within the S/N of these stamps.
    assert np.all(np.abs(df.fit_mag[converged] - truth.mag[converged]) < 0.3)
    assert read_table_metadata(out)["fit_init"] == "cnn"
    assert read_table_metadata(measured["bd_val"])["fit_init"] == "moments"  # the default
    with pytest.raises(InputError, match="fit_init must be moments or cnn"):
        measure(mixed_stores / "sersic_val", tmp_path / "x.parquet", baseline=True, fit_init="truth", progress=False)


@pytest.mark.e2e
def test_fits_over_the_time_limit_are_stopped(small_set, tmp_path):
    out = tmp_path / "limited.parquet"
    measure(small_set, out, baseline=True, first=2, fit_time_limit_s=0.05, workers=1, progress=False)
    df = pq.read_table(out).to_pandas()
    assert list(df.fit_status) == ["timed_out"] * 2 and list(df.fit_bd_status) == ["timed_out"] * 2
    assert df.fit_mag.isna().all() and df.cnn_mag.notna().all()
    assert read_table_metadata(out)["fit_time_limit_s"] == 0.05
    with pytest.raises(InputError, match="fit_time_limit_s must be a positive"):
        measure(small_set, tmp_path / "x.parquet", baseline=True, fit_time_limit_s=0, progress=False)


@pytest.mark.e2e
def test_measure_gives_both_models_and_keeps_stars_out_of_the_fits(measured):
    stars = pd.read_parquet(measured["star_val"])
    called_star = stars["class"] == "star"
    assert called_star.all()  # 18-23 mag stars, well above the noise
    assert stars.cnn_mag.isna().all() and stars.cnn_bt.isna().all() and stars.fit_status.isna().all()
    assert ((stars.cnn_flags & 4) != 0).all()
    galaxies = pd.read_parquet(measured["bd_val"])
    assert (galaxies["class"] != "star").all()
    assert galaxies[["cnn_bt", "cnn_bulge_re", "fit_bt", "fit_total_re", "fit_delta_bic"]].notna().all().all()
    assert set(galaxies.fit_class) <= {"sersic", "bulge_disk"}
    assert set(galaxies.fit_bd_status) <= {"converged", "hit_bound", "failed"}
    # The refined bulge + disk fit: by default for the galaxies the CNN classifies bulge_disk, and only them.
    classified = galaxies["class"] == "bulge_disk"
    assert classified.any() and set(galaxies.ref_bd_status[classified]) <= {"converged", "max_iter"}
    assert galaxies.loc[classified, ["ref_bt", "ref_bt_err", "ref_disk_re", "ref_total_re"]].notna().all().all()
    assert galaxies.ref_bd_status[~classified].isna().all() and stars.ref_bd_status.isna().all()
    # Where both refined fits ran they are compared, and only the CNN's bulge + disks may become single Sérsics.
    assert galaxies.ref_delta_bic[classified].notna().all() and galaxies.ref_delta_bic[~classified].isna().all()
    assert (galaxies.ref_class[~classified] == galaxies["class"][~classified]).all()
    assert set(galaxies.ref_class[classified]) <= {"sersic", "bulge_disk"} and (stars.ref_class == "star").all()


def test_measure_writes_the_ref_columns_by_default(config, tmp_path):
    from galsurvey.cli import main

    image = render_stamp("sersic", BRIGHT, config, rng=np.random.default_rng(9)).astype(np.float32)
    path = tmp_path / "cube.fits"
    fits.PrimaryHDU(np.stack([image, np.full_like(image, np.nan)]),
                    header=fits.Header({"PIXSCALE": 0.06, "PHOTZP": 25.9463})).writeto(path)
    assert main(["measure", str(path), "-o", str(tmp_path / "ref.parquet"), "--quiet"]) == 0
    table = pq.read_table(tmp_path / "ref.parquet")
    units = {f.name: f.metadata[b"unit"].decode() for f in table.schema}
    assert units["ref_re"] == "arcsec" and units["ref_mag"] == "mag(AB)" and units["ref_mag_err"] == "mag"
    df = table.to_pandas()
    assert df.ref_status[0] == "converged" and pd.isna(df.ref_status[1])
    assert abs(df.ref_mag[0] - BRIGHT["mag"]) < 0.01 and abs(df.ref_re[0] / BRIGHT["re"] - 1) < 0.02
    assert 0 < df.ref_mag_err[0] < df.cnn_mag_err[0] and np.isnan(df.ref_mag[1])
    assert abs(df.ref_sky[0]) < 0.002 and df.ref_mask_share[0] == 0  # a clean stamp: no sky left (rms 0.0046), no mask
    assert read_table_metadata(tmp_path / "ref.parquet")["refine_seconds"] > 0
    assert main(["measure", str(path), "-o", str(tmp_path / "cnn.parquet"), "--no-refine", "--quiet"]) == 0
    assert not any(name.startswith("ref_") for name in pq.read_schema(tmp_path / "cnn.parquet").names)
