"""The pipeline tests' shared sky and the run on it that the pipeline and the reliability tests both use."""

import time

import pytest

from galsurvey.cli import main
from galsurvey.sim.mosaic import simulate_mosaic

from helpers import pipeline_yaml


@pytest.fixture(scope="session")
def sky(tmp_path_factory):
    """A 1024x1024 mosaic (16 tiles of 256 px) with a weight map, and its pipeline (with the refined fit)."""
    tmp = tmp_path_factory.mktemp("sky")
    pipeline, config = pipeline_yaml(tmp / "pipeline.yaml", run={"refine": True}, galaxy_density_per_arcmin2=80.0,
                                     faint_density_per_arcmin2=30.0, star_density_per_arcmin2=12.0)
    sim = simulate_mosaic(tmp / "sky.fits", 1024, 1024, seed=11, config=config, noise_map="weight", workers=2,
                          progress=False)
    return tmp, sim, pipeline


@pytest.fixture(scope="session")
def local_run(sky):
    """``galsurvey run`` of the sky on a local cluster of two workers, without the classical fits: its output
    directory and wall time (the reference of the same-catalog and fault tests)."""
    tmp, sim, pipeline = sky
    out = tmp / "run-local"
    t0 = time.perf_counter()
    assert main(["run", str(sim.path), "-o", str(out), "--weight", str(sim.noise_map_path), "--config",
                 str(pipeline), "--workers", "2", "--baseline", "none", "--quiet"]) == 0
    return out, time.perf_counter() - t0
