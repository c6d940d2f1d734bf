"""Frozen, documented configuration of every galsurvey stage, and its YAML form.

Each stage has one frozen dataclass whose fields carry their unit in the name and are
checked on construction (:class:`~galsurvey.errors.ConfigError` names the field and the
allowed range). The files in ``pipelines/`` are these dataclasses serialized:
``load_config(path)`` reads one, ``dump_config(config)`` writes one back, and the two
round-trip. Defaults are HST WFC3/IR F160W in CANDELS-Wide mosaics.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .errors import ConfigError, InputError

__all__ = [
    "DEPTH_PRESETS",
    "BASELINE_MODES",
    "BulgeDiskPriors",
    "ClusterConfig",
    "DetectionConfig",
    "Instrument",
    "MosaicConfig",
    "NoiseModel",
    "RunConfig",
    "SersicPriors",
    "SimulationConfig",
    "StarPriors",
    "TrainingConfig",
    "dump_config",
    "load_config",
    "load_training_config",
]

#: GalSim's supported range of the Sérsic index.
GALSIM_N_RANGE = (0.3, 6.2)

#: Named CANDELS depths: 5-sigma point-source AB limit and a representative exposure time (s).
DEPTH_PRESETS = {
    "wide": {"depth_5sigma_ab": 27.0, "exposure_time_s": 2100.0},
    "deep": {"depth_5sigma_ab": 27.7, "exposure_time_s": 9000.0},
}


def _check_range(name, value, lo=-math.inf, hi=math.inf, *, strict_lo=False):
    """Check that ``value`` is a (min, max) pair with lo <= min < max <= hi."""
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(name, value, "expected a pair [min, max] of numbers") from None
    low_ok = a > lo if strict_lo else a >= lo
    if not (low_ok and b <= hi and a < b):
        raise ConfigError(name, value, f"expected {lo} {'<' if strict_lo else '<='} min < max <= {hi}")


def _check_positive(name, value):
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(name, value, "expected a positive number")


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
    zero_point_ab: float = 25.9463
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

    def __post_init__(self):
        for name in ("pixel_scale_arcsec", "wavelength_nm", "diameter_m", "broadening_fwhm_arcsec"):
            _check_positive(f"instrument.{name}", getattr(self, name))
        if not (isinstance(self.zero_point_ab, int | float) and 10 <= self.zero_point_ab <= 40):
            raise ConfigError("instrument.zero_point_ab", self.zero_point_ab, "expected an AB zero point in [10, 40]")
        if not 0 <= self.strut_thickness < 0.5:
            raise ConfigError("instrument.strut_thickness", self.strut_thickness, "expected 0 <= thickness < 0.5")
        if not (isinstance(self.strut_angle_deg, int | float) and math.isfinite(self.strut_angle_deg)):
            raise ConfigError("instrument.strut_angle_deg", self.strut_angle_deg, "expected an angle in degrees")
        if self.psf_file is not None and not isinstance(self.psf_file, str):
            raise ConfigError("instrument.psf_file", self.psf_file, "expected a path to a FITS file")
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

    def __post_init__(self):
        for name in ("depth_aperture_radius_arcsec", "exposure_time_s"):
            _check_positive(f"noise.{name}", getattr(self, name))
        if not 15 <= self.depth_5sigma_ab <= 35:
            raise ConfigError("noise.depth_5sigma_ab", self.depth_5sigma_ab, "expected an AB mag in [15, 35]")
        if not (isinstance(self.correlation_radius_px, int) and 1 <= self.correlation_radius_px <= 10):
            raise ConfigError("noise.correlation_radius_px", self.correlation_radius_px, "expected 1..10")


def _check_n_range(name, value):
    try:
        _check_range(name, value, *GALSIM_N_RANGE)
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
        _check_range("sersic.mag_range", self.mag_range, 10, 35)
        _check_range("sersic.re_range_arcsec", self.re_range_arcsec, 0, 30, strict_lo=True)
        _check_range("sersic.q_range", self.q_range, 0.05, 1.0)
        _check_n_range("sersic.n_range", self.n_range)
        _check_range("sersic.pa_range_deg", self.pa_range_deg, 0, 180)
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
        _check_range("bulge_disk.total_mag_range", self.total_mag_range, 10, 35)
        _check_range("bulge_disk.bt_range", self.bt_range, 0, 1)
        _check_n_range("bulge_disk.bulge_n_range", self.bulge_n_range)
        _check_n_grid(self.bulge_n_grid_size, "bulge_disk.bulge_n_grid_size")
        if not GALSIM_N_RANGE[0] <= self.disk_n < self.bulge_n_range[0]:
            raise ConfigError(
                "bulge_disk.disk_n", self.disk_n, "expected 0.3 <= disk_n < the smallest bulge n"
            )
        _check_range("bulge_disk.disk_re_range_arcsec", self.disk_re_range_arcsec, 0, 30, strict_lo=True)
        _check_range("bulge_disk.bulge_to_disk_re_range", self.bulge_to_disk_re_range, 0, 1, strict_lo=True)
        _check_range("bulge_disk.disk_q_range", self.disk_q_range, 0.05, 1.0)
        _check_range("bulge_disk.bulge_q_range", self.bulge_q_range, 0.05, 1.0)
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
        _check_range("star.mag_range", self.mag_range, 5, 35)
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
        _check_range("mosaic.faint_mag_range", self.faint_mag_range, 10, 35)
        _check_range("mosaic.faint_re_range_arcsec", self.faint_re_range_arcsec, 0, 30, strict_lo=True)
        _check_range("mosaic.star_mag_range", self.star_mag_range, 5, 35)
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


@dataclass(frozen=True)
class DetectionConfig:
    """Source detection of ``galsurvey run`` (photutils), per tile.

    The background and its rms are estimated in boxes of ``background_box_px`` aligned to
    the mosaic's pixel grid (so every tile sees the same values where they overlap), median
    filtered and interpolated bilinearly; an rms or weight map, when given, replaces the rms.
    """

    background_box_px: int = 128
    """Side of the background boxes, pixels (the tile size and halo are multiples of it)."""
    background_filter_size: int = 3
    """Median filter over the box grid, boxes (odd)."""
    kernel_fwhm_px: float = 3.0
    """FWHM of the Gaussian that smooths the image before thresholding, pixels (the PSF's is 3.0)."""
    threshold_sigma: float = 1.5
    """Detection threshold per smoothed pixel, in units of the background rms."""
    min_pixels: int = 10
    """Smallest number of connected pixels above the threshold for a detection."""
    deblend: bool = True
    """Split blended sources (photutils ``deblend_sources``)."""
    deblend_levels: int = 32
    """Multi-thresholding levels of the deblending."""
    deblend_contrast: float = 0.005
    """Fraction of a segment's flux a component needs to be split off."""
    deblend_max_area_px: int = 40000
    """Segments larger than this are not deblended (flagged): it bounds photutils' slowest case."""
    deblend_min_area_px: int = 40
    """Segments smaller than this are not deblended (their components would hardly be separable)."""

    def __post_init__(self):
        for name in ("background_box_px", "background_filter_size", "min_pixels", "deblend_levels",
                     "deblend_max_area_px"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ConfigError(f"detection.{name}", value, "expected a positive integer")
        if self.background_box_px % 16 or not 16 <= self.background_box_px <= 512:
            raise ConfigError("detection.background_box_px", self.background_box_px,
                              "expected a multiple of 16 in 16..512")
        if self.background_filter_size % 2 == 0:
            raise ConfigError("detection.background_filter_size", self.background_filter_size, "expected an odd number")
        _check_positive("detection.kernel_fwhm_px", self.kernel_fwhm_px)
        _check_positive("detection.threshold_sigma", self.threshold_sigma)
        if not 0 < self.deblend_contrast < 1:
            raise ConfigError("detection.deblend_contrast", self.deblend_contrast, "expected 0 < contrast < 1")
        if not isinstance(self.deblend, bool):
            raise ConfigError("detection.deblend", self.deblend, "expected true or false")
        if not (isinstance(self.deblend_min_area_px, int) and 0 <= self.deblend_min_area_px):
            raise ConfigError("detection.deblend_min_area_px", self.deblend_min_area_px,
                              "expected a non-negative integer")


BASELINE_MODES = ("none", "sample", "all")


@dataclass(frozen=True)
class RunConfig:
    """Tiling, inference and the classical baseline of ``galsurvey run``."""

    tile_size_px: int = 2048
    """Side of a tile's core, pixels (a multiple of ``detection.background_box_px``)."""
    halo_px: int = 256
    """Margin read around each core, pixels: half a cutout (64) plus the reach of the
    largest segment kept whole and of the background boxes around it."""
    max_sources_per_tile: int = 16384
    """Cutout slots reserved per tile in cutouts.zarr (unused slots take no disk space)."""
    baseline: str = "none"
    """Classical fit for ``none``, a ``sample`` or ``all`` of the objects."""
    baseline_fraction: float = 0.05
    """Fraction of objects fitted with ``baseline: sample``."""
    baseline_seed: int = 0
    """Seed of the baseline sample (a hash of seed and object id, so independent of tiling)."""
    fit_time_limit_s: float = 60.0
    """Wall-time limit of one classical fit; a fit that runs over is stopped (status timed_out, flag 128)."""
    batch_size: int = 256
    """Cutouts per CNN batch."""
    cutout_chunk: int = 16
    """Cutouts per Zarr chunk."""

    def __post_init__(self):
        for name in ("tile_size_px", "halo_px", "max_sources_per_tile", "batch_size", "cutout_chunk"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ConfigError(f"run.{name}", value, "expected a positive integer")
        if not 256 <= self.tile_size_px <= 16384:
            raise ConfigError("run.tile_size_px", self.tile_size_px, "expected 256..16384 pixels")
        if self.halo_px < 64:
            raise ConfigError("run.halo_px", self.halo_px, "expected at least 64 pixels (half a cutout)")
        if self.max_sources_per_tile % self.cutout_chunk:
            raise ConfigError("run.max_sources_per_tile", self.max_sources_per_tile,
                              f"expected a multiple of run.cutout_chunk ({self.cutout_chunk})")
        if self.baseline not in BASELINE_MODES:
            raise ConfigError("run.baseline", self.baseline, f"expected one of {', '.join(BASELINE_MODES)}")
        if not 0 < self.baseline_fraction <= 1:
            raise ConfigError("run.baseline_fraction", self.baseline_fraction, "expected 0 < fraction <= 1")
        _check_positive("run.fit_time_limit_s", self.fit_time_limit_s)


@dataclass(frozen=True)
class ClusterConfig:
    """A batch-system cluster for ``galsurvey run --cluster slurm|pbs`` (dask-jobqueue).

    Each job runs ``processes`` Dask workers sharing ``cores`` and ``memory``.
    """

    jobs: int = 2
    """Number of batch jobs to start."""
    cores: int = 1
    """Cores per job."""
    processes: int = 1
    """Dask worker processes per job."""
    memory: str = "3GB"
    """Memory per job (dask-jobqueue syntax)."""
    walltime: str = "01:00:00"
    """Wall-time limit of each job."""
    queue: str | None = None
    """Partition (SLURM) or queue (PBS); none = the batch system's default."""
    account: str | None = None
    """Account to charge; none = the default."""
    job_extra_directives: tuple[str, ...] = ()
    """Extra ``#SBATCH`` / ``#PBS`` lines, e.g. ``["--constraint=cpu"]``."""
    job_script_prologue: tuple[str, ...] = ()
    """Shell lines run before the worker starts, e.g. ``["source /path/to/venv/bin/activate"]``."""
    local_directory: str | None = None
    """Scratch directory for the workers' spill files; none = the worker's default."""
    scheduler_host: str | None = None
    """Address the scheduler listens on (must be reachable from the compute nodes); none = this host's."""

    def __post_init__(self):
        for name in ("jobs", "cores", "processes"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ConfigError(f"cluster.{name}", value, "expected a positive integer")
        if self.processes > self.cores:
            raise ConfigError("cluster.processes", self.processes, f"expected at most cluster.cores ({self.cores})")
        for name in ("memory", "walltime"):
            if not isinstance(getattr(self, name), str):
                raise ConfigError(f"cluster.{name}", getattr(self, name), "expected a string, e.g. 3GB or 01:00:00")


@dataclass(frozen=True)
class SimulationConfig:
    """Everything a simulation or a survey run needs; one section per stage, as in ``pipelines/*.yaml``."""

    instrument: Instrument = field(default_factory=Instrument)
    noise: NoiseModel = field(default_factory=NoiseModel)
    sersic: SersicPriors = field(default_factory=SersicPriors)
    bulge_disk: BulgeDiskPriors = field(default_factory=BulgeDiskPriors)
    star: StarPriors = field(default_factory=StarPriors)
    mosaic: MosaicConfig = field(default_factory=MosaicConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    run: RunConfig = field(default_factory=RunConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)

    def replace(self, **sections) -> SimulationConfig:
        """A copy with some sections replaced."""
        return dataclasses.replace(self, **sections)

    def to_dict(self) -> dict:
        """Plain nested dict (tuples as lists), as written in YAML."""
        return _plain(dataclasses.asdict(self))


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [_plain(v) for v in obj]
    return obj


def _build_section(cls, section: str, values) -> object:
    if values is None:
        return cls()
    if not isinstance(values, dict):
        raise ConfigError(section, values, "expected a mapping of field: value")
    names = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; known fields: {', '.join(names)}"
            raise ConfigError(f"{section}.{key}", value, f"unknown field{hint}")
        if isinstance(value, list):
            value = tuple(value)
        # YAML writes 2.0 as 2.0 but users write 2; accept ints for float fields.
        default = names[key].default
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(section, values, str(exc)) from None


def config_from_dict(data: dict) -> SimulationConfig:
    """Build a :class:`SimulationConfig` from a nested dict; unknown sections are refused."""
    sections = {f.name: f for f in dataclasses.fields(SimulationConfig)}
    data = data or {}
    if not isinstance(data, dict):
        raise ConfigError("<top level>", data, "expected a mapping of section: fields")
    kwargs = {}
    for key, values in data.items():
        if key not in sections:
            close = difflib.get_close_matches(str(key), sections, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"known sections: {', '.join(sections)}"
            raise ConfigError(key, "...", f"unknown section; {hint}")
        kwargs[key] = _build_section(sections[key].default_factory, key, values)
    return SimulationConfig(**kwargs)


def load_config(path: str | Path | None = None) -> SimulationConfig:
    """Read a pipeline YAML file; ``None`` gives the built-in defaults (CANDELS-Wide F160W).

    Raises
    ------
    InputError
        If the file cannot be read or is not YAML.
    ConfigError
        If a field is unknown or out of range.
    """
    if path is None:
        return SimulationConfig()
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"cannot read config {path}: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"config {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc.field}", exc.value, str(exc).split(": ", 1)[1]) from None


class _Dumper(yaml.SafeDumper):
    """Block-style mappings, flow-style ``[min, max]`` lists."""


_Dumper.add_representer(list, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))


def dump_config(config: SimulationConfig) -> str:
    """YAML text of a configuration; ``load_config`` of it gives the same object back."""
    return yaml.dump(config.to_dict(), Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True)


@dataclass(frozen=True)
class TrainingConfig:
    """Training of a CNN (``galsurvey train``; ``pipelines/train_sersic.yaml``, ``train_bulge_disk.yaml``).

    Stores are stamp-store directories made by ``galsurvey simulate stamps``; relative
    paths are taken from the directory of the YAML file. The ``bulge_disk`` task trains the
    bulge + disk regression on ``train_store`` (bulge-disk stamps) and, on those and the
    ``class_train_stores`` (stars, single Sérsic), a head that classifies each stamp as
    star, sersic or bulge_disk.
    """

    task: str = "sersic"
    """``sersic`` (single-Sérsic parameters) or ``bulge_disk`` (bulge + disk parameters and the class head)."""
    train_store: str = "data/train"
    """Training stamp store (24,000 stamps in the paper's split)."""
    val_store: str = "data/val"
    """Validation stamp store (6,000)."""
    n_train: int = 0
    """Use only the first n_train training stamps (0 = all)."""
    n_val: int = 0
    """Use only the first n_val validation stamps (0 = all)."""
    class_train_stores: tuple[str, ...] = ()
    """Further training stores for the class head only (``bulge_disk`` task): star and sersic stamps."""
    class_val_stores: tuple[str, ...] = ()
    """Their validation stores."""
    n_class_train: int = 0
    """Use only the first n_class_train stamps of each class store (0 = all)."""
    n_class_val: int = 0
    """Use only the first n_class_val stamps of each class validation store (0 = all)."""
    class_loss_weight: float = 1.0
    """Weight of the class head's cross-entropy beside the regression's Gaussian NLL."""
    architecture: str = "galnet"
    """``galnet`` (default) or ``paper`` (Tuccillo et al. 2017)."""
    width: int = 32
    """Channel width of galnet's first stage."""
    stem_stride: int = 4
    """Downsampling of galnet's stem convolution (2 or 4)."""
    optimizer: str = "adamw"
    """``adamw`` or ``sgd`` (with Nesterov momentum 0.9; the paper's choice)."""
    learning_rate: float = 2e-3
    """Peak learning rate of the one-cycle schedule."""
    weight_decay: float = 1e-4
    """Decoupled weight decay."""
    epochs: int = 30
    """Passes over the training set."""
    batch_size: int = 128
    """Stamps per optimizer step."""
    augment: bool = True
    """Random flips and transposes (with the PA transformed to match)."""
    bf16: str = "auto"
    """``auto`` (bf16 autocast where the CPU has AMX/AVX512-BF16), ``on`` or ``off``."""
    threads: int = 0
    """Torch threads (0 = all cores)."""
    seed: int = 0
    """Seed of initialization, shuffling and augmentation."""

    def __post_init__(self):
        if self.task not in ("sersic", "bulge_disk"):
            raise ConfigError("training.task", self.task, "expected sersic or bulge_disk")
        if self.task == "sersic" and (self.class_train_stores or self.class_val_stores):
            raise ConfigError("training.class_train_stores", self.class_train_stores,
                              "only the bulge_disk task has a class head; remove them or set task: bulge_disk")
        if bool(self.class_train_stores) != bool(self.class_val_stores):
            raise ConfigError("training.class_val_stores", self.class_val_stores,
                              "give validation stores for the class head as well as training stores")
        if self.architecture not in ("galnet", "paper"):
            raise ConfigError("training.architecture", self.architecture, "expected galnet or paper")
        if self.optimizer not in ("adamw", "sgd"):
            raise ConfigError("training.optimizer", self.optimizer, "expected adamw or sgd")
        if self.bf16 not in ("auto", "on", "off"):
            raise ConfigError("training.bf16", self.bf16, "expected auto, on or off")
        if self.stem_stride not in (2, 4):
            raise ConfigError("training.stem_stride", self.stem_stride, "expected 2 or 4")
        for name in ("epochs", "batch_size", "width"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"training.{name}", value, "expected a positive integer")
        for name in ("n_train", "n_val", "n_class_train", "n_class_val", "threads", "seed"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 0):
                raise ConfigError(f"training.{name}", value, "expected a non-negative integer")
        _check_positive("training.learning_rate", self.learning_rate)
        _check_positive("training.class_loss_weight", self.class_loss_weight)
        if not (isinstance(self.weight_decay, int | float) and 0 <= self.weight_decay < 1):
            raise ConfigError("training.weight_decay", self.weight_decay, "expected 0 <= weight_decay < 1")
        for name in ("train_store", "val_store"):
            if not isinstance(getattr(self, name), str):
                raise ConfigError(f"training.{name}", getattr(self, name), "expected a path to a stamp store")
        for name in ("class_train_stores", "class_val_stores"):
            if not all(isinstance(v, str) for v in getattr(self, name)):
                raise ConfigError(f"training.{name}", getattr(self, name), "expected a list of stamp-store paths")


def load_training_config(path: str | Path) -> tuple[TrainingConfig, Path]:
    """Read the ``training:`` section of a YAML file; returns it and the file's directory.

    Raises
    ------
    InputError, ConfigError
        As :func:`load_config`.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise InputError(f"cannot read training config {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"training config {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict) or set(data) - {"training"}:
        raise ConfigError(f"{path}", sorted(data) if isinstance(data, dict) else data,
                          "expected a single 'training:' section")
    return _build_section(TrainingConfig, "training", data.get("training")), path.parent
