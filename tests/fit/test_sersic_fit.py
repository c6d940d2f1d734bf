"""The single-Sérsic classical fit: real pyimfit fits of real GalSim renders, one at a time and in parallel."""

import numpy as np
import pytest

from galsurvey.conventions import wrap_pa_difference
from galsurvey.fit.batch import fit_stamps
from galsurvey.fit.sersic import fit_sersic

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
