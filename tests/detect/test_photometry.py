"""galsurvey.detect.photometry against photutils' SourceCatalog, column by column, on synthetic fields."""

import warnings

import numpy as np
import pytest
from photutils.geometry import circular_overlap_grid, elliptical_overlap_grid
from photutils.segmentation import SegmentationImage, SourceCatalog, deblend_sources, detect_sources

from galsurvey.config import DetectionConfig
from galsurvey.detect.photometry import KRON_PARAMS, pixel_overlap, source_photometry
from galsurvey.detect.segment import detect, smooth

COLUMNS = ("area", "segment_flux", "segment_flux_err", "max_value", "x_centroid", "y_centroid", "semimajor_axis",
           "semiminor_axis", "orientation", "kron_radius", "kron_flux", "kron_flux_err")
#: Sums photutils makes with np.add.reduceat and so do we: the same numbers.
EXACT = ("area", "segment_flux", "segment_flux_err", "max_value")
RMS = 0.01


def _sersic(shape, x0, y0, flux, re, n, q, pa):
    yy, xx = np.mgrid[:shape[0], :shape[1]].astype(float)
    c, s = np.cos(pa), np.sin(pa)
    u, v = (xx - x0) * c + (yy - y0) * s, (yy - y0) * c - (xx - x0) * s
    r = np.hypot(u, v / q)
    bn = 2 * n - 1 / 3
    profile = np.exp(-bn * ((r / re) ** (1 / n) - 1))
    return flux * profile / profile.sum()


def _field(seed=0, shape=(150, 170)):
    """Blobs with noise: touching pairs (so that the mirroring matters), a source cut by the left edge and one by
    the bottom edge, a bright elongated one, faint ones, and a block of bad (NaN, masked) pixels in a Kron
    aperture."""
    rng = np.random.default_rng(seed)
    image = np.zeros(shape)
    sources = [(40, 40, 60, 4, 1.0, 0.7, 0.3), (49, 44, 40, 3, 1.5, 0.6, 1.2),  # a touching pair
               (100, 50, 80, 6, 4.0, 0.5, 2.0), (111, 60, 20, 2, 1.0, 0.9, 0.0),  # a bright one and its neighbour
               (1.5, 90, 30, 3, 1.0, 0.8, 0.5), (120, 0.8, 25, 3, 1.0, 0.5, 2.5),  # cut by the edges
               (60, 110, 15, 4, 4.0, 0.9, 0.1), (140, 120, 6, 1.5, 1.0, 0.8, 1.0),  # a faint, a diffuse one
               (80, 125, 30, 3, 4.0, 0.3, 0.8), (86, 131, 30, 3, 1.0, 0.7, 2.2)]  # an elongated pair
    for x0, y0, flux, re, n, q, pa in sources:
        image += _sersic(shape, x0, y0, flux, re, n, q, pa)
    image += rng.normal(0, RMS, shape)
    bad = np.zeros(shape, bool)
    bad[47:50, 97:99] = True  # in the bright source's segment and aperture
    bad[:3, 150:] = True
    image[bad] = np.nan
    return image.astype(np.float32), bad


def _segmentation(image, bad):
    clean = np.where(bad, 0.0, image).astype(np.float32)
    convolved = smooth(clean, 2.0)
    segm = detect_sources(convolved, np.where(bad, np.inf, 10 * RMS), n_pixels=5, mask=bad)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        segm = deblend_sources(convolved, segm, n_pixels=5, progress_bar=False)
    return clean, convolved, segm


def _photutils(clean, segm, convolved, error, bad, labels, kron_params=None):
    """photutils' columns for ``labels``, with its own default ``kron_params`` unless given."""
    extra = {} if kron_params is None else {"kron_params": kron_params}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cat = SourceCatalog(clean, segm, convolved_data=convolved, error=error, mask=bad, **extra)
        cat = cat[np.flatnonzero(np.isin(segm.labels, labels))]
        return {k: np.atleast_1d(np.asarray(getattr(getattr(cat, k), "value", getattr(cat, k)), float))
                for k in COLUMNS}


def _assert_same(ours, ref, rtol=1e-10):
    for key in COLUMNS:
        np.testing.assert_array_equal(np.isnan(ours[key]), np.isnan(ref[key]), err_msg=key)
        if key in EXACT:
            np.testing.assert_array_equal(ours[key], ref[key], err_msg=key)
        else:
            np.testing.assert_allclose(ours[key], ref[key], rtol=rtol, atol=0, err_msg=key)


@pytest.fixture(scope="module")
def field():
    image, bad = _field()
    clean, convolved, segm = _segmentation(image, bad)
    return image, bad, clean, convolved, segm


def test_the_field_has_what_the_comparison_needs(field):
    """Touching segments, segments on the edges, bad pixels by the brightest centre, measured Kron radii."""
    image, bad, clean, convolved, segm = field
    ref = _photutils(clean, segm, convolved, None, bad, segm.labels)
    data = segm.data
    assert segm.n_labels >= 8
    assert data[:, 0].any() and data[0].any()
    assert ((data[:, 1:] != data[:, :-1]) & (data[:, 1:] > 0) & (data[:, :-1] > 0)).any()
    k = int(np.nanargmax(ref["kron_flux"]))
    assert np.hypot(*(np.argwhere(bad) - [ref["y_centroid"][k], ref["x_centroid"][k]]).T).min() < 3
    assert (ref["kron_radius"] > KRON_PARAMS[1]).sum() >= 3


@pytest.mark.parametrize("error_kind", ["poisson", "rms", None])
def test_every_column_matches_photutils(field, error_kind):
    image, bad, clean, convolved, segm = field
    error = {"poisson": np.sqrt(RMS**2 + np.clip(clean, 0, None) / 50.0).astype(np.float32),
             "rms": np.full(clean.shape, RMS, np.float32), None: None}[error_kind]
    labels = segm.labels
    ours = source_photometry(clean, segm.data, labels, convolved=convolved, error=error, mask=bad)
    np.testing.assert_array_equal(ours["label"], labels)
    _assert_same(ours, _photutils(clean, segm, convolved, error, bad, labels))
    if error is None:
        assert np.isnan(ours["kron_flux_err"]).all() and np.isnan(ours["segment_flux_err"]).all()


def test_a_subset_of_labels_and_other_kron_params(field):
    """A subset, in photutils' order; a larger scale and minimum radius, and a minimum circle some sources fall
    back to (their Kron radius 0 and circular apertures)."""
    image, bad, clean, convolved, segm = field
    error = np.full(clean.shape, RMS, np.float32)
    labels = segm.labels[::2]
    for params in [(2.0, 1.0, 0.0), (2.5, 1.4, 7.0)]:
        ours = source_photometry(clean, segm.data, labels, convolved=convolved, error=error, mask=bad,
                                 kron_params=params)
        ref = _photutils(clean, segm, convolved, error, bad, labels, kron_params=params)
        _assert_same(ours, ref)
    assert (ref["kron_radius"] == 0).any() and (ref["kron_radius"] > 0).any()


def test_no_labels_give_empty_columns(field):
    image, bad, clean, convolved, segm = field
    ours = source_photometry(clean, segm.data, np.zeros(0, np.int32), convolved=convolved, mask=bad)
    assert set(ours) == {"label", *COLUMNS} and all(len(v) == 0 for v in ours.values())


def test_a_wrong_kron_scale_is_caught(field):
    """The comparison can fail: our columns with photutils' default scale are not photutils' at another."""
    image, bad, clean, convolved, segm = field
    ours = source_photometry(clean, segm.data, segm.labels, convolved=convolved, mask=bad)
    ref = _photutils(clean, segm, convolved, None, bad, segm.labels, kron_params=(2.4, 1.4, 0.0))
    with pytest.raises(AssertionError, match="kron_flux"):
        _assert_same(ours, ref)


def test_sources_masked_or_without_positive_moments_are_nan():
    """A segment wholly masked, and one whose convolved pixels are all negative: NaN as photutils gives."""
    image, bad = _field(seed=3)
    clean, convolved, segm = _segmentation(image, bad)
    labels = segm.labels
    data = segm.data
    bad = bad | (data == labels[0])
    convolved = convolved.copy()
    convolved[data == labels[1]] *= -1
    ours = source_photometry(clean, data, labels, convolved=convolved, mask=bad)
    ref = _photutils(clean, segm, convolved, None, bad, labels)
    assert np.isnan(ref["area"][0]) and np.isnan(ref["kron_flux"][1])
    _assert_same(ours, ref)


def test_pixel_overlap_is_photutils_exact_overlap():
    rng = np.random.default_rng(4)
    for _ in range(40):
        a = rng.uniform(0.4, 12.0)
        b, theta, (xc, yc) = a * rng.uniform(0.1, 1.0), rng.uniform(-4, 4), rng.uniform(-1, 1, 2)
        n = int(2 * a) + 4
        lo = -(n // 2)
        edges = (lo - 0.5 - xc, lo + n - 0.5 - xc, lo - 0.5 - yc, lo + n - 0.5 - yc)
        gy, gx = np.mgrid[lo:lo + n, lo:lo + n]
        ref = elliptical_overlap_grid(*edges, n, n, a, b, theta, 1, 1)
        np.testing.assert_allclose(pixel_overlap(gx - xc, gy - yc, a, b, theta), ref, rtol=0, atol=1e-12)
        ref = circular_overlap_grid(*edges, n, n, b, 1, 1)
        np.testing.assert_allclose(pixel_overlap(gx - xc, gy - yc, b, b, 0.0), ref, rtol=0, atol=1e-12)


def test_detect_table_is_the_one_photutils_gives(field):
    image, bad, *_ = field
    config = DetectionConfig()
    rms = np.full(image.shape, RMS, np.float32)
    det = detect(image, rms, bad, config, exposure_time_s=50.0)
    # What detect() handed photutils' SourceCatalog.
    clean = np.where(bad, 0.0, image).astype(np.float32)
    convolved = smooth(clean, config.kernel_fwhm_px)
    error = np.sqrt(np.clip(clean, 0, None) / 50.0 + rms**2)
    segm = SegmentationImage(det.segmentation)
    ref = _photutils(clean, segm, convolved, error, bad, segm.labels)
    names = {"semimajor_sigma": "semimajor_axis", "semiminor_sigma": "semiminor_axis"}
    assert len(det.table["label"]) == segm.n_labels >= 5
    np.testing.assert_array_equal(det.table["label"], segm.labels)
    for key in ("area", "segment_flux", "segment_flux_err", "kron_flux", "kron_flux_err", "kron_radius",
                "semimajor_sigma", "semiminor_sigma", "orientation", "max_value"):
        assert det.table[key].dtype == np.float64
        expected = ref[names.get(key, key)]
        np.testing.assert_array_equal(np.isnan(det.table[key]), np.isnan(expected), err_msg=key)
        np.testing.assert_allclose(det.table[key], expected, rtol=1e-10, err_msg=key)
