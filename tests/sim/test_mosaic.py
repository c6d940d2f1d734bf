import dataclasses

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from astropy.io import fits
from astropy.wcs import WCS

from galsurvey.config import Instrument
from galsurvey.conventions import flux_to_mag
from galsurvey.errors import InputError, OutputExistsError
from galsurvey.io.tables import read_table_metadata
from galsurvey.sim.mosaic import simulate_mosaic
from galsurvey.sim.psf import build_psf


@pytest.fixture(scope="module")
def mosaic(tmp_path_factory, small_mosaic_config):
    out = tmp_path_factory.mktemp("mosaic") / "sky.fits"
    sim = simulate_mosaic(out, 640, 512, seed=7, config=small_mosaic_config, noise_map="weight", workers=2,
                          progress=False)
    return sim


def test_header_wcs_and_units(mosaic):
    header = fits.getheader(mosaic.path)
    assert header["BUNIT"] == "ELECTRONS/S" and header["PHOTZP"] == 25.9463
    assert header["NAXIS1"] == 640 and header["NAXIS2"] == 512
    # North up, east left: a CD matrix with CD1_1 < 0, CD2_2 > 0 and no rotation.
    assert header["CD1_1"] == pytest.approx(-0.06 / 3600) and header["CD2_2"] == pytest.approx(0.06 / 3600)
    assert header["CD1_2"] == 0 and header["CD2_1"] == 0
    data = fits.getdata(mosaic.path)
    assert data.shape == (512, 640) and np.all(np.isfinite(data))


def test_truth_catalog_wcs_round_trip(mosaic):
    truth = pd.read_parquet(mosaic.truth_path)
    wcs = WCS(fits.getheader(mosaic.path))
    x, y = wcs.world_to_pixel_values(truth.ra.to_numpy(), truth.dec.to_numpy())
    # 0-based pixels in the table, astropy's 0-based pixel API: agreement to 1e-6 px.
    np.testing.assert_allclose(x, truth.x, atol=1e-6)
    np.testing.assert_allclose(y, truth.y, atol=1e-6)
    # East is left: moving to larger x lowers RA.
    i, j = truth.x.idxmin(), truth.x.idxmax()
    assert truth.ra[i] > truth.ra[j]
    assert set(truth.type) <= {"sersic", "bulge_disk", "star"} and {"main", "faint", "star"} <= set(truth.population)
    assert read_table_metadata(mosaic.truth_path)["seed"] == 7


def test_objects_are_where_the_truth_says(mosaic):
    truth = pd.read_parquet(mosaic.truth_path)
    data = fits.getdata(mosaic.path).astype(float)
    nearest = [np.sort(np.hypot(truth.x - r.x, truth.y - r.y))[1] for r in truth.itertuples()]
    stars = truth[(truth.type == "star") & (truth.mag < 22.5) & (np.array(nearest) > 30)
                  & truth.x.between(10, 629) & truth.y.between(10, 501)]
    assert len(stars) >= 1
    psf = build_psf(Instrument()).image
    in_box = psf[20 - 7:20 + 8, 20 - 7:20 + 8].sum()
    for _, s in stars.iterrows():
        xi, yi = int(round(s.x)), int(round(s.y))
        box = data[yi - 7:yi + 8, xi - 7:xi + 8]
        peak = np.unravel_index(np.argmax(box), box.shape)
        assert abs(peak[0] - 7) <= 1 and abs(peak[1] - 7) <= 1
        # The box holds `in_box` of an isolated point source's light; noise and sub-pixel
        # position move that by < 0.02 mag.
        assert flux_to_mag(box.sum(), 25.9463) == pytest.approx(s.mag - 2.5 * np.log10(in_box), abs=0.05)


@pytest.fixture(scope="module")
def empty_config(small_mosaic_config):
    """Small blocks and no objects at all."""
    return small_mosaic_config.replace(mosaic=dataclasses.replace(
        small_mosaic_config.mosaic, galaxy_density_per_arcmin2=0, faint_density_per_arcmin2=0,
        star_density_per_arcmin2=0))


def test_noise_is_seamless_across_blocks(tmp_path, empty_config):
    sim = simulate_mosaic(tmp_path / "blank.fits", 512, 512, seed=2, config=empty_config, workers=1, progress=False)
    data = fits.getdata(sim.path).astype(float)
    var = data.var()
    # Neighbouring columns straddling the block edge at x = 256 vs inside a block.
    across = np.mean(data[:, 255] * data[:, 256]) / var
    inside = np.mean(data[:, 127] * data[:, 128]) / var
    assert across == pytest.approx(0.478, abs=0.06) and inside == pytest.approx(0.478, abs=0.06)
    assert data.std() == pytest.approx(sim.background_rms, rel=0.03)


def test_weight_map_and_determinism(mosaic, tmp_path, small_mosaic_config):
    weight = fits.getdata(mosaic.noise_map_path)
    assert weight.shape == (512, 640)
    np.testing.assert_allclose(weight, 1.0 / mosaic.background_rms**2, rtol=1e-6)
    again = simulate_mosaic(tmp_path / "again.fits", 640, 512, seed=7, config=small_mosaic_config, workers=1,
                            progress=False)
    np.testing.assert_array_equal(fits.getdata(again.path), fits.getdata(mosaic.path))
    assert pd.read_parquet(again.truth_path).equals(pd.read_parquet(mosaic.truth_path))


def test_bad_mosaic_arguments_leave_nothing_behind(tmp_path):
    with pytest.raises(InputError, match="nx must be an integer number of pixels"):
        simulate_mosaic(tmp_path / "m.fits", 10, 512, seed=1)
    with pytest.raises(InputError, match="noise_map must be rms or weight"):
        simulate_mosaic(tmp_path / "m.fits", 512, 512, seed=1, noise_map="variance")
    assert list(tmp_path.iterdir()) == []


def test_empty_mosaic_has_a_full_truth_schema(tmp_path, empty_config):
    sim = simulate_mosaic(tmp_path / "empty.fits", 256, 256, seed=1, config=empty_config, workers=1, progress=False)
    schema = pq.read_schema(sim.truth_path)
    assert sim.n_objects == 0 and str(schema.field("type").type) == "string"


def test_block_size_does_not_change_the_mosaic(tmp_path, small_mosaic_config):
    big = small_mosaic_config.replace(mosaic=dataclasses.replace(small_mosaic_config.mosaic, block_size_px=512))
    a = simulate_mosaic(tmp_path / "a.fits", 512, 384, seed=3, config=small_mosaic_config, workers=1, progress=False)
    b = simulate_mosaic(tmp_path / "b.fits", 512, 384, seed=3, config=big, workers=1, progress=False)
    np.testing.assert_array_equal(fits.getdata(a.path), fits.getdata(b.path))


def test_existing_noise_map_is_refused_before_any_work(tmp_path):
    (tmp_path / "m_rms.fits").write_bytes(b"mine")
    with pytest.raises(OutputExistsError, match="m_rms.fits already exists"):
        simulate_mosaic(tmp_path / "m.fits", 256, 256, seed=1, noise_map="rms", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m_rms.fits"]
