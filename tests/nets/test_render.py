"""The Fourier-space renderer (cnn_chi2nu, the refined fit) against GalSim, and its derivatives."""

import numpy as np
import pytest
import torch

from galsurvey.conventions import mag_to_flux
from galsurvey.nets.render import (
    chi2nu,
    model_spectra,
    profile_factors,
    psf_spectrum,
    render_sersic,
    sersic_transform,
    table_nodes,
    tabulate,
)
from galsurvey.sim.noise import background_rms
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp

#: Bright, compact, high-n: where a renderer's cusp error shows.
COMPACT = {"mag": 18.3, "re": 0.05, "n": 5.5, "q": 0.7, "pa": 30.0, "dx": 0.3, "dy": -0.2}
#: A bright galaxy of ordinary size.
GALAXY = {"mag": 18.6, "re": 0.35, "n": 2.5, "q": 0.55, "pa": 120.0, "dx": 0.2, "dy": -0.3}


@pytest.fixture(scope="module")
def psf(config):
    return build_psf(config.instrument).image


def _params(p, instrument, size=128):
    """The renderer's parameter vector of a render_stamp galaxy."""
    return torch.tensor([[np.log(mag_to_flux(p["mag"], instrument.zero_point)), size // 2 + p["dx"],
                          size // 2 + p["dy"], np.log(p["re"] / instrument.pixel_scale_arcsec), np.log(p["n"]),
                          p["q"], np.radians(p["pa"])]], dtype=torch.float32)


def test_torch_renderer_matches_galsim(config):
    psf = build_psf(config.instrument).image
    p = {"mag": 20.0, "re": 0.3, "n": 1.5, "q": 0.5, "pa": 30.0, "dx": 0.2, "dy": -0.4}
    galsim_image = render_stamp("sersic", p, config, None)
    model = render_sersic(x=[64.2], y=[63.6], flux=[mag_to_flux(20.0, 25.9463)], re_px=[5.0], n=[1.5], q=[0.5],
                          pa_deg=[30.0], psf=psf)[0].numpy()
    # Resolved galaxy: 0.5% of the peak, flux to 0.2% (docs/results.md has the test-set statistics).
    assert np.abs(model - galsim_image).max() < 0.005 * galsim_image.max()
    assert model.sum() == pytest.approx(galsim_image.sum(), rel=0.002)
    noisy = galsim_image + np.random.default_rng(0).normal(0, 0.0046, galsim_image.shape)
    assert chi2nu(noisy[None], model[None], background_rms=0.0046)[0] == pytest.approx(1.0, abs=0.05)
    wrong = render_sersic(x=[64.2], y=[63.6], flux=[mag_to_flux(20.0, 25.9463)], re_px=[5.0], n=[1.5], q=[0.5],
                          pa_deg=[120.0], psf=psf)[0].numpy()
    assert chi2nu(noisy[None], wrong[None], background_rms=0.0046)[0] > 5.0


def test_shipped_table_is_galsims_transform():
    ln_n, ln_u = table_nodes()
    rows, cols = [0, 40, 96], [0, 200, 320, 480]
    expected = tabulate(ln_n[rows], ln_u[cols])
    assert sersic_transform().table[rows][:, cols].numpy() == pytest.approx(expected, abs=2e-6)


def test_model_matches_galsim_for_a_bright_cusp(psf, config):
    """The exact transform needs no sub-sampling: a bright n = 5.5 galaxy of 0.8 px is right to < 0.2 sigma."""
    rms = background_rms(config.noise, config.instrument)
    image = render_stamp("sersic", COMPACT, config, rng=None)
    p = COMPACT
    model = render_sersic(x=[64 + p["dx"]], y=[64 + p["dy"]], flux=[mag_to_flux(p["mag"], 25.9463)],
                          re_px=[p["re"] / 0.06], n=[p["n"]], q=[p["q"]], pa_deg=[p["pa"]], psf=psf)[0].numpy()
    assert np.abs(model - image).max() < 0.2 * rms
    assert model.sum() == pytest.approx(image.sum(), rel=2e-3)


def test_derivatives_are_those_of_the_model(config, psf):
    length = 192
    psf_hat = psf_spectrum(psf, length)
    theta = _params(GALAXY, config.instrument)
    spectra = model_spectra(theta, psf_hat, length)
    for k, h in enumerate((1e-3, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3, 1e-3)):
        step = torch.zeros(1, 7)
        step[0, k] = h
        numeric = (model_spectra(theta + step, psf_hat, length, False) -
                   model_spectra(theta - step, psf_hat, length, False))[:, 0] / (2 * h)
        analytic = spectra[:, 0] if k == 0 else spectra[:, k]
        assert float((numeric - analytic).abs().max() / analytic.abs().max()) < 3e-3, k


def test_exponential_profile_is_galsims_and_its_derivatives_are_exact():
    """The disk's analytic n = 1 transform: GalSim's Sersic(n=1) to 1e-5, its derivatives those of finite steps."""
    import galsim

    length = 64
    theta = torch.tensor([np.log(4.0), 0.6, 0.7], dtype=torch.float64)  # ln re, q, pa

    def profile(t, derivatives=True):
        return profile_factors(t[None, 0], None, t[None, 1], t[None, 2], length, derivatives)

    s, ds = profile(theta)
    kx = 2 * np.pi * np.fft.rfftfreq(length)
    ky = 2 * np.pi * np.fft.fftfreq(length)
    # GalSim's shear keeps the area (its radius is the circularized one) and its PA is from +x, ours from +y.
    disk = galsim.Sersic(n=1, half_light_radius=4.0 * np.sqrt(0.6))
    disk = disk.shear(q=0.6, beta=(0.7 + np.pi / 2) * galsim.radians)
    for iy, ix in ((0, 1), (3, 2), (60, 5), (10, 0)):
        assert float(s[0, iy, ix]) == pytest.approx(disk.kValue(kx[ix], ky[iy]).real, abs=1e-5)
    for k in range(3):
        step = torch.zeros(3, dtype=torch.float64)
        step[k] = 1e-4
        numeric = (profile(theta + step, False)[0] - profile(theta - step, False)[0]) / 2e-4
        assert torch.allclose(numeric, ds[:, k], atol=1e-7), k


def _reference_transform(table, ln_n, ln_u):
    """The transform as first written: each point's four taps gathered and combined where it lies."""
    def position(value, start, step, nodes):
        t = torch.clamp((value - start) / step, 0.0, nodes - 1.0 - 1e-6)
        i = torch.clamp(torch.floor(t), 1, nodes - 3)
        return i.long(), t - i

    def cubic(taps, f):
        p0, p1, p2, p3 = taps
        a, b, c = p2 - p0, 2 * p0 - 5 * p1 + 4 * p2 - p3, 3 * (p1 - p2) + p3 - p0
        return p1 + 0.5 * f * (a + f * (b + f * c)), 0.5 * a + f * (b + 1.5 * f * c)

    nodes_n, nodes_u = table_nodes()
    i, f = position(ln_n, float(nodes_n[0]), float(nodes_n[1] - nodes_n[0]), len(nodes_n))
    row, row_dn = cubic(table.table[i[:, None] + torch.arange(-1, 3)].unbind(1), f[:, None])
    row_dn = row_dn / float(nodes_n[1] - nodes_n[0])
    step = float(nodes_u[1] - nodes_u[0])
    j, g = position(ln_u.reshape(len(ln_n), -1), float(nodes_u[0]), step, len(nodes_u))
    s, s_df = cubic([torch.gather(row, 1, j + k) for k in (-1, 0, 1, 2)], g)
    s_dn, _ = cubic([torch.gather(row_dn, 1, j + k) for k in (-1, 0, 1, 2)], g)
    return [v.reshape(ln_u.shape) for v in (s, s_dn, s_df / step)]


def test_transform_is_the_per_point_cubic_bit_for_bit():
    """The cubics set up once per interval give the same numbers as each point's own taps, everywhere: inside,
    below and beyond the table, at nodes and for every n."""
    rng = np.random.default_rng(5)
    ln_n = torch.tensor(rng.uniform(np.log(0.2), np.log(8.0), 37), dtype=torch.float32)
    ln_u = torch.tensor(rng.uniform(-12.0, 9.0, (37, 50, 31)), dtype=torch.float32)
    nodes_u = table_nodes()[1]
    ln_u[:, 0, :20] = torch.tensor(nodes_u[rng.integers(0, len(nodes_u), 20)], dtype=torch.float32)
    table = sersic_transform()
    for got, want in zip(table(ln_n, ln_u), _reference_transform(table, ln_n, ln_u), strict=True):
        assert torch.equal(got, want)
    s, none_dn, none_du = table(ln_n, ln_u, derivatives=False)
    assert torch.equal(s, _reference_transform(table, ln_n, ln_u)[0]) and none_dn is None and none_du is None
