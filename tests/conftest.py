"""Shared fixtures: small configurations and seeded skies made with galsurvey.sim."""

import contextlib
import dataclasses
import socket
import subprocess
import sys
import time

import pytest

from galsurvey.config import MosaicConfig, PipelineConfig


@pytest.fixture(scope="session")
def config():
    """The default CANDELS-Wide F160W configuration."""
    return PipelineConfig()


@pytest.fixture(scope="session")
def small_mosaic_config():
    """Small blocks (so a 512-px mosaic spans several) and a dense sky."""
    return PipelineConfig(mosaic=dataclasses.replace(MosaicConfig(), block_size_px=256,
                                                       galaxy_density_per_arcmin2=60.0,
                                                       star_density_per_arcmin2=40.0))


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
