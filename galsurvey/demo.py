"""``galsurvey demo``: a small simulated CANDELS-like mosaic through the whole pipeline, compared with its truth."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from . import __version__
from .config import PipelineConfig
from .errors import OutputExistsError
from .evaluate.mosaic import mosaic_accuracy
from .pipeline import RunResult, run
from .sim.mosaic import MosaicSimulation, simulate_mosaic

__all__ = ["DEMO_MARKER", "DemoResult", "demo"]

#: The file that marks a directory as a demo's (a previous demo there may be replaced).
DEMO_MARKER = "galsurvey-demo.json"
#: The demo mosaic's seed.
DEMO_SEED = 2017
#: Fraction of the measurable galaxies the demo fits classically (a handful on the 1024² mosaic).
DEMO_BASELINE_FRACTION = 0.25
#: Seconds a classical fit of the demo may take (the pipeline's default is 60): its fits run beside each other
#: on the workers, so the slowest one sets the demo's pace; one that stops there says ``timed_out``.
DEMO_FIT_TIME_LIMIT_S = 20.0


@dataclass(frozen=True)
class DemoResult:
    """What the demo made and how the CNN did.

    Attributes
    ----------
    mosaic : MosaicSimulation
        The simulated mosaic and its truth catalog.
    run : RunResult
        The pipeline run on it.
    accuracy : dict
        :func:`~galsurvey.evaluate.mosaic.mosaic_accuracy` of the catalog against the truth.
    """

    mosaic: MosaicSimulation
    run: RunResult
    accuracy: dict


def demo(outdir="galsurvey-demo", *, size: int = 1024, workers: int | None = None, progress: bool = True,
         echo=print) -> DemoResult:
    """Simulate a ``size``² mosaic in ``outdir``, run the pipeline on it (classical fits of a quarter of the
    galaxies in the measurement range, at most :data:`DEMO_FIT_TIME_LIMIT_S` each) and compare the catalog with
    the truth.

    Parameters
    ----------
    outdir : path-like
        The demo's directory; a previous demo there is replaced, anything else is refused.
    size : int
        Side of the mosaic, pixels.
    workers : int, optional
        Worker processes (default: all cores).
    progress : bool
        Show progress (bars on a terminal, lines in a log).
    echo : callable
        Where to say what is happening between the stages.

    Raises
    ------
    OutputExistsError
        If ``outdir`` exists and is not a demo directory.
    """
    outdir = Path(outdir)
    if outdir.exists() and not (outdir / DEMO_MARKER).exists():
        raise OutputExistsError(f"{outdir} exists and is not a galsurvey demo directory; choose another outdir",
                                arguments=("outdir",))
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / DEMO_MARKER).write_text(json.dumps({"galsurvey_version": __version__, "mosaic": "mosaic.fits"}))
    sim = simulate_mosaic(outdir / "mosaic.fits", size, size, seed=DEMO_SEED, noise_map="weight", overwrite=True,
                          progress=progress)
    echo(f"simulated {sim.path} ({sim.nx}x{sim.ny} px, {sim.n_objects} objects; truth {sim.truth_path})")
    config = PipelineConfig()
    config = config.replace(run=dataclasses.replace(config.run, baseline="sample",
                                                    baseline_fraction=DEMO_BASELINE_FRACTION,
                                                    fit_time_limit_s=DEMO_FIT_TIME_LIMIT_S))
    result = run(sim.path, outdir / "run", config=config, weight=sim.noise_map_path, workers=workers,
                 overwrite=True, progress=progress, echo=echo)
    accuracy = mosaic_accuracy(pd.read_parquet(result.catalog), pd.read_parquet(sim.truth_path), sim.nx, sim.ny,
                               pixel_scale_arcsec=PipelineConfig().instrument.pixel_scale_arcsec)
    return DemoResult(sim, result, accuracy)
