"""Two components and model selection: the bulge + disk fit, the bulge + disk CNN with its class head,
star stamps, the new measure and catalog columns, and their evaluation."""

import json

import numpy as np
import pandas as pd
import pytest

from galsurvey.config import TrainingConfig
from galsurvey.conventions import bulge_disk_total_re, mag_to_flux, wrap_pa_difference
from galsurvey.errors import ConfigError, InputError
from galsurvey.evaluate import evaluate, evaluate_classes
from galsurvey.fit.bulge_disk import fit_bulge_disk
from galsurvey.fit.sersic import fit_sersic
from galsurvey.io.catalog import CATALOG_FLAGS, catalog_schema
from galsurvey.io.stamps import open_stamps
from galsurvey.measure import measure
from galsurvey.nets.predict import ModelSet, Predictor, shipped_model_dir
from galsurvey.nets.targets import TASKS, decode_bulge_disk, encode_bulge_disk
from galsurvey.nets.train import train
from galsurvey.sim.noise import noise_field
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp, simulate_stamps

BULGE_DISK = {"mag": 18.5, "bt": 0.4, "bulge_re": 0.25, "bulge_n": 4.0, "bulge_q": 0.8, "bulge_pa": 32.0,
              "disk_re": 0.8, "disk_n": 1.0, "disk_q": 0.45, "disk_pa": 30.0, "dx": 0.2, "dy": -0.3}
BULGE_DISK["bulge_mag"] = BULGE_DISK["mag"] - 2.5 * np.log10(BULGE_DISK["bt"])
BULGE_DISK["disk_mag"] = BULGE_DISK["mag"] - 2.5 * np.log10(1 - BULGE_DISK["bt"])
SINGLE = {"mag": 18.5, "re": 0.6, "n": 1.0, "q": 0.5, "pa": 100.0, "dx": 0.0, "dy": 0.0}


@pytest.fixture(scope="module")
def fit_kwargs(config):
    return {"psf": build_psf(config.instrument).image, "background_rms": noise_field(config.noise,
            config.instrument).sigma, "zero_point": 25.9463, "pixel_scale_arcsec": 0.06,
            "exposure_time_s": config.noise.exposure_time_s}


@pytest.fixture(scope="module")
def bright_bulge_disk(config):
    return render_stamp("bulge-disk", BULGE_DISK, config, rng=np.random.default_rng(7))


def test_bulge_disk_fit_recovers_a_bright_galaxy(bright_bulge_disk, fit_kwargs):
    result = fit_bulge_disk(bright_bulge_disk, **fit_kwargs)
    assert result["status"] in ("converged", "hit_bound")
    assert result["mag"] == pytest.approx(BULGE_DISK["mag"], abs=0.03)
    assert result["bt"] == pytest.approx(BULGE_DISK["bt"], abs=0.05)
    assert result["bulge_mag"] == pytest.approx(BULGE_DISK["bulge_mag"], abs=0.15)
    assert result["disk_re"] == pytest.approx(BULGE_DISK["disk_re"], rel=0.05)
    assert result["disk_q"] == pytest.approx(BULGE_DISK["disk_q"], abs=0.03)
    assert result["bulge_re"] == pytest.approx(BULGE_DISK["bulge_re"], rel=0.25)
    assert 2.5 < result["bulge_n"] < 5.5
    assert wrap_pa_difference(result["disk_pa"] - BULGE_DISK["disk_pa"]) == pytest.approx(0.0, abs=2.0)
    assert result["total_re"] == pytest.approx(bulge_disk_total_re(BULGE_DISK), rel=0.05)
    assert (result["x"], result["y"]) == pytest.approx((64.2, 63.7), abs=0.1)
    assert 0.8 < result["chi2nu"] < 1.2
    for key in ("mag", "bt", "bulge_re", "disk_re", "total_re"):
        assert 0 < result[f"{key}_err"] < 0.2 * abs(result[key]) + 0.05


def test_bic_prefers_two_components_only_where_there_are_two(config, bright_bulge_disk, fit_kwargs):
    # The two fits of a stamp see the same pixels, so their BICs compare.
    two = bright_bulge_disk
    one = render_stamp("sersic", SINGLE, config, rng=np.random.default_rng(8))
    delta_two = fit_sersic(two, **fit_kwargs)["bic"] - fit_bulge_disk(two, **fit_kwargs)["bic"]
    delta_one = fit_sersic(one, **fit_kwargs)["bic"] - fit_bulge_disk(one, **fit_kwargs)["bic"]
    assert delta_two > 50
    assert delta_one < 10


def test_bulge_disk_targets_round_trip():
    truth = pd.DataFrame({"mag": [19.0, 22.5], "bt": [0.05, 0.9], "bulge_re": [0.04, 1.2], "bulge_n": [2.1, 6.0],
                          "bulge_q": [0.55, 0.9], "disk_re": [0.2, 1.8], "disk_q": [0.25, 0.75],
                          "total_re": [0.19, 1.3], "disk_pa": [5.0, 170.0]})
    out = decode_bulge_disk(encode_bulge_disk(truth), np.full((2, 10), -20.0))
    for key in truth:
        np.testing.assert_allclose(out[key], truth[key], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(out["bulge_mag"], truth.mag - 2.5 * np.log10(truth.bt), rtol=1e-5)
    np.testing.assert_allclose(out["disk_mag"], truth.mag - 2.5 * np.log10(1 - truth.bt), rtol=1e-5)
    assert TASKS["bulge_disk"].n_outputs == 23


def test_star_stamps_are_the_psf_at_their_magnitude(tmp_path):
    sim = simulate_stamps(tmp_path / "stars", 4, seed=3, model="star", workers=1, progress=False)
    stamps = open_stamps(sim.path)
    truth = stamps.truth()
    assert list(truth.columns) == ["stamp_index", "model", "mag", "flux", "x", "y", "background_rms"]
    assert (truth.model == "star").all() and truth.mag.between(18, 23).all()
    images = np.asarray(stamps.images[:])
    # Noise (rms 0.0046 per pixel over 16384 pixels) adds ~0.6 e-/s to the sum.
    np.testing.assert_allclose(images.sum(axis=(1, 2)), mag_to_flux(truth.mag, 25.9463), atol=2.0, rtol=0.01)


def test_training_config_refuses_class_stores_for_the_sersic_task():
    with pytest.raises(ConfigError, match="class head"):
        TrainingConfig(class_train_stores=("stars",), class_val_stores=("stars_val",))
    with pytest.raises(ConfigError, match="validation stores"):
        TrainingConfig(task="bulge_disk", class_train_stores=("stars",))


@pytest.fixture(scope="module")
def mixed_stores(tmp_path_factory):
    base = tmp_path_factory.mktemp("mixed")
    for name, model, n, seed in (("bd", "bulge-disk", 64, 31), ("bd_val", "bulge-disk", 16, 32),
                                 ("star", "star", 32, 33), ("star_val", "star", 16, 34),
                                 ("sersic", "sersic", 32, 35), ("sersic_val", "sersic", 16, 36)):
        simulate_stamps(base / name, n, seed=seed, model=model, workers=2, chunk=32, progress=False)
    return base


def test_tiny_bulge_disk_cnn_with_class_head_trains_and_predicts(mixed_stores, tmp_path):
    config = TrainingConfig(task="bulge_disk", train_store="bd", val_store="bd_val",
                            class_train_stores=("star", "sersic"), class_val_stores=("star_val", "sersic_val"),
                            width=8, epochs=3, batch_size=16, learning_rate=3e-3, threads=1, seed=2)
    result = train(config, tmp_path / "model", base_dir=mixed_stores, progress=False)
    card = json.loads(result.card.read_text())
    assert card["task"] == "bulge_disk" and card["classes"] == ["star", "sersic", "bulge_disk"]
    assert card["architecture_kwargs"]["n_outputs"] == 23 and card["class_temperature"] > 0
    assert [s["model"] for s in card["data"]["class_train"]] == ["star", "sersic"]
    assert card["history"][-1]["train_loss"] < card["history"][0]["train_loss"]
    models = ModelSet.load(None, tmp_path / "model")
    images = np.asarray(open_stamps(mixed_stores / "bd_val").images[:4])
    pred = models.predict(images, pixel_scale_arcsec=0.06)
    probs = np.stack([pred["p_star"], pred["p_sersic"], pred["p_bulge_disk"]], axis=1)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-6)
    assert set(pred["class"]) <= {"star", "sersic", "bulge_disk"}
    assert {"mag", "bd_mag", "bt", "bulge_mag", "disk_re", "total_re_err"} <= set(pred)
    with pytest.raises(InputError, match="bulge_disk model"):
        ModelSet.load(None, shipped_model_dir("sersic"))
    with pytest.raises(InputError, match="stamps; the bulge_disk CNN trains on bulge-disk"):
        train(TrainingConfig(task="bulge_disk", train_store="star", val_store="bd_val"), tmp_path / "x",
              base_dir=mixed_stores, progress=False)


def test_shipped_classifier_separates_a_bright_star_from_a_bright_galaxy(config):
    models = ModelSet.load()
    rng = np.random.default_rng(5)
    star = render_stamp("star", {"mag": 19.0, "dx": 0.2, "dy": -0.1}, config, rng)
    galaxy = render_stamp("sersic", {**SINGLE, "mag": 19.0, "re": 0.4, "n": 2.0}, config, rng)
    two = render_stamp("bulge-disk", BULGE_DISK, config, rng)
    pred = models.predict(np.stack([star, galaxy, two]), pixel_scale_arcsec=0.06)
    assert list(pred["class"][:2]) == ["star", "sersic"]
    assert pred["p_star"][0] > 0.95 and pred["p_star"][1] < 0.05 and pred["p_star"][2] < 0.05
    assert pred["class"][2] == "bulge_disk"
    assert pred["bt"][2] == pytest.approx(BULGE_DISK["bt"], abs=0.15)


def test_shipped_bulge_disk_card():
    card = Predictor.load(shipped_model_dir("bulge_disk")).card
    assert card["task"] == "bulge_disk" and card["data"]["train"]["n"] == 24000
    assert card["data"]["val"]["n"] == 6000 and card["training_seconds"] < 3600
    assert set(card["sigma_scale"]) == set(TASKS["bulge_disk"].parameters)


ISSUE_COLUMNS = ("bt", "bulge_mag", "bulge_re", "bulge_n", "bulge_q", "disk_mag", "disk_re", "disk_q", "total_re")


def test_catalog_schema_has_both_models_and_the_class():
    schema = {c.name: c for c in catalog_schema()}
    for method in ("cnn", "fit"):
        for p in ISSUE_COLUMNS:
            assert f"{method}_{p}" in schema and f"{method}_{p}_err" in schema
    for name in ("class", "p_star", "p_sersic", "p_bulge_disk", "fit_delta_bic", "fit_class", "fit_bd_status"):
        assert name in schema
    assert schema["class"].dtype == "string" and schema["cnn_bulge_re"].unit == "arcsec"
    assert 256 in CATALOG_FLAGS and "star" in CATALOG_FLAGS[256]


@pytest.fixture(scope="module")
def measured(mixed_stores, tmp_path_factory):
    """Shipped models and both fits on 3 bulge + disk, 3 single-Sérsic and 3 star stamps."""
    out = tmp_path_factory.mktemp("measured")
    tables = {}
    for name in ("bd_val", "sersic_val", "star_val"):
        tables[name] = out / f"{name}.parquet"
        measure(mixed_stores / name, tables[name], baseline=True, first=3, workers=2, progress=False)
    return tables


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


def test_evaluate_bulge_disk_and_classes(measured, mixed_stores, tmp_path):
    report = evaluate(measured["bd_val"], mixed_stores / "bd_val" / "truth.parquet", tmp_path / "bd")
    assert report["model"] == "bulge-disk" and report["methods"] == ["fit", "cnn"]
    assert {"cnn_bt", "fit_bulge_re", "cnn_total_re"} <= set(report["overall"])
    assert (tmp_path / "bd" / "bulge_disk_true_vs_predicted.png").stat().st_size > 10_000
    pairs = [(measured[n], mixed_stores / n / "truth.parquet") for n in ("bd_val", "sersic_val", "star_val")]
    classes = evaluate_classes(pairs, tmp_path / "classes")
    assert sum(classes["confusion"]["star"].values()) == 3
    assert classes["star_vs_galaxy"]["all"]["n"] == 9
    assert "fit" in classes["sersic_vs_bulge_disk"]
    assert (tmp_path / "classes" / "classes.md").read_text().startswith("Confusion matrix")
