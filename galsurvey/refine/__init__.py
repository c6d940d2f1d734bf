"""Fit-level precision at CNN speed: batched model fits in torch, started from the CNN's answers.

:func:`~galsurvey.refine.sersic.refine_sersic` refines the single-Sérsic parameters of many
stamps at once, :func:`~galsurvey.refine.bulge_disk.refine_bulge_disk` the bulge + disk ones
(Levenberg-Marquardt, :mod:`galsurvey.refine.lm`, the CNN's estimate and σ as a prior); the
models and their derivatives are drawn in Fourier space from the exact transform of the Sérsic
profile (:mod:`galsurvey.nets.render`, the renderer of ``cnn_chi2nu`` too). ``measure --refine``
and ``run.refine`` write their ``ref_*`` columns (docs/refine.md). On pipeline cutouts the
single-Sérsic errors are scaled by factors calibrated on validation cutouts
(:mod:`galsurvey.refine.calibration`). Where both fits ran, :mod:`galsurvey.refine.choice` says
which model the data support (``ref_delta_bic``, ``ref_class``).
"""

from .bulge_disk import refine_bulge_disk
from .choice import delta_bic, refined_class
from .lm import RefineSettings
from .sersic import refine_sersic

__all__ = ["RefineSettings", "delta_bic", "refine_bulge_disk", "refine_sersic", "refined_class"]
