"""Shared fixtures: small configurations and seeded skies and stamp sets made with galsurvey.sim, each made once
per session and shared by the modules that need it.

The suite runs on two pytest-xdist workers (``addopts`` in pyproject.toml). Tests that use one
of the expensive session fixtures are grouped (``xdist_group``), so that each fixture is made
on one worker only, once. The fixtures simulate and fit in one process (``workers=1``): the other
xdist worker has the second core, and a pool of processes would only cost its start (~7 s here
per small store); the tests of parallelism itself ask for their workers.
"""

import dataclasses

import pytest

from galsurvey.config import MosaicConfig, PipelineConfig
from galsurvey.measure import measure
from galsurvey.sim.stamps import simulate_stamps

#: The expensive session fixtures and the xdist group of the tests that use them.
_GROUPS = {"sky": "sky", "local_run": "sky", "scheduler_run": "sky", "sixteen_tiles": "sky",
           "mixed_stores": "mixed", "measured": "mixed"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        groups = {_GROUPS[name] for name in item.fixturenames if name in _GROUPS}
        if groups:
            item.add_marker(pytest.mark.xdist_group(min(groups)))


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


@pytest.fixture(scope="session")
def mixed_stores(tmp_path_factory):
    """Small stamp stores of every kind: bulge + disk, stars and single Sérsics, each with a validation store."""
    base = tmp_path_factory.mktemp("mixed")
    for name, model, n, seed in (("bd", "bulge-disk", 64, 31), ("bd_val", "bulge-disk", 16, 32),
                                 ("star", "star", 32, 33), ("star_val", "star", 16, 34),
                                 ("sersic", "sersic", 32, 35), ("sersic_val", "sersic", 16, 36)):
        simulate_stamps(base / name, n, seed=seed, model=model, workers=1, chunk=32, progress=False)
    return base


@pytest.fixture(scope="session")
def measured(mixed_stores, tmp_path_factory):
    """Shipped models and both fits on 3 bulge + disk, 2 single-Sérsic and 3 star stamps; the single Sérsics'
    classical fits started from the CNN (``fit_init="cnn"``), the others' as by default, from the image's
    moments. (The third single Sérsic's bulge + disk fit from the CNN takes 41 s, as long as the rest together.)"""
    out = tmp_path_factory.mktemp("measured")
    tables = {}
    for name, first in (("bd_val", 3), ("sersic_val", 2), ("star_val", 3)):
        tables[name] = out / f"{name}.parquet"
        measure(mixed_stores / name, tables[name], baseline=True, first=first, workers=1, progress=False,
                **({"fit_init": "cnn"} if name == "sersic_val" else {}))
    return tables
