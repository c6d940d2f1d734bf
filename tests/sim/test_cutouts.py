"""Cutout sets (``galsurvey simulate cutouts``): pipeline cutouts of simulated fields over a range of conditions,
matched to their truth; and the fixed conditions the test sets use."""

import dataclasses
import json

import numpy as np
import pytest

from galsurvey.config import ConditionsConfig, PipelineConfig
from galsurvey.io.cutouts import BAD, NEIGHBOUR, OUTSIDE
from galsurvey.io.stamp_inputs import read_stamp_input
from galsurvey.io.stamps import open_stamps
from galsurvey.psf_image import psf_fwhm_arcsec
from galsurvey.refine.calibrate import calibrate
from galsurvey.refine.calibration import FAMILIES, TABLE_PATH
from galsurvey.sim.cutouts import condition_config, draw_condition, fixed_condition, simulate_cutouts
from galsurvey.sim.noise import background_rms
from galsurvey.sim.psf import build_psf

#: Small fields, so a few seconds make a set.
SMALL = PipelineConfig(conditions=dataclasses.replace(ConditionsConfig(), field_size_px=512))


@pytest.fixture(scope="module")
def cutout_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("cutouts") / "set"
    simulate_cutouts(out, 24, 7, config=SMALL, workers=1, progress=False)
    return out


def test_a_cutout_set_holds_pipeline_cutouts_with_their_truth_and_conditions(cutout_set):
    stamps = open_stamps(cutout_set)
    truth = stamps.truth()
    assert stamps.images.shape == (24, 128, 128) and stamps.attrs["model"] == "cutouts"
    assert np.isfinite(stamps.images[:]).all()  # masked pixels are noise-filled, as the CNN sees them
    # ... and their masks are kept (neighbours in some cutouts, nothing at the centre), as a run's cutouts.zarr does.
    masks = stamps.masks[:]
    assert masks.shape == stamps.images.shape and masks.any() and not masks[:, 64, 64].any()
    assert set(np.unique(masks)) <= {0, NEIGHBOUR, BAD, OUTSIDE, NEIGHBOUR | BAD}
    assert stamps.psf.ndim == 3 and stamps.psf.shape[0] == truth.field.max() + 1
    assert set(truth.model) <= {"star", "sersic", "bulge-disk"} and "sersic" in set(truth.model)
    # The rms the pipeline measured is that of the field's noise (a little above: source light in the boxes).
    ratio = truth.background_rms / truth.field_background_rms
    assert 0.9 < ratio.median() < 1.15
    # Cutouts centred on the pipeline's centroid: the truth within a pixel or two of the centre pixel.
    assert (np.hypot(truth.dx, truth.dy) <= 2.5).all() and np.hypot(truth.dx, truth.dy).median() < 0.7
    # The conditions drawn are those of the ranges, and the recorded FWHM is that of the stored PSF.
    lo, hi = SMALL.conditions.noise_factor_range
    assert truth.noise_factor.between(lo, hi).all()
    for field, rows in truth.groupby("psf_index"):
        assert rows.psf_fwhm_arcsec.iloc[0] == pytest.approx(psf_fwhm_arcsec(stamps.psf[field], 0.06))
        assert rows.psf_fwhm_arcsec.iloc[0] == pytest.approx(
            draw_condition(7, int(rows.field.iloc[0]), SMALL).psf_fwhm_arcsec, rel=0.04)


def test_the_same_seed_gives_the_same_set_on_any_number_of_workers(cutout_set, tmp_path):
    again = simulate_cutouts(tmp_path / "again", 24, 7, config=SMALL, workers=2, progress=False)
    a, b = open_stamps(cutout_set), open_stamps(again)
    np.testing.assert_array_equal(a.images[:], b.images[:])
    np.testing.assert_array_equal(a.masks[:], b.masks[:])
    assert a.truth().equals(b.truth())


def test_measure_reads_each_cutouts_mask_psf_and_exposure_time(cutout_set):
    """What the refinement and the fits of ``measure`` get from a cutout set: per stamp its field's PSF and
    exposure time (fields differ in depth, so the source Poisson term differs) and its mask."""
    stamps, truth = read_stamp_input(cutout_set), open_stamps(cutout_set).truth()
    np.testing.assert_array_equal(stamps.exposure_times(), truth.exposure_time_s)
    np.testing.assert_array_equal(stamps.exposure_times(slice(3, 5)), truth.exposure_time_s[3:5])
    np.testing.assert_array_equal(np.asarray(stamps.masks[:]), open_stamps(cutout_set).masks[:])
    bits = np.asarray(open_stamps(cutout_set).masks[:])
    masks, neighbours = stamps.mask_rows(slice(None))  # for the refined fits' margin about the neighbours
    np.testing.assert_array_equal(masks, bits != 0)
    np.testing.assert_array_equal(neighbours, (bits & NEIGHBOUR) != 0)
    assert neighbours.any()
    np.testing.assert_array_equal(stamps.mask_rows(np.array([7, 3]))[1], neighbours[[7, 3]])
    head = stamps.head(4)
    assert len(head.exposure_times()) == 4 and head.masks.shape == (4, 128, 128)
    for psf, k in stamps.psf_groups():
        field = truth.psf_index[k[0]]
        assert (truth.psf_index[k] == field).all() and np.array_equal(psf, stamps.psf[field])


def test_the_refined_errors_cutout_factors_are_measured_again_with_the_stamps_kept(cutout_set):
    """``python -m galsurvey.refine.calibrate measure --stamps-from TABLE``: what a change to the cutouts' fits (their
    masks) alters is measured again; the clean stamps' factors stay the table's."""
    table = json.loads(TABLE_PATH.read_text())
    out = calibrate([], [cutout_set], table["noise_reference_rms"], min_count_share=3, progress=False,
                    stamp_table=table)
    assert out["noise_ratio_range"] == table["noise_ratio_range"]
    for family in FAMILIES:
        assert out[family]["signal"] == table[family]["signal"] and out[family]["noise"] == table[family]["noise"]
    share = out["sersic"]["share"]
    assert sum(share["count"]) > 0 and all(np.all(np.isfinite(v)) and np.all(np.asarray(v) > 0)
                                           for v in share["scale"].values())
    with pytest.raises(ValueError, match="noise reference"):
        calibrate([], [cutout_set], 2 * table["noise_reference_rms"], progress=False, stamp_table=table)


def test_fixed_conditions_scale_the_noise_and_set_the_psf(config):
    base_rms = background_rms(config.noise, config.instrument)
    for factor, fwhm, beta in ((2.0, 0.22, None), (0.5, 0.16, None), (1.0, 0.20, 3.0)):
        observed = condition_config(config, fixed_condition(config, factor, fwhm, beta))
        assert background_rms(observed.noise, observed.instrument) == pytest.approx(factor * base_rms, rel=1e-6)
        assert observed.noise.exposure_time_s == pytest.approx(config.noise.exposure_time_s / factor**2)
        assert psf_fwhm_arcsec(build_psf(observed.instrument).image, 0.06) == pytest.approx(fwhm, rel=0.03)
        assert observed.instrument.psf_model == ("moffat" if beta else "optical")
