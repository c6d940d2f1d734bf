"""Simulated CANDELS-like mosaics, rendered and written block by block.

The object list (positions, types, parameters) is drawn up front from the seed. The
mosaic is cut into square blocks; one Dask task per block renders every object whose box
touches the block, adds noise, and writes the block into the FITS file in place. No process
ever holds more than a block, so a mosaic larger than memory can be made.

The background noise is seamless across blocks: it is white noise defined on a fixed grid
of cells (each seeded from the seed and its cell index) convolved with the correlation
kernel, and each block convolves its own pixels plus a margin.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path

import dask
import numpy as np
from astropy.io import fits

from .. import __version__
from ..cluster import local_workers
from ..config import PipelineConfig
from ..conventions import bulge_disk_total_re, mag_to_flux
from ..errors import InputError
from ..io.fits import MosaicWriter, mosaic_wcs, wcs_header
from ..io.outputs import atomic_output
from ..io.tables import Column, write_table
from ..parallel import compute
from .noise import NoiseField, add_source_poisson, noise_field
from .priors import draw_bulge_disk, log_uniform, n_values
from .profiles import bulge_disk_profile, sersic_profile
from .psf import build_psf
from .stamps import _component

__all__ = ["MosaicSimulation", "draw_objects", "mosaic_truth_schema", "simulate_mosaic"]

#: Side of the cells the white noise is seeded on, pixels.
NOISE_CELL = 128
#: Largest mosaic side we accept, pixels.
MAX_SIDE = 200_000


def mosaic_truth_schema() -> list[Column]:
    """Columns of a mosaic's truth catalog."""
    return [
        Column("object_id", "", "object number, 0-based, in drawing order"),
        Column("type", "", "sersic, bulge_disk or star"),
        Column("population", "", "main (measurement-range priors), faint (below it) or star"),
        Column("x", "pixel", "centre column in the mosaic, 0-based"),
        Column("y", "pixel", "centre row in the mosaic, 0-based"),
        Column("ra", "deg", "right ascension of the centre (ICRS)"),
        Column("dec", "deg", "declination of the centre (ICRS)"),
        Column("mag", "mag(AB)", "total (untruncated) magnitude"),
        Column("flux", "electron/s", "total flux"),
        Column("re", "arcsec", "semi-major half-light radius (total_re for bulge_disk; null for stars)"),
        Column("n", "", "Sérsic index (null for bulge_disk and stars)"),
        Column("q", "", "axis ratio b/a (the disk's for bulge_disk; null for stars)"),
        Column("pa", "deg", "position angle from +y (the disk's for bulge_disk; null for stars)"),
        Column("bt", "", "bulge-to-total flux ratio (bulge_disk only)"),
        *_component("bulge", "bulge (bulge_disk only)"),
        *_component("disk", "disk (bulge_disk only)"),
        Column("render_radius", "pixel", "half-size of the box the object was rendered in"),
    ]


@dataclass(frozen=True)
class MosaicSimulation:
    """What :func:`simulate_mosaic` made."""

    path: Path
    truth_path: Path
    noise_map_path: Path | None
    nx: int
    ny: int
    n_objects: int
    background_rms: float


def _poisson_count(rng, density, area):
    return int(rng.poisson(density * area))


def draw_objects(nx: int, ny: int, seed: int, config: PipelineConfig) -> dict[str, np.ndarray]:
    """The objects of a mosaic: a dict of equal-length arrays with the truth-schema columns.

    Missing values are NaN. Positions are uniform over the mosaic.

    Parameters
    ----------
    nx, ny : int
        Mosaic size, pixels.
    seed : int
        Simulation seed; the same seed and config give the same objects.
    config : PipelineConfig
        Instrument, priors (sersic, bulge_disk) and mosaic densities.

    Returns
    -------
    dict of (M,) arrays
        The columns of :func:`mosaic_truth_schema` (``x, y`` 0-based pixels, ``re`` semi-major arcsec, ``pa``
        degrees from +y).
    """
    rng = np.random.default_rng([seed, 0])
    inst, mos, ser = config.instrument, config.mosaic, config.sersic
    area = nx * ny * inst.pixel_scale_arcsec**2 / 3600.0
    n_main = _poisson_count(rng, mos.galaxy_density_per_arcmin2, area)
    n_faint = _poisson_count(rng, mos.faint_density_per_arcmin2, area)
    n_star = _poisson_count(rng, mos.star_density_per_arcmin2, area)
    n_total = n_main + n_faint + n_star
    cols = {c.name: np.full(n_total, np.nan) for c in mosaic_truth_schema()}
    cols["object_id"] = np.arange(n_total, dtype=np.int64)
    population = np.array(["main"] * n_main + ["faint"] * n_faint + ["star"] * n_star, dtype=object)
    cols["population"] = population
    cols["x"] = rng.uniform(-0.5, nx - 0.5, n_total)
    cols["y"] = rng.uniform(-0.5, ny - 0.5, n_total)

    # Main and faint galaxies: single Sérsic, except a fraction of the main ones.
    n_gal = n_main + n_faint
    mag = np.concatenate([rng.uniform(*ser.mag_range, n_main), rng.uniform(*mos.faint_mag_range, n_faint)])
    re = np.concatenate([log_uniform(rng, *ser.re_range_arcsec, n_main),
                         log_uniform(rng, *mos.faint_re_range_arcsec, n_faint)])
    cols["mag"][:n_gal] = mag
    cols["re"][:n_gal] = re
    cols["n"][:n_gal] = n_values(rng, ser.n_range, ser.n_grid_size, n_gal)
    cols["q"][:n_gal] = rng.uniform(*ser.q_range, n_gal)
    cols["pa"][:n_gal] = rng.uniform(*ser.pa_range_deg, n_gal)
    cols["mag"][n_gal:] = rng.uniform(*mos.star_mag_range, n_star)
    types = np.array(["sersic"] * n_gal + ["star"] * n_star, dtype=object)

    is_bd = np.zeros(n_total, bool)
    is_bd[:n_main] = rng.uniform(size=n_main) < mos.bulge_disk_fraction
    bd_index = np.flatnonzero(is_bd)
    if len(bd_index):
        bd = draw_bulge_disk(config.bulge_disk, len(bd_index), rng)
        for key, values in bd.items():
            if key in cols and key not in ("mag",):
                cols[key][bd_index] = values
        cols["mag"][bd_index] = bd["mag"]
        cols["q"][bd_index] = bd["disk_q"]
        cols["pa"][bd_index] = bd["disk_pa"]
        cols["n"][bd_index] = np.nan
        cols["re"][bd_index] = [bulge_disk_total_re({k: v[i] for k, v in bd.items()}) for i in range(len(bd_index))]
        types[bd_index] = "bulge_disk"
    cols["type"] = types
    cols["flux"] = mag_to_flux(cols["mag"], inst.zero_point)
    cols["render_radius"] = _render_radius(cols, types, config)
    wcs = mosaic_wcs(nx, ny, ra_deg=mos.ra_center_deg, dec_deg=mos.dec_center_deg,
                     pixel_scale_arcsec=inst.pixel_scale_arcsec)
    cols["ra"], cols["dec"] = wcs.pixel_to_world_values(cols["x"], cols["y"])
    return cols


def _render_radius(cols, types, config) -> np.ndarray:
    """Half-size (pixels) of each object's render box: many Re for high n, plus the PSF."""
    scale = config.instrument.pixel_scale_arcsec
    psf_radius = config.instrument.psf_size_px // 2
    re_px = np.nan_to_num(np.fmax(cols["re"], np.fmax(cols["bulge_re"], cols["disk_re"]))) / scale
    n = np.nan_to_num(np.fmax(cols["n"], cols["bulge_n"]), nan=1.0)
    radius = np.ceil((4.0 + 2.0 * n) * re_px) + psf_radius
    radius[types == "star"] = psf_radius
    return np.clip(radius, 8, config.mosaic.max_render_radius_px).astype(np.int64)


def _object_profile(obj: dict, config: PipelineConfig):
    zp = config.instrument.zero_point
    if obj["type"] == "sersic":
        return sersic_profile(mag=obj["mag"], re_arcsec=obj["re"], n=obj["n"], q=obj["q"], pa_deg=obj["pa"],
                              zero_point=zp)
    if obj["type"] == "bulge_disk":
        return bulge_disk_profile(obj, zp)
    return None  # a star: the PSF itself


def _white_noise(seed: int, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """Unit white noise of mosaic pixels [y0, y1) x [x0, x1), from the fixed seeded cell grid."""
    out = np.empty((y1 - y0, x1 - x0))
    for cy in range(y0 // NOISE_CELL, -(-y1 // NOISE_CELL)):
        for cx in range(x0 // NOISE_CELL, -(-x1 // NOISE_CELL)):
            # Cells may lie just outside the mosaic (for the margin); shift indices to be >= 0.
            cell = np.random.default_rng([seed, 2, cy + 1, cx + 1]).standard_normal((NOISE_CELL, NOISE_CELL))
            ys, xs = cy * NOISE_CELL, cx * NOISE_CELL
            a0, a1 = max(y0, ys), min(y1, ys + NOISE_CELL)
            b0, b1 = max(x0, xs), min(x1, xs + NOISE_CELL)
            out[a0 - y0:a1 - y0, b0 - x0:b1 - x0] = cell[a0 - ys:a1 - ys, b0 - xs:b1 - xs]
    return out


def _render_block(writer: MosaicWriter, x0: int, y0: int, x1: int, y1: int, objects: dict,
                  config: PipelineConfig, noise: NoiseField, seed: int) -> None:
    import galsim

    inst = config.instrument
    psf = build_psf(inst)
    # GalSim bounds are 1-based and inclusive: mosaic pixel x (0-based) is GalSim x + 1.
    block = galsim.ImageD(galsim.BoundsI(x0 + 1, x1, y0 + 1, y1), scale=inst.pixel_scale_arcsec)
    for i in range(len(objects["x"])):
        obj = {k: v[i] for k, v in objects.items()}
        galaxy = _object_profile(obj, config)
        profile = psf.profile.withFlux(obj["flux"]) if galaxy is None else galsim.Convolve(galaxy, psf.profile)
        r = int(obj["render_radius"])
        stamp = profile.drawImage(nx=2 * r + 1, ny=2 * r + 1, scale=inst.pixel_scale_arcsec,
                                  center=galsim.PositionD(obj["x"] + 1.0, obj["y"] + 1.0),
                                  method=psf.draw_method)
        overlap = stamp.bounds & block.bounds
        if overlap.isDefined():
            block[overlap] += stamp[overlap]
    model = block.array
    # Source Poisson noise, seeded per noise cell (blocks are whole cells): independent of the block size.
    image = np.empty_like(model)
    for cy in range(y0 // NOISE_CELL, -(-y1 // NOISE_CELL)):
        for cx in range(x0 // NOISE_CELL, -(-x1 // NOISE_CELL)):
            ys = slice(cy * NOISE_CELL - y0, min((cy + 1) * NOISE_CELL, y1) - y0)
            xs = slice(cx * NOISE_CELL - x0, min((cx + 1) * NOISE_CELL, x1) - x0)
            rng = np.random.default_rng([seed, 3, cy, cx])
            image[ys, xs] = add_source_poisson(model[ys, xs], config.noise.exposure_time_s, rng)
    m = noise.margin
    image += noise.from_white(_white_noise(seed, x0 - m, y0 - m, x1 + m, y1 + m))
    writer.write(image.astype(np.float32), x0, y0)


def _blocks(nx: int, ny: int, size: int):
    for y0 in range(0, ny, size):
        for x0 in range(0, nx, size):
            yield x0, y0, min(x0 + size, nx), min(y0 + size, ny)


def _header(config: PipelineConfig, nx: int, ny: int, seed: int, rms: float) -> fits.Header:
    inst, mos = config.instrument, config.mosaic
    header = wcs_header(mosaic_wcs(nx, ny, ra_deg=mos.ra_center_deg, dec_deg=mos.dec_center_deg,
                                   pixel_scale_arcsec=inst.pixel_scale_arcsec))
    header["BUNIT"] = ("ELECTRONS/S", "pixel unit")
    header["PHOTZP"] = (inst.zero_point, "AB mag of 1 e-/s")
    header["PIXSCALE"] = (inst.pixel_scale_arcsec, "arcsec/pixel")
    header["EXPTIME"] = (config.noise.exposure_time_s, "effective exposure time (s) of the source noise")
    header["BKGRMS"] = (rms, "per-pixel rms of the background noise, e-/s")
    header["INSTRUME"] = (inst.name[:68], "simulated instrument")
    header["ORIGIN"] = (f"galsurvey {__version__}", "simulated with galsurvey simulate mosaic")
    header["SIMSEED"] = (seed, "galsurvey simulation seed")
    return header


def _sibling(path: Path, suffix: str) -> Path:
    stem = path.name[:-len(".fits")] if path.name.endswith(".fits") else path.stem
    return path.with_name(f"{stem}{suffix}")


def simulate_mosaic(out: str | os.PathLike, nx: int, ny: int, seed: int, *, config: PipelineConfig | None = None,
                    noise_map: str | None = None, workers: int | None = None, overwrite: bool = False,
                    progress: bool = True) -> MosaicSimulation:
    """Simulate a CANDELS-like mosaic ``out`` (FITS) and its truth catalog.

    Writes ``out`` (float32 e-/s, TAN WCS north up east left, BUNIT, PHOTZP), the truth
    catalog ``<stem>_truth.parquet`` beside it and, with ``noise_map`` ``"rms"`` or
    ``"weight"``, ``<stem>_rms.fits`` or ``<stem>_wht.fits`` (inverse variance).

    Parameters
    ----------
    out : path-like
        The FITS mosaic to write.
    nx, ny : int
        Mosaic size, pixels, each in 64..200000.
    seed : int
        Seed of everything random (>= 0); the same seed gives the same mosaic.
    config : PipelineConfig, optional
        Instrument, noise, priors and mosaic layout (default: CANDELS-Wide F160W).
    noise_map : {None, "rms", "weight"}
        Also write a constant rms (e-/s) or weight (inverse variance) map.
    workers : int, optional
        Processes to render in (default: all cores).
    overwrite : bool
        Replace existing outputs.
    progress : bool
        Show progress on stderr (a bar on a terminal, lines in a log).

    Returns
    -------
    MosaicSimulation

    Raises
    ------
    InputError
        For sizes, seeds or options out of range.
    OutputExistsError
        If an output exists and ``overwrite`` is False.
    """
    config = config or PipelineConfig()
    out = Path(out)
    for name, side in (("nx", nx), ("ny", ny)):
        if not isinstance(side, int) or not 64 <= side <= MAX_SIDE:
            raise InputError(f"{name} must be an integer number of pixels in 64..{MAX_SIDE}, got {side}",
                             arguments=(name,))
    if not isinstance(seed, int) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed}", arguments=("seed",))
    if noise_map not in (None, "rms", "weight"):
        raise InputError(f"noise_map must be rms or weight, got {noise_map!r}", arguments=("noise_map",))
    workers = local_workers(workers)
    build_psf(config.instrument)  # validates a user PSF before any work
    noise = noise_field(config.noise, config.instrument)
    objects = draw_objects(nx, ny, seed, config)
    header = _header(config, nx, ny, seed, noise.sigma)
    truth_path = _sibling(out, "_truth.parquet")
    map_path = None if noise_map is None else _sibling(out, "_rms.fits" if noise_map == "rms" else "_wht.fits")

    with contextlib.ExitStack() as stack:
        # Every output is claimed before any work, so a clash fails at once.
        tmp = stack.enter_context(atomic_output(out, overwrite=overwrite))
        tmp_truth = stack.enter_context(atomic_output(truth_path, overwrite=overwrite))
        tmp_map = None if map_path is None else stack.enter_context(atomic_output(map_path, overwrite=overwrite))
        writer = MosaicWriter(tmp, nx, ny, header)
        tasks = []
        x, y, r = objects["x"], objects["y"], objects["render_radius"]
        for x0, y0, x1, y1 in _blocks(nx, ny, config.mosaic.block_size_px):
            inside = (x + r >= x0 - 0.5) & (x - r < x1 + 0.5) & (y + r >= y0 - 0.5) & (y - r < y1 + 0.5)
            subset = {k: v[inside] for k, v in objects.items()}
            tasks.append(dask.delayed(_render_block)(writer, x0, y0, x1, y1, subset, config, noise, seed))
        compute(tasks, workers, progress, "simulate mosaic")
        meta = {"galsurvey_version": __version__, "seed": seed, "nx": nx, "ny": ny, "mosaic": out.name,
                "background_rms": noise.sigma, "config": config.to_dict()}
        write_table(objects, tmp_truth, schema=mosaic_truth_schema(), metadata=meta)
        if tmp_map is not None:
            _write_noise_map(tmp_map, noise_map, nx, ny, noise.sigma, header)
    return MosaicSimulation(out, truth_path, map_path, nx, ny, len(objects["x"]), noise.sigma)


def _write_noise_map(path: Path, kind: str, nx: int, ny: int, sigma: float, header: fits.Header) -> None:
    """A constant rms (e-/s) or weight (1/rms², s²/e²) map with the mosaic's WCS."""
    value = sigma if kind == "rms" else 1.0 / sigma**2
    header = header.copy()
    header["BUNIT"] = "ELECTRONS/S" if kind == "rms" else "(ELECTRONS/S)^-2"
    header["MAPTYPE"] = (kind.upper(), "noise map of the mosaic")
    writer = MosaicWriter(path, nx, ny, header)
    rows = max(1, (8 << 20) // (4 * nx))
    for y0 in range(0, ny, rows):
        writer.write(np.full((min(rows, ny - y0), nx), value, np.float32), 0, y0)
