"""galsurvey: survey-scale galaxy morphology with CNNs and classical Sérsic fits.

The Python API mirrors the command line: ``galsurvey.sim.stamps.simulate_stamps`` is
``galsurvey simulate stamps``, ``galsurvey.sim.mosaic.simulate_mosaic`` is
``galsurvey simulate mosaic``.
"""

from ._version import __version__

__all__ = ["__version__"]
