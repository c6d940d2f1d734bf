"""The inputs of a run: every file and option checked before anything is written (:func:`prepare_inputs`),
and a tile's pixels read from them (:func:`read_tile`)."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import PipelineConfig
from ..conventions import STAMP_SIZE
from ..detect.noise import smoothed_noise_ratio
from ..errors import InputError
from ..io.fits import read_psf_image
from ..io.mosaic import MosaicImage, noise_map_rms, open_mosaic, pixel_scale_arcsec
from ..io.mosaic import zero_point as mosaic_zero_point
from ..nets.cards import ModelCards

__all__ = ["RunInputs", "input_warning", "open_image_and_noise", "prepare_inputs", "read_box", "read_tile"]


@dataclass(frozen=True)
class RunInputs:
    """Everything a tile task needs: checked inputs, configuration and where to write (picklable).

    Attributes
    ----------
    mosaic : MosaicImage
    noise_map : MosaicImage or None
        The weight or rms map, when one was given.
    noise_kind : {"rms", "weight"} or None
    psf : (P, P) float array
        The effective PSF in force, sum 1.
    zero_point : float
        AB magnitude of 1 e-/s.
    pixel_scale_arcsec : float
    exposure_time_s : float or None
        From the mosaic's EXPTIME, for the source Poisson term.
    noise_ratio : float
        The smoothed image's noise over the per-pixel rms, the detection threshold's unit: the configured
        ``detection.smoothed_noise_ratio``, else measured on the mosaic (:mod:`galsurvey.detect.noise`).
    config : PipelineConfig
    model_dir, bd_model_dir : str or None
        The models (None: the shipped ones).
    outdir : pathlib.Path
    provenance : dict
        What run.json and every catalog part record (inputs, configuration, models).
    progress : bool
        Tile tasks print a line every few seconds while their classical fits run.
    """

    mosaic: MosaicImage
    noise_map: MosaicImage | None
    noise_kind: str | None  # "rms" or "weight"
    psf: np.ndarray
    zero_point: float
    pixel_scale_arcsec: float
    exposure_time_s: float | None
    noise_ratio: float
    config: PipelineConfig
    model_dir: str | None
    bd_model_dir: str | None
    outdir: Path
    provenance: dict = field(default_factory=dict)
    progress: bool = False

    @property
    def slots_per_tile(self) -> int:
        """Cutout slots reserved for each tile in cutouts.zarr."""
        return self.config.run.max_sources_per_tile


def _file_identity(path: Path) -> dict:
    st = path.stat()
    return {"path": str(path.resolve()), "bytes": st.st_size, "mtime_ns": st.st_mtime_ns}


def prepare_inputs(mosaic_path, outdir, *, weight=None, rms=None, psf=None, zero_point=None, hdu=None,
                   config: PipelineConfig | None = None, model_dir=None, bd_model_dir=None,
                   force_domain: bool = False) -> RunInputs:
    """Open and check every input of a run; nothing is written.

    Parameters are those of :func:`galsurvey.pipeline.run`.

    Raises
    ------
    InputError
        Naming the file and what is wrong with it.
    """
    config = config or PipelineConfig()
    mosaic, noise_map, kind = open_image_and_noise(mosaic_path, weight=weight, rms=rms, hdu=hdu)
    scale = pixel_scale_arcsec(mosaic)
    zp = mosaic_zero_point(mosaic, zero_point)
    models = ModelCards.load(model_dir, bd_model_dir)  # the cards only: the workers load the networks
    with _naming(mosaic.path):
        models.check_stamps((1, STAMP_SIZE, STAMP_SIZE), scale)
    if psf is not None:
        psf_image = read_psf_image(psf)
    else:
        if not np.isclose(scale, config.instrument.pixel_scale_arcsec, rtol=1e-3):
            raise InputError(f"{mosaic.path} has {scale:.4f}″ pixels but the configured PSF is for "
                             f"{config.instrument.pixel_scale_arcsec}″; give psf", arguments=("psf",))
        from ..sim.psf import build_psf  # the instrument's PSF model (GalSim) only where no PSF file was given

        psf_image = build_psf(config.instrument).image
    with _naming(mosaic.path):
        models.check_domain(psf_image, scale, force=force_domain)
    header = mosaic.fits_header()
    exptime = header.get("EXPTIME")
    exptime = float(exptime) if isinstance(exptime, int | float) and exptime > 0 else None
    det, run_cfg = config.detection, config.run
    box = det.background_box_px
    if run_cfg.tile_size_px % box or run_cfg.halo_px % box:
        raise InputError(f"run.tile_size_px ({run_cfg.tile_size_px}) and run.halo_px ({run_cfg.halo_px}) must be "
                         f"multiples of detection.background_box_px ({box})")
    measured, _ = smoothed_noise_ratio(lambda *box: read_box(mosaic, noise_map, kind, box), (mosaic.ny, mosaic.nx),
                                       det)
    noise_ratio = _noise_ratio(mosaic, measured, det)
    provenance = {
        "galsurvey_version": __version__,
        "input": {"mosaic": {**_file_identity(mosaic.path), "hdu": mosaic.hdu, "nx": mosaic.nx, "ny": mosaic.ny},
                  "noise_map": None if noise_map is None else {**_file_identity(noise_map.path), "kind": kind},
                  "psf": "configured model" if psf is None else _file_identity(Path(psf)),
                  "zero_point": zp, "pixel_scale_arcsec": scale, "exposure_time_s": exptime},
        "detection": {"smoothed_noise_ratio": noise_ratio, "measured": det.smoothed_noise_ratio is None,
                      "threshold_per_pixel_rms": det.threshold_smoothed_sigma * noise_ratio},
        "noise_correlation": models.noise_correlation(measured, det.kernel_fwhm_px),  # measured, even if configured
        **models.provenance(),
        "config": config.to_dict(),
    }
    return RunInputs(mosaic, noise_map, kind, psf_image, zp, scale, exptime, noise_ratio, config,
                     None if model_dir is None else str(model_dir),
                     None if bd_model_dir is None else str(bd_model_dir), Path(outdir), provenance)


def open_image_and_noise(mosaic_path, *, weight=None, rms=None,
                         hdu=None) -> tuple[MosaicImage, MosaicImage | None, str | None]:
    """Open a mosaic and its weight or rms map (at most one), checked to have finite pixels and the same size.

    Returns
    -------
    mosaic, noise_map, kind
        ``noise_map`` and ``kind`` (``"weight"`` or ``"rms"``) None without a map.
    """
    if weight is not None and rms is not None:
        raise InputError("give either weight or rms, not both", arguments=("weight", "rms"))
    mosaic = open_mosaic(mosaic_path, hdu=hdu)
    if not mosaic.has_finite_pixels():
        raise InputError(f"{mosaic.path} HDU {mosaic.hdu} has no finite pixel (all NaN or infinite); "
                         f"check the file or choose another HDU with hdu", arguments=("hdu",))
    if weight is None and rms is None:
        return mosaic, None, None
    kind = "weight" if weight is not None else "rms"
    noise_map = open_mosaic(weight if weight is not None else rms, what=f"{kind} map")
    if (noise_map.nx, noise_map.ny) != (mosaic.nx, mosaic.ny):
        raise InputError(f"{kind} map {noise_map.path} is {noise_map.nx}x{noise_map.ny} pixels but the mosaic "
                         f"{mosaic.path} is {mosaic.nx}x{mosaic.ny}; give the map made for this mosaic")
    return mosaic, noise_map, kind


def _noise_ratio(mosaic: MosaicImage, measured: float, det) -> float:
    """The detection threshold's unit: the configured ratio, else the one measured on the mosaic."""
    if det.smoothed_noise_ratio is not None:
        return det.smoothed_noise_ratio
    if not np.isfinite(measured):
        raise InputError(f"{mosaic.path}: too few source-free pixels to measure the smoothed noise (the detection "
                         f"threshold's unit); set detection.smoothed_noise_ratio (0.41 for CANDELS-like drizzled "
                         f"noise, 0.22 for white noise)")
    return measured


def input_warning(inputs: RunInputs) -> str | None:
    """What a run of ``inputs`` warns of before it starts: noise correlated unlike the models' training noise
    (:func:`galsurvey.nets.domain.noise_correlation`), naming the mosaic; None if nothing."""
    warning = inputs.provenance["noise_correlation"]["warning"]
    return None if warning is None else f"{inputs.mosaic.path}: {warning}"


@contextlib.contextmanager
def _naming(path):
    """An InputError raised inside names ``path`` first (the models' checks do not know the file)."""
    try:
        yield
    except InputError as exc:
        raise InputError(f"{path}: {exc}", arguments=exc.arguments) from None


def read_tile(tile, inputs: RunInputs):
    """Pixels, bad-pixel mask and (when a map was given) rms of a tile's read region.

    Parameters
    ----------
    tile : Tile
        The tile; its ``read_box`` (core + halo) is read.
    inputs : RunInputs
        The run's mosaic and noise map.

    Returns
    -------
    data : (H, W) float array, e-/s
    bad : (H, W) bool array
        Non-finite pixels, and pixels where the noise map has no usable value.
    map_rms : (H, W) float32 array or None
    """
    return read_box(inputs.mosaic, inputs.noise_map, inputs.noise_kind, tile.read_box)


def read_box(mosaic: MosaicImage, noise_map: MosaicImage | None, kind: str | None, box):
    """:func:`read_tile` of the box ``(x0, y0, x1, y1)`` (mosaic pixels)."""
    data = mosaic.read(*box)
    bad = ~np.isfinite(data)
    map_rms = None
    if noise_map is not None:
        map_rms = noise_map_rms(noise_map.read(*box), kind)
        bad |= ~np.isfinite(map_rms)
    return data, bad, map_rms
