"""The survey run: detection, tiling and baseline of ``galsurvey run``, its cluster, and the whole
pipeline's configuration (:class:`PipelineConfig`, one section per stage, as in ``pipelines/*.yaml``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from ..errors import ConfigError
from .checks import check_positive
from .instrument import Instrument, NoiseModel
from .simulation import BulgeDiskPriors, ConditionsConfig, MosaicConfig, SersicPriors, StarPriors

__all__ = ["BASELINE_MODES", "BULGE_DISK_CHOICES", "ClusterConfig", "DetectionConfig", "PipelineConfig", "RunConfig"]

@dataclass(frozen=True)
class DetectionConfig:
    """Source detection of ``galsurvey run`` (photutils), per tile.

    The background and its rms are estimated in boxes of ``background_box_px`` aligned to
    the mosaic's pixel grid (so every tile sees the same values where they overlap), median
    filtered and interpolated bilinearly; an rms or weight map, when given, replaces the rms.
    The threshold is in units of the smoothed image's noise, which depends on how the noise is
    correlated: :mod:`galsurvey.detect.noise` measures it once per mosaic.
    """

    background_box_px: int = 128
    """Side of the background boxes, pixels (the tile size and halo are multiples of it)."""
    background_filter_size: int = 3
    """Median filter over the box grid, boxes (odd)."""
    kernel_fwhm_px: float = 3.0
    """FWHM of the Gaussian that smooths the image before thresholding, pixels (the PSF's is 3.0)."""
    threshold_smoothed_sigma: float = 3.66
    """Detection threshold per smoothed pixel, in units of the smoothed image's noise (3.66: the threshold of
    1.5 times the per-pixel rms used until 2026-12-23, on CANDELS-like noise, where smoothing leaves 0.41 of it)."""
    smoothed_noise_ratio: float | None = None
    """The smoothed image's noise over the per-pixel noise, a property of how the noise is correlated; None:
    measured on the mosaic's source-free pixels (:func:`galsurvey.detect.noise.smoothed_noise_ratio`). The
    threshold is ``threshold_smoothed_sigma`` times this ratio times the per-pixel rms in use (the rms or weight
    map, else the background rms), so it follows the map's scale. 1, with a ``threshold_smoothed_sigma`` of 1.5,
    thresholds at 1.5 times the per-pixel rms, as SExtractor's DETECT_THRESH 1.5 with filtering (and galsurvey
    until 2026-12-23) do."""
    min_pixels: int = 10
    """Smallest number of connected pixels above the threshold for a detection."""
    deblend: bool = True
    """Split blended sources (photutils' multi-threshold algorithm: :func:`galsurvey.detect.deblend.deblend`)."""
    deblend_levels: int = 32
    """Multi-thresholding levels of the deblending."""
    deblend_contrast: float = 0.005
    """Fraction of a segment's flux a component needs to be split off."""
    deblend_max_area_px: int = 40000
    """Segments larger than this are not deblended (flagged): it bounds the deblender's slowest case."""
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
        check_positive("detection.kernel_fwhm_px", self.kernel_fwhm_px)
        check_positive("detection.threshold_smoothed_sigma", self.threshold_smoothed_sigma)
        if self.smoothed_noise_ratio is not None:
            check_positive("detection.smoothed_noise_ratio", self.smoothed_noise_ratio)
            if self.smoothed_noise_ratio > 1:
                raise ConfigError("detection.smoothed_noise_ratio", self.smoothed_noise_ratio,
                                  "expected a ratio <= 1 (smoothing leaves at most all of the noise: 0.41 for "
                                  "CANDELS-like drizzled noise, 0.22 for white noise); the threshold is "
                                  "threshold_smoothed_sigma")
        if not 0 < self.deblend_contrast < 1:
            raise ConfigError("detection.deblend_contrast", self.deblend_contrast, "expected 0 < contrast < 1")
        if not isinstance(self.deblend, bool):
            raise ConfigError("detection.deblend", self.deblend, "expected true or false")
        if not (isinstance(self.deblend_min_area_px, int) and 0 <= self.deblend_min_area_px):
            raise ConfigError("detection.deblend_min_area_px", self.deblend_min_area_px,
                              "expected a non-negative integer")


BASELINE_MODES = ("none", "sample", "all")
#: Which refined galaxies are also refined with a bulge + disk model (``run.refine_bulge_disk``).
BULGE_DISK_CHOICES = ("classified", "all", "none")
#: Pixels about a pipeline cutout's masked neighbours that the refined fits also leave out
#: (``run.refine_neighbour_margin_px``, ``galsurvey measure --neighbour-margin``; docs/refine.md).
NEIGHBOUR_MARGIN_PX = 8.0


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
    """Fraction of the objects in the measurement range (``mag_kron`` within ``sersic.mag_range`` ± 0.5, no
    RANGE flag) fitted with ``baseline: sample``."""
    baseline_seed: int = 0
    """Seed of the baseline sample (a hash of seed and object id, so independent of tiling)."""
    fit_time_limit_s: float = 60.0
    """Wall-time limit of one classical fit; a fit that runs over is stopped (status timed_out, flag 128)."""
    batch_size: int = 256
    """Cutouts per CNN batch."""
    cutout_chunk: int = 16
    """Cutouts per Zarr chunk."""
    refine: bool = True
    """Refine the single-Sérsic CNN answer of each galaxy in the measurement range (``mag_kron`` within
    ``sersic.mag_range`` ± 0.5) by a batched model fit started from it (the ``ref_*`` columns, docs/refine.md);
    off (``false``), and for the other sources: those columns are null."""
    refine_prior: bool = True
    """The refinement uses the CNN's estimate and σ as a Gaussian prior (false: as the start only)."""
    refine_bulge_disk: str = "classified"
    """Which of the refined galaxies are also refined with a bulge + disk model (the ``ref_`` bulge + disk
    columns): ``classified`` (those the CNN classifies ``bulge_disk``), ``all`` or ``none``."""
    refine_neighbour_margin_px: float = NEIGHBOUR_MARGIN_PX
    """Pixels about each cutout's masked neighbours that the refined fits also leave out (a neighbour's light
    reaches beyond its segment; 0: the masks as they are)."""
    hats: bool = True
    """Also write the catalog as HATS (``OUTDIR/catalog.hats``) when the optional ``galsurvey[hats]`` libraries
    are installed (without them, nothing happens)."""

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
        check_positive("run.fit_time_limit_s", self.fit_time_limit_s)
        for name in ("refine", "refine_prior", "hats"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"run.{name}", getattr(self, name), "expected true or false")
        if self.refine_bulge_disk not in BULGE_DISK_CHOICES:
            raise ConfigError("run.refine_bulge_disk", self.refine_bulge_disk,
                              f"expected one of {', '.join(BULGE_DISK_CHOICES)}")
        if not (isinstance(self.refine_neighbour_margin_px, int | float) and not isinstance(
                self.refine_neighbour_margin_px, bool) and 0 <= self.refine_neighbour_margin_px <= 32):
            raise ConfigError("run.refine_neighbour_margin_px", self.refine_neighbour_margin_px,
                              "expected a distance of 0..32 pixels")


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
class PipelineConfig:
    """Everything a simulation or a survey run needs; one section per stage, as in ``pipelines/*.yaml``."""

    instrument: Instrument = field(default_factory=Instrument)
    noise: NoiseModel = field(default_factory=NoiseModel)
    sersic: SersicPriors = field(default_factory=SersicPriors)
    bulge_disk: BulgeDiskPriors = field(default_factory=BulgeDiskPriors)
    star: StarPriors = field(default_factory=StarPriors)
    mosaic: MosaicConfig = field(default_factory=MosaicConfig)
    conditions: ConditionsConfig = field(default_factory=ConditionsConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    run: RunConfig = field(default_factory=RunConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)

    def replace(self, **sections) -> PipelineConfig:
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


