"""The instrument and its noise: what turns a model into pixels (pixel scale, zero point, PSF, depth)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ConfigError
from .checks import check_positive

__all__ = ["DEPTH_PRESETS", "PSF_MODELS", "Instrument", "NoiseModel"]

#: The PSF models :func:`galsurvey.sim.psf.build_psf` renders without a ``psf_file``.
PSF_MODELS = ("optical", "moffat")

#: Named CANDELS depths: 5-sigma point-source AB limit and a representative exposure time (s).
DEPTH_PRESETS = {
    "wide": {"depth_5sigma_ab": 27.0, "exposure_time_s": 2100.0},
    "deep": {"depth_5sigma_ab": 27.7, "exposure_time_s": 9000.0},
}

@dataclass(frozen=True)
class Instrument:
    """Telescope, filter and mosaic: what turns a model into pixels.

    The default PSF is a GalSim optical model of HST at ``wavelength_nm`` (aperture
    ``diameter_m``, central obscuration, struts) convolved with a Gaussian of
    ``broadening_fwhm_arcsec`` that stands for detector diffusion and drizzling; with the
    0.06″ pixel its FWHM is 0.180″ (see docs/simulation.md). A ``psf_file`` replaces it.
    """

    name: str = "HST WFC3/IR F160W, CANDELS mosaic"
    pixel_scale_arcsec: float = 0.06
    """Mosaic pixel scale, arcsec/pixel."""
    zero_point: float = 25.9463
    """AB magnitude of 1 e-/s."""
    wavelength_nm: float = 1545.0
    """Effective wavelength of the optical PSF model, nm."""
    diameter_m: float = 2.4
    """Telescope aperture diameter, m."""
    obscuration: float = 0.33
    """Linear central obscuration, fraction of the diameter."""
    n_struts: int = 4
    """Number of secondary-mirror support struts."""
    strut_thickness: float = 0.05
    """Strut thickness, fraction of the diameter."""
    strut_angle_deg: float = 45.0
    """Angle of the first strut from the +y axis, degrees."""
    broadening_fwhm_arcsec: float = 0.1252
    """FWHM of the Gaussian convolved with the optics (diffusion, drizzle), arcsec."""
    psf_size_px: int = 41
    """Side of the pixel-sampled PSF image stored with stamps and used by fitters, pixels (odd)."""
    psf_file: str | None = None
    """A FITS image of the PSF at ``pixel_scale_arcsec`` (odd-sized, finite); replaces the model."""
    psf_model: str = "optical"
    """The PSF model without ``psf_file``: ``optical`` (the telescope's optics, broadened) or ``moffat``
    (a Moffat profile, as of a ground-based seeing disk or a PSF unlike the optical model)."""
    moffat_fwhm_arcsec: float = 0.18
    """FWHM of the Moffat PSF model, arcsec (``psf_model: moffat``)."""
    moffat_beta: float = 3.5
    """Moffat index of the Moffat PSF model (2.5 = wide wings, 5 = nearly Gaussian)."""

    def __post_init__(self):
        for name in ("pixel_scale_arcsec", "wavelength_nm", "diameter_m", "broadening_fwhm_arcsec"):
            check_positive(f"instrument.{name}", getattr(self, name))
        if not (isinstance(self.zero_point, int | float) and 10 <= self.zero_point <= 40):
            raise ConfigError("instrument.zero_point", self.zero_point, "expected an AB zero point in [10, 40]")
        if not 0 <= self.strut_thickness < 0.5:
            raise ConfigError("instrument.strut_thickness", self.strut_thickness, "expected 0 <= thickness < 0.5")
        if not (isinstance(self.strut_angle_deg, int | float) and math.isfinite(self.strut_angle_deg)):
            raise ConfigError("instrument.strut_angle_deg", self.strut_angle_deg, "expected an angle in degrees")
        if self.psf_file is not None and not isinstance(self.psf_file, str):
            raise ConfigError("instrument.psf_file", self.psf_file, "expected a path to a FITS file")
        if self.psf_model not in PSF_MODELS:
            raise ConfigError("instrument.psf_model", self.psf_model, f"expected one of {', '.join(PSF_MODELS)}")
        check_positive("instrument.moffat_fwhm_arcsec", self.moffat_fwhm_arcsec)
        if not (isinstance(self.moffat_beta, int | float) and 1.5 <= self.moffat_beta <= 10):
            raise ConfigError("instrument.moffat_beta", self.moffat_beta, "expected a Moffat index in [1.5, 10]")
        if not 0 <= self.obscuration < 1:
            raise ConfigError("instrument.obscuration", self.obscuration, "expected 0 <= obscuration < 1")
        if not (isinstance(self.psf_size_px, int) and self.psf_size_px >= 9 and self.psf_size_px % 2 == 1):
            raise ConfigError("instrument.psf_size_px", self.psf_size_px, "expected an odd integer >= 9")
        if not (isinstance(self.n_struts, int) and self.n_struts >= 0):
            raise ConfigError("instrument.n_struts", self.n_struts, "expected a non-negative integer")


@dataclass(frozen=True)
class NoiseModel:
    """CANDELS-like noise: drizzle-correlated background plus source Poisson noise.

    The background rms per pixel is set so that a point source of ``depth_5sigma_ab`` has
    S/N = 5 inside a circular aperture of radius ``depth_aperture_radius_arcsec``
    (aperture flux of the PSF, pixel correlations included). Pixel correlations follow
    GalSim's measured HST (COSMOS ACS) correlation function, read in pixel lags out to
    ``correlation_radius_px``.
    """

    depth_5sigma_ab: float = 27.0
    """5-sigma point-source depth, AB (CANDELS Wide H = 27.0, Deep = 27.7)."""
    depth_aperture_radius_arcsec: float = 0.2
    """Radius of the aperture the depth refers to, arcsec."""
    exposure_time_s: float = 2100.0
    """Effective exposure time for the source Poisson noise, s (representative)."""
    correlated: bool = True
    """Correlate the background noise like a drizzled mosaic; False gives white noise."""
    correlation_radius_px: int = 3
    """Largest pixel lag kept from the measured correlation function."""
    correlation_file: str | None = None
    """A FITS image of the pixel correlation rho(dy, dx) (odd square, centre 1), as ``galsurvey
    noise-correlation`` measures it on a survey's mosaic; replaces the COSMOS correlation (its half-size is then
    the largest lag, and ``correlation_radius_px`` is not used)."""

    def __post_init__(self):
        for name in ("depth_aperture_radius_arcsec", "exposure_time_s"):
            check_positive(f"noise.{name}", getattr(self, name))
        if not 15 <= self.depth_5sigma_ab <= 35:
            raise ConfigError("noise.depth_5sigma_ab", self.depth_5sigma_ab, "expected an AB mag in [15, 35]")
        if not (isinstance(self.correlation_radius_px, int) and 1 <= self.correlation_radius_px <= 10):
            raise ConfigError("noise.correlation_radius_px", self.correlation_radius_px, "expected 1..10")
        if self.correlation_file is not None and not isinstance(self.correlation_file, str):
            raise ConfigError("noise.correlation_file", self.correlation_file, "expected a path to a FITS file")
        if self.correlation_file is not None and not self.correlated:
            raise ConfigError("noise.correlation_file", self.correlation_file,
                              "a correlation file needs correlated: true (false is white noise)")


