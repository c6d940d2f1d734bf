"""Fixtures of the fit tests: bright galaxies rendered with GalSim and the fits' keyword arguments."""

import numpy as np
import pytest

from galsurvey.sim.noise import noise_field
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp

from helpers import BULGE_DISK, TRUE_SERSIC


@pytest.fixture(scope="session")
def fit_kwargs(config):
    """PSF, noise, zero point and pixel scale of the default instrument, as the fits take them."""
    return {"psf": build_psf(config.instrument).image,
            "background_rms": noise_field(config.noise, config.instrument).sigma, "zero_point": 25.9463,
            "pixel_scale_arcsec": 0.06, "exposure_time_s": config.noise.exposure_time_s}


@pytest.fixture(scope="session")
def bright(config, fit_kwargs):
    """A bright single-Sérsic galaxy (``helpers.TRUE_SERSIC``) and the fit's keyword arguments."""
    return render_stamp("sersic", TRUE_SERSIC, config, rng=np.random.default_rng(4)), fit_kwargs


@pytest.fixture(scope="session")
def bright_bulge_disk(config):
    """A bright bulge + disk galaxy (``helpers.BULGE_DISK``)."""
    return render_stamp("bulge-disk", BULGE_DISK, config, rng=np.random.default_rng(7))
