"""Simulated stamp sets: N galaxies, one per 128×128 stamp, with their exact truth.

``simulate_stamps`` draws every parameter up front from one seed, renders the stamps in
parallel Dask tasks (one task per Zarr chunk, each writing only its own chunk) and writes
the truth table last. Noise is seeded per stamp, so the result does not depend on the
number of workers or on the chunking.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import dask
import numpy as np

from .. import __version__
from ..cluster import local_workers
from ..config import PipelineConfig
from ..conventions import STAMP_CENTER, STAMP_SIZE, bulge_disk_total_re, mag_to_flux
from ..errors import InputError
from ..io.outputs import atomic_output
from ..io.stamps import PSF_NAME, TRUTH_NAME, create_stamp_store, is_stamp_store, write_stamps
from ..io.tables import Column, write_table
from ..parallel import compute
from .noise import add_source_poisson, correlation_function, noise_field
from .priors import draw_bulge_disk, draw_sersic, draw_star
from .profiles import bulge_disk_profile, sersic_profile
from .psf import build_psf

__all__ = ["MODELS", "StampSimulation", "render_stamp", "simulate_stamps", "truth_schema"]

MODELS = ("sersic", "bulge-disk", "star")

_COMMON = [
    Column("stamp_index", "", "index of the stamp along the images axis"),
    Column("model", "", "model rendered: sersic, bulge-disk or star"),
    Column("mag", "mag(AB)", "total (untruncated) model magnitude"),
    Column("flux", "electron/s", "total model flux"),
]
_POSITION = [
    Column("x", "pixel", "centre column in the stamp, 0-based (nominal centre 64)"),
    Column("y", "pixel", "centre row in the stamp, 0-based (nominal centre 64)"),
    Column("background_rms", "electron/s", "per-pixel rms of the background noise"),
]
_SERSIC = [
    Column("re", "arcsec", "semi-major-axis half-light radius"),
    Column("n", "", "Sérsic index"),
    Column("q", "", "axis ratio b/a"),
    Column("pa", "deg", "position angle, counter-clockwise from +y, [0, 180)"),
]


def _component(prefix: str, what: str) -> list[Column]:
    return [
        Column(f"{prefix}_mag", "mag(AB)", f"{what} magnitude (inf when its flux is 0)"),
        Column(f"{prefix}_re", "arcsec", f"{what} semi-major-axis half-light radius"),
        Column(f"{prefix}_n", "", f"{what} Sérsic index"),
        Column(f"{prefix}_q", "", f"{what} axis ratio b/a"),
        Column(f"{prefix}_pa", "deg", f"{what} position angle from +y, [0, 180)"),
    ]


def truth_schema(model: str) -> list[Column]:
    """Columns of the truth table of a stamp set of ``model``.

    Parameters
    ----------
    model : {"sersic", "bulge-disk", "star"}
        The stamp set's model; any other value gives the bulge + disk columns.

    Returns
    -------
    list of Column
    """
    if model == "sersic":
        return _COMMON + _SERSIC + _POSITION
    if model == "star":
        return _COMMON + _POSITION
    return (_COMMON
            + [Column("bt", "", "bulge-to-total flux ratio"),
               Column("total_re", "arcsec",
                      "semi-major half-light radius of the summed light, in ellipses of the disk's q and PA")]
            + _component("bulge", "bulge") + _component("disk", "disk") + _POSITION)


@dataclass(frozen=True)
class StampSimulation:
    """What :func:`simulate_stamps` made: the store directory, its size and noise level."""

    path: Path
    n_stamps: int
    model: str
    seed: int
    background_rms: float


def _profile(model: str, p: dict, zero_point: float):
    import galsim

    if model == "star":
        return galsim.DeltaFunction(flux=float(mag_to_flux(p["mag"], zero_point)))
    if model == "sersic":
        return sersic_profile(mag=p["mag"], re_arcsec=p["re"], n=p["n"], q=p["q"], pa_deg=p["pa"],
                              zero_point=zero_point)
    return bulge_disk_profile(p, zero_point)


def render_stamp(model: str, params: dict, config: PipelineConfig, rng: np.random.Generator | None,
                 size: int = STAMP_SIZE) -> np.ndarray:
    """One stamp (size, size) float64, e-/s: the PSF-convolved model, plus noise if ``rng``.

    The model centre is at pixel ``(STAMP_CENTER + dx, STAMP_CENTER + dy)`` (0-based).

    Parameters
    ----------
    model : {"sersic", "bulge-disk", "star"}
    params : dict of float
        One object's values of the keys of :func:`~galsurvey.sim.priors.draw_sersic`, ``draw_bulge_disk`` or
        ``draw_star`` for ``model``, including the centre offsets ``dx, dy`` (pixels).
    config : PipelineConfig
        Instrument (pixel scale, zero point, PSF) and noise.
    rng : numpy.random.Generator or None
        Source of the source Poisson and background noise (None: the noiseless model).
    size : int
        Stamp side, pixels.
    """
    import galsim

    inst = config.instrument
    psf = build_psf(inst)
    galaxy = galsim.Convolve(_profile(model, params, inst.zero_point), psf.profile)
    # GalSim puts an even image's true centre on a pixel corner (63.5 for 128 px, 0-based).
    offset = (STAMP_CENTER - (size - 1) / 2 + params["dx"], STAMP_CENTER - (size - 1) / 2 + params["dy"])
    image = galaxy.drawImage(nx=size, ny=size, scale=inst.pixel_scale_arcsec, method=psf.draw_method,
                             offset=offset).array.astype(np.float64)
    if rng is None:
        return image
    image = add_source_poisson(image, config.noise.exposure_time_s, rng)
    return image + noise_field(config.noise, inst).draw(image.shape, rng)


def _stamp_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([seed, 1, index])


def _render_chunk(directory: str, start: int, model: str, params: dict, config: PipelineConfig,
                  seed: int) -> None:
    n = len(params["mag"])
    images = np.empty((n, STAMP_SIZE, STAMP_SIZE), dtype=np.float32)
    for i in range(n):
        p = {k: v[i] for k, v in params.items()}
        images[i] = render_stamp(model, p, config, _stamp_rng(seed, start + i))
    write_stamps(directory, start, images)


def draw_parameters(model: str, n: int, seed: int, config: PipelineConfig) -> dict[str, np.ndarray]:
    """All parameters of a stamp set, from its seed alone."""
    rng = np.random.default_rng([seed, 0])
    if model == "sersic":
        return draw_sersic(config.sersic, n, rng)
    if model == "star":
        return draw_star(config.star, n, rng)
    params = draw_bulge_disk(config.bulge_disk, n, rng)
    params["total_re"] = np.array([bulge_disk_total_re({k: v[i] for k, v in params.items()}) for i in range(n)])
    return params


def simulate_stamps(out: str | os.PathLike, n: int, seed: int, *, model: str = "sersic",
                    config: PipelineConfig | None = None, workers: int | None = None, chunk: int = 64,
                    overwrite: bool = False, progress: bool = True) -> StampSimulation:
    """Simulate ``n`` stamps into the stamp store directory ``out``.

    Parameters
    ----------
    out : path
        Directory to create (``stamps.zarr``, ``truth.parquet``, ``psf.fits`` inside).
    n : int
        Number of stamps, >= 1.
    seed : int
        Seed of everything random; the same seed gives the same store.
    model : {"sersic", "bulge-disk", "star"}
    config : PipelineConfig, optional
        Instrument, noise and priors; default CANDELS-Wide F160W.
    workers : int, optional
        Processes to render in (default: all cores).
    chunk : int
        Stamps per Zarr chunk and per Dask task.
    overwrite : bool
        Replace an existing ``out``.
    progress : bool
        Show progress on stderr (a bar on a terminal, lines in a log).

    Raises
    ------
    InputError
        For a bad ``n``, ``seed``, ``model`` or an unusable PSF file.
    OutputExistsError
        If ``out`` exists and ``overwrite`` is False.
    """
    from astropy.io import fits

    config = config or PipelineConfig()
    if not isinstance(n, int) or n < 1:
        raise InputError(f"n must be a positive number of stamps, got {n}", arguments=("n",))
    if not isinstance(seed, int) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed}", arguments=("seed",))
    if model not in MODELS:
        raise InputError(f"model must be one of {', '.join(MODELS)}, got {model!r}", arguments=("model",))
    if not 1 <= chunk <= 4096:
        raise InputError(f"chunk must be 1..4096 stamps, got {chunk}")
    workers = local_workers(workers)
    psf = build_psf(config.instrument)  # validates a user PSF before any work
    rms = noise_field(config.noise, config.instrument).sigma
    params = draw_parameters(model, n, seed, config)

    with atomic_output(out, overwrite=overwrite, directory=True, replaceable=is_stamp_store) as tmp:
        inst = config.instrument
        attrs = {
            "galsurvey_version": __version__,
            "model": model,
            "n_stamps": n,
            "seed": seed,
            "stamp_size": STAMP_SIZE,
            "stamp_center": STAMP_CENTER,
            "unit": "electron/s",
            "instrument": {"name": inst.name, "pixel_scale_arcsec": inst.pixel_scale_arcsec,
                           "zero_point_ab": inst.zero_point, "psf_source": psf.source,
                           "psf_fwhm_arcsec": psf.fwhm_arcsec},
            "noise": {"background_rms": rms, "exposure_time_s": config.noise.exposure_time_s,
                      "depth_5sigma_ab": config.noise.depth_5sigma_ab, "correlated": config.noise.correlated,
                      "correlation_radius_px": config.noise.correlation_radius_px,
                      "correlation": correlation_function(config.noise).tolist()},
            "config": config.to_dict(),
            "truth": TRUTH_NAME,
        }
        create_stamp_store(tmp, n_stamps=n, stamp_size=STAMP_SIZE, chunk=chunk, psf=psf.image, attrs=attrs)
        fits.PrimaryHDU(psf.image.astype(np.float32)).writeto(tmp / PSF_NAME)
        tasks = [
            dask.delayed(_render_chunk)(str(tmp), start, model,
                                        {k: v[start:start + chunk] for k, v in params.items()}, config, seed)
            for start in range(0, n, chunk)
        ]
        compute(tasks, workers, progress, "simulate stamps")
        truth = {"stamp_index": np.arange(n), "model": np.full(n, model),
                 **{k: v for k, v in params.items() if k not in ("dx", "dy")},
                 "flux": mag_to_flux(params["mag"], inst.zero_point),
                 "x": STAMP_CENTER + params["dx"], "y": STAMP_CENTER + params["dy"],
                 "background_rms": np.full(n, rms)}
        write_table(truth, tmp / TRUTH_NAME, schema=truth_schema(model),
                    metadata={"galsurvey_version": __version__, "model": model, "seed": seed, "n_stamps": n})
    return StampSimulation(Path(out), n, model, seed, rms)
