"""The survey catalog: its versioned schema and the writer that enforces it.

The schema is defined here, once. ``python -m galsurvey.io.catalog`` writes its two
published forms, ``catalogs/galsurvey-catalog-v{N}.yaml`` (the contract for consumers:
every column with its Arrow type, unit and description, and the flag bits) and
``docs/catalog.md``; a test keeps both equal to what this module generates.

A catalog is a Parquet dataset: the directory ``catalog.parquet/`` with one file per tile,
``part-<tile>.parquet``, each written under a hidden name and renamed into place (readers
skip hidden files, so they never see a partial part).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import yaml

from .tables import Column, write_table

__all__ = ["CATALOG_FLAGS", "SCHEMA_NAME", "SCHEMA_VERSION", "catalog_schema", "part_name", "schema_markdown",
           "schema_yaml", "write_catalog_part"]

SCHEMA_NAME = "galsurvey-catalog"
#: Bumped whenever a column is added, removed, renamed or changes type, unit or meaning.
SCHEMA_VERSION = 2

#: Bits of the ``flags`` column.
CATALOG_FLAGS = {
    1: "cutout reaches beyond the mosaic edge (those pixels are padded with NaN and masked)",
    2: "cutout holds bad pixels (NaN, infinite or zero weight) within 10 pixels of the centroid",
    4: "neighbouring segments were masked in the cutout (the CNN saw noise there; the fit ignored them)",
    8: "deblended from a larger segment",
    16: "segment larger than detection.deblend_max_area_px: not deblended",
    32: "segment touches the edge of the region read for its tile (larger than the halo): may be cut",
    64: "mag_kron more than 0.5 mag outside sersic.mag_range, the magnitudes the CNN was trained on "
        "(its parameters are extrapolations)",
    128: "a classical fit stopped at run.fit_time_limit_s (fit_status or fit_bd_status timed_out)",
    256: "classified as a star (class = star): no galaxy parameters, not fitted",
}

_DETECTION = [
    Column("object_id", "", "identifier, unique in the catalog: tile_id * 2**20 + rank of the source in its tile "
           "(sorted by y, then x)", "int64"),
    Column("tile_id", "", "tile that owns the source (its core holds the centroid)", "int32"),
    Column("cutout_index", "", "index of the source's cutout along the arrays of cutouts.zarr", "int64"),
    Column("x", "pixel", "windowed centroid column in the full mosaic, 0-based (pixel centres are integers)",
           "float64"),
    Column("y", "pixel", "windowed centroid row in the full mosaic, 0-based", "float64"),
    Column("ra", "deg", "right ascension of the centroid (the mosaic's WCS frame, normally ICRS)", "float64"),
    Column("dec", "deg", "declination of the centroid", "float64"),
    Column("area", "pixel2", "area of the source's segment", "float64"),
    Column("segment_flux", "electron/s", "background-subtracted flux inside the segment", "float64"),
    Column("segment_flux_err", "electron/s", "1-sigma uncertainty of segment_flux", "float64"),
    Column("kron_flux", "electron/s", "flux in the Kron aperture (2.5 Kron radii)", "float64"),
    Column("kron_flux_err", "electron/s", "1-sigma uncertainty of kron_flux", "float64"),
    Column("mag_kron", "mag(AB)", "AB magnitude of kron_flux", "float64"),
    Column("mag_kron_err", "mag(AB)", "1-sigma uncertainty of mag_kron", "float64"),
    Column("kron_radius", "pixel", "unscaled first-moment Kron radius", "float64"),
    Column("semimajor_sigma", "pixel", "rms extent along the major axis (second moments of the segment)",
           "float64"),
    Column("semiminor_sigma", "pixel", "rms extent along the minor axis", "float64"),
    Column("det_pa", "deg", "position angle of the segment's major axis from +y, counter-clockwise, [0, 180)",
           "float64"),
    Column("max_value", "electron/s", "largest background-subtracted pixel of the segment", "float64"),
    Column("background_rms", "electron/s", "median background rms per pixel in the cutout", "float64"),
]

_FIT_TYPES = {"fit_status": "string", "fit_bd_status": "string", "fit_class": "string", "class": "string",
              "cnn_flags": "int32", "stamp_index": "int64"}


def catalog_schema() -> list[Column]:
    """Every column of the catalog, in order, with type, unit and description."""
    from ..measure import measure_schema

    measured = [c.with_dtype(_FIT_TYPES.get(c.name, "float64")) for c in measure_schema(baseline=True)
                if c.name != "stamp_index"]
    for c in measured:
        if c.name.startswith("fit_"):
            c.description += " (null where not fitted)"
    flags = "; ".join(f"{bit} = {text}" for bit, text in CATALOG_FLAGS.items())
    return [*_DETECTION, *measured, Column("flags", "", f"bit flags: {flags}", "int32")]


def part_name(tile_index: int) -> str:
    return f"part-{tile_index:05d}.parquet"


def write_catalog_part(columns: dict[str, np.ndarray], path: str | os.PathLike, metadata: dict) -> None:
    """Write one tile's rows, cast to the schema's types (NaN as null), atomically.

    Raises
    ------
    KeyError
        If a schema column is missing or an unknown column is given.
    """
    schema = catalog_schema()
    missing = [c.name for c in schema if c.name not in columns]
    if missing:
        raise KeyError(f"catalog part lacks schema columns: {missing}")
    meta = {"schema": SCHEMA_NAME, "schema_version": SCHEMA_VERSION, **metadata}
    write_table(columns, path, schema=schema, metadata=meta, nan_as_null=True)


def schema_yaml() -> str:
    """The published schema file, ``catalogs/galsurvey-catalog-v{N}.yaml``."""
    doc = {
        "schema": SCHEMA_NAME,
        "version": SCHEMA_VERSION,
        "format": "Parquet dataset: catalog.parquet/part-<tile>.parquet; field metadata holds unit and "
                  "description, file metadata holds provenance (JSON values)",
        "flags": {int(bit): text for bit, text in CATALOG_FLAGS.items()},
        "columns": [{"name": c.name, "dtype": c.dtype, "unit": c.unit, "description": c.description}
                    for c in catalog_schema()],
    }
    header = ("# Generated by `python -m galsurvey.io.catalog` from galsurvey/io/catalog.py; do not edit.\n"
              "# Null means no value (not fitted, or no measurement possible).\n")
    return header + yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=1000)


def schema_markdown() -> str:
    """docs/catalog.md."""
    lines = [
        f"# The catalog (schema {SCHEMA_NAME} v{SCHEMA_VERSION})",
        "",
        "<!-- Generated by `python -m galsurvey.io.catalog` from galsurvey/io/catalog.py; do not edit. -->",
        "",
        "`galsurvey run` writes `OUTDIR/catalog.parquet/`, a Parquet dataset with one file per tile",
        "(`part-<tile>.parquet`). Read it whole with `pandas.read_parquet(\"OUTDIR/catalog.parquet\")`,",
        "`pyarrow.dataset.dataset(\"OUTDIR/catalog.parquet\")`, `dask.dataframe.read_parquet(...)` or DuckDB",
        "(`SELECT * FROM 'OUTDIR/catalog.parquet/*.parquet'`). Each field carries `unit` and `description` in",
        "its Parquet metadata; each file's metadata holds the provenance as JSON: `galsurvey_version`,",
        "`schema`, `schema_version`, `model`, `model_sha256`, `input` (mosaic path, size, HDU), `config`",
        "(the resolved pipeline YAML) and `tile`.",
        "",
        "Null means no value: `fit_*` are null for objects the classical fit was not run on",
        "(`--baseline none|sample`), and any measurement that could not be made is null. Conventions",
        "(magnitudes, radii, q, PA, 0-based pixels) are those of [conventions.md](conventions.md).",
        f"The machine-readable form is `catalogs/{SCHEMA_NAME}-v{SCHEMA_VERSION}.yaml`.",
        "",
        "| column | type | unit | description |",
        "|---|---|---|---|",
    ]
    for c in catalog_schema():
        lines.append(f"| `{c.name}` | {c.dtype} | {c.unit or '–'} | {c.description.replace('|', '/')} |")
    lines += ["", "## Flags", "", "`flags` is the sum of these bits:", "", "| bit | meaning |", "|---|---|"]
    lines += [f"| {bit} | {text} |" for bit, text in CATALOG_FLAGS.items()]
    from ..measure import CNN_FLAGS

    lines += ["", "`cnn_flags`:", "", "| bit | meaning |", "|---|---|"]
    lines += [f"| {bit} | {text} |" for bit, text in CNN_FLAGS.items()]
    return "\n".join(lines) + "\n"


def published_paths(root: str | os.PathLike) -> dict[Path, str]:
    """The generated files under the repository ``root`` and their contents."""
    root = Path(root)
    return {root / "catalogs" / f"{SCHEMA_NAME}-v{SCHEMA_VERSION}.yaml": schema_yaml(),
            root / "docs" / "catalog.md": schema_markdown()}


if __name__ == "__main__":  # python -m galsurvey.io.catalog [REPO_ROOT]
    for path, text in published_paths(sys.argv[1] if len(sys.argv) > 1 else ".").items():
        path.write_text(text)
        print(f"wrote {path}")
