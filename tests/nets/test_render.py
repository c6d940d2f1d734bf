"""The torch renderer behind cnn_chi2nu against GalSim."""

import numpy as np
import pytest

from galsurvey.conventions import mag_to_flux
from galsurvey.nets.render import chi2nu, render_sersic
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp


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
