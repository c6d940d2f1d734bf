"""What several test modules share: the galaxies they render, a real Dask cluster, small pipeline files."""

import contextlib
import dataclasses
import socket
import subprocess
import sys
import time

import numpy as np

from galsurvey.config import DetectionConfig, MosaicConfig, PipelineConfig, RunConfig, dump_config

#: A bright single-Sérsic galaxy for the classical fit.
TRUE_SERSIC = {"mag": 19.0, "re": 0.45, "n": 2.5, "q": 0.45, "pa": 135.0, "dx": 0.3, "dy": -0.2}
#: A bright single-Sérsic galaxy for the CNN.
BRIGHT = {"mag": 19.0, "re": 0.4, "n": 2.0, "q": 0.4, "pa": 60.0, "dx": 0.1, "dy": -0.2}
#: A bright exponential disk.
SINGLE = {"mag": 18.5, "re": 0.6, "n": 1.0, "q": 0.5, "pa": 100.0, "dx": 0.0, "dy": 0.0}
#: A bright bulge + disk galaxy.
BULGE_DISK = {"mag": 18.5, "bt": 0.4, "bulge_re": 0.25, "bulge_n": 4.0, "bulge_q": 0.8, "bulge_pa": 32.0,
              "disk_re": 0.8, "disk_n": 1.0, "disk_q": 0.45, "disk_pa": 30.0, "dx": 0.2, "dy": -0.3}
BULGE_DISK["bulge_mag"] = BULGE_DISK["mag"] - 2.5 * np.log10(BULGE_DISK["bt"])
BULGE_DISK["disk_mag"] = BULGE_DISK["mag"] - 2.5 * np.log10(1 - BULGE_DISK["bt"])

#: Tile side of the pipeline tests' small mosaics, pixels.
TILE = 256


def pipeline_yaml(path, *, run=None, **mosaic):
    """A pipeline YAML at ``path`` with small tiles (so a small mosaic has several) and ``mosaic`` densities.

    64-px background boxes: with 128-px halos they keep the background of neighbouring tiles
    identical near the borders (1.5 boxes), as the default 128-px boxes do with the default
    256-px halo; no HATS catalog unless ``run`` asks for it. Returns the path and the configuration.
    """
    run = {"tile_size_px": TILE, "halo_px": 128, "max_sources_per_tile": 512, "hats": False, **(run or {})}
    config = PipelineConfig(mosaic=dataclasses.replace(MosaicConfig(), block_size_px=256, **mosaic),
                            detection=DetectionConfig(background_box_px=64),
                            run=dataclasses.replace(RunConfig(), **run))
    path.write_text(dump_config(config))
    return path, config


@contextlib.contextmanager
def dask_processes(n_workers: int = 2):
    """A real ``dask scheduler`` and ``n_workers`` ``dask worker`` processes (with nannies) on 127.0.0.1.

    Yields the scheduler address and the processes (scheduler first), once every worker has connected.
    """
    from distributed import Client

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], **quiet)]
    worker = [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--no-dashboard",
              "--host", "127.0.0.1"]
    procs += [subprocess.Popen(worker, **quiet) for _ in range(n_workers)]
    try:
        deadline = time.time() + 60
        while True:
            try:
                with Client(address, timeout="5s") as client:
                    client.wait_for_workers(n_workers, timeout=max(deadline - time.time(), 1))
                break
            except OSError:
                if time.time() > deadline:
                    raise
                time.sleep(0.5)
        yield address, procs
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)


def quarter_noise(shape, rng):
    """White noise smoothed by [1/4, 1/2, 1/4] along each of the last two axes (more correlated than galsurvey's
    noise: the noise of benchmarks/independent_stamps.py), unit rms."""
    k = np.array([0.25, 0.5, 0.25])
    w = rng.standard_normal((*shape[:-2], shape[-2] + 2, shape[-1] + 2))
    w = k[0] * w[..., :-2, :] + k[1] * w[..., 1:-1, :] + k[2] * w[..., 2:, :]
    w = k[0] * w[..., :-2] + k[1] * w[..., 1:-1] + k[2] * w[..., 2:]
    return w / np.sqrt(np.sum(np.outer(k, k) ** 2))


def quarter_correlation():
    """The pixel correlation of :func:`quarter_noise`, (5, 5), centre 1."""
    from galsurvey.sim.noise import kernel_correlation

    return kernel_correlation(np.outer([0.25, 0.5, 0.25], [0.25, 0.5, 0.25]))


def with_bright_galaxies(noise):
    """``noise`` (2-D, e-/s) with nine bright GalSim galaxies (19 mag, re 0.5'', without their own noise) on a
    grid 300 px apart: the sources a noise measurement must mask."""
    from galsurvey.sim.stamps import render_stamp

    field = np.array(noise, np.float32)
    truth = {"mag": 19.0, "re": 0.5, "n": 2.0, "q": 0.6, "pa": 30.0, "dx": 0.0, "dy": 0.0}
    galaxy = render_stamp("sersic", truth, PipelineConfig(), rng=None).astype(np.float32)  # noise-free
    for y0 in range(64, field.shape[0] - 128, 300):
        for x0 in range(64, field.shape[1] - 128, 300):
            field[y0:y0 + 128, x0:x0 + 128] += galaxy
    return field


def blank_mosaic(path, data):
    """Write ``data`` (e-/s) as a mosaic ``run`` reads: float32, a TAN WCS of 0.06'' pixels, the default PHOTZP."""
    from astropy.io import fits
    from astropy.wcs import WCS

    ny, nx = np.shape(data)
    wcs = WCS(naxis=2)
    wcs.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    wcs.wcs.crval, wcs.wcs.crpix = [150.1, 2.2], [nx / 2 + 0.5, ny / 2 + 0.5]
    wcs.wcs.cd = np.diag([-0.06 / 3600, 0.06 / 3600])
    header = wcs.to_header()
    header["PHOTZP"] = PipelineConfig().instrument.zero_point
    fits.PrimaryHDU(np.asarray(data, np.float32), header=header).writeto(path)
