"""The catalog contract: every column and flag bit of galsurvey's tables, and the writer that enforces it.

Every column (name, unit, description, Arrow type) and every flag bit of both tables that
galsurvey writes is defined here, once: the ``measure`` table of a stamp set
(:func:`measure_schema`) and the survey catalog of ``galsurvey run`` (:func:`catalog_schema`:
the detection columns, then the ``measure`` columns, then ``flags``). The flag bits are
:class:`CnnFlag` (``cnn_flags``) and :class:`CatalogFlag` (``flags``), with the text the docs
use in :data:`CNN_FLAGS` and :data:`CATALOG_FLAGS`. ``python -m galsurvey.io.catalog`` writes its two
published forms, ``catalogs/galsurvey-catalog-v{N}.yaml`` (the contract for consumers:
every column with its Arrow type, unit and description, and the flag bits) and
``docs/catalog.md``; a test keeps both equal to what this module generates.

A catalog is a Parquet dataset: the directory ``catalog.parquet/`` with one file per tile,
``part-<tile>.parquet``, each written under a hidden name and renamed into place (readers
skip hidden files, so they never see a partial part).
"""

from __future__ import annotations

import enum
import os
import sys
from pathlib import Path

import numpy as np
import yaml

from ..conventions import CLASSES, SERSIC_PARAMETERS
from ..nets.domain import DISAGREEMENT_LIMIT
from .tables import Column, write_table

__all__ = ["BULGE_DISK_COLUMNS", "CATALOG_FLAGS", "CNN_FLAGS", "DELTA_BIC_BULGE_DISK", "ID_SHIFT", "NO_GALAXY",
           "RANGE_MARGIN_MAG", "REFINE_COLUMNS", "REFINE_STATUSES", "SCHEMA_NAME", "SCHEMA_VERSION", "SURVEY_COLUMNS",
           "CatalogFlag", "CnnFlag", "catalog_schema", "survey_catalog_schema", "galaxy_rows", "measure_schema",
           "part_name", "refine_columns", "schema_markdown", "schema_yaml", "write_catalog_part"]

SCHEMA_NAME = "galsurvey-catalog"
#: Bumped whenever a column is added, removed, renamed or changes type, unit or meaning.
SCHEMA_VERSION = 8

#: object_id = tile_id * 2**ID_SHIFT + rank of the source within its tile.
ID_SHIFT = 20
#: Margin around the model's training magnitudes before :attr:`CatalogFlag.RANGE`, mag.
RANGE_MARGIN_MAG = 0.5
#: A bulge + disk fit is preferred over the single Sérsic (``fit_class``) when it lowers the BIC by more.
DELTA_BIC_BULGE_DISK = 10.0


class CnnFlag(enum.IntFlag):
    """Bits of ``cnn_flags`` (the CNN stage's own flags, in ``measure`` tables and the catalog)."""

    NAN_PIXELS = 1
    EMPTY = 2
    STAR = 4
    DOMAIN = 8


class CatalogFlag(enum.IntFlag):
    """Bits of the catalog's ``flags`` column."""

    EDGE = 1
    BAD = 2
    NEIGHBOURS = 4
    DEBLENDED = 8
    NOT_DEBLENDED = 16
    CUT = 32
    RANGE = 64
    TIMEOUT = 128
    STAR = 256
    DOMAIN = 512


#: What each ``cnn_flags`` bit means (the text of the docs and the schema file).
CNN_FLAGS = {
    CnnFlag.NAN_PIXELS: "stamp has non-finite pixels (set to 0 for the CNN, left out of cnn_chi2nu)",
    CnnFlag.EMPTY: "stamp has no finite pixel: no CNN parameters",
    CnnFlag.STAR: "classified as a star (class = star): no galaxy parameters, no classical fit",
    CnnFlag.DOMAIN: "the stamp's noise or PSF lies outside the conditions the models were trained on (the model "
                    "card's domain), or the galaxy is measured brighter, fainter for its noise, larger or smaller "
                    "than the training galaxies (the card's galaxy ranges; by the refined fit where it converged), "
                    f"or the refined fits under its PSF disagree with the CNN on over {DISAGREEMENT_LIMIT:.0%} of "
                    "the galaxies inside those ranges (a PSF shape the CNN does not know): the CNN's numbers and "
                    "errors are extrapolations",
}
#: ``cnn_flags`` bits of the stamps that get no galaxy parameters and no classical fit.
NO_GALAXY = CnnFlag.EMPTY | CnnFlag.STAR

#: What each ``flags`` bit means.
CATALOG_FLAGS = {
    CatalogFlag.EDGE: "cutout reaches beyond the mosaic edge (those pixels are padded with NaN and masked)",
    CatalogFlag.BAD: "cutout holds bad pixels (NaN, infinite or zero weight) within 10 pixels of the centroid",
    CatalogFlag.NEIGHBOURS: "neighbouring segments were masked in the cutout (the CNN saw noise there; the fit "
                            "ignored them)",
    CatalogFlag.DEBLENDED: "deblended from a larger segment",
    CatalogFlag.NOT_DEBLENDED: "segment larger than detection.deblend_max_area_px: not deblended",
    CatalogFlag.CUT: "segment touches the edge of the region read for its tile (larger than the halo): may be cut",
    CatalogFlag.RANGE: f"mag_kron more than {RANGE_MARGIN_MAG:g} mag outside sersic.mag_range, the measurement "
                       "range (the refined fit and the baseline sample run within it; the magnitudes the two-model "
                       "set was trained on: with it, the parameters are extrapolations)",
    CatalogFlag.TIMEOUT: "a classical fit stopped at run.fit_time_limit_s (fit_status or fit_bd_status timed_out)",
    CatalogFlag.STAR: "classified as a star (class = star): no galaxy parameters, not fitted",
    CatalogFlag.DOMAIN: "the cutout's noise or the PSF lies outside the conditions the models were trained on, "
                        "the galaxy lies outside the training galaxies' magnitudes and sizes, or the CNN does not "
                        "know the PSF's shape (cnn_flags 8): the CNN's numbers and errors are extrapolations",
}


def galaxy_rows(cnn_flags) -> np.ndarray:
    """Indices of the stamps with galaxy parameters (not empty, not classified as stars): the ones fitted.

    Parameters
    ----------
    cnn_flags : (N,) int array
        The ``cnn_flags`` column.
    """
    return np.flatnonzero((np.asarray(cnn_flags) & NO_GALAXY) == 0)


_DETECTION = [
    Column("object_id", "", f"identifier, unique in the catalog: tile_id * 2**{ID_SHIFT} + rank of the source in its "
           f"tile (sorted by y, then x)", "int64"),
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
    Column("mag_kron_err", "mag", "1-sigma uncertainty of mag_kron", "float64"),
    Column("kron_radius", "pixel", "unscaled first-moment Kron radius", "float64"),
    Column("semimajor_sigma", "pixel", "rms extent along the major axis (second moments of the segment)",
           "float64"),
    Column("semiminor_sigma", "pixel", "rms extent along the minor axis", "float64"),
    Column("det_pa", "deg", "position angle of the segment's major axis from +y, counter-clockwise, [0, 180)",
           "float64"),
    Column("max_value", "electron/s", "largest background-subtracted pixel of the segment", "float64"),
    Column("background_rms", "electron/s", "median background rms per pixel in the cutout", "float64"),
]

_UNITS = dict(zip(SERSIC_PARAMETERS, ("mag(AB)", "arcsec", "", "", "deg"), strict=True))
_WHAT = {"mag": "total magnitude", "re": "semi-major half-light radius", "n": "Sérsic index",
         "q": "axis ratio b/a", "pa": "position angle from +y, counter-clockwise"}


def _error_unit(unit: str) -> str:
    """The unit of an uncertainty: a magnitude difference is in ``mag``, not on the AB scale."""
    return "mag" if unit == "mag(AB)" else unit


#: How each method's uncertainties are made, appended to the descriptions of its ``*_err`` columns.
_ERRORS = {
    "cnn": "; calibrated on validation stamps and cutouts per noise level and PSF, signal and masking (docs/cnn.md)",
    "ref": "; calibrated on validation stamps and cutouts along the signal (the flux S/N), the noise level and the "
           "mask share (docs/refine.md)",
    "fit": "; Imfit's formal error, without covariances (on simulated single Sérsics its ±1σ held 18-45% of the "
           "truths in re, n, q and pa, 71% in mag: docs/results.md)",
}


def _error_column(prefix: str, name: str, unit: str, who: str) -> Column:
    return Column(f"{prefix}_{name}_err", _error_unit(unit),
                  f"{who}: 1-sigma uncertainty of {prefix}_{name}{_ERRORS[prefix]}")


def _method_columns(prefix: str, who: str) -> list[Column]:
    cols = []
    for p in _UNITS:
        cols.append(Column(f"{prefix}_{p}", _UNITS[p], f"{who}: {_WHAT[p]}"))
        cols.append(_error_column(prefix, p, _UNITS[p], who))
    cols.append(Column(f"{prefix}_chi2nu", "", f"{who}: reduced chi² of the PSF-convolved model against the stamp"))
    return cols


_BULGE_DISK = (
    ("bd_mag", "mag(AB)", "total magnitude of the bulge + disk model"),
    ("bt", "", "bulge-to-total flux ratio B/T"),
    ("bulge_mag", "mag(AB)", "bulge magnitude (inf where B/T = 0)"),
    ("bulge_re", "arcsec", "bulge semi-major half-light radius"),
    ("bulge_n", "", "bulge Sérsic index (the bulge is the component with n > 1)"),
    ("bulge_q", "", "bulge axis ratio b/a"),
    ("disk_mag", "mag(AB)", "disk magnitude (inf where B/T = 1)"),
    ("disk_re", "arcsec", "disk (n = 1) semi-major half-light radius"),
    ("disk_q", "", "disk axis ratio b/a"),
    ("disk_pa", "deg", "disk position angle from +y, counter-clockwise"),
    ("total_re", "arcsec", "semi-major half-light radius of the summed light, in ellipses of the disk's q and PA"),
)
#: Outcomes of the refined fits (``ref_status``, ``ref_bd_status``), see :mod:`galsurvey.refine.lm`.
REFINE_STATUSES = ("converged", "max_iter", "diverged", "no_signal")

#: The bulge + disk parameters of a ``measure`` table or catalog (each also with ``_err``), without prefix.
BULGE_DISK_COLUMNS = tuple(name for name, _, _ in _BULGE_DISK)


def _bulge_disk_columns(prefix: str, who: str) -> list[Column]:
    cols = []
    for name, unit, what in _BULGE_DISK:
        cols.append(Column(f"{prefix}_{name}", unit, f"{who}: {what}"))
        cols.append(_error_column(prefix, name, unit, who))
    return cols


#: IVOA UCD1+ of the columns with fixed names (the catalog's and the ``measure`` table's).
_UCDS = {
    "object_id": "meta.id;meta.main", "tile_id": "meta.id.part", "cutout_index": "meta.record",
    "stamp_index": "meta.record", "x": "pos.cartesian.x;instr.det", "y": "pos.cartesian.y;instr.det",
    "ra": "pos.eq.ra;meta.main", "dec": "pos.eq.dec;meta.main", "area": "phys.angArea",
    "segment_flux": "phot.flux", "kron_flux": "phot.flux", "mag_kron": "phot.mag",
    "kron_radius": "phys.angSize", "semimajor_sigma": "phys.angSize.smajAxis",
    "semiminor_sigma": "phys.angSize.sminAxis", "det_pa": "pos.posAng", "max_value": "phot.flux;stat.max",
    "background_rms": "stat.stdev;instr.background", "class": "src.class", "fit_class": "src.class",
    "cnn_flags": "meta.code.qual", "flags": "meta.code.qual", "fit_status": "meta.code.status",
    "fit_bd_status": "meta.code.status", "fit_time_s": "time.processing", "fit_bd_time_s": "time.processing",
    "fit_delta_bic": "stat.fit.goodness", "ref_status": "meta.code.status", "ref_iterations": "meta.number",
    "ref_bd_status": "meta.code.status", "ref_bd_iterations": "meta.number",
    "ref_bd_sky": "phot.flux.sb;instr.skyLevel", "ref_bd_mask_share": "phys.angArea;arith.ratio",
    "ref_mag_re_corr": "stat.correlation", "ref_mask_share": "phys.angArea;arith.ratio",
    "ref_flux_snr": "stat.snr", "ref_bd_flux_snr": "stat.snr",
    "ref_sky": "phot.flux.sb;instr.skyLevel", "ref_delta_bic": "stat.fit.goodness", "ref_class": "src.class",
}
#: UCD1+ of the model parameters, by the name after the method prefix (``cnn_``, ``fit_``).
_PARAMETER_UCDS = {
    "mag": "phot.mag", "bd_mag": "phot.mag", "bulge_mag": "phot.mag", "disk_mag": "phot.mag",
    "re": "phys.angSize", "bulge_re": "phys.angSize", "disk_re": "phys.angSize", "total_re": "phys.angSize",
    "n": "src.morph.param", "bulge_n": "src.morph.param", "bt": "src.morph.param",
    "q": "phys.size.axisRatio", "bulge_q": "phys.size.axisRatio", "disk_q": "phys.size.axisRatio",
    "pa": "pos.posAng", "disk_pa": "pos.posAng", "chi2nu": "stat.fit.chi2", "bd_chi2nu": "stat.fit.chi2",
}


def column_ucd(name: str) -> str:
    """The IVOA UCD1+ of a catalog or ``measure`` column (``""`` for none): uncertainties (``*_err``) get
    ``stat.error;`` before their value's, class probabilities ``stat.probability;src.class``.

    Parameters
    ----------
    name : str
        A column name of :func:`catalog_schema` or :func:`measure_schema`.
    """
    if name.endswith("_err"):
        ucd = column_ucd(name[:-4])
        return f"stat.error;{ucd}" if ucd else ""
    if name.startswith("p_"):
        return "stat.probability;src.class"
    if name in _UCDS:
        return _UCDS[name]
    method, _, parameter = name.partition("_")
    return _PARAMETER_UCDS.get(parameter, "") if method in ("cnn", "fit", "ref") else ""


def _with_ucds(columns: list[Column]) -> list[Column]:
    return [c.with_ucd(column_ucd(c.name)) for c in columns]


def refine_columns() -> list[Column]:
    """The ``ref_*`` columns: the refined single-Sérsic fit, then the refined bulge + disk fit
    (:mod:`galsurvey.refine`)."""
    who = "refined fit (CNN-started, batched)"
    bd = "refined bulge + disk fit (CNN-started, batched)"
    return [*_method_columns("ref", who),
            Column("ref_mag_re_corr", "", f"{who}: correlation coefficient of the errors of ref_mag and log ref_re "
                   "(they are strongly correlated: a brighter fit is a larger one)"),
            Column("ref_sky", "electron/s", f"{who}: the constant sky fitted beside the galaxy, per pixel, left "
                   "after the background subtraction (negative: the box background took some of the galaxy's "
                   "light)"),
            Column("ref_mask_share", "", f"{who}: share of the pixels within 3 ref_re + 5 px of the centre that the "
                   "fit left out (masked neighbours with the margin about them, run.refine_neighbour_margin_px; "
                   "bad pixels); the errors of masked cutouts are scaled by their group's calibrated factor "
                   "(docs/refine.md)"),
            Column("ref_flux_snr", "", f"{who}: the flux over its error from the data alone (without the CNN's "
                   "prior): the signal by which the errors are calibrated (docs/refine.md)"),
            Column("ref_status", "", f"{who}: {', '.join(REFINE_STATUSES)}; the parameters are null unless "
                   "converged or max_iter"),
            Column("ref_iterations", "", f"{who}: Levenberg-Marquardt iterations taken"),
            *_bulge_disk_columns("ref", bd),
            Column("ref_bd_chi2nu", "", f"{bd}: reduced chi² of the PSF-convolved model against the stamp"),
            Column("ref_bd_sky", "electron/s", f"{bd}: the constant sky fitted beside the galaxy, per pixel"),
            Column("ref_bd_mask_share", "", f"{bd}: share of the pixels within 3 ref_total_re + 5 px of the centre "
                   "that the fit left out (as ref_mask_share's); the errors of masked cutouts are scaled by their "
                   "group's calibrated factor"),
            Column("ref_bd_flux_snr", "", f"{bd}: the flux over its error from the data alone"),
            Column("ref_bd_status", "", f"{bd}: {', '.join(REFINE_STATUSES)}; the parameters are null unless "
                   "converged or max_iter; by default only the galaxies the CNN classifies bulge_disk are fitted "
                   "(run.refine_bulge_disk)"),
            Column("ref_bd_iterations", "", f"{bd}: Levenberg-Marquardt iterations taken"),
            Column("ref_delta_bic", "", "BIC of the refined Sérsic fit minus BIC of the refined bulge + disk fit, "
                   "on the same pixels (> 0 favours bulge + disk); null unless both ran (docs/refine.md)"),
            Column("ref_class", "", "the class after the refined fits' choice, which columns to use: the CNN's "
                   "class, but sersic where it says bulge_disk and ref_delta_bic is not above the threshold of "
                   "galsurvey.refine.choice (or only the single Sérsic fit gave parameters)")]


#: The float columns of :func:`refine_columns` (the others: the statuses, the iteration counts and the class).
REFINE_COLUMNS = tuple(c.name for c in refine_columns()
                       if not c.name.endswith(("_status", "_iterations", "_class")))


def measure_schema(baseline: bool, refine: bool = False) -> list[Column]:
    """Columns of a ``measure`` table, in order (without their Arrow types, which follow the data).

    Parameters
    ----------
    baseline : bool
        Include the classical fits' ``fit_*`` columns.
    refine : bool
        Include the refined fit's ``ref_*`` columns.
    """
    flags = "; ".join(f"{bit} = {text}" for bit, text in CNN_FLAGS.items())
    cols = [Column("stamp_index", "", "index of the stamp in the input"),
            Column("background_rms", "electron/s", "background rms per pixel the CNN was told: given, the store's or "
                   "noise map's, or estimated from the stamp's source-free pixels", "float64"),
            *_method_columns("cnn", "CNN"),
            *_bulge_disk_columns("cnn", "bulge + disk CNN"),
            Column("class", "", "CNN classification: star, sersic (one component) or bulge_disk; says which "
                   "model's columns to trust"),
            *[Column(f"p_{c}", "", f"CNN probability that the source is {c}, with the model card's class priors "
                                   "(the three sum to 1)") for c in CLASSES],
            Column("cnn_flags", "", f"bit flags: {flags}")]
    if refine:
        cols += refine_columns()
    if baseline:
        cols += [*_method_columns("fit", "classical Sérsic fit (pyimfit)"),
                 Column("fit_status", "", "converged, hit_bound, failed or timed_out"),
                 Column("fit_time_s", "s", "wall time of this fit on one core"),
                 *_bulge_disk_columns("fit", "classical bulge + disk fit (pyimfit)"),
                 Column("fit_bd_chi2nu", "", "classical bulge + disk fit: reduced chi²"),
                 Column("fit_bd_status", "", "bulge + disk fit: converged, hit_bound, failed or timed_out"),
                 Column("fit_bd_time_s", "s", "wall time of the bulge + disk fit on one core"),
                 Column("fit_delta_bic", "", "BIC of the Sérsic fit minus BIC of the bulge + disk fit "
                        "(> 0 favours bulge + disk)"),
                 Column("fit_class", "", f"the fits' choice: bulge_disk where fit_delta_bic > "
                        f"{DELTA_BIC_BULGE_DISK:g}, else sersic")]
    return _with_ucds(cols)


_FIT_TYPES = {"fit_status": "string", "fit_bd_status": "string", "fit_class": "string", "class": "string",
              "cnn_flags": "int32", "stamp_index": "int64", "ref_status": "string", "ref_iterations": "int32",
              "ref_bd_status": "string", "ref_bd_iterations": "int32", "ref_class": "string"}


#: Columns of a measure table that a catalog has otherwise (``background_rms``: the cutout's, measured) or not.
_MEASURE_ONLY = ("stamp_index", "background_rms")


def catalog_schema() -> list[Column]:
    """Every column of the catalog, in order, with type, unit and description."""
    measured = [c.with_dtype(_FIT_TYPES.get(c.name, "float64")) for c in measure_schema(baseline=True, refine=True)
                if c.name not in _MEASURE_ONLY]
    for c in measured:
        if c.name.startswith(("fit_", "ref_")):
            c.description += " (null where not fitted)"
    flags = "; ".join(f"{bit} = {text}" for bit, text in CATALOG_FLAGS.items())
    return _with_ucds([*_DETECTION, *measured, Column("flags", "", f"bit flags: {flags}", "int32")])


#: The columns a survey catalog (several fields, ``galsurvey run survey.yaml``) adds after the catalog's.
SURVEY_COLUMNS = [
    Column("field", "", "name of the field (mosaic) the row comes from", "string", "meta.id;obs.field"),
    Column("field_index", "", "index of the field in the survey file, 0-based", "int32", "meta.id.part"),
    Column("survey_object_id", "", "identifier, unique in the survey: field_index * 2**44 + object_id",
           "int64", "meta.id;meta.main"),
    Column("edge_distance_px", "pixel", "distance of the centroid from the nearest edge of its field's mosaic "
           "(the owner rule keeps the detection farthest from its edge)", "float64", "pos.distance;instr.det"),
    Column("duplicate_field", "", "field of another detection of the same object in an overlap, dropped by the "
           "owner rule (null: none)", "string", "meta.id;obs.field"),
    Column("duplicate_object_id", "", "survey_object_id of that dropped detection (null: none)", "int64",
           "meta.id.cross"),
]


def survey_catalog_schema() -> list[Column]:
    """Every column of a survey catalog: :func:`catalog_schema`'s, then :data:`SURVEY_COLUMNS` (whose
    ``survey_object_id`` is the main identifier there, not the field's ``object_id``)."""
    return [c.with_ucd("meta.id") if c.name == "object_id" else c for c in catalog_schema()] + SURVEY_COLUMNS


def part_name(tile_index: int) -> str:
    """File name of a tile's catalog part in ``catalog.parquet/``.

    Parameters
    ----------
    tile_index : int
        The tile's index (its ``tile_id``), zero-padded to 5 digits in the name.
    """
    return f"part-{tile_index:05d}.parquet"


def write_catalog_part(columns: dict[str, np.ndarray], path: str | os.PathLike, metadata: dict) -> None:
    """Write one tile's rows, cast to the schema's types (NaN as null), atomically.

    Parameters
    ----------
    columns : dict of str to (N,) array
        Every column of :func:`catalog_schema`, one row per source of the tile.
    path : path-like
        The part to write, ``catalog.parquet/`` + :func:`part_name`.
    metadata : dict
        File-level provenance (JSON-serializable values), stored with ``schema`` and ``schema_version``.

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


def _column_entry(c: Column) -> dict:
    return {"name": c.name, "dtype": c.dtype, "unit": c.unit, "ucd": c.ucd, "description": c.description}


def schema_yaml() -> str:
    """The published schema file, ``catalogs/galsurvey-catalog-v{N}.yaml``."""
    doc = {
        "schema": SCHEMA_NAME,
        "version": SCHEMA_VERSION,
        "format": "Parquet dataset: catalog.parquet/part-<tile>.parquet; field metadata holds unit, "
                  "description and ucd (IVOA UCD1+), file metadata holds provenance (JSON values) and "
                  "astropy's table header (table_meta_yaml)",
        "flags": {int(bit): text for bit, text in CATALOG_FLAGS.items()},
        "columns": [_column_entry(c) for c in catalog_schema()],
        "survey_columns": [_column_entry(c) for c in SURVEY_COLUMNS],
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
        "(`SELECT * FROM 'OUTDIR/catalog.parquet/*.parquet'`). Each field carries `unit`, `description` and",
        "`ucd` (its IVOA UCD1+, for TOPCAT and VO tools) in its Parquet metadata; each file's metadata holds",
        "the provenance as JSON: `galsurvey_version`, `schema`, `schema_version`, `model`, `model_sha256`,",
        "`model_card_sha256` (and the same of `bd_model`), `input` (mosaic path, size, HDU), `detection`",
        "(`smoothed_noise_ratio`, the detection threshold's unit measured on the mosaic, and the threshold it",
        "gave in units of the per-pixel rms: docs/pipeline.md), `noise_correlation` (that ratio beside the models'",
        "training noise's, and a warning where the noise is correlated differently: docs/cnn.md), `config` (the",
        "resolved pipeline YAML) and `tile`.",
        "",
        "With astropy, `galsurvey.io.tables.read_table(\"OUTDIR/catalog.parquet\")` reads the whole catalog",
        "as a `Table` with masked nulls, units, descriptions, UCDs (`col.meta[\"ucd\"]`) and the provenance",
        "(`table.meta`). Each part also opens with `astropy.table.Table.read(\"OUTDIR/catalog.parquet/",
        "part-00000.parquet\")` with the same units, descriptions and UCDs (each file holds astropy's own",
        "header too), but astropy's Parquet reader knows no nulls: there a null float reads as NaN and a",
        "null string (`class`, `fit_status`, ...) as the text `None`.",
        "",
        "Null means no value: `fit_*` are null for objects the classical fit was not run on",
        "(`--baseline none|sample`), `ref_*` where the refined fit was off (`run.refine: false`), for stars",
        "and for sources outside the measurement range (flag RANGE), or where it gave no numbers",
        "(`ref_status`), and the refined bulge + disk columns (`ref_bd_*`, `ref_bt`, `ref_bulge_*`,",
        "`ref_disk_*`, `ref_total_re`) also for the galaxies `run.refine_bulge_disk` does not select",
        "(by default those the CNN does not classify `bulge_disk`; `ref_bd_status`); any measurement",
        "that could not be made is null. Conventions",
        "(magnitudes, radii, q, PA, 0-based pixels) are those of [conventions.md](conventions.md).",
        f"The machine-readable form is `catalogs/{SCHEMA_NAME}-v{SCHEMA_VERSION}.yaml`.",
        "",
        "| column | type | unit | UCD | description |",
        "|---|---|---|---|---|",
    ]
    lines += _column_rows(catalog_schema())
    lines += ["", "## Survey catalogs", "",
              "A run of several fields (`galsurvey run survey.yaml`, docs/pipeline.md) writes",
              "`OUTDIR/catalog.parquet/part-<field>-<tile>.parquet` with every column above (each field's own",
              "`object_id`) and then these, each object once (the owner rule of overlaps):", "",
              "| column | type | unit | UCD | description |", "|---|---|---|---|---|", *_column_rows(SURVEY_COLUMNS)]
    lines += ["", "## Flags", "", "`flags` is the sum of these bits (in Python `galsurvey.io.catalog.CatalogFlag`;",
              "`cnn_flags` is `CnnFlag`). In pandas test one with `(catalog[\"flags\"] & 256) != 0` or",
              "`catalog[\"flags\"] & int(CatalogFlag.STAR)` (`catalog.flags` is pandas' own attribute, and",
              "pandas does not take the flag member itself).", "",
              "| bit | meaning |", "|---|---|"]
    lines += [f"| {bit} | {text} |" for bit, text in CATALOG_FLAGS.items()]
    lines += ["", "Bit 4 says only that some neighbour was masked somewhere in the cutout. How much a mask near",
              "the galaxy costs is in `ref_mask_share` (the share masked within 3 re + 5 px): on 2,000 simulated",
              "CANDELS-Wide cutouts (docs/results.md, \"Where the cutouts lose precision\") the CNN's σ68 in",
              "magnitude and re is 1.1 × that on clean stamps of the same magnitudes and sizes where nothing is",
              "masked near, 1.0–1.8 × at up to 20% masked and about 3 × beyond; the refined fits' grows more (to",
              "about 4.3 × in magnitude beyond 20%, with the 8-px margin they leave about each masked neighbour).",
              "The errors (`cnn_*_err`, `ref_*_err`) are calibrated per such group, so",
              "they widen with it; select on `ref_mask_share` for the cleanest sample."]
    lines += ["", "`cnn_flags`:", "", "| bit | meaning |", "|---|---|"]
    lines += [f"| {bit} | {text} |" for bit, text in CNN_FLAGS.items()]
    return "\n".join(lines) + "\n"


def _column_rows(columns: list[Column]) -> list[str]:
    return [f"| `{c.name}` | {c.dtype} | {c.unit or '–'} | {c.ucd or '–'} | {c.description.replace('|', '/')} |"
            for c in columns]


def published_paths(root: str | os.PathLike) -> dict[Path, str]:
    """The generated files under the repository ``root`` and their contents."""
    root = Path(root)
    return {root / "catalogs" / f"{SCHEMA_NAME}-v{SCHEMA_VERSION}.yaml": schema_yaml(),
            root / "docs" / "catalog.md": schema_markdown()}


if __name__ == "__main__":  # python -m galsurvey.io.catalog [REPO_ROOT]
    for path, text in published_paths(sys.argv[1] if len(sys.argv) > 1 else ".").items():
        path.write_text(text)
        print(f"wrote {path}")
