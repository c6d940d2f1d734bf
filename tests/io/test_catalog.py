"""The catalog contract: both models and the class in the schema, the published files, the writer's checks."""

from pathlib import Path

import numpy as np
import pytest

from galsurvey.io.catalog import CATALOG_FLAGS, catalog_schema

ISSUE_COLUMNS = ("bt", "bulge_mag", "bulge_re", "bulge_n", "bulge_q", "disk_mag", "disk_re", "disk_q", "total_re")


def test_catalog_schema_has_both_models_and_the_class():
    schema = {c.name: c for c in catalog_schema()}
    for method in ("cnn", "fit"):
        for p in ISSUE_COLUMNS:
            assert f"{method}_{p}" in schema and f"{method}_{p}_err" in schema
    for name in ("class", "p_star", "p_sersic", "p_bulge_disk", "fit_delta_bic", "fit_class", "fit_bd_status"):
        assert name in schema
    assert schema["class"].dtype == "string" and schema["cnn_bulge_re"].unit == "arcsec"
    assert 256 in CATALOG_FLAGS and "star" in CATALOG_FLAGS[256]


def test_published_schema_is_what_the_writer_enforces():
    from galsurvey.io.catalog import published_paths

    root = Path(__file__).resolve().parents[2]
    for path, text in published_paths(root).items():
        assert path.read_text() == text, f"{path} is stale: run python -m galsurvey.io.catalog"


def test_catalog_part_refuses_missing_columns(tmp_path):
    from galsurvey.io.catalog import write_catalog_part

    with pytest.raises(KeyError, match="lacks schema columns"):
        write_catalog_part({"object_id": np.zeros(1, np.int64)}, tmp_path / "part.parquet", {})
    assert not list(tmp_path.iterdir())


def test_every_column_has_a_valid_ucd():
    from astropy.io.votable.ucd import parse_ucd

    for c in catalog_schema():
        assert c.ucd, f"{c.name} has no UCD"
        parse_ucd(c.ucd, check_controlled_vocabulary=True, has_colon=False)
    schema = {c.name: c.ucd for c in catalog_schema()}
    assert schema["ra"] == "pos.eq.ra;meta.main" and schema["fit_re_err"] == "stat.error;phys.angSize"


def _catalog_rows(n: int) -> dict:
    """``n`` rows of every catalog column: numbers, one null per float column and a null class."""
    columns = {}
    for c in catalog_schema():
        if c.dtype == "string":
            columns[c.name] = np.array([None] + ["sersic"] * (n - 1), dtype=object)
        elif c.dtype.startswith("int"):
            columns[c.name] = np.arange(n)
        else:
            columns[c.name] = np.r_[np.nan, np.linspace(1.0, 2.0, n - 1)]
    return columns


def test_catalog_opens_in_astropy_with_units_ucds_and_masked_nulls(tmp_path):
    import warnings

    import astropy.units as u
    from astropy.table import Table

    from galsurvey.io.catalog import part_name, write_catalog_part
    from galsurvey.io.tables import read_table

    catalog = tmp_path / "catalog.parquet"
    catalog.mkdir()
    for tile in (0, 1):
        write_catalog_part(_catalog_rows(3), catalog / part_name(tile), {"tile": tile, "model": "sersic"})

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "No table::len" or unit warning: astropy finds its own header
        part = Table.read(catalog / part_name(1))
    assert part["cnn_re"].unit == u.arcsec and part["mag_kron"].unit == u.ABmag
    assert part["ra"].meta["ucd"] == "pos.eq.ra;meta.main" and "right ascension" in part["ra"].description
    assert list(part["class"]) == ["None", "sersic", "sersic"] and part.meta["tile"] == 1

    whole = read_table(catalog)
    assert len(whole) == 6 and whole["fit_re"].unit == u.arcsec
    assert whole["class"].mask.tolist() == [True, False, False] * 2
    assert whole["fit_mag"].mask.tolist() == [True, False, False] * 2 and whole["fit_mag"][1] == 1.0
    assert whole["dec"].meta["ucd"] == "pos.eq.dec;meta.main" and whole.meta["schema"] == "galsurvey-catalog"
    assert "table_meta_yaml" not in whole.meta


def test_astropy_header_is_astropys_own_dump_of_the_part(tmp_path):
    """The header made from the schema's cached column block and each part's provenance is, line for line, what
    astropy dumps for the whole table (columns of each type, string widths, nested provenance)."""
    import json

    import pyarrow.parquet as pq
    from astropy.table import Table
    from astropy.table.meta import get_yaml_from_table

    from galsurvey.io.catalog import write_catalog_part

    rows = _catalog_rows(3)
    provenance = {"tile": {"index": 4, "core": [0, 0, 256, 256]}, "config": {"run": {"refine": True}},
                  "note": "a: quoted, 'text' #1"}
    for path in (tmp_path / "a.parquet", tmp_path / "b.parquet"):  # the second from the cached column block
        write_catalog_part(rows, path, provenance)
        stored = pq.read_schema(path).metadata
        whole = Table(meta={"schema": "galsurvey-catalog", "schema_version": json.loads(stored[b"schema_version"]),
                            **provenance})
        for column in catalog_schema():
            field = pq.read_schema(path).field(column.name)
            kind = f"U{stored[f'table::len::{column.name}'.encode()].decode()}" \
                if f"table::len::{column.name}".encode() in stored else field.type.to_pandas_dtype()
            whole[column.name] = np.zeros(0, kind)
            whole[column.name].unit = column.unit or None
            whole[column.name].description = column.description
            if column.ucd:
                whole[column.name].meta["ucd"] = column.ucd
        assert stored[b"table_meta_yaml"].decode() == "\n".join(get_yaml_from_table(whole))
