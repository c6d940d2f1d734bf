"""Shared fixtures: small configurations and seeded skies made with galsurvey.sim."""

import dataclasses

import pytest

from galsurvey.config import MosaicConfig, SimulationConfig


@pytest.fixture(scope="session")
def config():
    """The default CANDELS-Wide F160W configuration."""
    return SimulationConfig()


@pytest.fixture(scope="session")
def small_mosaic_config():
    """Small blocks (so a 512-px mosaic spans several) and a dense sky."""
    return SimulationConfig(mosaic=dataclasses.replace(MosaicConfig(), block_size_px=256,
                                                       galaxy_density_per_arcmin2=60.0,
                                                       star_density_per_arcmin2=40.0))
