"""Evaluation against the truth: :mod:`.metrics` (the error definitions, shared with training),
:mod:`.stamps` (``galsurvey evaluate``), :mod:`.mosaic` (a run's catalog against its mosaic's
truth), :mod:`.classes` (``galsurvey evaluate-classes``)."""

from .classes import evaluate_classes
from .mosaic import isolated_galaxies, match_catalog, mosaic_accuracy, spurious_detections
from .stamps import evaluate

__all__ = ["evaluate", "evaluate_classes", "isolated_galaxies", "match_catalog", "mosaic_accuracy",
           "spurious_detections"]
