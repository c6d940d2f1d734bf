"""The catalog partitioned on the sky: ``OUTDIR/catalog.hats/``, a HATS catalog for LSDB and its kin.

HATS (Hierarchical Adaptive Tiling Scheme) splits a catalog into HEALPix pixels of adaptive
order, so that ``lsdb.read_hats("OUTDIR/catalog.hats")`` opens billions of rows lazily with Dask,
and cone searches and cross-matches read only the pixels they need. It is made with
``hats-import`` from the run's Parquet parts (``catalog.parquet/``), on the run's own Dask
cluster; its columns keep their units, descriptions and UCDs (the Parquet field metadata of the
parts), and its ``hats.properties`` names galsurvey, the schema version and the models.

hats-import gathers all the rows of a HEALPix pixel in one task, so the memory of a worker grows with
the rows a pixel may hold (:data:`PIXEL_THRESHOLD`), not with the size of the survey.

The libraries are the optional extra ``galsurvey[hats]``. With it installed ``galsurvey run``
writes ``catalog.hats/`` after the tiles; ``galsurvey catalog hats OUTDIR`` converts an existing
run.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from ..errors import InputError
from .catalog import SCHEMA_NAME, SCHEMA_VERSION
from .tables import read_table_metadata

__all__ = ["DENSE_ORDER", "HATS_DIR", "HIGHEST_ORDER", "PIXEL_THRESHOLD", "hats_available", "write_hats"]

#: The HATS catalog's directory in a run's output directory.
HATS_DIR = "catalog.hats"
#: The HATS catalog's name (``obs_collection`` in its hats.properties).
CATALOG_NAME = "galsurvey"
#: Most rows in one HEALPix pixel of the catalog before hats-import splits it. The task that writes a pixel
#: holds all its rows: ~0.9 GiB for 135,000 rows of the catalog, so 50,000 keep a worker near a third of
#: that whatever the survey's size (hats-import's default, 1,000,000, would need ~7 GiB).
PIXEL_THRESHOLD = 50_000
#: The finest HEALPix order of the catalog's pixels (hats-import's ``highest_healpix_order``, at which it counts
#: the rows of every input file): order 9 pixels are 47 arcmin², which hold :data:`PIXEL_THRESHOLD` rows only
#: at more than ~1,060 objects per arcmin² (the Hubble Ultra Deep Field's detections: ~900). hats-import's
#: default, 10, counts on 4 times as many pixels: the 16384² benchmark's catalog (22,927 rows, the same
#: partitions) took 11.8 s on fresh workers at 10 against 7.0 s at 9 (docs/benchmarks.md). A catalog with a
#: pixel of order 9 denser than the threshold is built again at :data:`DENSE_ORDER`.
HIGHEST_ORDER, DENSE_ORDER = 9, 10


def hats_available() -> bool:
    """Whether the optional HATS libraries (``galsurvey[hats]``) are installed."""
    try:
        import hats_import  # noqa: F401
    except ImportError:
        return False
    return True


def write_hats(outdir: str | os.PathLike, *, client=None, workers: int = 1,
               pixel_threshold: int = PIXEL_THRESHOLD, orders: tuple[int, int] = (HIGHEST_ORDER, DENSE_ORDER),
               progress: bool = False) -> Path:
    """Write ``outdir/catalog.hats/`` from the Parquet parts of the run in ``outdir``.

    The catalog is built under a hidden name and renamed into place; a previous one is replaced.

    Parameters
    ----------
    outdir : path-like
        A ``galsurvey run`` output directory (with ``catalog.parquet/``).
    client : distributed.Client, optional
        The Dask cluster to build it on (default: a local one of ``workers`` processes).
    workers : int
        Worker processes of the local cluster when no ``client`` is given.
    pixel_threshold : int
        Most rows in one HEALPix pixel.
    orders : (int, int)
        The finest HEALPix order of the catalog's pixels, and the one it is built at instead where a pixel of the
        first holds more than ``pixel_threshold`` rows.
    progress : bool
        Show hats-import's progress.

    Returns
    -------
    Path
        The HATS catalog's directory.

    Raises
    ------
    InputError
        If the HATS libraries are missing, or ``outdir`` holds no catalog parts or parts without sky positions.
    """
    if not hats_available():
        raise InputError("writing a HATS catalog needs the optional libraries: pip install 'galsurvey[hats]'")
    from hats_import.catalog.arguments import ImportArguments
    from hats_import.pipeline import pipeline_with_client

    outdir = Path(outdir)
    parts = sorted(p for p in (outdir / "catalog.parquet").glob("part-*.parquet"))
    if not parts:
        raise InputError(f"{outdir} holds no catalog parts (catalog.parquet/part-*.parquet); give the output "
                         f"directory of a galsurvey run")
    meta = read_table_metadata(parts[0])
    if meta.get("schema") != SCHEMA_NAME:
        raise InputError(f"{parts[0]} is not a galsurvey catalog part")
    build = outdir / ".hats-build"  # hats-import's output and scratch; the finished catalog is moved out

    def import_at(order: int, client) -> None:
        shutil.rmtree(build, ignore_errors=True)
        pipeline_with_client(ImportArguments(
            output_path=build, output_artifact_name=CATALOG_NAME, input_file_list=[str(p) for p in parts],
            file_reader="parquet", ra_column="ra", dec_column="dec", use_schema_file=str(parts[0]),
            pixel_threshold=pixel_threshold, highest_healpix_order=order, tmp_dir=build / "tmp", resume=False,
            progress_bar=progress, simple_progress_bar=True, addl_hats_properties={
                "obs_title": "galsurvey catalog", "galsurvey_version": str(meta.get("galsurvey_version")),
                "galsurvey_schema": f"{SCHEMA_NAME} v{SCHEMA_VERSION}",
                "galsurvey_model_sha256": str(meta.get("model_sha256", "")),
            }), client)

    def build_on(client) -> None:
        try:
            import_at(orders[0], client)
        except ValueError as error:  # hats-import's "single pixel row count N exceeds threshold T"
            if "exceeds threshold" not in str(error):
                raise
            import_at(orders[1], client)

    try:
        if client is None:
            from ..cluster import connect

            with connect(workers=workers, echo=lambda _: None) as own:
                build_on(own)
        else:
            build_on(client)
    except BaseException:
        shutil.rmtree(build, ignore_errors=True)  # no half-built catalog left behind
        raise
    final = outdir / HATS_DIR
    shutil.rmtree(final, ignore_errors=True)
    os.replace(build / CATALOG_NAME, final)
    shutil.rmtree(build, ignore_errors=True)
    return final
