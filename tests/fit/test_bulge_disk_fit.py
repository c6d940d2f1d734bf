"""The bulge + disk classical fit and the BIC choice between one and two components."""

import numpy as np
import pytest

from galsurvey.conventions import bulge_disk_total_re, wrap_pa_difference
from galsurvey.fit.bulge_disk import fit_bulge_disk
from galsurvey.fit.sersic import fit_sersic
from galsurvey.sim.stamps import render_stamp

from helpers import BULGE_DISK, SINGLE


def test_bulge_disk_fit_recovers_a_bright_galaxy(bright_bulge_disk, fit_kwargs):
    result = fit_bulge_disk(bright_bulge_disk, **fit_kwargs)
    assert result["status"] in ("converged", "hit_bound")
    assert result["mag"] == pytest.approx(BULGE_DISK["mag"], abs=0.03)
    assert result["bt"] == pytest.approx(BULGE_DISK["bt"], abs=0.05)
    assert result["bulge_mag"] == pytest.approx(BULGE_DISK["bulge_mag"], abs=0.15)
    assert result["disk_re"] == pytest.approx(BULGE_DISK["disk_re"], rel=0.05)
    assert result["disk_q"] == pytest.approx(BULGE_DISK["disk_q"], abs=0.03)
    assert result["bulge_re"] == pytest.approx(BULGE_DISK["bulge_re"], rel=0.25)
    assert 2.5 < result["bulge_n"] < 5.5
    assert wrap_pa_difference(result["disk_pa"] - BULGE_DISK["disk_pa"]) == pytest.approx(0.0, abs=2.0)
    assert result["total_re"] == pytest.approx(bulge_disk_total_re(BULGE_DISK), rel=0.05)
    assert (result["x"], result["y"]) == pytest.approx((64.2, 63.7), abs=0.1)
    assert 0.8 < result["chi2nu"] < 1.2
    for key in ("mag", "bt", "bulge_re", "disk_re", "total_re"):
        assert 0 < result[f"{key}_err"] < 0.2 * abs(result[key]) + 0.05


def test_bic_prefers_two_components_only_where_there_are_two(config, bright_bulge_disk, fit_kwargs):
    # The two fits of a stamp see the same pixels, so their BICs compare.
    two = bright_bulge_disk
    one = render_stamp("sersic", SINGLE, config, rng=np.random.default_rng(8))
    delta_two = fit_sersic(two, **fit_kwargs)["bic"] - fit_bulge_disk(two, **fit_kwargs)["bic"]
    delta_one = fit_sersic(one, **fit_kwargs)["bic"] - fit_bulge_disk(one, **fit_kwargs)["bic"]
    assert delta_two > 50
    assert delta_one < 10
