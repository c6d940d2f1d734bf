"""The refined fit on GalSim stamps with real (correlated, Poisson) noise."""

import dataclasses
import json

import numpy as np
import pytest

from galsurvey.refine import RefineSettings, refine_sersic
from galsurvey.refine.calibrate import NOISE_BINS, factors, noise_slope
from galsurvey.refine.calibration import (
    PARAMETERS,
    SHARE_GROUPS,
    SIGNAL_GROUPS,
    TABLE_PATH,
    error_scales,
    noise_factors,
    share_group,
    signal_group,
)
from galsurvey.refine.lm import with_neighbour_margin
from galsurvey.refine.sersic import mask_share
from galsurvey.sim.noise import background_rms
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp

#: Bright, compact, high-n: where a renderer's cusp error shows.
COMPACT = {"mag": 18.3, "re": 0.05, "n": 5.5, "q": 0.7, "pa": 30.0, "dx": 0.3, "dy": -0.2}
#: A bright galaxy of ordinary size for the fits.
GALAXY = {"mag": 18.6, "re": 0.35, "n": 2.5, "q": 0.55, "pa": 120.0, "dx": 0.2, "dy": -0.3}


@pytest.fixture(scope="module")
def instrument(config):
    return config.instrument


@pytest.fixture(scope="module")
def psf(instrument):
    return build_psf(instrument).image


@pytest.fixture(scope="module")
def rms(config):
    return background_rms(config.noise, config.instrument)


def _start(p, err_scale=1.0, **offsets):
    """A CNN-like start: the truth moved by ``offsets`` (in the parameters' units), with CNN-sized errors."""
    start = {k: np.array([p[k] + offsets.get(k, 0.0)]) for k in ("mag", "re", "n", "q", "pa")}
    start.update(x=np.array([64.0]), y=np.array([64.0]))
    errors = {"mag_err": 0.03, "re_err": 0.03 * p["re"], "n_err": 0.05 * p["n"], "q_err": 0.01, "pa_err": 1.0}
    start.update({k: np.array([v * err_scale]) for k, v in errors.items()})
    return start


def _refine(images, start, psf, rms, instrument, config, **kw):
    return refine_sersic(np.asarray(images)[None] if np.ndim(images) == 2 else images, start, psf=psf,
                         background_rms=rms, zero_point=instrument.zero_point,
                         pixel_scale_arcsec=instrument.pixel_scale_arcsec,
                         exposure_time_s=config.noise.exposure_time_s, **kw)


@pytest.fixture(scope="module")
def noisy_galaxy(config):
    return render_stamp("sersic", GALAXY, config, rng=np.random.default_rng(3)).astype(np.float32)


def test_bright_galaxy_refined_to_fit_precision(noisy_galaxy, instrument, psf, rms, config):
    """From a start 2-3 CNN sigmas off, the refined answer lands within the classical fit's precision at
    18-19 mag (docs/results.md: 0.007 mag, 2% in re and n, 0.003 in q), with errors of that size."""
    start = _start(GALAXY, mag=0.06, re=0.03, n=-0.3, q=0.03, pa=3.0)
    for prior in (True, False):
        out = _refine(noisy_galaxy, start, psf, rms, instrument, config, settings=RefineSettings(prior=prior))
        assert out["status"][0] == "converged" and out["iterations"][0] <= 10
        assert abs(out["mag"][0] - GALAXY["mag"]) < 0.007
        assert abs(out["re"][0] / GALAXY["re"] - 1) < 0.02 and abs(out["n"][0] / GALAXY["n"] - 1) < 0.02
        assert abs(out["q"][0] - GALAXY["q"]) < 0.003 and abs(out["pa"][0] - GALAXY["pa"]) < 0.5
        assert out["mag_err"][0] < 0.005 and out["re_err"][0] / out["re"][0] < 0.02
        assert out["x"][0] == pytest.approx(64 + GALAXY["dx"], abs=0.05)
        assert out["chi2nu"][0] == pytest.approx(1.0, abs=0.1)


def test_noise_only_stamp_is_no_signal(config, instrument, psf, rms):
    noise = render_stamp("sersic", {**GALAXY, "mag": 40.0}, config, rng=np.random.default_rng(4))
    start = _start({**GALAXY, "mag": 24.5}, err_scale=10.0)
    out = _refine(noise.astype(np.float32), start, psf, rms, instrument, config)
    assert out["status"][0] == "no_signal" and np.isnan(out["mag"][0]) and np.isnan(out["mag_err"][0])
    assert out["iterations"][0] <= 4  # it leaves the batch early instead of running to max_iter


def test_masked_pixels_are_left_out(noisy_galaxy, config, instrument, psf, rms):
    """Junk under the mask (a saturated neighbour, a bad column) changes nothing; unmasked it ruins the fit."""
    mask = np.zeros((1, 128, 128), bool)
    mask[0, 80:100, 70:90] = mask[0, :, 40] = True
    junk = noisy_galaxy.copy()
    junk[mask[0]] = 1.0  # about 200 sigma
    start = _start(GALAXY, mag=0.03)
    clean = _refine(noisy_galaxy, start, psf, rms, instrument, config, masks=mask)
    masked = _refine(junk, start, psf, rms, instrument, config, masks=mask)
    unmasked = _refine(junk, start, psf, rms, instrument, config)
    assert clean["status"][0] == masked["status"][0] == "converged"
    for p in ("mag", "re", "n", "q", "pa", "mag_err", "re_err"):
        assert masked[p][0] == pytest.approx(clean[p][0], rel=1e-6), p
    assert unmasked["status"][0] != "converged" or abs(unmasked["mag"][0] - clean["mag"][0]) > 0.1


def test_the_neighbour_margin_is_a_disc_about_each_stamps_own_neighbours():
    masks = np.zeros((2, 16, 16), bool)
    neighbours = np.zeros_like(masks)
    neighbours[0, 8, 8] = masks[0, 8, 8] = True
    masks[1, 0, 0] = True  # a bad pixel, not a neighbour: it does not grow
    grown = with_neighbour_margin(masks, neighbours, 2.0)
    assert grown[0].sum() == 13  # the pixels within 2 px of (8, 8): 1 + 4 + 4 + 4
    assert grown[0, 8, 10] and grown[0, 10, 8] and grown[0, 9, 9] and not grown[0, 10, 9]
    np.testing.assert_array_equal(grown[1], masks[1])  # nothing grows from one stamp into the next
    assert not masks[0, 8, 10]  # the masks given are left as they were
    for margin, known in ((0.0, neighbours), (2.0, None)):
        assert with_neighbour_margin(masks, known, margin) is masks


def test_a_neighbours_light_beyond_its_segment_is_left_out_with_the_margin(noisy_galaxy, config, instrument, psf,
                                                                            rms):
    """A neighbour's segment masked, its wings beyond the segment in the data: the fit reads them as the galaxy's,
    unless the margin leaves them out too."""
    segment = np.zeros((1, 128, 128), bool)
    segment[0, 80:90, 60:70] = True  # 16-26 px from the galaxy's centre
    yy, xx = np.mgrid[:128, :128]
    wings = 0.5 * np.exp(-np.hypot(yy - 84.5, xx - 64.5) / 3.0)  # a neighbour's light, ~20σ at its segment's edge
    grown = with_neighbour_margin(segment, segment, 6.0)
    lit = (noisy_galaxy + np.where(grown[0], wings, 0.0)).astype(np.float32)  # its light within the margin only
    start = _start(GALAXY, mag=0.03)
    clean = _refine(noisy_galaxy, start, psf, rms, instrument, config, masks=grown)
    with_margin = _refine(lit, start, psf, rms, instrument, config, masks=grown)
    segment_only = _refine(lit, start, psf, rms, instrument, config, masks=segment)
    for p in ("mag", "re", "n", "q"):
        assert with_margin[p][0] == pytest.approx(clean[p][0], rel=1e-6), p
    for p in ("mag", "q"):  # brighter by 5σ, rounder by 7σ when they are read as the galaxy's
        assert abs(segment_only[p][0] - clean[p][0]) > 3 * clean[f"{p}_err"][0], p


def test_a_batch_gives_each_stamps_own_answer(config, instrument, psf, rms):
    galaxies = [GALAXY, {**GALAXY, "mag": 21.0, "n": 1.0}, {**GALAXY, "re": 0.8, "q": 0.3}, COMPACT]
    images = np.stack([render_stamp("sersic", g, config, rng=np.random.default_rng(10 + i))
                       for i, g in enumerate(galaxies)]).astype(np.float32)
    starts = [_start(g, mag=0.04, q=0.02) for g in galaxies]
    together = _refine(images, {k: np.concatenate([s[k] for s in starts]) for k in starts[0]}, psf, rms,
                       instrument, config)
    for i, start in enumerate(starts):
        alone = _refine(images[i], start, psf, rms, instrument, config)
        for key in ("mag", "re", "n", "q", "pa", "mag_err", "chi2nu"):
            assert together[key][i] == pytest.approx(alone[key][0], rel=1e-4, abs=1e-6), (i, key)
        assert together["status"][i] == alone["status"][0] == "converged"


@pytest.mark.parametrize("n, q", [(6.2, 0.55), (0.3, 0.55), (2.5, 1.0)])
def test_galaxies_on_the_bounds_converge(config, instrument, psf, rms, n, q):
    """n at either end of GalSim's range and a round galaxy: the bound holds the parameter, the fit converges."""
    galaxy = {**GALAXY, "n": n, "q": q}
    image = render_stamp("sersic", galaxy, config, rng=np.random.default_rng(5)).astype(np.float32)
    out = _refine(image, _start({**galaxy, "n": min(1.3 * n, 6.0), "q": min(q, 0.95)}), psf, rms, instrument, config)
    assert out["status"][0] == "converged" and out["iterations"][0] <= 8
    assert abs(out["n"][0] / n - 1) < 0.02 and abs(out["q"][0] - q) < 0.005
    assert abs(out["mag"][0] - galaxy["mag"]) < 0.01


def test_an_over_subtracted_background_is_fitted_as_sky(config, instrument, psf, rms):
    """A cutout's box background holds some of the galaxy's own light, so the stamp sits a little below 0
    (pipeline cutouts: about -0.07 rms). Over an extended galaxy's wings that reads as a fainter, smaller galaxy
    unless the constant sky is fitted beside it."""
    galaxy = {**GALAXY, "mag": 19.5, "re": 0.8, "n": 4.0}
    image = render_stamp("sersic", galaxy, config, rng=np.random.default_rng(6)).astype(np.float32) - 0.15 * rms
    start = _start(galaxy, mag=0.05)
    fitted = _refine(image, start, psf, rms, instrument, config)
    assert fitted["status"][0] == "converged"
    assert fitted["sky"][0] == pytest.approx(-0.15 * rms, abs=3 * fitted["sky_err"][0])
    assert abs(fitted["mag"][0] - galaxy["mag"]) < 3 * fitted["mag_err"][0]
    fixed = _refine(image, start, psf, rms, instrument, config, settings=RefineSettings(sky=False))
    assert np.isnan(fixed["sky"][0])
    assert fixed["mag"][0] - galaxy["mag"] > 3 * fixed["mag_err"][0]  # fainter than the truth, beyond its errors


def test_each_stamp_has_its_own_exposure_time(config, instrument, psf, rms):
    """Stamps of fields of different depths in one batch: each weighted with its own source Poisson term."""
    images = np.stack([render_stamp("sersic", GALAXY, config, rng=np.random.default_rng(20 + i))
                       for i in range(2)]).astype(np.float32)
    start = {k: np.concatenate([v, v]) for k, v in _start(GALAXY, mag=0.03).items()}
    t = config.noise.exposure_time_s
    together = refine_sersic(images, start, psf=psf, background_rms=rms, zero_point=instrument.zero_point,
                             pixel_scale_arcsec=instrument.pixel_scale_arcsec, exposure_time_s=np.array([t, 4 * t]))
    for i, t_i in enumerate((t, 4 * t)):
        alone = refine_sersic(images[i:i + 1], {k: v[i:i + 1] for k, v in start.items()}, psf=psf,
                              background_rms=rms, zero_point=instrument.zero_point,
                              pixel_scale_arcsec=instrument.pixel_scale_arcsec, exposure_time_s=t_i)
        for key in ("mag", "re", "mag_err", "chi2nu"):
            assert together[key][i] == pytest.approx(alone[key][0], rel=1e-4), (i, key)
    # Declared 4x deeper, the source noise is taken 4x smaller: smaller errors on this bright galaxy.
    assert together["mag_err"][1] < 0.8 * together["mag_err"][0]


def test_mask_share_counts_the_unusable_pixels_near_the_galaxy():
    unusable = np.zeros((3, 128, 128), bool)
    unusable[1, :, :64] = True  # half of everything
    unusable[2, :10, :10] = True  # far from the galaxy
    share = mask_share(unusable, np.full(3, 64.0), np.full(3, 64.0), np.array([5.0, 5.0, 5.0]))
    assert share[0] == 0 and share[1] == pytest.approx(0.5, abs=0.03) and share[2] == 0
    assert np.isnan(mask_share(unusable[:1], np.array([np.nan]), np.array([64.0]), np.array([5.0])))[0]
    np.testing.assert_array_equal(share_group([0.0, 0.01, 0.05, 0.1, 0.5, np.nan]), [0, 1, 1, 2, 3, -1])


def test_the_errors_are_scaled_by_the_signal_and_on_cutouts_by_the_masked_share(noisy_galaxy, config, instrument,
                                                                                 psf, rms):
    """Every stamp's errors are the statistical ones times the shipped factors of its flux_snr group and of its
    noise level (those measured with the prior or those without it, as the fit); a stamp given with a mask's also
    times its mask-share group's and the cutouts' factor of its noise level."""
    mask = np.zeros((1, 128, 128), bool)
    mask[0, 60:68, 80:90] = True  # a neighbour's segment beside the galaxy
    start = _start(GALAXY, mag=0.03)
    uncalibrated = RefineSettings(signal_calibration=False, cutout_calibration=False)
    for prior in (True, False):
        raw = _refine(noisy_galaxy, start, psf, rms, instrument, config, masks=mask,
                      settings=dataclasses.replace(uncalibrated, prior=prior))
        calibrated = _refine(noisy_galaxy, start, psf, rms, instrument, config, masks=mask,
                             settings=RefineSettings(prior=prior))
        clean = _refine(noisy_galaxy, start, psf, rms, instrument, config, settings=RefineSettings(prior=prior))
        clean_raw = _refine(noisy_galaxy, start, psf, rms, instrument, config,
                            settings=dataclasses.replace(uncalibrated, prior=prior))
        share, signal = share_group(calibrated["mask_share"])[0], signal_group(calibrated["flux_snr"])[0]
        assert 0 < calibrated["mask_share"][0] < 0.2 and share in (1, 2) and clean["mask_share"][0] == 0
        assert raw["flux_snr"][0] > 100 and signal >= 0
        signal_factors, noise = error_scales("sersic", "signal", prior), noise_factors(rms, "sersic", prior)
        cutout = noise_factors(rms, "sersic", part="share")
        for p, share_factors in error_scales("sersic", "share").items():
            assert share_factors.shape == (len(SHARE_GROUPS),)
            assert signal_factors[p].shape == (len(SIGNAL_GROUPS) + 1,)
            alone = signal_factors[p][signal] * noise[p]
            assert calibrated[f"{p}_err"][0] == pytest.approx(
                share_factors[share] * cutout[p] * alone * raw[f"{p}_err"][0], rel=1e-9)
            assert clean[f"{p}_err"][0] == pytest.approx(alone * clean_raw[f"{p}_err"][0], rel=1e-9)
            assert calibrated[p][0] == raw[p][0]
    # The same stamp declared at twice the noise, alone and as a cutout: its errors also take that level's factors
    # (at the fixture's rms, the reference, every one is 1). The stamps' slope of the magnitude makes them differ;
    # the cutouts' own slopes, none for the single Sérsic since the neighbours' margin, are applied alike.
    noise, cutout = noise_factors(2 * rms, "sersic"), noise_factors(2 * rms, "sersic", part="share")
    assert abs(noise["mag"] - 1) > 0.02
    assert all(np.all(noise_factors(rms, "sersic", part=part)[p] == pytest.approx(1.0))
               for part in ("signal", "share") for p in PARAMETERS)
    for masks in (None, mask):
        raw = _refine(noisy_galaxy, start, psf, 2 * rms, instrument, config, masks=masks, settings=uncalibrated)
        calibrated = _refine(noisy_galaxy, start, psf, 2 * rms, instrument, config, masks=masks,
                             settings=RefineSettings())
        signal, share = signal_group(calibrated["flux_snr"])[0], share_group(calibrated["mask_share"])[0]
        for p, signal_factors in error_scales("sersic", "signal").items():
            factor = signal_factors[signal] * noise[p]
            if masks is not None:
                factor *= error_scales("sersic", "share")[p][share] * cutout[p]
            assert calibrated[f"{p}_err"][0] == pytest.approx(factor * raw[f"{p}_err"][0], rel=1e-9)


def test_signal_groups_and_their_factors():
    """Groups by upper edges (NaN in none), and per group the factor that makes 68% of its pulls < 1: errors
    twice too narrow in one group, twice too wide in another, right in a third; a group of too few galaxies takes
    its nearest measured neighbour's."""
    np.testing.assert_array_equal(signal_group([3.0, 15.0, 15.1, 999.0, 5000.0, np.nan]), [0, 0, 1, 6, 7, -1])
    rng = np.random.default_rng(5)
    groups = np.repeat([0, 1, 2, 3], [4000, 4000, 4000, 10])
    z = np.abs(rng.normal(size=len(groups))) * np.array([2.0, 0.5, 1.0, 1.0])[groups]
    z[:100] = np.nan  # not evaluated
    table = factors({"mag": z}, groups, 5, min_count=50)
    mag = np.array(table["scale"]["mag"])
    np.testing.assert_allclose(mag[:3], [2.0, 0.5, 1.0], rtol=0.05)
    assert mag[3] == mag[2] and mag[4] == mag[2]  # 10 galaxies, and none: their neighbour's
    assert table["count"] == [4000, 4000, 4000, 10, 0]
    assert table["coverage_before"]["mag"][0] == pytest.approx(0.38, abs=0.03)
    assert table["coverage_before"]["mag"][4] is None


def test_the_noise_slope_evens_the_coverage_over_the_noise_levels():
    """Errors too narrow by (rms ratio)^-0.2 on top of a signal group's factor: the slope found is -0.2 and the
    coverage after it is 68% in every noise bin; with one noise level only, or right errors, there is no slope. The
    shipped factors are the ratio, clipped to the validation range, to the power of the slope (1 for an unknown rms),
    the stamps' and the cutouts'."""
    rng = np.random.default_rng(8)
    ratio = np.exp(rng.uniform(np.log(0.4), np.log(3.0), 20000))
    groups = rng.integers(0, 3, len(ratio))
    z = np.abs(rng.normal(size=len(ratio))) * np.array([1.5, 1.0, 0.8])[groups] * ratio**-0.2
    slope, summary = noise_slope(z, groups, 3, np.log(ratio), min_count=100)
    assert slope == pytest.approx(-0.2, abs=0.03)
    assert len(summary["count"]) == len(NOISE_BINS) + 1 and sum(summary["count"]) == len(z)
    assert np.ptp(summary["coverage_before"]) > 0.08
    np.testing.assert_allclose(summary["coverage_after"], 0.683, atol=0.025)
    assert noise_slope(z, groups, 3, np.zeros(len(z)), min_count=100)[0] == 0.0
    # Right errors on 1,000 galaxies: the slope that fits the counts' scatter best is not kept.
    flat = np.abs(rng.normal(size=1000)) * np.array([1.5, 1.0, 0.8])[groups[:1000]]
    assert noise_slope(flat, groups[:1000], 3, np.log(ratio[:1000]), min_count=30, significance=0.0)[0] != 0.0
    assert noise_slope(flat, groups[:1000], 3, np.log(ratio[:1000]), min_count=30)[0] == 0.0
    table = json.loads(TABLE_PATH.read_text())
    low, high = table["noise_ratio_range"]
    wide = table["noise_reference_rms"]
    for part, entries in (("signal", table["sersic"]["noise"]["prior"]), ("share", table["sersic"]["share_noise"])):
        factor = noise_factors(wide * np.array([1.0, 2.0, high * 2, low / 2, np.nan]), "sersic", part=part)
        for p, entry in entries.items():
            slope = entry["slope"]
            np.testing.assert_allclose(factor[p], [1.0, 2.0**slope, high**slope, low**slope, 1.0])


def test_the_validation_stamps_conditions_span_the_training_ranges_reproducibly():
    """The signal factors' validation stamps are observed in noise levels and PSFs drawn from the training
    ranges (the default config's conditions section), the same for the same seed and others for another."""
    from galsurvey.config import PipelineConfig
    from galsurvey.refine.calibrate import validation_conditions

    ranges = PipelineConfig().conditions
    drawn = validation_conditions(520, 12)
    noise, fwhm = (np.array([getattr(c, key) for c in drawn]) for key in ("noise_factor", "psf_fwhm_arcsec"))
    assert ((noise >= ranges.noise_factor_range[0]) & (noise <= ranges.noise_factor_range[1])).all()
    assert ((fwhm >= ranges.psf_fwhm_range_arcsec[0]) & (fwhm <= ranges.psf_fwhm_range_arcsec[1])).all()
    assert len(np.unique(noise)) == 12 and noise.max() / noise.min() > 3
    np.testing.assert_array_equal(noise, [c.noise_factor for c in validation_conditions(520, 12)])
    assert not np.isin(noise, [c.noise_factor for c in validation_conditions(521, 12)]).any()
