"""The single-Sérsic classical fit: real pyimfit fits of real GalSim renders, one at a time and in parallel."""

import dataclasses

import numpy as np
import pytest

from galsurvey.conventions import wrap_pa_difference
from galsurvey.fit.batch import fit_stamps
from galsurvey.fit.imfit import FFT_LARGEST_PRIME, _largest_prime_factor, fft_friendly_psf
from galsurvey.fit.sersic import FitSettings, fit_sersic

from helpers import TRUE_SERSIC as TRUE


def _assert_recovered(result):
    # S/N ~ 800: tolerances a few times the formal errors, in our conventions.
    assert result["status"] == "converged"
    assert result["mag"] == pytest.approx(TRUE["mag"], abs=0.03)
    assert result["re"] == pytest.approx(TRUE["re"], rel=0.04)
    assert result["n"] == pytest.approx(TRUE["n"], rel=0.06)
    assert result["q"] == pytest.approx(TRUE["q"], abs=0.02)
    assert wrap_pa_difference(result["pa"] - TRUE["pa"]) == pytest.approx(0.0, abs=1.5)
    assert (result["x"], result["y"]) == pytest.approx((64.3, 63.8), abs=0.05)
    assert 0.8 < result["chi2nu"] < 1.2


def test_fit_recovers_a_bright_galaxy_from_moments(bright):
    image, kwargs = bright
    result = fit_sersic(image, **kwargs)
    _assert_recovered(result)
    assert all(np.isfinite(result[f"{p}_err"]) and result[f"{p}_err"] > 0 for p in ("mag", "re", "n", "q", "pa"))
    assert result["time_s"] > 0


def test_fit_ignores_masked_neighbour(bright):
    image, kwargs = bright
    spoiled = image.copy()
    spoiled[100:110, 20:30] += 5.0  # a bright "neighbour"
    mask = np.zeros(image.shape, bool)
    mask[98:112, 18:32] = True
    spoiled[0, :5] = np.nan  # bad pixels are always ignored
    _assert_recovered(fit_sersic(spoiled, mask=mask, **kwargs))


def test_fit_stamps_in_parallel_matches_serial(bright):
    image, kwargs = bright
    images = np.stack([image, image[:, ::-1]])
    results = fit_stamps(images, workers=2, chunk=1, **kwargs)
    _assert_recovered(results[0])
    assert results[1]["pa"] == pytest.approx(180.0 - results[0]["pa"], abs=0.5)  # mirrored PA
    assert results[0]["mag"] == pytest.approx(fit_sersic(image, **kwargs)["mag"], abs=1e-6)


def test_fft_friendly_psf_adds_only_zeros_for_a_fast_size():
    rng = np.random.default_rng(0)
    for side in (25, 41, 63):
        psf = rng.random((side, side))
        for region in range(48, 129, 2):
            padded = fft_friendly_psf(psf, region)
            rings = (padded.shape[0] - side) // 2
            assert padded.shape == (side + 2 * rings,) * 2
            np.testing.assert_array_equal(padded[rings:rings + side, rings:rings + side], psf)
            assert padded.sum() == psf.sum()
            assert _largest_prime_factor(region + 3 * padded.shape[0] - 1) <= FFT_LARGEST_PRIME
            if rings:  # the fewest rings: none fewer makes the size fast
                assert _largest_prime_factor(region + 3 * (padded.shape[0] - 2) - 1) > FFT_LARGEST_PRIME
        assert fft_friendly_psf(psf, 104, max_pad=0) is psf


def test_fft_padding_leaves_the_fit_unchanged(bright):
    image, kwargs = bright
    # A region of 114 px needs a ring of zeros around the PSF of 41 px (an FFT of 114 + 3 x 41 - 1 = 236 = 4 x 59).
    settings = FitSettings(min_region_px=114)
    padded = fit_sersic(image, **kwargs, settings=settings)
    assert padded["region_px"] == 114
    assert fft_friendly_psf(kwargs["psf"], 114).shape == (43, 43)
    given = fit_sersic(image, **kwargs, settings=dataclasses.replace(settings, fft_max_pad=0))
    for p in ("mag", "re", "n", "q", "pa", "x", "y", "chi2nu"):
        assert padded[p] == pytest.approx(given[p], rel=1e-7), p
