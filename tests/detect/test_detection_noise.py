"""The detection threshold's unit: the smoothed noise, measured on the mosaic, and what it does to detection."""

import dataclasses

import numpy as np
import pytest

from galsurvey.config import DetectionConfig, PipelineConfig, config_from_dict
from galsurvey.cutouts import find_sources
from galsurvey.detect.noise import expected_ratio, smoothed_noise_ratio, stamps_noise_ratio
from galsurvey.errors import ConfigError
from galsurvey.sim.noise import NoiseField, correlation_function
from galsurvey.sim.stamps import render_stamp

from helpers import blank_mosaic, quarter_correlation, quarter_noise, with_bright_galaxies

RMS = 0.00464  # e-/s, CANDELS-Wide


def _measure(field, config=None, map_rms=None):
    config = config or DetectionConfig()
    bad = np.zeros(field.shape, bool)

    def read(x0, y0, x1, y1):
        return field[y0:y1, x0:x1], bad[y0:y1, x0:x1], None if map_rms is None else map_rms[y0:y1, x0:x1]

    return smoothed_noise_ratio(read, field.shape, config)


@pytest.mark.parametrize("kind", ["white", "galsurvey", "quarter"])
def test_the_measured_ratio_is_the_one_the_noise_correlation_gives(kind):
    """On 1024² of noise of known correlation, with bright galaxies on it, the measured ratio is the one
    computed from the correlation (within 2%): white 0.216, galsurvey's CANDELS-like 0.410, [1/4, 1/2, 1/4]
    0.505; whatever the scale of the rms map."""
    config = PipelineConfig()
    rng = np.random.default_rng(["white", "galsurvey", "quarter"].index(kind))
    shape = (1024, 1024)
    if kind == "white":
        noise, rho = RMS * rng.standard_normal(shape), np.ones((1, 1))
    elif kind == "galsurvey":
        noise, rho = NoiseField(config.noise, RMS).draw(shape, rng), correlation_function(config.noise)
    else:
        noise, rho = RMS * quarter_noise(shape, rng), quarter_correlation()
    field = with_bright_galaxies(noise.astype(np.float32))
    expected = expected_ratio(rho, config.detection.kernel_fwhm_px)
    assert expected == pytest.approx({"white": 0.216, "galsurvey": 0.410, "quarter": 0.505}[kind], abs=0.001)
    ratio, windows = _measure(field)
    assert windows == 4 and ratio == pytest.approx(expected, rel=0.02)
    # A map claiming half the true rms leaves it: it is the noise's correlation's, not the map's.
    ratio_map, _ = _measure(field, map_rms=np.full(shape, RMS / 2, np.float32))
    assert ratio_map == pytest.approx(ratio, rel=1e-3)


def test_the_threshold_unit_keeps_false_detections_down_on_correlated_noise():
    """Blank 1024² of [1/4, 1/2, 1/4] noise: at 1.5 x the per-pixel rms (3.0 σ of the smoothed noise) the
    detection finds dozens of noise peaks; in units of the measured smoothed noise (the default) a few at
    most, as on galsurvey's own noise; a configured ratio is used as given."""
    config = DetectionConfig()
    field = (RMS * quarter_noise((1024, 1024), np.random.default_rng(7))).astype(np.float32)

    def detections(noise_ratio=None, detection=config):
        return len(find_sources(field.copy(), np.zeros(field.shape, bool), None, (0, 0), field.shape, detection,
                                None, noise_ratio=noise_ratio).x)

    per_pixel = detections(1.5 / config.threshold_smoothed_sigma)
    measured, _ = _measure(field)
    assert per_pixel >= 10
    assert detections(measured) <= 3 and detections() <= 3  # given, or measured on the region itself
    assert detections(detection=dataclasses.replace(config, smoothed_noise_ratio=1.0,
                                                    threshold_smoothed_sigma=1.5)) == per_pixel


def test_a_region_too_small_to_measure_is_refused_and_the_old_field_name_explained():
    config = DetectionConfig(background_box_px=32)
    field = (RMS * np.random.default_rng(1).standard_normal((40, 40))).astype(np.float32)
    assert np.isnan(_measure(field, config)[0])
    with pytest.raises(ValueError, match="source-free pixels"):
        find_sources(field, np.zeros(field.shape, bool), None, (0, 0), field.shape, config, None)
    assert len(find_sources(field, np.zeros(field.shape, bool), None, (0, 0), field.shape, config, None,
                            noise_ratio=0.41).x) == 0  # given, it is not measured
    with pytest.raises(ConfigError, match="threshold_smoothed_sigma"):
        config_from_dict({"detection": {"threshold_sigma": 1.5}})
    with pytest.raises(ConfigError, match="expected a ratio <= 1"):
        config_from_dict({"detection": {"smoothed_noise_ratio": 1.5}})
    given = config_from_dict({"detection": {"smoothed_noise_ratio": 1}}).detection.smoothed_noise_ratio
    assert isinstance(given, float) and given == 1.0  # as 1.0 would be (the run's fingerprint too)


def test_every_part_of_a_mosaic_between_one_and_two_windows_wide_is_measured_and_still_noise_is_not_a_ratio():
    """A 1000² mosaic: windows at both ends of each axis, overlapping. Stamps that do not vary give NaN."""
    boxes = []

    def read(x0, y0, x1, y1):
        boxes.append((x0, y0, x1, y1))
        shape = (y1 - y0, x1 - x0)
        return np.random.default_rng(x0 + y0).standard_normal(shape), np.zeros(shape, bool), None

    smoothed_noise_ratio(read, (1000, 1000), DetectionConfig())
    assert {(b[0], b[2]) for b in boxes} == {(0, 512), (512, 1000)} == {(b[1], b[3]) for b in boxes}
    assert np.isnan(stamps_noise_ratio(np.zeros((4, 128, 128), np.float32), None, DetectionConfig())[0])


def test_the_ratio_of_a_set_of_stamps_pools_their_source_free_pixels_and_leaves_out_the_masked_ones():
    """32 stamps of [1/4, 1/2, 1/4] noise with a bright galaxy each: 0.505 within 3%. Their right halves
    replaced by white noise (0.216) and masked, as a pipeline's noise-filled neighbours are: the same."""
    config = DetectionConfig()
    rng = np.random.default_rng(5)
    galaxy = render_stamp("sersic", {"mag": 19.0, "re": 0.5, "n": 2.0, "q": 0.6, "pa": 30.0, "dx": 0.0, "dy": 0.0},
                          PipelineConfig(), rng=None).astype(np.float32)
    stamps = galaxy + RMS * quarter_noise((32, 128, 128), rng).astype(np.float32)
    ratio, n_pixels = stamps_noise_ratio(stamps, None, config)
    assert n_pixels > 32 * 8000 and ratio == pytest.approx(0.505, rel=0.03)
    masks = np.zeros(stamps.shape, np.uint8)
    masks[:, :, 64:] = 1
    stamps[:, :, 64:] = RMS * rng.standard_normal((32, 128, 64))
    assert stamps_noise_ratio(stamps, masks, config)[0] == pytest.approx(ratio, rel=0.03)
    assert stamps_noise_ratio(stamps, None, config)[0] < 0.9 * ratio


def test_stamps_that_a_bright_galaxy_fills_give_the_noise_s_ratio_and_not_its_wings():
    """32 stamps of one 17-mag exponential galaxy of re 1'' on [1/4, 1/2, 1/4] noise: within 3% of the noise's
    own ratio (a mosaic's source mask, which takes the wings for noise, gave 0.72 against 0.50)."""
    config = DetectionConfig()
    noise = RMS * quarter_noise((32, 128, 128), np.random.default_rng(5)).astype(np.float32)
    galaxy = render_stamp("sersic", {"mag": 17.0, "re": 1.0, "n": 1.0, "q": 0.7, "pa": 30.0, "dx": 0.0, "dy": 0.0},
                          PipelineConfig(), rng=None).astype(np.float32)
    assert stamps_noise_ratio(galaxy + noise, None, config)[0] == pytest.approx(
        stamps_noise_ratio(noise, None, config)[0], rel=0.03)


def test_a_configured_ratio_sets_the_threshold_and_the_noise_correlation_is_still_measured(tmp_path):
    """A blank 1024² mosaic of galsurvey's noise run with ``smoothed_noise_ratio: 1.0`` (the old per-pixel
    threshold): the detection uses 1.0; the noise-correlation check measures 0.41, the training noise's, and
    does not warn."""
    from galsurvey.pipeline.inputs import prepare_inputs

    noise = NoiseField(PipelineConfig().noise, RMS).draw((1024, 1024), np.random.default_rng(11))
    blank_mosaic(tmp_path / "blank.fits", noise)
    given = config_from_dict({"detection": {"smoothed_noise_ratio": 1.0, "threshold_smoothed_sigma": 1.5}})
    inputs = prepare_inputs(tmp_path / "blank.fits", tmp_path / "run", config=given)
    assert inputs.noise_ratio == 1.0 and not inputs.provenance["detection"]["measured"]
    correlation = inputs.provenance["noise_correlation"]
    assert correlation["measured"] == pytest.approx(0.410, rel=0.03) and correlation["warning"] is None
