"""The CNN: targets, symmetries, renderer, training steps, prediction checks."""

import json

import numpy as np
import pytest
import torch

from galsurvey.config import TrainingConfig
from galsurvey.conventions import mag_to_flux
from galsurvey.errors import InputError, OutputExistsError
from galsurvey.moments import image_moments
from galsurvey.nets.architectures import build_network
from galsurvey.nets.augment import dihedral
from galsurvey.nets.render import chi2nu, render_sersic
from galsurvey.nets.targets import decode, encode
from galsurvey.nets.train import train
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp, simulate_stamps


def test_targets_round_trip():
    mag, re, n, q, pa = [19.2, 22.9], [0.04, 1.5], [0.4, 5.9], [0.25, 0.75], [3.0, 171.0]
    out = decode(encode(mag, re, n, q, pa), np.full((2, 6), -20.0))
    for key, want in zip(("mag", "re", "n", "q", "pa"), (mag, re, n, q, pa), strict=True):
        np.testing.assert_allclose(out[key], want, rtol=1e-5, atol=1e-4)
        assert np.all(out[f"{key}_err"] < 1e-2)


@pytest.mark.parametrize(("transpose", "flip_x", "flip_y"), [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 1, 1)])
def test_augmentation_moves_pa_like_the_image(config, transpose, flip_x, flip_y):
    p = {"mag": 18.0, "re": 0.6, "n": 1.0, "q": 0.35, "pa": 25.0, "dx": 0.0, "dy": 0.0}
    image = torch.as_tensor(render_stamp("sersic", p, config, None), dtype=torch.float32)[None, None]
    out, pa = dihedral(image, torch.tensor([25.0]), *(torch.tensor([bool(v)]) for v in (transpose, flip_x, flip_y)))
    m = image_moments(out[0, 0].numpy(), psf=build_psf(config.instrument).image)
    assert abs(((m.pa_deg - float(pa[0])) + 90) % 180 - 90) < 1.0
    assert (m.x, m.y) == pytest.approx((64.0, 64.0), abs=0.05)  # the centre pixel stays put


def test_torch_renderer_matches_galsim(config):
    psf = build_psf(config.instrument).image
    p = {"mag": 20.0, "re": 0.3, "n": 1.5, "q": 0.5, "pa": 30.0, "dx": 0.2, "dy": -0.4}
    galsim_image = render_stamp("sersic", p, config, None)
    model = render_sersic(x=[64.2], y=[63.6], flux=[mag_to_flux(20.0, 25.9463)], re_px=[5.0], n=[1.5], q=[0.5],
                          pa_deg=[30.0], psf=psf)[0].numpy()
    # Resolved galaxy: 0.5% of the peak, flux to 0.2% (docs/results.md has the test-set statistics).
    assert np.abs(model - galsim_image).max() < 0.005 * galsim_image.max()
    assert model.sum() == pytest.approx(galsim_image.sum(), rel=0.002)
    noisy = galsim_image + np.random.default_rng(0).normal(0, 0.0046, galsim_image.shape)
    assert chi2nu(noisy[None], model[None], background_rms=0.0046)[0] == pytest.approx(1.0, abs=0.05)
    wrong = render_sersic(x=[64.2], y=[63.6], flux=[mag_to_flux(20.0, 25.9463)], re_px=[5.0], n=[1.5], q=[0.5],
                          pa_deg=[120.0], psf=psf)[0].numpy()
    assert chi2nu(noisy[None], wrong[None], background_rms=0.0046)[0] > 5.0


@pytest.mark.parametrize("name", ["galnet", "paper"])
def test_architectures_shapes(name):
    net = build_network(name)
    assert net(torch.zeros(3, 1, 128, 128)).shape == (3, 12)


@pytest.fixture(scope="module")
def tiny_stores(tmp_path_factory):
    base = tmp_path_factory.mktemp("train")
    simulate_stamps(base / "train", 96, seed=11, workers=2, chunk=32, progress=False)
    simulate_stamps(base / "val", 32, seed=12, workers=1, progress=False)
    return base


def test_tiny_cnn_trains_and_loss_falls_and_resumes(tiny_stores, tmp_path):
    config = TrainingConfig(train_store="train", val_store="val", width=8, epochs=4, batch_size=16,
                            learning_rate=3e-3, threads=1, seed=1)
    result = train(config, tmp_path / "model", base_dir=tiny_stores, progress=False)
    history = json.loads(result.card.read_text())["history"]
    assert history[-1]["train_loss"] < history[0]["train_loss"] - 0.2
    with pytest.raises(OutputExistsError, match="pass resume"):
        train(config, tmp_path / "model", base_dir=tiny_stores, progress=False)
    # Stopping after 2 epochs and resuming gives the same weights as the uninterrupted run.
    assert train(config, tmp_path / "again", base_dir=tiny_stores, progress=False, epochs_this_run=2) is None
    assert not (tmp_path / "again" / "model.pt").exists()
    train(config, tmp_path / "again", base_dir=tiny_stores, progress=False, resume=True)
    a = torch.load(tmp_path / "model" / "model.pt")
    b = torch.load(tmp_path / "again" / "model.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_training_refuses_wrong_store(tiny_stores, tmp_path):
    with pytest.raises(InputError, match="not a Zarr stamp store"):
        train(TrainingConfig(train_store="nowhere", val_store="val"), tmp_path / "m", base_dir=tiny_stores,
              progress=False)
