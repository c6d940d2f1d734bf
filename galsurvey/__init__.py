"""galsurvey: survey-scale galaxy morphology with CNNs and classical Sérsic fits.

The library face mirrors the command line, one function per command:

- ``galsurvey.run(mosaic, outdir, ...)`` is ``galsurvey run`` (:func:`galsurvey.pipeline.run`);
- ``galsurvey.measure_stamps(stamps, out, ...)`` is ``galsurvey measure``
  (:func:`galsurvey.measure.measure`);
- ``galsurvey.simulate_stamps(out, n, seed, ...)`` is ``galsurvey simulate stamps``
  (:func:`galsurvey.sim.stamps.simulate_stamps`);
- ``galsurvey.simulate_mosaic(out, nx, ny, seed, ...)`` is ``galsurvey simulate mosaic``
  (:func:`galsurvey.sim.mosaic.simulate_mosaic`).

Each is imported on first use, so that ``import galsurvey`` stays light.
"""

import importlib

from ._version import __version__

__all__ = ["__version__", "measure_stamps", "run", "simulate_mosaic", "simulate_stamps"]

_API = {"run": ("galsurvey.pipeline", "run"), "measure_stamps": ("galsurvey.measure", "measure"),
        "simulate_stamps": ("galsurvey.sim.stamps", "simulate_stamps"),
        "simulate_mosaic": ("galsurvey.sim.mosaic", "simulate_mosaic")}


def __getattr__(name):
    if name in _API:
        module, attribute = _API[name]
        return getattr(importlib.import_module(module), attribute)
    raise AttributeError(f"module 'galsurvey' has no attribute {name!r}")
