"""The choice between the two refined fits (``ref_delta_bic``, ``ref_class``) on GalSim stamps with real noise."""

import numpy as np
import pytest

from galsurvey.refine import delta_bic, refine_bulge_disk, refine_sersic, refined_class
from galsurvey.refine.choice import DELTA_BIC_THRESHOLD
from galsurvey.refine.lm import usable_pixels, window_chi2
from galsurvey.refine.sersic import SERSIC
from galsurvey.sim.noise import background_rms
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp

#: A bright single Sérsic of intermediate n (which a bulge + disk can only imitate) and a bright bulge + disk with a
#: compact bulge in an extended disk (which no single Sérsic fits).
SINGLE = {"mag": 19.0, "re": 0.4, "n": 2.0, "q": 0.6, "pa": 40.0, "dx": 0.2, "dy": -0.3}
DOUBLE = {"mag": 19.0, "bt": 0.4, "bulge_re": 0.12, "bulge_n": 4.0, "bulge_q": 0.85, "bulge_pa": 42.0,
          "disk_re": 0.8, "disk_n": 1.0, "disk_q": 0.4, "disk_pa": 40.0, "dx": 0.2, "dy": -0.3,
          "bulge_mag": 19.0 - 2.5 * np.log10(0.4), "disk_mag": 19.0 - 2.5 * np.log10(0.6)}


@pytest.fixture(scope="module")
def conditions(config):
    inst = config.instrument
    return {"psf": build_psf(inst).image, "background_rms": background_rms(config.noise, inst),
            "exposure_time_s": config.noise.exposure_time_s}


#: Noise realisations of the single Sérsic: under the single-Sérsic hypothesis ΔBIC scatters (the correlated noise
#: widens it), so the test looks at several.
SINGLE_SEEDS = (5, 7, 8, 9)


@pytest.fixture(scope="module")
def fits(config, conditions):
    """Both refined fits of single-Sérsic stamps and a bulge + disk stamp (the last), from the same rough, CNN-like
    starts for all: a single Sérsic and a bulge + disk of about the light's size."""
    inst = config.instrument
    images = np.stack([*(render_stamp("sersic", SINGLE, config, rng=np.random.default_rng(seed))
                         for seed in SINGLE_SEEDS),
                       render_stamp("bulge-disk", DOUBLE, config, rng=np.random.default_rng(6))]).astype(np.float32)
    ones = np.ones(len(images))
    common = {"x": 64.0 * ones, "y": 64.0 * ones}
    single = {"mag": 19.0 * ones, "re": 0.45 * ones, "n": 2.5 * ones, "q": 0.55 * ones, "pa": 40.0 * ones,
              "mag_err": 0.1 * ones, "re_err": 0.1 * ones, "n_err": 1.0 * ones, "q_err": 0.1 * ones,
              "pa_err": 5.0 * ones, **common}
    double = {"bd_mag": 19.0 * ones, "bt": 0.3 * ones, "bulge_re": 0.15 * ones, "bulge_n": 3.5 * ones,
              "bulge_q": 0.8 * ones, "disk_re": 0.6 * ones, "disk_q": 0.5 * ones, "disk_pa": 40.0 * ones,
              "bd_mag_err": 0.1 * ones, "bt_err": 0.2 * ones, "bulge_re_err": 0.1 * ones, "bulge_n_err": 1.5 * ones,
              "bulge_q_err": 0.2 * ones, "disk_re_err": 0.3 * ones, "disk_q_err": 0.2 * ones,
              "disk_pa_err": 10.0 * ones, **common}
    where = {"zero_point": inst.zero_point, "pixel_scale_arcsec": inst.pixel_scale_arcsec, **conditions}
    return images, refine_sersic(images, single, **where), refine_bulge_disk(images, double, **where)


def test_the_window_chi2_of_a_fit_is_its_own(fits, conditions):
    """Drawn again on its own window and grid, a fit's model gives the χ² its fit ended with."""
    images, single, _ = fits
    count = len(images)
    chi2, pixels = window_chi2(SERSIC, single["theta"], images, usable_pixels(images, None),
                               rms=np.full(count, conditions["background_rms"]),
                               exposure_time_s=np.full(count, conditions["exposure_time_s"], np.float32),
                               psf=conditions["psf"], sides=single["window"], grids=single["grid"])
    np.testing.assert_allclose(chi2 / (pixels - single["theta"].shape[1]), single["chi2nu"], rtol=1e-4)


def test_the_data_choose_the_model(fits, conditions):
    """The single Sérsics' ΔBIC lies below the threshold (their median, and most of them), the bulge + disk's far
    above it; a CNN that calls them all bulge_disk is overruled on the single Sérsics."""
    images, single, double = fits
    assert set(single["status"]) | set(double["status"]) <= {"converged", "max_iter"}
    delta = delta_bic(images, single, double, **conditions)
    singles = delta[:len(SINGLE_SEEDS)]
    assert np.median(singles) < DELTA_BIC_THRESHOLD and np.sum(singles < DELTA_BIC_THRESHOLD) >= 3
    assert delta[-1] > DELTA_BIC_THRESHOLD + 1000
    ok = np.ones(len(images), bool)
    called = refined_class(np.full(len(images), "bulge_disk", object), ok, ok, delta)
    assert called[-1] == "bulge_disk" and np.sum(called[:-1] == "sersic") >= 3


def test_a_mask_leaves_the_same_pixels_out_of_both_fits(fits, conditions):
    """Masked pixels count in neither χ²: a bright neighbour's light under a mask changes nothing."""
    images, single, double = fits
    masks = np.zeros(images.shape, bool)
    masks[:, 70:76, 58:64] = True
    marred = images.copy()
    marred[masks] += 50.0
    np.testing.assert_allclose(delta_bic(marred, single, double, masks=masks, **conditions),
                               delta_bic(images, single, double, masks=masks, **conditions), rtol=1e-6)


def test_the_class_follows_the_usable_fits():
    """The CNN's class, but sersic where it says bulge_disk and the data do not support it (ΔBIC at or below the
    threshold, or no bulge + disk parameters beside a single Sérsic's); stars, unrefined galaxies and those
    without any refined parameters keep the CNN's class."""
    cnn = np.array(["bulge_disk", "bulge_disk", "bulge_disk", "bulge_disk", "sersic", "bulge_disk", "star", None],
                   object)
    sersic_ok = np.array([True, True, True, False, True, False, False, False])
    bulge_disk_ok = np.array([True, True, False, True, True, False, False, False])
    delta = np.array([50.0, -5.0, np.nan, np.nan, 50.0, np.nan, np.nan, np.nan])
    np.testing.assert_array_equal(refined_class(cnn, sersic_ok, bulge_disk_ok, delta, threshold=10.0),
                                  np.array(["bulge_disk", "sersic", "sersic", "bulge_disk", "sersic", "bulge_disk",
                                            "star", None], object))
