"""The models' training domain: the card records it, stamps outside it are flagged, inputs far outside are refused."""

import dataclasses
import pickle
import re
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
from astropy.io import fits

from galsurvey.cli import main
from galsurvey.config import Instrument, NoiseModel, PipelineConfig
from galsurvey.errors import InputError
from galsurvey.io.catalog import CnnFlag
from galsurvey.io.tables import read_table_metadata
from galsurvey.measure import measure
from galsurvey.nets.cards import ModelCards, task_name
from galsurvey.nets.domain import (
    DISAGREEMENT_LIMIT,
    DISAGREEMENT_MIN_GALAXIES,
    MAG_TOLERANCE,
    SIZE_TOLERANCE,
    TrainingDomain,
    disagreement,
    galaxy_ranges,
    noise_correlation,
)
from galsurvey.nets.predict import ModelSet, Predictor, shipped_model_dir
from galsurvey.psf_image import psf_fwhm_arcsec
from galsurvey.refine import RefineSettings
from galsurvey.sim.noise import noise_field
from galsurvey.sim.psf import build_psf, measure_fwhm_arcsec
from galsurvey.sim.stamps import render_stamp, simulate_stamps

from helpers import BRIGHT, quarter_noise


def _gaussian_psf(fwhm_arcsec, size=41, scale=0.06):
    sigma = fwhm_arcsec / 2.3548 / scale
    yy, xx = np.mgrid[:size, :size] - size // 2
    image = np.exp(-(xx**2 + yy**2) / (2 * sigma**2))
    return image / image.sum()


def test_psf_fwhm_without_galsim():
    narrow, wide = (psf_fwhm_arcsec(_gaussian_psf(f), 0.06) for f in (0.2, 0.4))
    assert narrow == pytest.approx(0.2, rel=0.03) and wide == pytest.approx(2 * narrow, rel=0.03)
    psf = build_psf(Instrument()).image
    assert psf_fwhm_arcsec(psf, 0.06) == pytest.approx(measure_fwhm_arcsec(psf, 0.06), rel=0.03)


def test_the_provenance_follows_the_cards_calibration_not_only_the_weights():
    """A card recalibrated for the same weights gives other errors: runs and tables must tell them apart."""
    shipped = ModelCards.load()
    recalibrated = dataclasses.replace(shipped, sersic={**shipped.sersic, "sigma_scale": {"sersic.mag": 2.0}})
    before, after = shipped.provenance(), recalibrated.provenance()
    assert before["model_sha256"] == after["model_sha256"]
    assert before["model_card_sha256"] != after["model_card_sha256"]


@pytest.mark.parametrize("dirs", [(None, None), ("sersic", None), (None, "bulge_disk")])
def test_the_cards_alone_check_as_the_loaded_networks_do(dirs):
    cards, models = ModelCards.load(*dirs), ModelSet.load(*dirs)
    assert cards.provenance() == models.provenance() and cards.domain == models.domain
    assert [task_name(c) for c in cards.all] == [p.task.name for p in models.predictors]
    wide = _gaussian_psf(0.6)
    for check in (cards, models):
        with pytest.raises(InputError, match="force_domain"):
            check.check_domain(wide, 0.06)
        with pytest.raises(InputError, match="pixel scale"):
            check.check_stamps((1, 128, 128), 0.1)


def test_the_run_driver_checks_its_inputs_and_hears_of_a_failed_tile_without_torch():
    # The driver process holds no network: torch and the detection libraries load only in the tile workers.
    from galsurvey.pipeline.tile import TileError

    failed = pickle.dumps(TileError("tile-00005 has 8 sources"))  # as a worker sends it
    code = ("import pickle, sys; from galsurvey.pipeline import driver, survey; "
            "from galsurvey.nets.cards import ModelCards; ModelCards.load(); "
            "print(pickle.loads(sys.stdin.buffer.read()), "
            "sorted(m for m in ('torch', 'photutils', 'pyimfit') if m in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code], input=failed, capture_output=True,
                          check=True).stdout.decode().strip() == "tile-00005 has 8 sources []"


def test_the_two_model_sets_domain_holds_its_training_condition_and_not_the_issues_examples():
    domain = ModelSet.load("sersic").domain  # the two-model set of galsurvey 0.1
    assert domain == TrainingDomain.from_card(Predictor.load(shipped_model_dir("sersic")).card)
    wide = noise_field(NoiseModel(), Instrument()).sigma
    psf = psf_fwhm_arcsec(build_psf(Instrument()).image, 0.06)
    assert domain.inside([wide], psf).all()
    # 1.45x and 0.5x the Wide noise, and the 0.170-arcsec PSF of broadening 0.112 arcsec, are outside.
    assert not domain.inside([1.45 * wide], psf).any() and not domain.inside([0.5 * wide], psf).any()
    narrow = psf_fwhm_arcsec(build_psf(dataclasses.replace(Instrument(), broadening_fwhm_arcsec=0.112)).image, 0.06)
    assert not domain.inside([wide], narrow).any()
    assert domain.refusal([wide], psf) is None and domain.refusal([wide], narrow) is None
    assert "FWHM is 0.450″" in domain.refusal([wide], 0.45)
    assert "median background rms" in domain.refusal([4 * wide], psf)


def test_the_survey_models_domain_spans_the_depths_and_psfs_it_was_trained_on():
    domain = ModelSet.load("survey").domain  # the shipped one-pass model, by name
    assert domain == ModelSet.load().domain  # the default
    wide = noise_field(NoiseModel(), Instrument()).sigma
    fwhm = {b: psf_fwhm_arcsec(build_psf(dataclasses.replace(Instrument(), broadening_fwhm_arcsec=b)).image, 0.06)
            for b in (0.1252, 0.112, 0.15)}  # 0.183, 0.172, 0.205 arcsec
    assert domain.inside([0.5 * wide, wide, 1.45 * wide, 2.5 * wide], fwhm[0.1252]).all()
    assert domain.inside([wide], [fwhm[0.112], fwhm[0.15]]).all()
    assert not domain.inside([0.2 * wide, 6 * wide], fwhm[0.1252]).any()
    assert not domain.inside([wide], 0.3).any()
    assert "FWHM is 0.600″" in domain.refusal([wide], 0.6)


def test_the_training_galaxies_ranges_hold_their_magnitudes_depths_and_sizes():
    rng = np.random.default_rng(3)
    zp, wide = 25.9463, 0.00464
    rms = wide * rng.choice([0.5, 1.0, 2.0], 2000)
    mag = rng.uniform(17.0, 22.0 - 2.5 * np.log10(rms / wide))  # each depth to its own faint end: 22 mag at Wide
    re = np.exp(rng.uniform(np.log(0.03), np.log(1.9), 2000))
    ranges = galaxy_ranges(mag, re, rms, zp)
    assert ranges["brightest_mag_ab"] == pytest.approx(np.quantile(mag, 0.005) - MAG_TOLERANCE)
    assert ranges["re_arcsec"] == pytest.approx((0.03 * (1 - SIZE_TOLERANCE), 1.9 * (1 + SIZE_TOLERANCE)), rel=0.03)
    domain = TrainingDomain((0.002, 0.01), (0.15, 0.24), 0.06, **ranges)
    assert TrainingDomain.from_card({"domain": domain.to_dict()}) == domain
    # The faint end follows the noise (at the Wide rms 22.2 mag, 0.75 mag brighter at twice the rms, fainter at
    # half); the bright end is 16.8 at every depth.
    cases = [(22.1, 0.3, wide, True), (22.5, 0.3, wide, False), (22.1, 0.3, 2 * wide, False),
             (22.1, 0.3, wide / 2, True), (16.7, 0.3, wide, False), (16.9, 0.3, wide, True),
             (20.0, 0.02, wide, False), (20.0, 2.5, wide, False), (20.0, np.nan, wide, True), (np.nan, 0.3, wide, True)]
    mags, radii, noise, expected = zip(*cases, strict=True)
    assert domain.galaxies_inside(mags, radii, noise, zp).tolist() == list(expected)
    # Outside by less than the measurement's error is not known to be outside.
    assert domain.galaxies_inside([16.7, 20.0, 20.0], [0.3, 2.3, 2.3], [wide] * 3, zp, mag_err=[0.2, 0.1, 0.1],
                                  re_err=[0.01, 0.4, 0.2]).tolist() == [True, True, False]
    # A domain without the galaxy ranges (older cards) puts no galaxy outside; used together, the recorded ones hold.
    older = TrainingDomain((0.001, 0.02), (0.14, 0.25), 0.06)
    assert older.galaxies_inside([10.0], [9.0], [wide], zp).all() and "re_arcsec" not in older.to_dict()
    both = older.intersection(domain)
    assert both.background_rms == domain.background_rms and both.re_arcsec == domain.re_arcsec
    assert both == domain.intersection(older)


def test_galaxies_brighter_than_the_training_ones_are_flagged_and_do_not_condemn_the_psf(tmp_path, capsys):
    """Bright galaxies (14.5-16.5 mag; the survey model's brightest trained galaxies are of 17 mag) are measured
    by an extrapolation: each is flagged, and the refined fits, which disagree with it, are not taken as a
    verdict on the PSF (before the galaxy ranges they were: every stamp flagged, and a warning blamed the PSF)."""
    config = PipelineConfig().replace(sersic=dataclasses.replace(PipelineConfig().sersic, mag_range=(14.5, 16.5)))
    simulate_stamps(tmp_path / "bright", 40, seed=8, config=config, workers=1, progress=False)
    assert main(["measure", str(tmp_path / "bright"), "-o", str(tmp_path / "bright.parquet"), "--quiet"]) == 0
    table = pq.read_table(tmp_path / "bright.parquet").to_pandas()
    galaxies = table[table["class"] != "star"]
    assert len(galaxies) >= DISAGREEMENT_MIN_GALAXIES and ((galaxies.cnn_flags & int(CnnFlag.DOMAIN)) != 0).all()
    assert read_table_metadata(tmp_path / "bright.parquet")["cnn_ref_disagreement"] == {}  # no PSF judged
    assert "the PSF is unlike" not in capsys.readouterr().err
    assert ModelSet.load().domain.brightest_mag_ab == pytest.approx(16.86, abs=0.05)  # the shipped card's


def test_a_galaxy_is_judged_on_its_converged_refined_fit_else_on_the_cnn_and_outside_ones_judge_no_psf():
    from galsurvey.infer import _flag_galaxies_outside, _judge_psfs
    from galsurvey.io.stamp_inputs import StampInput

    domain = TrainingDomain((0.002, 0.01), (0.15, 0.24), 0.06, 17.0, 67.0, (0.03, 2.0))
    n = 2 * DISAGREEMENT_MIN_GALAXIES
    values = {"mag": 20.0, "re": 0.5, "n": 2.0, "q": 0.5}  # the CNN and the refined fit agree, errors 0.01
    columns = {f"{m}_{p}": np.full(n, v) for m in ("cnn", "ref") for p, v in values.items()}
    columns.update({f"{m}_{p}_err": np.full(n, 0.01) for m in ("cnn", "ref") for p in values})
    for bd, p in (("bd_mag", "mag"), ("total_re", "re")):  # the bulge + disk answers (not refined here)
        columns[f"cnn_{bd}"], columns[f"cnn_{bd}_err"] = np.full(n, values[p]), np.full(n, 0.01)
    columns["ref_status"] = np.array(["converged"] * n, object)
    columns["class"] = np.array(["sersic"] * n, object)
    columns["cnn_flags"] = np.zeros(n, np.int32)
    half = slice(0, n // 2)
    columns["ref_re"][half] = 3.0  # outside by its refined fit, which also disagrees with the CNN
    columns["cnn_re"][0] = 3.0  # the refined fit, converged, is what counts
    columns["ref_status"][1] = "max_iter"  # not converged: the CNN's 0.5 counts
    columns["class"][2] = "bulge_disk"  # its single Sérsic's 3.0 does not count: its total radius, 0.5, does
    stamps = StampInput(np.zeros((n, 8, 8), np.float32), 0.06, 25.9463, np.ones((5, 5)), np.full(n, 0.005), None,
                        "test")
    inside = _flag_galaxies_outside(columns, domain, stamps)
    expected = np.arange(n) >= n // 2
    expected[1] = expected[2] = True
    np.testing.assert_array_equal(inside, expected)
    assert ((columns["cnn_flags"] & CnnFlag.DOMAIN) != 0).tolist() == (~expected).tolist()
    # The disagreeing half lies outside: judged on the others, the PSF is not flagged.
    judged = _judge_psfs(columns, stamps, RefineSettings(), inside)
    assert judged[0]["galaxies"] == n // 2 and not judged[0]["flagged"]  # the max_iter one is not judged
    assert _judge_psfs(columns, stamps, RefineSettings(), np.ones(n, bool))[0]["flagged"]


def test_stamps_at_another_depth_are_flagged_by_the_two_model_set_and_not_by_the_default_survey_model(tmp_path):
    deep = PipelineConfig(noise=NoiseModel(depth_5sigma_ab=27.7, exposure_time_s=9000.0))  # 0.52x the Wide rms
    simulate_stamps(tmp_path / "deep", 2, seed=4, config=deep, workers=1, progress=False)
    for model, flagged in (("sersic", True), (None, False)):
        measure(tmp_path / "deep", tmp_path / "deep.parquet", model_dir=model, overwrite=True, progress=False)
        flags = pq.read_table(tmp_path / "deep.parquet").to_pandas().cnn_flags
        assert (((flags & int(CnnFlag.DOMAIN)) != 0) == flagged).all()


def test_a_psf_far_outside_is_refused_unless_forced(config, tmp_path):
    image = render_stamp("sersic", BRIGHT, config, rng=np.random.default_rng(2)).astype(np.float32)
    path = tmp_path / "stamp.fits"
    fits.PrimaryHDU(image, header=fits.Header({"PIXSCALE": 0.06, "PHOTZP": 25.9463})).writeto(path)
    wide_psf = tmp_path / "wide_psf.fits"
    fits.PrimaryHDU(_gaussian_psf(0.6, size=61)).writeto(wide_psf)
    with pytest.raises(InputError, match="FWHM is 0.[56].*train models for these data .galsurvey train. or pass "
                                         "force_domain"):
        measure(path, tmp_path / "x.parquet", psf_path=wide_psf, progress=False)
    assert not (tmp_path / "x.parquet").exists()
    measure(path, tmp_path / "forced.parquet", psf_path=wide_psf, force_domain=True, progress=False)
    forced = pq.read_table(tmp_path / "forced.parquet").to_pandas()
    assert (forced.cnn_flags & int(CnnFlag.DOMAIN) != 0).all() and forced.cnn_mag.notna().all()
    measure(path, tmp_path / "own.parquet", progress=False)  # the instrument's own PSF: inside
    assert (pq.read_table(tmp_path / "own.parquet").to_pandas().cnn_flags == 0).all()


def test_a_single_sersic_disagrees_where_its_converged_refined_fit_lies_beyond_three_cnn_sigmas_in_any():
    columns = {f"{m}_{p}": np.zeros(5) for m in ("cnn", "ref") for p in ("mag", "re", "n", "q")}
    columns.update({f"cnn_{p}_err": np.ones(5) for p in ("mag", "re", "n", "q")})
    columns["ref_n"] = np.array([2.9, 3.1, 0.0, 3.1, 9.0])
    columns["ref_q"] = np.array([0.0, 0.0, -3.5, 0.0, 0.0])
    columns["ref_status"] = np.array(["converged"] * 3 + ["no_signal", "converged"], object)
    columns["class"] = np.array(["sersic"] * 5, object)
    columns["cnn_mag_err"][4] = np.nan  # no CNN error: not judged
    np.testing.assert_array_equal(disagreement(columns), [0.0, 1.0, 1.0, np.nan, np.nan])
    columns["class"][1] = "bulge_disk"  # no single-Sérsic answer to agree on: not judged
    np.testing.assert_array_equal(disagreement(columns), [0.0, np.nan, 1.0, np.nan, np.nan])


@pytest.mark.parametrize("psf_shape, flagged, refine", [("the instrument's", False, True), ("core + halo", True, True),
                                                        ("core + halo", True, False)])
def test_a_psf_shape_the_cnn_does_not_know_is_flagged_where_the_refined_fits_disagree(psf_shape, flagged, refine,
                                                                                      tmp_path):
    config = PipelineConfig()
    if psf_shape == "core + halo":  # a trained FWHM (0.22″), but a quarter of the light in a halo of 0.5″
        path = tmp_path / "halo.fits"
        fits.PrimaryHDU(0.75 * _gaussian_psf(0.21) + 0.25 * _gaussian_psf(0.5)).writeto(path)
        config = PipelineConfig(instrument=Instrument(psf_file=str(path)))
    simulate_stamps(tmp_path / "set", 48, seed=5, config=config, workers=1, progress=False)
    result = measure(tmp_path / "set", tmp_path / "set.parquet", refine=refine, progress=False)
    judged = result.disagreement[0]  # the store's one PSF: all its galaxies refined, or a sample to judge it
    assert judged["galaxies"] >= DISAGREEMENT_MIN_GALAXIES and judged["flagged"] == flagged
    assert (judged["fraction"] > DISAGREEMENT_LIMIT) == flagged and read_table_metadata(tmp_path / "set.parquet")[
        "cnn_ref_disagreement"]["0"] == judged
    flags = pq.read_table(tmp_path / "set.parquet").to_pandas().cnn_flags
    assert (((flags & int(CnnFlag.DOMAIN)) != 0) == flagged).all()


def test_a_card_without_a_domain_gets_its_training_condition_or_a_refusal():
    card = dict(Predictor.load(shipped_model_dir("sersic")).card)
    recorded = TrainingDomain.from_card(card)
    card.pop("domain")
    assert TrainingDomain.from_card(card) == recorded  # rebuilt from the default PSF model and the noise
    card["instrument"] = {**card["instrument"], "psf_fwhm_arcsec": 0.25}  # another PSF: cannot be rebuilt
    with pytest.raises(InputError, match="records neither its training domain nor a PSF galsurvey can rebuild"):
        TrainingDomain.from_card(card)


def test_noise_correlated_unlike_the_training_noise_is_measured_on_the_stamps_and_warned_of(tmp_path, capsys):
    """galsurvey's own stamps (the training noise): their smoothed-noise ratio within 3% of the training noise's
    0.410, no warning. A bright galaxy in [1/4, 1/2, 1/4] noise, a plain FITS cube: 0.505, 23% more, warned of
    on the command line and recorded in the table's metadata; white noise (0.216) would be warned of too, the
    other way; the numbers are written either way."""
    simulate_stamps(tmp_path / "own", 8, seed=3, config=PipelineConfig(), workers=1, progress=False)
    own = measure(tmp_path / "own", tmp_path / "own.parquet", refine=False, progress=False).noise_correlation
    assert own["trained"] == pytest.approx(0.410, abs=0.001)
    assert own["measured"] == pytest.approx(0.410, rel=0.03) and own["warning"] is None
    galaxy = render_stamp("sersic", BRIGHT, PipelineConfig(), rng=None)
    cube = (galaxy + 0.00464 * quarter_noise((16, 128, 128), np.random.default_rng(8))).astype(np.float32)
    path = tmp_path / "quarter.fits"
    fits.PrimaryHDU(cube, header=fits.Header({"PIXSCALE": 0.06, "PHOTZP": 25.9463})).writeto(path)
    assert main(["measure", str(path), "-o", str(tmp_path / "q.parquet"), "--no-refine", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert re.search(r"warning: the noise is correlated more than the models' training noise .* about 1\.2\dx "
                     r"too small", err)
    recorded = read_table_metadata(tmp_path / "q.parquet")["noise_correlation"]
    assert recorded["measured"] == pytest.approx(0.505, rel=0.03) and recorded["warning"] in err
    assert pq.read_table(tmp_path / "q.parquet").to_pandas().cnn_mag.notna().all()
    assert "correlated less" in noise_correlation(0.216, 0.410)["warning"]
    assert noise_correlation(0.43, 0.410)["warning"] is None and noise_correlation(np.nan, 0.41)["measured"] is None
