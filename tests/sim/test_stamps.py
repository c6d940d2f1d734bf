import numpy as np
import pyarrow.parquet as pq
import pytest
import zarr

from galsurvey.conventions import STAMP_CENTER, flux_to_mag, mag_to_flux, wrap_pa_difference
from galsurvey.errors import InputError, OutputExistsError
from galsurvey.io.stamps import open_stamps
from galsurvey.moments import image_moments
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp, simulate_stamps


@pytest.fixture(scope="module")
def sersic_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("stamps") / "set"
    simulate_stamps(out, 12, seed=3, workers=2, chunk=8, progress=False)
    return out


def test_store_layout_and_metadata(sersic_set):
    group = zarr.open_group(sersic_set / "stamps.zarr", mode="r")
    assert group.metadata.zarr_format == 3
    images = group["images"]
    assert images.shape == (12, 128, 128) and images.dtype == np.float32 and images.chunks == (8, 128, 128)
    assert group.attrs["format"] == "galsurvey.stamps" and group.attrs["unit"] == "electron/s"
    assert group.attrs["instrument"]["pixel_scale_arcsec"] == 0.06
    assert group["psf"].shape == (41, 41) and np.sum(group["psf"][...]) == pytest.approx(1.0)
    assert np.all(np.isfinite(images[...]))
    assert (sersic_set / "psf.fits").exists()


def test_truth_table_columns_units_and_priors(sersic_set):
    table = pq.read_table(sersic_set / "truth.parquet")
    units = {f.name: f.metadata[b"unit"].decode() for f in table.schema}
    assert units["mag"] == "mag(AB)" and units["re"] == "arcsec" and units["pa"] == "deg" and units["x"] == "pixel"
    truth = table.to_pandas()
    assert list(truth.stamp_index) == list(range(12))
    assert truth.mag.between(18, 23).all() and truth.re.between(0.03, 1.9).all()
    assert truth.q.between(0.2, 0.8).all() and truth.n.between(0.3, 6.2).all() and truth.pa.between(0, 180).all()
    assert (truth.x - STAMP_CENTER).abs().max() <= 0.5
    np.testing.assert_allclose(truth.flux, mag_to_flux(truth.mag, 25.9463))


def test_same_seed_same_stamps_whatever_the_parallelism(sersic_set, tmp_path):
    other = tmp_path / "again"
    simulate_stamps(other, 12, seed=3, workers=1, chunk=5, progress=False)
    a, b = open_stamps(sersic_set), open_stamps(other)
    np.testing.assert_array_equal(a.images[...], b.images[...])
    assert a.truth().equals(b.truth())
    different = tmp_path / "other-seed"
    simulate_stamps(different, 12, seed=4, workers=1, progress=False)
    assert not np.array_equal(a.images[...], open_stamps(different).images[...])


def test_stamp_flux_gives_back_the_magnitude(config):
    p = {"mag": 20.0, "re": 0.2, "n": 1.0, "q": 0.6, "pa": 40.0, "dx": 0.2, "dy": -0.3}
    image = render_stamp("sersic", p, config, rng=None)
    # A compact exponential loses < 1e-4 of its light outside 128 px: 0.002 mag tolerance.
    assert flux_to_mag(image.sum(), config.instrument.zero_point) == pytest.approx(20.0, abs=0.002)
    noisy = render_stamp("sersic", p, config, rng=np.random.default_rng(0))
    # Background noise (rms 0.0046 e-/s, correlated) on 16384 px: ~2 e-/s on a 100 e-/s galaxy.
    assert flux_to_mag(noisy.sum(), config.instrument.zero_point) == pytest.approx(20.0, abs=0.05)


def test_moments_give_back_q_pa_and_centre_of_a_bright_elongated_galaxy(config):
    p = {"mag": 18.0, "re": 0.6, "n": 1.0, "q": 0.4, "pa": 30.0, "dx": 0.3, "dy": -0.2}
    image = render_stamp("sersic", p, config, rng=np.random.default_rng(1))
    psf = build_psf(config.instrument).image
    m = image_moments(image, radius_px=50, center=(64, 64), threshold=3 * 0.0046, psf=psf)
    # PSF-corrected moments above 3 sigma: q within 0.02 (the threshold and noise move it ~0.005).
    assert m.q == pytest.approx(0.4, abs=0.02)
    assert wrap_pa_difference(m.pa_deg - 30.0) == pytest.approx(0.0, abs=2.0)
    assert (m.x, m.y) == pytest.approx((64.3, 63.8), abs=0.05)


def test_bulge_disk_stamps(tmp_path, config):
    out = tmp_path / "bd"
    simulate_stamps(out, 4, seed=1, model="bulge-disk", workers=1, progress=False)
    truth = open_stamps(out).truth()
    assert truth.bt.between(0, 1).all()
    assert (truth.bulge_n >= 2.0).all() and (truth.disk_n == 1.0).all()
    assert (truth.bulge_re <= truth.disk_re + 1e-12).all()
    total = mag_to_flux(truth.bulge_mag, 25.9463) + mag_to_flux(truth.disk_mag, 25.9463)
    np.testing.assert_allclose(total, truth.flux, rtol=1e-10)
    for _, row in truth.iterrows():
        assert row.total_re == pytest.approx(_half_light_in_disk_ellipses(row.to_dict()), rel=0.01)
    p = {k: truth.iloc[0][k] for k in truth.columns}
    p["dx"], p["dy"] = p["x"] - 64, p["y"] - 64
    image = render_stamp("bulge-disk", p, config, rng=None)
    assert flux_to_mag(image.sum(), 25.9463) == pytest.approx(p["mag"], abs=0.05)


def _half_light_in_disk_ellipses(p):
    """Brute force: shoot photons from the unconvolved bulge + disk, take their median disk-ellipse radius."""
    import galsim

    from galsurvey.sim.profiles import bulge_disk_profile

    photons = bulge_disk_profile(p, 25.9463).shoot(2_000_000, galsim.BaseDeviate(5))
    t = np.deg2rad(p["disk_pa"])
    major = -photons.x * np.sin(t) + photons.y * np.cos(t)  # along the disk PA (from +y, counter-clockwise)
    minor = photons.x * np.cos(t) + photons.y * np.sin(t)
    radius = np.hypot(major, minor / p["disk_q"])
    order = np.argsort(radius)
    light = np.cumsum(photons.flux[order])
    return radius[order][np.searchsorted(light, 0.5 * light[-1])]


def test_bad_arguments(tmp_path, sersic_set):
    with pytest.raises(InputError, match="n must be a positive number of stamps, got -1"):
        simulate_stamps(tmp_path / "x", -1, seed=1)
    with pytest.raises(InputError, match="model must be one of"):
        simulate_stamps(tmp_path / "x", 1, seed=1, model="spiral")
    with pytest.raises(OutputExistsError, match="already exists"):
        simulate_stamps(sersic_set, 1, seed=1)
    assert not (tmp_path / "x").exists()


def test_overwrite_replaces_a_stamp_store_but_never_a_foreign_directory(tmp_path):
    out = tmp_path / "set"
    simulate_stamps(out, 2, seed=1, workers=1, progress=False)
    simulate_stamps(out, 3, seed=2, workers=1, progress=False, overwrite=True)
    assert len(open_stamps(out)) == 3
    mine = tmp_path / "my-data"
    mine.mkdir()
    (mine / "notes.txt").write_text("precious")
    with pytest.raises(OutputExistsError, match="not a galsurvey product of this kind"):
        simulate_stamps(mine, 2, seed=1, workers=1, progress=False, overwrite=True)
    assert (mine / "notes.txt").read_text() == "precious"


def test_star_stamps_are_the_psf_at_their_magnitude(tmp_path):
    sim = simulate_stamps(tmp_path / "stars", 4, seed=3, model="star", workers=1, progress=False)
    stamps = open_stamps(sim.path)
    truth = stamps.truth()
    assert list(truth.columns) == ["stamp_index", "model", "mag", "flux", "x", "y", "background_rms"]
    assert (truth.model == "star").all() and truth.mag.between(18, 23).all()
    images = np.asarray(stamps.images[:])
    # Noise (rms 0.0046 per pixel over 16384 pixels) adds ~0.6 e-/s to the sum.
    np.testing.assert_allclose(images.sum(axis=(1, 2)), mag_to_flux(truth.mag, 25.9463), atol=2.0, rtol=0.01)
