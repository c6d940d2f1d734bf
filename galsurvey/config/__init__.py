"""Frozen, documented configuration of every galsurvey stage, and its YAML form.

Each stage has one frozen dataclass whose fields carry their unit in the name and are
checked on construction (:class:`~galsurvey.errors.ConfigError` names the field and the
allowed range):

- :mod:`.instrument`: :class:`Instrument` (pixel scale, zero point, PSF), :class:`NoiseModel`;
- :mod:`.simulation`: the simulators' priors and :class:`MosaicConfig`;
- :mod:`.survey`: :class:`DetectionConfig`, :class:`RunConfig`, :class:`ClusterConfig` and
  :class:`PipelineConfig`, the whole pipeline's configuration, one section per stage;
- :mod:`.training`: :class:`TrainingConfig`;
- :mod:`.loader`: the one YAML loader. The files in ``pipelines/`` are these dataclasses
  serialized: ``load_config(path)`` reads one, ``dump_config(config)`` writes one back, and
  the two round-trip.

Defaults are HST WFC3/IR F160W in CANDELS-Wide mosaics.
"""

from .instrument import DEPTH_PRESETS, PSF_MODELS, Instrument, NoiseModel
from .loader import config_from_dict, dump_config, load_config, load_training_config, load_training_pipeline
from .simulation import GALSIM_N_RANGE, BulgeDiskPriors, ConditionsConfig, MosaicConfig, SersicPriors, StarPriors
from .survey import (
    BASELINE_MODES,
    BULGE_DISK_CHOICES,
    NEIGHBOUR_MARGIN_PX,
    ClusterConfig,
    DetectionConfig,
    PipelineConfig,
    RunConfig,
)
from .training import TrainingConfig

__all__ = [
    "BASELINE_MODES",
    "BULGE_DISK_CHOICES",
    "DEPTH_PRESETS",
    "NEIGHBOUR_MARGIN_PX",
    "PSF_MODELS",
    "GALSIM_N_RANGE",
    "BulgeDiskPriors",
    "ClusterConfig",
    "ConditionsConfig",
    "DetectionConfig",
    "Instrument",
    "MosaicConfig",
    "NoiseModel",
    "PipelineConfig",
    "RunConfig",
    "SersicPriors",
    "StarPriors",
    "TrainingConfig",
    "config_from_dict",
    "dump_config",
    "load_config",
    "load_training_config",
    "load_training_pipeline",
]
