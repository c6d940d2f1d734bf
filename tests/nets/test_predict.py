"""The shipped models: their cards, a bright galaxy, a star, refusals of stamps they were not trained for."""

import numpy as np
import pytest

from galsurvey.conventions import wrap_pa_difference
from galsurvey.errors import InputError
from galsurvey.nets.predict import PASS_MULTIPLE, Conditions, ModelSet, Predictor, shipped_model_dir
from galsurvey.nets.targets import TASKS
from galsurvey.sim.noise import noise_field
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp

from helpers import BRIGHT, BULGE_DISK, SINGLE


@pytest.fixture(scope="module")
def predictor():
    return Predictor.load(shipped_model_dir("sersic"))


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


def _star_galaxy_bulge_disk(config):
    rng = np.random.default_rng(5)
    star = render_stamp("star", {"mag": 19.0, "dx": 0.2, "dy": -0.1}, config, rng)
    galaxy = render_stamp("sersic", {**SINGLE, "mag": 19.0, "re": 0.4, "n": 2.0}, config, rng)
    two = render_stamp("bulge-disk", BULGE_DISK, config, rng)
    conditions = Conditions(np.full(3, noise_field(config.noise, config.instrument).sigma),
                            build_psf(config.instrument).image)
    return np.stack([star, galaxy, two]), conditions


def test_the_two_model_sets_classifier_separates_a_bright_star_from_a_bright_galaxy(config):
    images, _ = _star_galaxy_bulge_disk(config)
    pred = ModelSet.load("sersic").predict(images, pixel_scale_arcsec=0.06)
    assert list(pred["class"][:2]) == ["star", "sersic"]
    assert pred["p_star"][0] > 0.95 and pred["p_star"][1] < 0.05 and pred["p_star"][2] < 0.05
    assert pred["class"][2] == "bulge_disk"
    assert pred["bt"][2] == pytest.approx(BULGE_DISK["bt"], abs=0.15)


def test_the_default_one_pass_model_tells_the_star_from_the_galaxies_and_measures_bt(config):
    """(Its sersic / bulge_disk split is weaker than the two-model set's: docs/results.md.)"""
    images, conditions = _star_galaxy_bulge_disk(config)
    pred = ModelSet.load().predict(images, pixel_scale_arcsec=0.06, conditions=conditions)
    assert pred["class"][0] == "star" and pred["p_star"][0] > 0.9 and (pred["p_star"][1:] < 0.1).all()
    assert pred["class"][2] == "bulge_disk"
    assert pred["bt"][2] == pytest.approx(BULGE_DISK["bt"], abs=0.15)


def test_the_network_sees_passes_of_a_multiple_of_16_stamps_and_the_padding_changes_no_answer(config):
    """(oneDNN keeps kernels for every batch shape it sees: a worker's memory grew with the tails of its tiles.)"""
    images, conditions = _star_galaxy_bulge_disk(config)
    models = ModelSet.load()
    shapes = []
    hook = models.predictors[0].net.register_forward_pre_hook(lambda _, args: shapes.append(args[0].shape[0]))
    try:
        alone = models.predict(images[:1], pixel_scale_arcsec=0.06, conditions=conditions[:1])
        together = models.predict(images, pixel_scale_arcsec=0.06, conditions=conditions, batch_size=2)
    finally:
        hook.remove()
    assert shapes == [PASS_MULTIPLE] * 3  # 1 stamp, then 2 + 1 (batch_size 2)
    assert len(together["mag"]) == 3
    for key in ("mag", "re", "mag_err", "bt", "p_star"):
        assert together[key][0] == pytest.approx(alone[key][0], rel=1e-4, abs=1e-5)


def test_shipped_bulge_disk_card():
    card = Predictor.load(shipped_model_dir("bulge_disk")).card
    assert card["task"] == "bulge_disk" and card["data"]["train"]["n"] == 24000
    assert card["data"]["val"]["n"] == 6000 and card["training_seconds"] < 3600
    assert set(card["sigma_scale"]) == set(TASKS["bulge_disk"].parameters)
