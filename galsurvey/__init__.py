"""galsurvey: survey-scale galaxy morphology with CNNs and classical Sérsic fits.

The Python API mirrors the command line: ``galsurvey.run(mosaic, outdir, ...)`` is
``galsurvey run`` (:func:`galsurvey.pipeline.run`), ``galsurvey.sim.stamps.simulate_stamps``
is ``galsurvey simulate stamps``, ``galsurvey.sim.mosaic.simulate_mosaic`` is
``galsurvey simulate mosaic``, ``galsurvey.measure.measure`` is ``galsurvey measure``.
"""

from ._version import __version__

__all__ = ["__version__", "run"]


def __getattr__(name):
    # Imported on first use, so that ``import galsurvey`` stays light.
    if name == "run":
        from .pipeline import run

        return run
    raise AttributeError(f"module 'galsurvey' has no attribute {name!r}")
