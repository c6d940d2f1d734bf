"""A survey's own noise correlation: measured on its mosaic (galsurvey noise-correlation), simulated and trained on."""

import dataclasses

import numpy as np
import pytest
import zarr
from astropy.io import fits

from galsurvey.cli import main
from galsurvey.config import DetectionConfig, NoiseModel, PipelineConfig
from galsurvey.detect.noise import expected_ratio, pixel_correlation, smoothed_noise_ratio
from galsurvey.errors import ConfigError, InputError
from galsurvey.io.fits import read_correlation_image
from galsurvey.nets.domain import training_noise_ratio
from galsurvey.sim.noise import NoiseField, background_rms
from galsurvey.sim.stamps import simulate_stamps

from helpers import blank_mosaic, quarter_correlation, quarter_noise, with_bright_galaxies

RMS = 0.00464  # e-/s, CANDELS-Wide


def _reader(field):
    bad = np.zeros(field.shape, bool)
    return lambda x0, y0, x1, y1: (field[y0:y1, x0:x1], bad[y0:y1, x0:x1], None)


def test_the_correlation_measured_on_a_field_with_galaxies_is_the_noise_s():
    """[1/4, 1/2, 1/4] noise on 1024² with nine bright galaxies: rho within 0.01 at every lag up to 3 (0 beyond
    the noise's reach of 2), and the ratio it gives within 1% of the noise's 0.505."""
    field = with_bright_galaxies(RMS * quarter_noise((1024, 1024), np.random.default_rng(21)))
    rho, windows = pixel_correlation(_reader(field), field.shape, DetectionConfig(), 3)
    truth = np.pad(quarter_correlation(), 1)
    assert windows == 4 and rho.shape == (7, 7) and np.abs(rho - truth).max() < 0.01
    assert expected_ratio(rho, 3.0) == pytest.approx(expected_ratio(truth, 3.0), rel=0.01)


def test_the_command_writes_it_and_galsurvey_simulates_and_records_noise_correlated_so(tmp_path, capsys):
    """``galsurvey noise-correlation`` on a blank mosaic of [1/4, 1/2, 1/4] noise writes its correlation; a noise
    model given the file draws noise whose smoothed-noise ratio is 0.505 (galsurvey's own: 0.410), sets the rms of
    a depth from it, and the stamps it makes record it for a model card. The output is not overwritten unasked."""
    blank_mosaic(tmp_path / "blank.fits", RMS * quarter_noise((1024, 1024), np.random.default_rng(22)))
    out = tmp_path / "corr.fits"
    assert main(["noise-correlation", str(tmp_path / "blank.fits"), "-o", str(out)]) == 0
    assert "smoothing leaves 0.50" in capsys.readouterr().out
    rho = read_correlation_image(out)
    assert fits.getheader(out)["GSRADIUS"] == 3 and np.abs(rho - np.pad(quarter_correlation(), 1)).max() < 0.01

    model = NoiseModel(correlation_file=str(out))
    noise = NoiseField(model, RMS).draw((1024, 1024), np.random.default_rng(23))
    assert smoothed_noise_ratio(_reader(noise), noise.shape, DetectionConfig())[0] == pytest.approx(0.505, rel=0.02)
    assert np.std(noise) == pytest.approx(RMS, rel=0.02)
    config = dataclasses.replace(PipelineConfig(), noise=model)
    assert background_rms(model, config.instrument) != background_rms(NoiseModel(), config.instrument)

    simulate_stamps(tmp_path / "stamps", 2, seed=1, config=config, workers=1, progress=False)
    attrs = zarr.open_group(tmp_path / "stamps" / "stamps.zarr", mode="r").attrs["noise"]
    assert training_noise_ratio({"noise": attrs}, 3.0) == pytest.approx(expected_ratio(rho, 3.0), rel=1e-6)

    before = out.read_bytes()
    assert main(["noise-correlation", str(tmp_path / "blank.fits"), "-o", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err and out.read_bytes() == before


def test_files_that_are_not_a_correlation_are_refused_with_what_is_wrong(tmp_path):
    for name, data, message in [("even.fits", np.ones((4, 4)), "odd sizes"),
                                ("wide.fits", np.eye(23), "at most 21 pixels"),
                                ("centre.fits", np.full((3, 3), 0.5), "not a correlation")]:
        fits.PrimaryHDU(data).writeto(tmp_path / name)
        with pytest.raises(InputError, match=message):
            read_correlation_image(tmp_path / name)
    with pytest.raises(ConfigError, match="needs correlated: true"):
        NoiseModel(correlated=False, correlation_file="corr.fits")
    with pytest.raises(InputError, match="does not exist"):
        NoiseField(NoiseModel(correlation_file=str(tmp_path / "missing.fits")), RMS)
