"""The faster detection pieces against the plain implementations they replace: the same numbers, to the bit."""

import numpy as np
from scipy import ndimage

from galsurvey.detect import segment
from galsurvey.detect.segment import gaussian_kernel_1d, smooth


def reference_smooth(image, fwhm_px):
    """:func:`smooth` as two ``correlate1d`` calls on the whole image."""
    k = gaussian_kernel_1d(fwhm_px).astype(np.float32)
    out = ndimage.correlate1d(image.astype(np.float32), k, axis=0, mode="constant", cval=0.0)
    return ndimage.correlate1d(out, k, axis=1, mode="constant", cval=0.0)


def test_smooth_in_strips_is_smooth_in_one_call():
    rng = np.random.default_rng(4)
    image = rng.normal(0, 1, (150, 3 * segment.SMOOTH_STRIP_PX + 11)).astype(np.float32)
    image[40:44, 60:70] += 500.0  # a bright source across a strip border
    for fwhm in (3.0, 4.5):
        assert np.array_equal(smooth(image, fwhm), reference_smooth(image, fwhm))
    assert np.array_equal(smooth(image.astype(np.float64), 3.0), reference_smooth(image, 3.0))
