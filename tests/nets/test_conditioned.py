"""The one-pass model told the conditions: condition vectors, per-condition calibration, the shipped survey
model's response to the declared noise, and a tiny model set trained in one command for another instrument."""

import dataclasses
import json
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch
from astropy.io import fits

from galsurvey.config import Instrument, load_training_config
from galsurvey.errors import InputError
from galsurvey.nets.conditions import (
    PSF_RADII,
    cell_sigma_scale,
    centred_mask_share,
    condition_vectors,
    enclosed_radii,
)
from galsurvey.nets.domain import TrainingDomain, galaxy_ranges
from galsurvey.nets.predict import Conditions, ModelSet, Predictor, shipped_model_dir
from galsurvey.nets.targets import TASKS
from galsurvey.nets.train import (
    TrainingSet,
    calibrate_sigmas,
    calibrate_sigmas_per_condition,
    load_training_set,
    recompute_batchnorm,
)
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp

from helpers import BRIGHT

GROUND = """
instrument:
  name: ground-based test instrument
  pixel_scale_arcsec: 0.168
  zero_point: 27.0
  psf_model: moffat
  moffat_fwhm_arcsec: 0.7
noise:
  depth_5sigma_ab: 26.0
  depth_aperture_radius_arcsec: 0.75
  correlated: false
conditions:
  noise_factor_range: [0.5, 2.0]
  psf_fwhm_range_arcsec: [0.5, 0.9]
  moffat_fraction: 1.0
  field_size_px: 512
  galaxy_density_per_arcmin2: 12.0
  faint_density_per_arcmin2: 4.0
  star_density_per_arcmin2: 2.0
detection:
  kernel_fwhm_px: 4.0
training:
  task: survey
  train_store: data/train
  val_store: data/val
  simulate_train: 48
  simulate_val: 24
  simulate_seed: 5
  architecture: conditioned_galnet
  width: 8
  epochs: 1
  batch_size: 16
  threads: 1
"""


def test_condition_vectors_carry_the_noise_and_the_psf_size():
    psf_narrow = build_psf(Instrument(broadening_fwhm_arcsec=0.05)).image
    psf_wide = build_psf(Instrument(broadening_fwhm_arcsec=0.2)).image
    v = condition_vectors([0.005, 0.01, np.nan], np.stack([psf_narrow, psf_wide]), 0.06, [0, 1, 1])
    assert v.shape == (3, 4) and np.isfinite(v).all()
    assert v[1, 0] - v[0, 0] == pytest.approx(np.log(2.0))  # ln rms
    assert v[2, 0] == pytest.approx(np.log(0.0075 / 0.01))  # unknown rms: the median of the known ones
    assert v[1, 1] > v[0, 1] and v[1, 2] > v[0, 2]  # the wider PSF has the larger FWHM and r50


def _gaussian_psf(sigma_px: float, size: int = 41, over: int = 9) -> np.ndarray:
    """A circular Gaussian of ``sigma_px`` integrated over the pixels (a 9x finer grid summed), sum 1."""
    c = (np.arange(size * over) + 0.5) / over - 0.5 - size // 2
    fine = np.exp(-(c[:, None] ** 2 + c[None, :] ** 2) / (2 * sigma_px**2))
    return fine.reshape(size, over, size, over).sum(axis=(1, 3)) / fine.sum()


def test_psf_radii_are_continuous_in_the_psf_width():
    """r50 and r90 grow with the PSF and hold the Gaussian's (pixel-convolved) enclosed-light radii, not the
    radii of the pixel grid the models of before 2026-12-24 took (``pixel_shells``: √2, 2, √5 px...)."""
    sigmas = np.linspace(1.0, 1.4, 9)
    radii = np.array([enclosed_radii(_gaussian_psf(s), (0.5, 0.9)) for s in sigmas])
    assert np.all(np.diff(radii, axis=0) > 0)
    # a pixel adds 1/12 px² to the variance: once in the image, once more where a pixel's flux is spread over it
    width = np.sqrt(sigmas**2 + 2 / 12)
    np.testing.assert_allclose(radii[:, 0], width * np.sqrt(2 * np.log(2)), rtol=0.02)
    np.testing.assert_allclose(radii[:, 1], width * np.sqrt(2 * np.log(10)), rtol=0.02)
    shells = np.array([enclosed_radii(_gaussian_psf(s), (0.5,), "pixel_shells")[0] for s in sigmas])
    assert len(np.unique(shells.round(6))) <= 4  # steps, most of them exactly a radius of the grid
    with pytest.raises(ValueError, match="psf_radii"):
        enclosed_radii(_gaussian_psf(1.0), (0.5,), "exact")


def test_a_model_is_told_the_psf_radii_it_was_trained_with(tmp_path):
    """A card without ``psf_radii`` (made before 2026-12-24) keeps the whole-pixel radii its network was trained
    on; a card that names them gets them."""
    for radii in (None, "pixel_shells", "apertures"):
        model = tmp_path / str(radii)
        shutil.copytree(shipped_model_dir("survey"), model)
        card = json.loads((model / "model_card.json").read_text())
        card.pop("psf_radii", None)
        (model / "model_card.json").write_text(json.dumps(card | ({"psf_radii": radii} if radii else {})))
        assert Predictor.load(model).psf_radii == (radii or "pixel_shells")
    conditions = Conditions(np.array([0.005]), build_psf(Instrument()).image)
    assert conditions.vectors(0.06, "pixel_shells")[0, 2] == pytest.approx(np.log(np.sqrt(5) / 3), abs=1e-6)
    assert conditions.vectors(0.06)[0, 2] != pytest.approx(conditions.vectors(0.06, "pixel_shells")[0, 2])


def test_per_condition_error_factors_are_looked_up_by_cell():
    cells = {"background_rms_edges": [0.0, 0.005, 0.01], "psf_fwhm_arcsec_edges": [0.1, 0.2, 0.3],
             "scales": {"sersic.mag": [[1.0, 2.0], [3.0, 4.0]]}}
    got = cell_sigma_scale(cells, [0.001, 0.007, 0.5, np.nan], [0.15, 0.25, 0.25, 0.5])
    np.testing.assert_array_equal(got["sersic.mag"], [1.0, 4.0, 4.0, 2.0])  # beyond the edges: the outer cells
    # the signal axis (predicted magnitude + 2.5 log10 rms) multiplies the cell's factor: bright stamps, 0.5
    cells |= {"signal_edges": [-20.0, 15.0, 40.0], "signal_scales": {"sersic.mag": [0.5, 2.0]}}
    got = cell_sigma_scale(cells, [0.001, 0.001], [0.15, 0.15], predicted_mag=[20.0, 24.0])
    np.testing.assert_array_equal(got["sersic.mag"], [0.5, 2.0])  # 20 - 7.5 = 12.5 < 15 < 24 - 7.5
    with pytest.raises(ValueError, match="predicted magnitudes"):
        cell_sigma_scale(cells, [0.001], [0.15])
    # the masking axis multiplies both, by the group of the share masked near the galaxy; none given: clean
    # (per signal bin: the faint bin's masked stamps keep their factor)
    cells |= {"mask_share_groups": [0.0, 0.05, 0.2, 1.0],
              "mask_scales": {"sersic.mag": [[1.0, 1.5, 2.0, 3.0], [1.0, 1.0, 1.0, 1.0]]},
              "mask_unknown_scales": {"sersic.mag": [1.2, 1.0]}}
    got = cell_sigma_scale(cells, [0.001] * 5, [0.15] * 5, [20.0] * 4 + [24.0], share=[0.0, 0.01, 0.5, np.nan, 0.5])
    np.testing.assert_array_equal(got["sersic.mag"], [0.5, 0.75, 1.5, 0.5, 2.0])
    # masking not known (no masks): the signal bin's mix
    np.testing.assert_array_equal(cell_sigma_scale(cells, [0.001] * 2, [0.15] * 2, [20.0, 24.0])["sersic.mag"],
                                  [0.6, 2.0])


def test_the_mask_share_is_taken_about_the_stamp_centre_within_3_re_plus_5_px():
    unusable = np.zeros((2, 32, 32), bool)
    unusable[1, :, 16:] = True  # the right half of the second stamp
    share = centred_mask_share(unusable, [1.0, 1.0])  # 8 px about pixel (16, 16)
    assert share[0] == 0.0 and 0.5 < share[1] < 0.6  # the right half with the centre column
    assert centred_mask_share(unusable, [20.0, 20.0])[1] == pytest.approx(0.5)  # the whole stamp
    assert centred_mask_share(None, [1.0, 2.0]) is None  # not known


def test_the_calibration_widens_the_errors_of_masked_stamps_and_narrows_the_clean_ones():
    """Synthetic network outputs whose errors are twice as wide on masked stamps as they say: the masking
    axis takes the factor of two."""
    rng = np.random.default_rng(5)
    n, task = 10000, TASKS["survey"]
    masked = rng.random(n) < 0.4
    targets = np.full((n, 16), np.nan, np.float32)
    targets[:, :6] = rng.normal(0.0, 1.0, (n, 6))
    outputs = np.zeros((n, task.n_outputs), np.float32)
    outputs[:, :6] = targets[:, :6] + rng.normal(0.0, 0.1, (n, 6)) * np.where(masked, 2.0, 1.0)[:, None]
    outputs[:, 6:12] = 2 * np.log(0.1)
    unusable = np.broadcast_to(masked[:, None, None], (n, 16, 16))
    empty = torch.zeros(n, 0)
    data = TrainingSet(torch.zeros(n, 1, 16, 16), torch.from_numpy(targets), torch.ones(n, dtype=torch.bool),
                       torch.ones(n, dtype=torch.long), empty, {"instrument": {"pixel_scale_arcsec": 0.06}},
                       background_rms=rng.uniform(0.002, 0.01, n), psf_fwhm_arcsec=rng.uniform(0.15, 0.24, n),
                       unusable=np.packbits(unusable, axis=-1))
    outputs = torch.from_numpy(outputs)
    cells = calibrate_sigmas_per_condition(outputs, data, task, calibrate_sigmas(outputs, data, task))
    for p in ("sersic.mag", "sersic.re", "sersic.n", "sersic.q"):
        pairs = zip(cells["mask_scales"][p], cells["mask_unknown_scales"][p], strict=True)
        for (clean, _, _, full), unknown in pairs:
            assert full / clean == pytest.approx(2.0, rel=0.15), p  # in every signal bin
            assert clean < unknown < full, p  # the mix of 60% clean, 40% masked
    # Without masks (stamp stores of one condition) there is no masking axis.
    assert "mask_scales" not in calibrate_sigmas_per_condition(
        outputs, dataclasses.replace(data, unusable=None), task, calibrate_sigmas(outputs, data, task))


@pytest.fixture(scope="module")
def survey_model():
    return ModelSet.load(shipped_model_dir("survey"))


def test_the_shipped_survey_model_widens_its_errors_with_the_declared_noise(survey_model, config):
    """The same pixels said to be noisier: the network must trust them less (conditioning works)."""
    image = render_stamp("sersic", {**BRIGHT, "mag": 21.5}, config, np.random.default_rng(3))[None]
    psf = build_psf(config.instrument).image
    errs = [survey_model.predict(image, conditions=Conditions(np.array([rms]), psf))["mag_err"][0]
            for rms in (0.004, 0.012)]
    assert errs[1] > 1.1 * errs[0]


def test_a_one_pass_model_needs_the_conditions_and_no_second_model(survey_model, config):
    image = np.zeros((1, 128, 128), np.float32)
    with pytest.raises(InputError, match="noise and PSF"):
        survey_model.sersic.predict(image)
    with pytest.raises(InputError, match="drop bulge_disk_dir"):
        ModelSet.load(shipped_model_dir("survey"), shipped_model_dir("bulge_disk"))


def test_one_command_trains_a_model_set_for_another_instrument(tmp_path, config):
    """`galsurvey train` of a survey file with instrument sections simulates its cutout sets, then trains; the
    model is told its own pixel scale and measures that instrument's stamps."""
    path = tmp_path / "ground.yaml"
    path.write_text(GROUND)
    run = subprocess.run([sys.executable, "-m", "galsurvey.cli", "train", str(path), "-o", str(tmp_path / "model"),
                          "--workers", "1", "--quiet"], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    training, _ = load_training_config(path)
    assert (tmp_path / "data" / "train").is_dir() and (tmp_path / "data" / "val").is_dir()
    card = json.loads((tmp_path / "model" / "model_card.json").read_text())
    truth = pd.read_parquet(tmp_path / "data" / "train" / "truth.parquet")
    galaxies = truth[truth["model"] != "star"]  # the domain holds its training galaxies' ranges
    expected = galaxy_ranges(galaxies["mag"], galaxies["re"], galaxies["background_rms"], 27.0)
    assert TrainingDomain.from_card(card) == dataclasses.replace(TrainingDomain.from_card(card), **expected)
    assert card["task"] == "survey" and card["pixel_scale_arcsec"] == 0.168 and card["psf_radii"] == PSF_RADII
    assert 0.45 < card["domain"]["psf_fwhm_arcsec"][0] < card["domain"]["psf_fwhm_arcsec"][1] < 0.95
    assert card["sigma_scale_cells"]["scales"] and len(card["sigma_scale_cells"]["signal_scales"]["sersic.mag"]) == 5
    _fine_tune(tmp_path, training, card)
    predictor = Predictor.load(tmp_path / "model")
    assert predictor.conditioned and predictor.pixel_scale_arcsec == 0.168
    # measure a FITS cube of that instrument's stamps with it (PSF given, noise estimated from the stamps).
    cube = tmp_path / "stamps.fits"
    header = fits.Header({"PIXSCALE": 0.168, "PHOTZP": 27.0})
    fits.PrimaryHDU(np.random.default_rng(1).normal(0, 0.05, (3, 128, 128)).astype(np.float32),
                    header=header).writeto(cube)
    psf = tmp_path / "psf.fits"
    fits.PrimaryHDU(build_psf(Instrument(pixel_scale_arcsec=0.168, psf_model="moffat",
                                         moffat_fwhm_arcsec=0.7)).image).writeto(psf)
    run = subprocess.run([sys.executable, "-m", "galsurvey.cli", "measure", str(cube), "-o", str(tmp_path / "m.pq"),
                          "--psf", str(psf), "--model", str(tmp_path / "model"), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert training.simulate_train == 48


def _fine_tune(tmp_path, training, card):
    """``training.init_from`` starts from a model's weights (recorded in the card) and refuses another
    architecture."""
    import dataclasses

    from galsurvey.nets.train import train

    tuned = dataclasses.replace(training, simulate_train=0, simulate_val=0, init_from="model", learning_rate=1e-6)
    train(tuned, tmp_path / "tuned", base_dir=tmp_path, progress=False)
    tuned_card = json.loads((tmp_path / "tuned" / "model_card.json").read_text())
    assert tuned_card["init_from_sha256"] == card["sha256"]
    assert tuned_card["history"][0]["loss"] == pytest.approx(card["validation"]["loss"], abs=0.05)
    # a fine-tune goes on with the PSF radii its start was trained with: a card without psf_radii, pixel shells
    assert tuned_card["psf_radii"] == card["psf_radii"] == "apertures"
    shutil.copytree(tmp_path / "model", tmp_path / "legacy")
    legacy_card = {k: v for k, v in card.items() if k != "psf_radii"}
    (tmp_path / "legacy" / "model_card.json").write_text(json.dumps(legacy_card))
    train(dataclasses.replace(tuned, init_from="legacy"), tmp_path / "from_legacy", base_dir=tmp_path, progress=False)
    assert json.loads((tmp_path / "from_legacy" / "model_card.json").read_text())["psf_radii"] == "pixel_shells"
    with pytest.raises(InputError, match="another architecture"):
        train(dataclasses.replace(tuned, width=16), tmp_path / "wide", base_dir=tmp_path, progress=False)
    # freeze_batchnorm: the BatchNorm statistics are those over the training set, held while the weights train.
    train(dataclasses.replace(tuned, freeze_batchnorm=True, learning_rate=3e-3), tmp_path / "held",
          base_dir=tmp_path, progress=False)
    start, held = Predictor.load(tmp_path / "model").net, Predictor.load(tmp_path / "held").net
    start_means = [m.running_mean.clone() for m in start.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    recompute_batchnorm(start, load_training_set(tmp_path / "data" / "train", task=TASKS["survey"]), bf16=False)
    pairs = [(a, b) for a, b in zip(start.modules(), held.modules(), strict=True)
             if isinstance(a, torch.nn.BatchNorm2d)]
    assert pairs and not all(torch.allclose(m, a.running_mean) for m, (a, _) in zip(start_means, pairs, strict=True))
    for a, b in pairs:  # equal to the recomputed ones (to the bf16 rounding of the shipped weights)
        torch.testing.assert_close(b.running_mean, a.running_mean, rtol=1e-2, atol=1e-3)
        torch.testing.assert_close(b.running_var, a.running_var, rtol=1e-2, atol=1e-3)
    assert not torch.equal(start.stem[0].weight, held.stem[0].weight)  # while the weights trained
