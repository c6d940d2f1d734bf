"""The class head's labels and priors: one-component bulge + disks do not teach it, and the card's log-prior
moves the sersic / bulge_disk boundary to where both classes are recovered equally often."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from galsurvey.config import ConditionsConfig, PipelineConfig
from galsurvey.errors import InputError
from galsurvey.io.stamps import open_stamps
from galsurvey.nets.predict import Conditions, Predictor, shipped_model_dir
from galsurvey.nets.targets import TASKS, class_probabilities
from galsurvey.nets.train import UNLABELLED, TrainingSet, calibrate_class_prior, join_training_sets, load_training_set
from galsurvey.sim.cutouts import simulate_cutouts
from galsurvey.sim.noise import background_rms
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp

from helpers import BRIGHT

SURVEY = TASKS["survey"]


def test_bulge_disks_outside_the_class_bt_range_do_not_label_the_class_head(tmp_path):
    store = tmp_path / "cutouts"
    config = PipelineConfig(conditions=dataclasses.replace(ConditionsConfig(), field_size_px=512))
    simulate_cutouts(store, 40, 3, config=config, workers=1, progress=False)
    truth = open_stamps(store).truth()
    everything = load_training_set(store, task=SURVEY)
    banded = load_training_set(store, task=SURVEY, class_bt_range=(0.3, 0.7))
    bd = (truth.model == "bulge-disk").to_numpy()
    inside = bd & truth.bt.between(0.3, 0.7).to_numpy()
    assert inside.any() and (bd & ~inside).any()  # the seed gives both kinds
    assert (everything.labels.numpy() >= 0).all()
    np.testing.assert_array_equal(banded.labels.numpy()[~bd], everything.labels.numpy()[~bd])
    assert (banded.labels.numpy()[inside] == SURVEY.classes.index("bulge_disk")).all()
    assert (banded.labels.numpy()[bd & ~inside] == UNLABELLED).all()
    # ... while the regression targets are those of every bulge + disk.
    np.testing.assert_array_equal(banded.has_targets.numpy(), everything.has_targets.numpy())
    np.testing.assert_allclose(banded.mag, truth.mag)
    # The masks come along (packed) for the error calibration by masking.
    masks = np.asarray(open_stamps(store).masks[:]) != 0
    assert masks.any()
    np.testing.assert_array_equal(np.unpackbits(everything.unusable, axis=-1, count=masks.shape[-1]), masks)
    joined = join_training_sets([everything, banded])
    assert len(joined.images) == 2 * len(masks) and joined.attrs == everything.attrs
    np.testing.assert_array_equal(joined.labels.numpy(), np.concatenate([everything.labels, banded.labels]))
    np.testing.assert_array_equal(joined.unusable[len(masks):], banded.unusable)
    with pytest.raises(InputError, match="only some of the sets have unusable"):
        join_training_sets([everything, dataclasses.replace(banded, unusable=None)])


def _scored_set(rng, n=4000):
    """Logits of a class head that calls single Sérsics (d = sersic - bulge_disk logit ~ N(0.5, 1)) less readily
    than two-component bulge + disks (d ~ N(-2, 1)); stars far apart; faint and one-component galaxies that
    the calibration must not score, with logits that would pull it away."""
    kind = rng.choice(["sersic", "bulge_disk", "faint", "one_component"], n)
    d = np.select([kind == "sersic", kind == "bulge_disk", kind == "faint"],
                  [rng.normal(0.5, 1, n), rng.normal(-2.0, 1, n), rng.normal(-5, 1, n)], rng.normal(5, 1, n))
    logits = np.stack([np.full(n, -10.0), d / 2, -d / 2], axis=1)
    labels = np.where(kind == "sersic", 1, 2)
    labels[kind == "faint"] = rng.choice([1, 2], (kind == "faint").sum())
    mag = np.where(kind == "faint", 24.5, rng.uniform(18, 23, n))
    bt = np.select([kind == "bulge_disk", kind == "one_component"], [rng.uniform(0.2, 0.8, n), 0.05], np.nan)
    bt[(kind == "faint") & (labels == 2)] = 0.5
    empty = torch.zeros(n, 0)
    data = TrainingSet(empty, empty, torch.ones(n, dtype=torch.bool), torch.from_numpy(labels), empty, {},
                       mag=mag, bt=bt)
    outputs = torch.cat([torch.zeros(n, SURVEY.class_offset), torch.from_numpy(logits).float()], dim=1)
    return outputs, data, kind


def test_the_calibrated_prior_equalizes_the_recalls_of_the_scored_galaxies():
    outputs, data, kind = _scored_set(np.random.default_rng(4))
    prior = calibrate_class_prior(outputs, data, SURVEY, temperature=1.0)
    assert prior["star"] == prior["bulge_disk"] == 0.0
    assert prior["sersic"] == pytest.approx(0.75, abs=0.15)  # the midpoint of the two classes' logit gaps
    chosen = class_probabilities(outputs[:, SURVEY.class_offset:].numpy(), 1.0, prior,
                                 classes=SURVEY.classes).argmax(axis=1)
    sersic, two = np.mean(chosen[kind == "sersic"] == 1), np.mean(chosen[kind == "bulge_disk"] == 2)
    assert abs(sersic - two) < 0.04 and min(sersic, two) > 0.75
    # Stamp stores (no true magnitudes) get no prior.
    assert calibrate_class_prior(outputs, dataclasses.replace(data, mag=None), SURVEY, 1.0) is None


def _with_prior(tmp_path, name, prior):
    """A copy of the shipped survey model whose card has ``class_log_prior = prior``."""
    model = tmp_path / name
    shutil.copytree(shipped_model_dir("survey"), model)
    card = json.loads((model / "model_card.json").read_text())
    card["class_log_prior"] = prior
    (model / "model_card.json").write_text(json.dumps(card))
    return model


def test_the_cards_class_log_prior_moves_the_probabilities(tmp_path, config):
    images = np.stack([render_stamp("sersic", {**BRIGHT, "mag": mag}, config, np.random.default_rng(3))
                       for mag in (19.0, 21.5, 23.0)])
    rms = background_rms(config.noise, config.instrument)
    conditions = Conditions(np.full(len(images), rms), build_psf(config.instrument).image)
    equal = _with_prior(tmp_path, "equal", None)  # a card without a prior: equal priors
    moved = _with_prior(tmp_path, "moved", {"star": 0.0, "sersic": 1.0, "bulge_disk": 0.0})
    plain, prior = (Predictor.load(m).predict(images, conditions=conditions) for m in (equal, moved))
    np.testing.assert_allclose(prior["p_sersic"] / prior["p_bulge_disk"],
                               np.e * plain["p_sersic"] / plain["p_bulge_disk"], rtol=1e-5)
    np.testing.assert_allclose(prior["p_star"] / prior["p_bulge_disk"], plain["p_star"] / plain["p_bulge_disk"],
                               rtol=1e-5)
    np.testing.assert_allclose(prior["mag"], plain["mag"])


def test_a_class_prior_is_matched_to_the_logits_by_class_name():
    logits = np.random.default_rng(5).normal(size=(6, 3))
    classes = ("star", "sersic", "bulge_disk")
    shuffled = {"bulge_disk": -0.5, "star": 0.2, "sersic": 1.0}  # not in the logits' order
    np.testing.assert_allclose(class_probabilities(logits, 1.5, shuffled, classes=classes),
                               class_probabilities(logits + np.array([0.2, 1.0, -0.5]) * 1.5, 1.5))
    for wrong in (None, classes[:2], ("star", "sersic", "bulge+disk")):
        with pytest.raises(ValueError, match="needs the class of each"):
            class_probabilities(logits, 1.0, shuffled, classes=wrong)
