"""Fit-level precision at CNN speed: a batched model fit in torch, started from the CNN's answer.

:func:`~galsurvey.refine.sersic.refine_sersic` refines the single-Sérsic parameters of many
stamps at once (Levenberg-Marquardt, the CNN's estimate and σ as a prior); its models and
their derivatives are drawn in Fourier space from the exact transform of the Sérsic profile
(:mod:`galsurvey.nets.render`, the renderer of ``cnn_chi2nu`` too). ``measure --refine`` and
``run.refine`` write its ``ref_*`` columns (docs/refine.md). On pipeline cutouts its errors are
scaled by factors calibrated on validation cutouts (:mod:`galsurvey.refine.calibration`).
"""

from .sersic import RefineSettings, refine_sersic

__all__ = ["RefineSettings", "refine_sersic"]
