"""The refined bulge + disk fit on GalSim bulge + disk stamps with real (correlated, Poisson) noise."""

import numpy as np
import pytest
import torch

from galsurvey.nets.render import psf_spectrum
from galsurvey.refine import RefineSettings
from galsurvey.refine.bulge_disk import BULGE_DISK, refine_bulge_disk
from galsurvey.sim.noise import background_rms
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp

#: A bright bulge + disk, the bulge a third of the light.
GALAXY = {"mag": 18.8, "bt": 0.35, "bulge_re": 0.15, "bulge_n": 3.5, "bulge_q": 0.8, "bulge_pa": 62.0,
          "disk_re": 0.6, "disk_n": 1.0, "disk_q": 0.45, "disk_pa": 60.0, "dx": 0.2, "dy": -0.3}
#: The CNN-sized σ of the prior.
ERRORS = {"bd_mag": 0.04, "bt": 0.03, "bulge_re": 0.2, "bulge_n": 0.25, "bulge_q": 0.05, "disk_re": 0.05,
          "disk_q": 0.02, "disk_pa": 1.5}  # bulge_re, bulge_n, disk_re: relative


def _with_magnitudes(galaxy: dict) -> dict:
    bt = galaxy["bt"]
    with np.errstate(divide="ignore"):
        return {**galaxy, "bulge_mag": galaxy["mag"] - 2.5 * np.log10(bt),
                "disk_mag": galaxy["mag"] - 2.5 * np.log10(1 - bt)}


def _stamp(config, galaxy, seed):
    return render_stamp("bulge-disk", _with_magnitudes(galaxy), config, rng=np.random.default_rng(seed))


def _start(galaxy, **offsets):
    """A CNN-like start: the truth moved by ``offsets`` (in the parameters' units), with CNN-sized errors."""
    value = {"bd_mag": galaxy["mag"], **{k: galaxy[k] for k in ERRORS if k != "bd_mag"}}
    start = {k: np.array([v + offsets.get(k, 0.0)]) for k, v in value.items()}
    for k, e in ERRORS.items():
        start[f"{k}_err"] = np.array([e * value[k] if k in ("bulge_re", "bulge_n", "disk_re") else e])
    start.update(x=np.array([64.0]), y=np.array([64.0]))
    return start


def _refine(config, images, start, **kw):
    inst = config.instrument
    images = np.asarray(images, dtype=np.float32)
    return refine_bulge_disk(images[None] if images.ndim == 2 else images, start, psf=build_psf(inst).image,
                             background_rms=background_rms(config.noise, inst), zero_point=inst.zero_point,
                             pixel_scale_arcsec=inst.pixel_scale_arcsec,
                             exposure_time_s=config.noise.exposure_time_s, **kw)


def test_the_spectra_derivatives_are_those_of_the_model(config):
    """Each of the 10 derivative spectra against a central difference of the model's (the bulge's n, the disk's
    analytic exponential and B/T included)."""
    length = 96
    psf_hat = psf_spectrum(build_psf(config.instrument).image, length)
    theta = torch.tensor([[np.log(800.0), 40.3, 39.6, 0.35, np.log(3.0), np.log(3.2), 0.8, 1.2, np.log(8.0), 0.45,
                           1.05]], dtype=torch.float64)
    spectra = BULGE_DISK.spectra(theta, psf_hat, length)
    for k in range(1, 11):
        h = 1e-5
        step = torch.zeros_like(theta)
        step[0, k] = h
        numeric = (BULGE_DISK.spectra(theta + step, psf_hat, length)[:, 0] -
                   BULGE_DISK.spectra(theta - step, psf_hat, length)[:, 0]) / (2 * h)
        assert float((numeric - spectra[:, k]).abs().max() / spectra[:, k].abs().max()) < 1e-3, k


@pytest.fixture(scope="module")
def image(config):
    return _stamp(config, GALAXY, seed=31)


@pytest.mark.parametrize("prior", [True, False])
def test_a_bright_bulge_disk_is_recovered(config, image, prior):
    """From a start a few CNN σ off, B/T, both components and the total come back to far better than the CNN's
    σ (docs/results.md: 0.02-0.04 in B/T at 18-20 mag), with errors that hold the truths."""
    start = _start(GALAXY, bd_mag=0.08, bt=-0.08, bulge_re=0.03, bulge_n=-1.0, disk_re=0.05, disk_q=0.04,
                   disk_pa=3.0)
    out = _refine(config, image, start, settings=RefineSettings(prior=prior))
    assert out["status"][0] == "converged" and out["iterations"][0] <= 15
    assert out["chi2nu"][0] == pytest.approx(1.0, abs=0.1)
    assert abs(out["bd_mag"][0] - GALAXY["mag"]) < 0.01
    assert abs(out["bt"][0] - GALAXY["bt"]) < 0.03
    assert abs(out["disk_re"][0] / GALAXY["disk_re"] - 1) < 0.02 and abs(out["disk_q"][0] - GALAXY["disk_q"]) < 0.01
    assert abs(out["disk_pa"][0] - GALAXY["disk_pa"]) < 1.0
    assert abs(out["bulge_re"][0] / GALAXY["bulge_re"] - 1) < 0.15
    for key, truth in (("bd_mag", GALAXY["mag"]), ("bt", GALAXY["bt"]), ("disk_re", GALAXY["disk_re"]),
                       ("bulge_n", GALAXY["bulge_n"]), ("disk_q", GALAXY["disk_q"])):
        assert 0 < out[f"{key}_err"][0] and abs(out[key][0] - truth) < 4 * out[f"{key}_err"][0], key
    # The component magnitudes follow from the total and B/T, with the covariance of the two.
    assert out["bulge_mag"][0] == pytest.approx(out["bd_mag"][0] - 2.5 * np.log10(out["bt"][0]), abs=1e-9)
    assert out["bulge_mag_err"][0] > out["bd_mag_err"][0]
    assert 0.2 < out["total_re"][0] < GALAXY["disk_re"] and out["total_re_err"][0] > 0


@pytest.mark.parametrize("prior", [True, False])
def test_a_pure_disk_holds_the_bulge_at_zero(config, prior):
    """B/T = 0: B/T runs onto its bound and the disk is measured as the single component it is. Without a prior
    the bulge's shape, which the data cannot measure at B/T = 0, is reported with a NaN error."""
    disk = {**GALAXY, "bt": 0.0}
    start = _start(disk, bt=0.05)
    out = _refine(config, _stamp(config, disk, seed=32), start, settings=RefineSettings(prior=prior))
    assert out["status"][0] == "converged"
    assert out["bt"][0] < 0.01 and abs(out["disk_re"][0] / disk["disk_re"] - 1) < 0.02
    assert abs(out["bd_mag"][0] - disk["mag"]) < 0.01 and np.isfinite(out["disk_mag"][0])
    assert out["bulge_mag"][0] > out["bd_mag"][0] + 5  # inf at B/T = 0
    assert np.isfinite(out["total_re"][0]) and abs(out["total_re"][0] / disk["disk_re"] - 1) < 0.05
    if out["bt"][0] == 0 and not prior:
        assert np.isnan(out["bulge_re_err"][0]) and np.isnan(out["bulge_n_err"][0])


def test_a_batch_gives_each_stamps_own_answer(config):
    galaxies = [GALAXY, {**GALAXY, "mag": 20.5, "bt": 0.7}, {**GALAXY, "disk_re": 1.2, "disk_q": 0.3}]
    images = np.stack([_stamp(config, g, seed=40 + i) for i, g in enumerate(galaxies)])
    starts = [_start(g, bd_mag=0.05, bt=0.05) for g in galaxies]
    together = _refine(config, images, {k: np.concatenate([s[k] for s in starts]) for k in starts[0]})
    for i, start in enumerate(starts):
        alone = _refine(config, images[i], start)
        assert together["status"][i] == alone["status"][0] == "converged"
        for key in ("bd_mag", "bt", "bulge_re", "disk_re", "disk_q", "bt_err", "total_re", "chi2nu"):
            assert together[key][i] == pytest.approx(alone[key][0], rel=1e-4, abs=1e-6), (i, key)


def test_noise_only_stamp_is_no_signal(config):
    noise = _stamp(config, {**GALAXY, "mag": 40.0}, seed=33)
    out = _refine(config, noise, _start({**GALAXY, "mag": 24.5}))
    assert out["status"][0] == "no_signal" and np.isnan(out["bt"][0]) and np.isnan(out["total_re"][0])
