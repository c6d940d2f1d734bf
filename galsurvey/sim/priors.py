"""Random draws of galaxy parameters from the documented priors.

Every function takes a NumPy ``Generator`` and returns a dict of equal-length arrays in our
conventions (``galsurvey.conventions``); nothing here renders.
"""

from __future__ import annotations

import numpy as np

from ..config import BulgeDiskPriors, SersicPriors, StarPriors
from ..conventions import wrap_pa

__all__ = ["draw_bulge_disk", "draw_sersic", "draw_star", "log_uniform", "n_values"]


def log_uniform(rng: np.random.Generator, lo: float, hi: float, size: int) -> np.ndarray:
    """Log-uniform draws in [lo, hi).

    Parameters
    ----------
    rng : numpy.random.Generator
    lo, hi : float
        Bounds, 0 < lo <= hi.
    size : int
        Number of draws.

    Returns
    -------
    (size,) float64 array
    """
    return np.exp(rng.uniform(np.log(lo), np.log(hi), size))


def n_values(rng: np.random.Generator, n_range, grid_size: int, size: int) -> np.ndarray:
    """Sérsic indices uniform over ``n_range``: on a grid of ``grid_size`` values, or continuous if 0.

    Parameters
    ----------
    rng : numpy.random.Generator
    n_range : (float, float)
        Smallest and largest n.
    grid_size : int
        Number of evenly spaced values over ``n_range``, ends included (0 = continuous).
    size : int
        Number of draws.

    Returns
    -------
    (size,) float64 array
    """
    if grid_size == 0:
        return rng.uniform(n_range[0], n_range[1], size)
    grid = np.linspace(n_range[0], n_range[1], grid_size)
    return grid[rng.integers(0, grid_size, size)]


def _jitter(rng, jitter, size):
    return rng.uniform(-jitter, jitter, size), rng.uniform(-jitter, jitter, size)


def draw_sersic(priors: SersicPriors, size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Single-Sérsic parameters: ``mag, re, n, q, pa`` and centre offsets ``dx, dy`` (pixels).

    Parameters
    ----------
    priors : SersicPriors
        Ranges of the parameters and the centre jitter.
    size : int
        Number of galaxies.
    rng : numpy.random.Generator

    Returns
    -------
    dict of (size,) float64 arrays
        ``mag`` AB, ``re`` semi-major arcsec, ``n``, ``q`` = b/a, ``pa`` degrees from +y in [0, 180), ``dx, dy``.
    """
    mag = rng.uniform(*priors.mag_range, size)
    re = log_uniform(rng, *priors.re_range_arcsec, size)
    q = rng.uniform(*priors.q_range, size)
    n = n_values(rng, priors.n_range, priors.n_grid_size, size)
    pa = wrap_pa(rng.uniform(*priors.pa_range_deg, size))
    dx, dy = _jitter(rng, priors.center_jitter_px, size)
    return {"mag": mag, "re": re, "n": n, "q": q, "pa": pa, "dx": dx, "dy": dy}


def draw_bulge_disk(priors: BulgeDiskPriors, size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Bulge + disk parameters.

    Returns ``mag`` (total), ``bt``, ``bulge_mag, bulge_re, bulge_n, bulge_q, bulge_pa``,
    ``disk_mag, disk_re, disk_n, disk_q, disk_pa`` and ``dx, dy``. A component with zero
    flux (B/T = 0 or 1) has an infinite magnitude.

    Parameters
    ----------
    priors : BulgeDiskPriors
        Ranges of the parameters, the disk n and the centre jitter.
    size : int
        Number of galaxies.
    rng : numpy.random.Generator
    """
    mag = rng.uniform(*priors.total_mag_range, size)
    bt = rng.uniform(*priors.bt_range, size)
    disk_re = log_uniform(rng, *priors.disk_re_range_arcsec, size)
    bulge_re = np.maximum(disk_re * log_uniform(rng, *priors.bulge_to_disk_re_range, size), 0.03)
    bulge_n = n_values(rng, priors.bulge_n_range, priors.bulge_n_grid_size, size)
    disk_q = rng.uniform(*priors.disk_q_range, size)
    bulge_q = rng.uniform(*priors.bulge_q_range, size)
    disk_pa = wrap_pa(rng.uniform(0.0, 180.0, size))
    bulge_pa = wrap_pa(disk_pa + rng.normal(0.0, priors.bulge_pa_scatter_deg, size))
    dx, dy = _jitter(rng, priors.center_jitter_px, size)
    with np.errstate(divide="ignore"):
        bulge_mag = mag - 2.5 * np.log10(bt)
        disk_mag = mag - 2.5 * np.log10(1.0 - bt)
    return {
        "mag": mag, "bt": bt,
        "bulge_mag": bulge_mag, "bulge_re": bulge_re, "bulge_n": bulge_n, "bulge_q": bulge_q, "bulge_pa": bulge_pa,
        "disk_mag": disk_mag, "disk_re": disk_re, "disk_n": np.full(size, priors.disk_n), "disk_q": disk_q,
        "disk_pa": disk_pa, "dx": dx, "dy": dy,
    }


def draw_star(priors: StarPriors, size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Star parameters: ``mag`` and centre offsets ``dx, dy`` (pixels).

    Parameters
    ----------
    priors : StarPriors
        Magnitude range and centre jitter.
    size : int
        Number of stars.
    rng : numpy.random.Generator
    """
    mag = rng.uniform(*priors.mag_range, size)
    dx, dy = _jitter(rng, priors.center_jitter_px, size)
    return {"mag": mag, "dx": dx, "dy": dy}
