"""The simulators' priors and mosaic layout: what galaxies, stars and skies ``galsurvey simulate`` draws."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError
from .checks import check_range

__all__ = ["GALSIM_N_RANGE", "BulgeDiskPriors", "ConditionsConfig", "MosaicConfig", "SersicPriors", "StarPriors"]

#: GalSim's supported range of the Sérsic index.
GALSIM_N_RANGE = (0.3, 6.2)


def _check_n_range(name, value):
    try:
        check_range(name, value, *GALSIM_N_RANGE)
    except ConfigError as exc:
        raise ConfigError(name, value, f"{str(exc).split(': ', 1)[1]} (GalSim renders Sérsic n only in "
                                       f"[{GALSIM_N_RANGE[0]}, {GALSIM_N_RANGE[1]}])") from None


@dataclass(frozen=True)
class SersicPriors:
    """Priors of single-Sérsic galaxies (Tuccillo et al. 2017, with GalSim's n limit).

    Magnitude, axis ratio, Sérsic index and PA are uniform, the semi-major half-light radius
    log-uniform. ``n`` is drawn uniformly from ``n_grid_size`` evenly spaced values over
    ``n_range`` (GalSim caches its Sérsic tables for at most 100 values of n, which makes
    rendering ~5x faster than continuous n); 0 draws it continuously. The truth table
    always holds the value that was rendered.
    """

    mag_range: tuple[float, float] = (18.0, 23.0)
    """Total AB magnitude range."""
    re_range_arcsec: tuple[float, float] = (0.03, 1.9)
    """Semi-major half-light radius range, arcsec (lower bound = half a 0.06″ pixel)."""
    q_range: tuple[float, float] = (0.2, 0.8)
    """Axis ratio b/a range."""
    n_range: tuple[float, float] = (0.3, 6.2)
    """Sérsic index range, within GalSim's [0.3, 6.2]."""
    n_grid_size: int = 99
    """Number of distinct n values (0 = continuous)."""
    pa_range_deg: tuple[float, float] = (0.0, 180.0)
    """Position angle range, degrees counter-clockwise from +y."""
    center_jitter_px: float = 0.5
    """Centre offset from the stamp's nominal centre, uniform in [-jitter, +jitter] px per axis."""

    def __post_init__(self):
        check_range("sersic.mag_range", self.mag_range, 10, 35)
        check_range("sersic.re_range_arcsec", self.re_range_arcsec, 0, 30, strict_lo=True)
        check_range("sersic.q_range", self.q_range, 0.05, 1.0)
        _check_n_range("sersic.n_range", self.n_range)
        check_range("sersic.pa_range_deg", self.pa_range_deg, 0, 180)
        _check_n_grid(self.n_grid_size, "sersic.n_grid_size")
        if not 0 <= self.center_jitter_px <= 8:
            raise ConfigError("sersic.center_jitter_px", self.center_jitter_px, "expected 0..8 pixels")


def _check_n_grid(value, name):
    if not (isinstance(value, int) and (value == 0 or 2 <= value <= 100)):
        raise ConfigError(name, value, "expected 0 (continuous) or 2..100 (GalSim caches at most 100 n values)")


@dataclass(frozen=True)
class BulgeDiskPriors:
    """Priors of bulge + disk galaxies: two Sérsic components sharing one centre.

    The *bulge* is by definition the component with the larger Sérsic index: its n is drawn
    in ``bulge_n_range`` (>= 2) while the disk's is fixed at ``disk_n`` = 1, so the labels
    are never ambiguous. The total magnitude and B/T are uniform; the disk radius is
    log-uniform and the bulge radius is the disk's times a log-uniform ratio <= 1. The
    bulge PA follows the disk's with a Gaussian scatter.
    """

    total_mag_range: tuple[float, float] = (18.0, 23.0)
    """Total (bulge + disk) AB magnitude range."""
    bt_range: tuple[float, float] = (0.0, 1.0)
    """Bulge-to-total flux ratio range."""
    bulge_n_range: tuple[float, float] = (2.0, 6.2)
    """Bulge Sérsic index range."""
    bulge_n_grid_size: int = 43
    """Distinct bulge n values (0 = continuous)."""
    disk_n: float = 1.0
    """Disk Sérsic index (exponential)."""
    disk_re_range_arcsec: tuple[float, float] = (0.15, 1.9)
    """Disk semi-major half-light radius range, arcsec (log-uniform)."""
    bulge_to_disk_re_range: tuple[float, float] = (0.1, 1.0)
    """Bulge-to-disk radius ratio range (log-uniform); the bulge Re is at least 0.03″."""
    disk_q_range: tuple[float, float] = (0.2, 0.8)
    """Disk axis ratio range."""
    bulge_q_range: tuple[float, float] = (0.5, 0.95)
    """Bulge axis ratio range."""
    bulge_pa_scatter_deg: float = 5.0
    """Gaussian sigma of the bulge PA about the disk PA, degrees."""
    center_jitter_px: float = 0.5
    """Centre offset from the stamp's nominal centre, as for single Sérsic."""

    def __post_init__(self):
        check_range("bulge_disk.total_mag_range", self.total_mag_range, 10, 35)
        check_range("bulge_disk.bt_range", self.bt_range, 0, 1)
        _check_n_range("bulge_disk.bulge_n_range", self.bulge_n_range)
        _check_n_grid(self.bulge_n_grid_size, "bulge_disk.bulge_n_grid_size")
        if not GALSIM_N_RANGE[0] <= self.disk_n < self.bulge_n_range[0]:
            raise ConfigError(
                "bulge_disk.disk_n", self.disk_n, "expected 0.3 <= disk_n < the smallest bulge n"
            )
        check_range("bulge_disk.disk_re_range_arcsec", self.disk_re_range_arcsec, 0, 30, strict_lo=True)
        check_range("bulge_disk.bulge_to_disk_re_range", self.bulge_to_disk_re_range, 0, 1, strict_lo=True)
        check_range("bulge_disk.disk_q_range", self.disk_q_range, 0.05, 1.0)
        check_range("bulge_disk.bulge_q_range", self.bulge_q_range, 0.05, 1.0)
        if not 0 <= self.bulge_pa_scatter_deg <= 90:
            raise ConfigError("bulge_disk.bulge_pa_scatter_deg", self.bulge_pa_scatter_deg, "expected 0..90")
        if not 0 <= self.center_jitter_px <= 8:
            raise ConfigError("bulge_disk.center_jitter_px", self.center_jitter_px, "expected 0..8 pixels")


@dataclass(frozen=True)
class StarPriors:
    """Priors of star stamps (``simulate stamps --model star``): the PSF at a uniform magnitude.

    The range matches the galaxies' so that brightness alone does not tell a star from a
    galaxy in the classifier's training set.
    """

    mag_range: tuple[float, float] = (18.0, 23.0)
    """AB magnitude range."""
    center_jitter_px: float = 0.5
    """Centre offset from the stamp's nominal centre, as for galaxies."""

    def __post_init__(self):
        check_range("star.mag_range", self.mag_range, 5, 35)
        if not 0 <= self.center_jitter_px <= 8:
            raise ConfigError("star.center_jitter_px", self.center_jitter_px, "expected 0..8 pixels")


@dataclass(frozen=True)
class MosaicConfig:
    """What a simulated mosaic holds besides the instrument and noise.

    Three populations are drawn at uniform random positions (so overlaps happen as often as
    on the sky at that density): galaxies in the measurement range (the Sérsic priors, a
    ``bulge_disk_fraction`` of them bulge + disk), fainter galaxies below it, and stars.
    """

    galaxy_density_per_arcmin2: float = 12.0
    """Galaxies within the measurement-range priors, per arcmin²."""
    faint_density_per_arcmin2: float = 60.0
    """Fainter galaxies (``faint_mag_range``), per arcmin²."""
    faint_mag_range: tuple[float, float] = (23.0, 26.5)
    """AB magnitude range of the faint population."""
    faint_re_range_arcsec: tuple[float, float] = (0.03, 0.6)
    """Semi-major half-light radius range of the faint population, arcsec (log-uniform)."""
    star_density_per_arcmin2: float = 0.5
    """Stars per arcmin²."""
    star_mag_range: tuple[float, float] = (18.0, 25.0)
    """AB magnitude range of stars."""
    bulge_disk_fraction: float = 0.0
    """Fraction of the measurement-range galaxies drawn as bulge + disk."""
    ra_center_deg: float = 53.1625
    """Right ascension of the mosaic centre, deg (default: GOODS-S)."""
    dec_center_deg: float = -27.7914
    """Declination of the mosaic centre, deg."""
    block_size_px: int = 2048
    """Side of the square blocks the mosaic is rendered and written in, pixels."""
    max_render_radius_px: int = 256
    """Largest half-size of the box an object is rendered in, pixels."""

    def __post_init__(self):
        for name in ("galaxy_density_per_arcmin2", "faint_density_per_arcmin2", "star_density_per_arcmin2"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 <= value <= 1e4):
                raise ConfigError(f"mosaic.{name}", value, "expected a density in [0, 10000] per arcmin²")
        check_range("mosaic.faint_mag_range", self.faint_mag_range, 10, 35)
        check_range("mosaic.faint_re_range_arcsec", self.faint_re_range_arcsec, 0, 30, strict_lo=True)
        check_range("mosaic.star_mag_range", self.star_mag_range, 5, 35)
        if not 0 <= self.bulge_disk_fraction <= 1:
            raise ConfigError("mosaic.bulge_disk_fraction", self.bulge_disk_fraction, "expected 0..1")
        if not 0 <= self.ra_center_deg < 360:
            raise ConfigError("mosaic.ra_center_deg", self.ra_center_deg, "expected 0 <= RA < 360")
        if not -90 <= self.dec_center_deg <= 90:
            raise ConfigError("mosaic.dec_center_deg", self.dec_center_deg, "expected -90..90")
        if not (isinstance(self.block_size_px, int) and 256 <= self.block_size_px <= 16384
                and self.block_size_px % 128 == 0):
            raise ConfigError("mosaic.block_size_px", self.block_size_px,
                              "expected a multiple of 128 (the noise cell) in 256..16384")
        if not (isinstance(self.max_render_radius_px, int) and 16 <= self.max_render_radius_px <= 2048):
            raise ConfigError("mosaic.max_render_radius_px", self.max_render_radius_px, "expected 16..2048")




def _check_pair(name, value, lo, hi):
    """A (min, max) pair with lo <= min <= max <= hi (min = max: one fixed condition)."""
    if not (isinstance(value, tuple | list) and len(value) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
            and lo <= value[0] <= value[1] <= hi):
        raise ConfigError(name, value, f"expected [min, max] with {lo} <= min <= max <= {hi}")


@dataclass(frozen=True)
class ConditionsConfig:
    """The observing conditions ``galsurvey simulate cutouts`` draws, one per simulated field, and what the
    fields hold.

    Each field gets a background rms of ``noise_factor`` (log-uniform in ``noise_factor_range``) times the
    ``noise`` section's (the exposure time scales as 1 / factor², so the source Poisson noise follows the
    depth), and a PSF of FWHM uniform in ``psf_fwhm_range_arcsec``: the optical model with its broadening
    set to give that FWHM or, for a ``moffat_fraction`` of the fields, a Moffat of index uniform in
    ``moffat_beta_range``. FWHMs are those of :func:`galsurvey.psf_image.psf_fwhm_arcsec`. A field's
    galaxies (single Sérsic and bulge + disk, the priors' sizes, n and q) have magnitudes uniform from
    ``bright_mag`` to ``limit_below_depth_mag`` above the field's 5σ point-source depth; fainter galaxies
    and stars sit among them.
    """

    noise_factor_range: tuple[float, float] = (0.4, 3.0)
    """Background rms relative to the ``noise`` section's, drawn log-uniformly."""
    psf_fwhm_range_arcsec: tuple[float, float] = (0.15, 0.24)
    """PSF FWHM, arcsec, drawn uniformly."""
    moffat_fraction: float = 0.25
    """Fraction of the fields with a Moffat PSF instead of the optical model."""
    moffat_beta_range: tuple[float, float] = (2.5, 5.0)
    """Moffat index of those fields, drawn uniformly."""
    field_size_px: int = 1024
    """Side of each simulated field, pixels."""
    galaxy_density_per_arcmin2: float = 40.0
    """Galaxies in the measurement range per arcmin² (denser than the sky: more neighbours per field)."""
    bulge_disk_fraction: float = 0.4
    """Fraction of them drawn as bulge + disk."""
    faint_density_per_arcmin2: float = 20.0
    """Galaxies fainter than the faintest measured ones, per arcmin² (neighbours and blends)."""
    star_density_per_arcmin2: float = 6.0
    """Stars per arcmin²."""
    bright_mag: float = 17.0
    """Brightest galaxy and star, AB mag."""
    limit_below_depth_mag: float = 1.5
    """Faintest galaxy of a field: its 5σ point-source depth minus this, AB mag."""

    def __post_init__(self):
        _check_pair("conditions.noise_factor_range", self.noise_factor_range, 0.05, 20.0)
        _check_pair("conditions.psf_fwhm_range_arcsec", self.psf_fwhm_range_arcsec, 0.01, 10.0)
        _check_pair("conditions.moffat_beta_range", self.moffat_beta_range, 1.5, 10.0)
        for name in ("moffat_fraction", "bulge_disk_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"conditions.{name}", getattr(self, name), "expected 0..1")
        if not (isinstance(self.field_size_px, int) and 256 <= self.field_size_px <= 4096
                and self.field_size_px % 128 == 0):
            raise ConfigError("conditions.field_size_px", self.field_size_px,
                              "expected a multiple of 128 in 256..4096")
        for name in ("galaxy_density_per_arcmin2", "faint_density_per_arcmin2", "star_density_per_arcmin2"):
            if not 0 <= getattr(self, name) <= 1e3:
                raise ConfigError(f"conditions.{name}", getattr(self, name), "expected 0..1000 per arcmin²")
        if not 10 <= self.bright_mag <= 30:
            raise ConfigError("conditions.bright_mag", self.bright_mag, "expected an AB mag in [10, 30]")
        if not 0 <= self.limit_below_depth_mag <= 10:
            raise ConfigError("conditions.limit_below_depth_mag", self.limit_below_depth_mag, "expected 0..10 mag")
