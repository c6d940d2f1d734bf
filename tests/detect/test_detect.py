"""Detection pieces: the background statistics, windowed centroids, and detect() on a rendered galaxy."""

import warnings

import numpy as np
from astropy.stats import sigma_clipped_stats

from galsurvey.config import DetectionConfig, PipelineConfig
from galsurvey.conventions import STAMP_CENTER
from galsurvey.detect.segment import _clipped_median_std, background_maps, detect, peak_counts, windowed_centroids
from galsurvey.detect.tiles import make_tiles
from galsurvey.sim.stamps import render_stamp


def test_clipped_statistics_match_astropy():
    rng = np.random.default_rng(3)
    values = rng.normal(0.2, 1.0, (4, 5, 1024))
    values[0, 0, :60] = 40.0  # a source in the box
    values[1, 2, 300:] = np.nan  # a masked part
    median, std, _ = _clipped_median_std(values)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, ref_median, ref_std = sigma_clipped_stats(values, axis=2, sigma=3.0, maxiters=5)
    np.testing.assert_allclose(median, ref_median, rtol=0, atol=1e-12)
    np.testing.assert_allclose(std, ref_std, rtol=1e-10)


def test_windowed_centroid_of_a_gaussian():
    yy, xx = np.mgrid[:64, :64]
    image = np.exp(-0.5 * ((xx - 30.3) ** 2 + (yy - 33.8) ** 2) / 2.0**2)
    x, y = windowed_centroids(image, np.array([31.0]), np.array([33.0]), np.array([2.0]))
    assert abs(x[0] - 30.3) < 1e-3 and abs(y[0] - 33.8) < 1e-3


def test_detect_finds_a_rendered_galaxy_where_it_is():
    config = PipelineConfig()
    truth = {"mag": 20.0, "re": 0.3, "n": 1.5, "q": 0.5, "pa": 30.0, "dx": 0.4, "dy": -0.3}
    image = render_stamp("sersic", truth, config, rng=np.random.default_rng(1)).astype(np.float32)
    bad = np.zeros(image.shape, bool)
    bkg, rms = background_maps(image, bad, (0, 0), DetectionConfig())
    det = detect(image - bkg, rms, bad, DetectionConfig(), exposure_time_s=2100.0)
    k = int(np.argmax(det.table["segment_flux"]))
    assert abs(det.table["x"][k] - (STAMP_CENTER + 0.4)) < 0.05
    assert abs(det.table["y"][k] - (STAMP_CENTER - 0.3)) < 0.05
    # Kron flux close to the total (the stamp background is noise only).
    assert abs(-2.5 * np.log10(det.table["kron_flux"][k]) + 25.9463 - 20.0) < 0.15


def test_owner_rule_partitions_the_mosaic():
    tiles = make_tiles(1000, 700, 256, 128)
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-0.5, 999.5, 20000), rng.uniform(-0.5, 699.5, 20000)
    x[:4], y[:4] = [255.4999, 255.5, -0.5, 999.49], [0.0, 0.0, 699.49, 300.0]  # on and near the borders
    owners = np.sum([t.owns(x, y) for t in tiles], axis=0)
    assert np.all(owners == 1)
    assert tiles[0].owns(255.4999, 0.0) and tiles[1].owns(255.5, 0.0)


def test_only_segments_with_several_peaks_are_given_to_the_deblender():
    """peak_counts: a lone blob has one local maximum (no threshold can split it), two blobs in one segment two;
    a brighter pixel outside the segment (masked, say) does not hide the segment's own peak."""
    yy, xx = np.mgrid[:40, :80]
    blobs = np.exp(-((xx - 20) ** 2 + (yy - 20) ** 2) / 8.0) + np.exp(-((xx - 30) ** 2 + (yy - 20) ** 2) / 8.0)
    lone = np.exp(-((xx - 65) ** 2 + (yy - 20) ** 2) / 8.0)
    image = (blobs + lone).astype(np.float32)
    segm = np.where(blobs > 0.05, 1, 0) + np.where(lone > 0.05, 2, 0)
    assert peak_counts(image, segm, 2)[1:].tolist() == [2, 1]
    image[20, 57] = 5.0  # just outside segment 2, brighter than its peak
    assert segm[20, 57] == 0 and peak_counts(image, segm, 2)[2] == 1
