import numpy as np
import pytest

from galsurvey import conventions as cv


def test_mag_flux_round_trip():
    zp = 25.9463
    assert cv.mag_to_flux(zp, zp) == pytest.approx(1.0)
    assert cv.mag_to_flux(zp + 2.5, zp) == pytest.approx(0.1)
    mags = np.array([18.0, 21.3, 23.0])
    np.testing.assert_allclose(cv.flux_to_mag(cv.mag_to_flux(mags, zp), zp), mags)
    assert np.isnan(cv.flux_to_mag(0.0, zp))


@pytest.mark.parametrize(("pa", "beta"), [(0.0, 90.0), (90.0, 0.0), (30.0, 120.0), (170.0, 80.0)])
def test_pa_to_galsim_beta(pa, beta):
    # Our PA is from +y; GalSim beta from +x: a galaxy along +y has beta 90.
    assert cv.pa_to_galsim_beta_deg(pa) == pytest.approx(beta)
    assert cv.galsim_beta_deg_to_pa(beta) == pytest.approx(pa)


def test_wrap_pa():
    np.testing.assert_allclose(cv.wrap_pa([-10.0, 180.0, 359.0]), [170.0, 0.0, 179.0])
    np.testing.assert_allclose(cv.wrap_pa_difference([179.0, -179.0, 90.0, 10.0]), [-1.0, 1.0, -90.0, 10.0])


def test_radius_conversions():
    assert cv.re_circularized(1.0, 0.25) == pytest.approx(0.5)
    assert cv.re_semimajor(0.5, 0.25) == pytest.approx(1.0)


def test_imfit_round_trip_and_conventions():
    params = cv.sersic_to_imfit(x=63.2, y=64.7, mag=20.5, re_arcsec=0.42, n=2.5, q=0.35, pa_deg=123.0,
                                zero_point=25.9463, pixel_scale_arcsec=0.06)
    assert params["X0"] == pytest.approx(64.2)  # Imfit pixels are 1-based
    assert params["ell"] == pytest.approx(0.65)
    assert params["PA"] == pytest.approx(123.0)  # Imfit's PA is ours: from +y, counter-clockwise
    assert params["r_e"] == pytest.approx(7.0)  # semi-major, pixels
    back = cv.imfit_to_sersic(params, zero_point=25.9463, pixel_scale_arcsec=0.06)
    assert back == pytest.approx({"x": 63.2, "y": 64.7, "mag": 20.5, "re_arcsec": 0.42, "n": 2.5, "q": 0.35,
                                  "pa_deg": 123.0})


def test_stamp_centre():
    assert cv.STAMP_SIZE == 128
    assert cv.STAMP_CENTER == 64


def test_total_re_of_many_bulge_disks_agrees_with_one_at_a_time():
    """The vectorized total radius (the refined fit's) against the scalar one (the classical fit's and the truth
    tables'), and its derivatives against finite differences of the scalar one."""
    rng = np.random.default_rng(1)
    n = 40
    p = {"bt": rng.uniform(0, 1, n), "bulge_re": rng.uniform(0.03, 0.5, n), "bulge_n": rng.uniform(1.5, 6, n),
         "bulge_q": rng.uniform(0.5, 1, n), "bulge_pa": rng.uniform(0, 180, n), "disk_re": rng.uniform(0.15, 1.9, n),
         "disk_n": np.ones(n), "disk_q": rng.uniform(0.2, 0.8, n), "disk_pa": rng.uniform(0, 180, n)}
    p["bt"][:3] = (0.0, 1.0, 0.5)
    total, grad = cv.bulge_disk_total_re_many(p, gradient=True)
    one = [{k: float(v[i]) for k, v in p.items()} for i in range(n)]
    np.testing.assert_allclose(total, [cv.bulge_disk_total_re(g) for g in one], rtol=1e-5)
    for i in (2, 5, 17):
        for key in ("bt", "bulge_re", "disk_re", "bulge_n", "bulge_q", "disk_q", "bulge_pa", "disk_pa"):
            step = 1e-2 if key.endswith("_pa") else 1e-4 * (1.0 if key in ("bt", "bulge_q", "disk_q") else p[key][i])
            slope = (cv.bulge_disk_total_re({**one[i], key: one[i][key] + step})
                     - cv.bulge_disk_total_re({**one[i], key: one[i][key] - step})) / (2 * step)
            assert grad[key][i] == pytest.approx(slope, rel=0.02, abs=1e-4), (i, key)
