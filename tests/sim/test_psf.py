import numpy as np
import pytest
from astropy.io import fits

from galsurvey.config import Instrument
from galsurvey.errors import InputError
from galsurvey.io.fits import read_psf_image
from galsurvey.sim.psf import build_psf, measure_fwhm_arcsec


def test_default_psf_fwhm_is_candels_like():
    psf = build_psf(Instrument())
    # Target FWHM 0.18″ of the pixel-convolved PSF; tolerance 0.003″ (5% of a pixel).
    assert psf.fwhm_arcsec == pytest.approx(0.180, abs=0.003)
    assert psf.image.shape == (41, 41)
    assert psf.image.sum() == pytest.approx(1.0)
    assert np.unravel_index(np.argmax(psf.image), psf.image.shape) == (20, 20)


def test_fwhm_of_a_gaussian_is_measured_right():
    sigma_px = 2.0
    yy, xx = np.mgrid[:31, :31] - 15
    image = np.exp(-(xx**2 + yy**2) / (2 * sigma_px**2))
    # A sampled Gaussian: FWHM = 2.3548 sigma (pixel integration adds ~1% at this width).
    assert measure_fwhm_arcsec(image, 0.06) == pytest.approx(2.3548 * sigma_px * 0.06, rel=0.02)


def test_user_psf_is_loaded_and_normalized(tmp_path):
    image = build_psf(Instrument()).image * 7.0
    path = tmp_path / "psf.fits"
    fits.PrimaryHDU(image.astype(np.float32)).writeto(path)
    psf = build_psf(Instrument(psf_file=str(path)))
    assert psf.includes_pixel and psf.source == str(path)
    assert psf.image.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(psf.image, image / image.sum(), rtol=1e-5, atol=1e-9)


def _write(path, data):
    fits.PrimaryHDU(data).writeto(path)
    return path


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (np.ones((40, 41)), "odd sizes"),
        (np.ones((3, 41, 41)), "3-D array"),
        (np.full((41, 41), np.nan), "NaN or infinite"),
        (-np.ones((41, 41)), "positive sum"),
        (np.zeros((41, 41)), "positive sum"),
    ],
)
def test_bad_psf_images_are_refused(tmp_path, data, message):
    path = _write(tmp_path / "bad.fits", data)
    with pytest.raises(InputError, match=rf"PSF file .*bad\.fits .*{message}"):
        read_psf_image(path)


def test_unreadable_psf_files(tmp_path):
    text = tmp_path / "notfits.fits"
    text.write_text("this is not FITS\n" * 200)
    with pytest.raises(InputError, match="is not a readable FITS file"):
        read_psf_image(text)
    with pytest.raises(InputError, match="does not exist"):
        read_psf_image(tmp_path / "missing.fits")
    empty = tmp_path / "empty.fits"
    fits.PrimaryHDU().writeto(empty)
    with pytest.raises(InputError, match="has no image data"):
        read_psf_image(empty)
