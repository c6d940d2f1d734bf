"""Detection pieces: the background statistics, windowed centroids, and detect() on a rendered galaxy."""

import warnings

import numpy as np
from astropy.stats import sigma_clipped_stats
from scipy import ndimage

from galsurvey.config import DetectionConfig, PipelineConfig
from galsurvey.conventions import STAMP_CENTER
from galsurvey.detect.deblend import deblend, peak_counts
from galsurvey.detect.segment import _clipped_median_std, background_maps, detect, smooth, windowed_centroids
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


def test_windowed_centroid_depends_only_on_its_own_source():
    """A source's windowed centroid is the same alone as beside a far larger one (each reads its own patch), and
    within 1e-4 px of one iterated the full 16 times."""
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[:96, :96]
    image = (np.exp(-0.5 * ((xx - 20.4) ** 2 + (yy - 22.7) ** 2) / 1.5**2)
             + 3 * np.exp(-0.5 * ((xx - 65.2) ** 2 + (yy - 60.1) ** 2) / 7.0**2) + rng.normal(0, 0.01, xx.shape))
    alone = windowed_centroids(image, np.array([21.0]), np.array([22.0]), np.array([1.5]))
    both = windowed_centroids(image, np.array([21.0, 64.0]), np.array([22.0, 61.0]), np.array([1.5, 8.0]))
    assert (both[0][0], both[1][0]) == (alone[0][0], alone[1][0])
    full = windowed_centroids(image, np.array([21.0, 64.0]), np.array([22.0, 61.0]), np.array([1.5, 8.0]),
                              tolerance_px=0.0)
    np.testing.assert_allclose(np.concatenate(both), np.concatenate(full), atol=1e-4)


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


def test_detect_gives_the_same_whether_bad_pixels_hold_nan_or_zero_and_leaves_the_image_alone():
    # find_sources hands detect() an image that is already zero where bad (detect then reads it in place).
    config = PipelineConfig()
    truth = {"mag": 20.0, "re": 0.3, "n": 1.5, "q": 0.5, "pa": 30.0, "dx": 0.4, "dy": -0.3}
    image = render_stamp("sersic", truth, config, rng=np.random.default_rng(2)).astype(np.float32)
    bad = np.zeros(image.shape, bool)
    bad[10:20, 30:90] = True
    bkg, rms = background_maps(image, bad, (0, 0), DetectionConfig())
    with_nan = np.where(bad, np.nan, image - bkg).astype(np.float32)
    zeroed = np.where(bad, 0.0, image - bkg).astype(np.float32)
    before = zeroed.copy()
    a = detect(with_nan, rms, bad, DetectionConfig(), exposure_time_s=2100.0)
    b = detect(zeroed, rms, bad, DetectionConfig(), exposure_time_s=2100.0)
    np.testing.assert_array_equal(zeroed, before)
    np.testing.assert_array_equal(a.segmentation, b.segmentation)
    assert a.table.keys() == b.table.keys() and len(a.table["x"]) >= 1
    for key in a.table:
        if key != "bbox":
            np.testing.assert_array_equal(a.table[key], b.table[key])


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
    slices = ndimage.find_objects(segm)
    assert peak_counts(image, segm, np.array([1, 2]), slices).tolist() == [2, 1]
    image[20, 57] = 5.0  # just outside segment 2, brighter than its peak
    assert segm[20, 57] == 0 and peak_counts(image, segm, np.array([2]), slices)[0] == 1


def test_deblend_is_photutils_deblend_sources(monkeypatch):
    """deblend gives photutils' deblend_sources' segmentation label for label: on noisy segments with several
    local maxima (pairs of blobs at several separations, lone blobs with noise bumps, triples whose markers split
    twice; three noise levels), with and without the contrast criterion, with the levels labelled together or one
    at a time, and with linear levels where a segment's lowest value is not positive (a box drawn around noise)."""
    from photutils.segmentation import SegmentationImage, deblend_sources, detect_sources

    from galsurvey.detect import deblend as module

    split, stacked_default = 0, module.MAX_STACKED_PIXELS
    for noise in (0.08, 0.15, 0.25):
        rng = np.random.default_rng(12)
        yy, xx = np.mgrid[:200, :600]
        image = np.zeros(xx.shape)
        for k, separation in enumerate([0, 0, 3, 4, 5, 6, 8, 10, 14, 0, 5, 9]):
            cx, cy = 25 + 48 * k, 60
            image += 2.0 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 18.0)
            image += rng.uniform(0.2, 2.0) * np.exp(-((xx - cx - separation) ** 2 + (yy - cy - 2) ** 2) / 12.0)
        for k, separation in enumerate([4, 5, 6, 7, 8, 10]):  # a pair beside a third blob: markers split twice
            cx, cy = 25 + 96 * k, 160
            for dx, amplitude in ((0, 2.0), (14, 1.5), (14 + separation, rng.uniform(0.5, 1.5))):
                image += amplitude * np.exp(-((xx - cx - dx) ** 2 + (yy - cy) ** 2) / 12.0)
        image = smooth((image + rng.normal(0, noise, image.shape)).astype(np.float32), 3.0)
        boxed = np.zeros(image.shape, np.int32)
        boxed[30:90, 100:220] = 1  # two pairs of blobs and the noise around them: linear levels
        for segm in (detect_sources(image, noise, n_pixels=10).data, boxed):
            slices = ndimage.find_objects(segm)
            labels = np.unique(segm[segm > 0])
            labels = labels[peak_counts(image, segm, labels, slices) > 1]
            # All levels in one call, in uneven chunks (about 5 levels of a 30x30 box), one at a time.
            for contrast, stacked in ((0.0, stacked_default), (0.005, stacked_default), (0.005, 5000), (0.005, 1)):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    theirs = deblend_sources(image, SegmentationImage(segm), n_pixels=10, labels=labels, n_levels=32,
                                             contrast=contrast, progress_bar=False)
                monkeypatch.setattr(module, "MAX_STACKED_PIXELS", stacked)
                ours, children = deblend(image, segm, labels, slices, n_pixels=10, n_levels=32, contrast=contrast)
                assert np.array_equal(ours, theirs.data)
                assert sorted(children) == sorted(theirs.deblended_labels)
                split += len(children)
    assert split >= 20


def test_deblend_falls_back_to_linear_levels_and_checks_its_labels():
    """A flat noisy segment with n_pixels 1 makes more than 200 markers on exponential levels: deblend, like
    photutils, starts again on linear ones (the same result); a label not in the segmentation is refused; a
    segmentation with a gap in its labels comes back renumbered, as photutils renumbers it."""
    import pytest
    from photutils.segmentation import SegmentationImage, deblend_sources

    from galsurvey.detect import deblend as module

    image = (5.0 + np.random.default_rng(3).normal(0.0, 1.0, (90, 90))).astype(np.float32)
    segm = np.ones(image.shape, np.int32)
    slices = ndimage.find_objects(segm)
    markers = module._markers(module._level_segments(image, segm == 1, module.thresholds(image.min(), image.max(), 32),
                                                     1))
    assert len(np.unique(markers)) - 1 > module.MAX_MARKERS  # the fallback's condition holds
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        theirs = deblend_sources(image, SegmentationImage(segm), n_pixels=1, n_levels=32, contrast=0.005,
                                 progress_bar=False)
    ours, children = deblend(image, segm, np.array([1]), slices, n_pixels=1, n_levels=32, contrast=0.005)
    assert np.array_equal(ours, theirs.data) and sorted(children) == sorted(theirs.deblended_labels)
    with pytest.raises(ValueError, match="label 2"):
        deblend(image, segm, np.array([2]), slices, n_pixels=1, n_levels=32, contrast=0.005)
    gaps = np.zeros((20, 40), np.int32)
    gaps[2:8, 2:8], gaps[2:8, 20:26] = 1, 3  # flat: nothing splits, but photutils renumbers 1, 3 as 1, 2
    flat = np.ones(gaps.shape, np.float32)
    theirs = deblend_sources(flat, SegmentationImage(gaps), n_pixels=1, labels=[1, 3], progress_bar=False)
    ours, children = deblend(flat, gaps, np.array([1, 3]), ndimage.find_objects(gaps), n_pixels=1, n_levels=32,
                             contrast=0.005)
    assert np.array_equal(ours, theirs.data) and set(np.unique(ours)) == {0, 1, 2} and len(children) == 0


def test_detect_flags_the_parts_of_a_deblended_pair():
    """detect()'s ``deblended`` column: both galaxies of a blended pair are parts of a split segment, a lone
    galaxy is not."""
    yy, xx = np.mgrid[:80, :160]
    image = sum(a * np.exp(-((xx - cx) ** 2 + (yy - 40) ** 2) / 10.0) for a, cx in ((1.0, 40), (0.8, 50), (1.0, 120)))
    image = (image + np.random.default_rng(4).normal(0.0, 0.01, image.shape)).astype(np.float32)
    det = detect(image, np.full(image.shape, 0.01, np.float32), np.zeros(image.shape, bool), DetectionConfig())
    x, deblended = det.table["x"], det.table["deblended"]
    assert len(x) == 3
    assert deblended[np.abs(x - 120) < 2].tolist() == [False]
    assert deblended[np.abs(x - 45) < 8].tolist() == [True, True]
