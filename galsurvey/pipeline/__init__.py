"""``galsurvey run``: a mosaic in, a Parquet catalog (and cutouts, and a report) out, on Dask.

:mod:`.inputs` checks the inputs and reads a tile's pixels, :mod:`.tile` is the tile task,
:mod:`.columns` the detection columns and flags, :mod:`.driver` the run: output directory,
manifest, resume, and the tasks on a cluster; :mod:`.survey` several mosaics (fields) in one run and
one catalog with the overlaps resolved.

One Dask task per tile does the whole chain for the sources the tile owns: read the
tile's section (core + halo), background, detection and deblending, cutouts into
``cutouts.zarr``, CNN inference, the classical baseline fit, and the tile's catalog part.
Tiles are independent, so the graph is flat, memory per worker is one tile, and a tile is
the unit of resumption: the driver records each finished tile with the checksum of its
part in ``manifest.json``.

Output directory::

    OUTDIR/
      run.json            inputs, resolved configuration, model, fingerprint (written first)
      manifest.json       finished and failed tiles (rewritten atomically as tiles finish)
      catalog.parquet/    part-<tile>.parquet, schema catalogs/galsurvey-catalog-v3.yaml
      cutouts.zarr/       images, mask, noise, object_id, origin, psf (galsurvey/io/cutouts.py)
      report.html, report/*.png
"""

from ..errors import TileError
from .driver import EXIT_INCOMPLETE, RunResult, run
from .inputs import RunInputs, prepare_inputs

__all__ = ["EXIT_INCOMPLETE", "RunInputs", "RunResult", "TileError", "TileSummary", "prepare_inputs", "process_tile",
           "run"]


def __getattr__(name: str):
    # The tile task's names, imported on first use: they bring torch and the detection libraries, which the
    # driver of a run does not need.
    if name in ("TileSummary", "process_tile"):
        from . import tile

        return getattr(tile, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
