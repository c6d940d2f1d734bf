import numpy as np
import pytest

from galsurvey.config import Instrument, NoiseModel
from galsurvey.conventions import mag_to_flux
from galsurvey.sim.noise import (
    add_source_poisson,
    background_rms,
    correlation_function,
    noise_field,
    realized_correlation,
)
from galsurvey.sim.psf import build_psf


def _lag_correlation(field, dy, dx):
    a = field[max(dy, 0):field.shape[0] + min(dy, 0), max(dx, 0):field.shape[1] + min(dx, 0)]
    b = field[max(-dy, 0):field.shape[0] + min(-dy, 0), max(-dx, 0):field.shape[1] + min(-dx, 0)]
    return np.mean(a * b) / np.var(field)


def test_wide_and_deep_rms_documented_values():
    inst = Instrument()
    # docs/simulation.md quotes these; 1% tolerance.
    assert background_rms(NoiseModel(), inst) == pytest.approx(0.00464, rel=0.01)
    assert background_rms(NoiseModel(depth_5sigma_ab=27.7), inst) == pytest.approx(0.00464 * 10 ** (-0.28), rel=0.01)


def test_noise_rms_and_correlation_of_a_realization():
    model = NoiseModel()
    field = noise_field(model, Instrument())
    image = field.draw((1024, 1024), np.random.default_rng(5))
    # rms within 1% (1M pixels, correlated: effective N ~ 3e5).
    assert image.std() == pytest.approx(field.sigma, rel=0.01)
    rho = correlation_function(model)
    r = model.correlation_radius_px
    assert rho[r, r + 1] == pytest.approx(0.478, abs=0.005)  # COSMOS lag-1 correlation
    for dy, dx in [(0, 1), (1, 0), (1, 1), (1, -1), (0, 2), (2, 0)]:
        assert _lag_correlation(image, dy, dx) == pytest.approx(rho[r + dy, r + dx], abs=0.01)
    np.testing.assert_allclose(realized_correlation(model), rho, atol=0.005)


def test_white_noise_option_is_uncorrelated():
    image = noise_field(NoiseModel(correlated=False), Instrument()).draw((512, 512), np.random.default_rng(1))
    assert abs(_lag_correlation(image, 0, 1)) < 0.01


def test_depth_gives_snr_5_for_a_point_source():
    inst, model = Instrument(), NoiseModel()
    psf = build_psf(inst).image
    field = noise_field(model, inst)
    c, radius = psf.shape[0] // 2, model.depth_aperture_radius_arcsec / inst.pixel_scale_arcsec
    yy, xx = np.mgrid[:psf.shape[0], :psf.shape[1]] - c
    aperture = xx**2 + yy**2 <= radius**2
    signal = mag_to_flux(model.depth_5sigma_ab, inst.zero_point) * psf[aperture].sum()
    rng = np.random.default_rng(11)
    sums = [field.draw(psf.shape, rng)[aperture].sum() for _ in range(3000)]
    # 3000 draws: the rms of the aperture sums is known to ~1.3%; allow 4%.
    assert signal / np.std(sums) == pytest.approx(5.0, rel=0.04)


def test_source_poisson_variance():
    t = 2100.0
    model = np.full((256, 256), 0.5)
    noisy = add_source_poisson(model, t, np.random.default_rng(2))
    assert noisy.mean() == pytest.approx(0.5, rel=0.002)
    assert noisy.var() == pytest.approx(0.5 / t, rel=0.02)
