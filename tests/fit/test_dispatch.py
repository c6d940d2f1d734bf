"""What the tables get from the fits: the baseline sample, a failed fit's result, the fit_* columns."""

import numpy as np

from galsurvey.fit.dispatch import baseline_sample, fit_columns, fit_or_fail, model_functions
from galsurvey.io.catalog import DELTA_BIC_BULGE_DISK


def test_the_baseline_sample_depends_only_on_the_object_and_the_seed():
    ids = np.arange(20000, dtype=np.int64) * 7 + 3
    chosen = baseline_sample(ids, "sample", 0.05, seed=0)
    assert 0.045 < chosen.mean() < 0.055
    # The same object is chosen whatever else is in the list and in whatever order (a tile, a resumed run).
    order = np.random.default_rng(1).permutation(len(ids))
    assert np.array_equal(baseline_sample(ids[order], "sample", 0.05, seed=0), chosen[order])
    assert np.array_equal(baseline_sample(ids[:100], "sample", 0.05, seed=0), chosen[:100])
    assert not np.array_equal(baseline_sample(ids, "sample", 0.05, seed=1), chosen)
    assert baseline_sample(ids, "all", 0.05, seed=0).all() and not baseline_sample(ids, "none", 0.05, seed=0).any()


def test_a_fit_that_raises_is_a_failed_fit():
    result = fit_or_fail("sersic", np.zeros((128, 128)), psf=None, background_rms=1.0, zero_point=25.0,
                         pixel_scale_arcsec=0.06)
    assert result["status"] == "failed" and "error" in result and np.isnan(result["mag"])


def test_fit_columns_spread_the_fits_and_choose_the_model():
    nan = float("nan")
    sersic = [{"mag": 20.0, "status": "converged", "bic": 100.0 + DELTA_BIC_BULGE_DISK + 1},
              {"mag": 21.0, "status": "converged", "bic": 50.0}, {"mag": nan, "status": "timed_out", "bic": nan}]
    bd = [{"mag": 19.9, "status": "converged", "bic": 100.0}, {"mag": 21.1, "status": "hit_bound", "bic": 49.0},
          {"mag": 22.0, "status": "converged", "bic": 10.0}]
    cols = fit_columns(_complete(sersic, "sersic"), _complete(bd, "bulge_disk"), 5, [0, 2, 4])
    assert list(cols["fit_status"]) == ["converged", None, "converged", None, "timed_out"]
    assert list(cols["fit_class"]) == ["bulge_disk", None, "sersic", None, None]
    assert cols["fit_mag"][0] == 20.0 and np.isnan(cols["fit_mag"][1])
    assert cols["fit_delta_bic"][2] == 1.0 and np.isnan(cols["fit_delta_bic"][4])


def _complete(fits, model):
    """Every key a real fit result has (NaN where not given)."""
    _, failed = model_functions(model)
    return [{**failed(time_s=1.0), **f} for f in fits]
