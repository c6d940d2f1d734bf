"""A survey mosaic's pixel noise correlation, measured for training models on it (``galsurvey noise-correlation``).

The CNN's uncertainties assume the pixels are correlated as in its training noise; ``run`` and ``measure``
warn where an input's are not (:func:`galsurvey.nets.domain.noise_correlation`). This measures the
correlation rho(dy, dx) on the mosaic's source-free pixels (:func:`galsurvey.detect.noise.pixel_correlation`)
and writes it as a FITS image that ``noise.correlation_file`` takes, so that ``galsurvey simulate`` and
``galsurvey train`` draw noise correlated like the survey's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from astropy.io import fits

from . import __version__
from .config import PipelineConfig
from .detect.noise import expected_ratio, pixel_correlation
from .errors import InputError
from .io.fits import MAX_CORRELATION_RADIUS
from .io.outputs import atomic_output
from .pipeline.inputs import open_image_and_noise, read_box

__all__ = ["NoiseCorrelation", "measure_noise_correlation"]


@dataclass(frozen=True)
class NoiseCorrelation:
    """What :func:`measure_noise_correlation` wrote."""

    path: Path
    correlation: np.ndarray
    """rho(dy, dx), (2 radius + 1) square, 1 at the centre."""
    smoothed_noise_ratio: float
    """How much of the rms the detection's smoothing leaves on such noise (:mod:`galsurvey.detect.noise`)."""
    n_windows: int


def measure_noise_correlation(mosaic_path, out_path, *, weight=None, rms=None, hdu=None, radius: int = 3,
                              config: PipelineConfig | None = None, overwrite: bool = False) -> NoiseCorrelation:
    """Measure a mosaic's pixel noise correlation and write it to ``out_path`` (FITS).

    Parameters
    ----------
    mosaic_path : path-like
        The mosaic (e-/s or any unit: the correlation does not depend on the scale).
    out_path : path-like
        The FITS image to write (only once complete).
    weight, rms : path-like, optional
        Its weight or rms map (at most one); without, the background rms measured on the mosaic.
    hdu : int or str, optional
        The mosaic's HDU (default: the first 2-D image).
    radius : int
        Largest lag, pixels (1 to :data:`~galsurvey.io.fits.MAX_CORRELATION_RADIUS`; 3, as galsurvey's own
        noise model).
    config : PipelineConfig, optional
        Its detection section: background, smoothing and source masking (default: built-in).
    overwrite : bool
        Replace an existing ``out_path``.

    Raises
    ------
    InputError
        A file that cannot be used, a radius out of range, or a mosaic with too few source-free pixels.
    """
    config = config or PipelineConfig()
    if not (isinstance(radius, int) and 1 <= radius <= MAX_CORRELATION_RADIUS):
        raise InputError(f"radius {radius!r}: expected 1..{MAX_CORRELATION_RADIUS} pixels", arguments=("radius",))
    mosaic, noise_map, kind = open_image_and_noise(mosaic_path, weight=weight, rms=rms, hdu=hdu)
    with atomic_output(out_path, overwrite=overwrite) as tmp:  # claims the output before the work
        rho, n_windows = pixel_correlation(lambda *box: read_box(mosaic, noise_map, kind, box),
                                           (mosaic.ny, mosaic.nx), config.detection, radius)
        if not n_windows:
            raise InputError(f"{mosaic.path}: too few source-free pixels to measure the noise's correlation on; "
                             f"give a mosaic with more blank sky (or its weight or rms map)")
        ratio = expected_ratio(rho, config.detection.kernel_fwhm_px)
        header = fits.Header()
        header["GSRADIUS"] = (radius, "largest pixel lag")
        header["SMRATIO"] = (round(ratio, 5), "rms left by the detection's smoothing, of 1")
        header["NWINDOWS"] = (n_windows, "windows of the mosaic measured")
        header["GSVERS"] = (__version__, "galsurvey version")
        header["HISTORY"] = f"galsurvey noise-correlation of {Path(mosaic.path).name}"
        fits.PrimaryHDU(rho.astype(np.float64), header=header).writeto(tmp)
    return NoiseCorrelation(Path(out_path), rho, ratio, n_windows)
