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
