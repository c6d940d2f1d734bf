"""Parquet tables with units and descriptions in the field metadata.

Every column written by galsurvey carries ``unit`` and ``description`` in its Parquet
field metadata; file-level metadata (provenance) goes in the schema's metadata as JSON.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["Column", "read_table_metadata", "write_table"]


class Column:
    """Name, unit, description and (optionally) Arrow type of a table column.

    ``unit`` is ``""`` for dimensionless columns. With a ``dtype`` (an Arrow type name such
    as ``"float64"``, ``"int64"``, ``"string"``) the writer casts to it and refuses values
    that do not fit; without one the type is inferred.
    """

    __slots__ = ("name", "unit", "description", "dtype")

    def __init__(self, name: str, unit: str, description: str, dtype: str | None = None):
        self.name, self.unit, self.description, self.dtype = name, unit, description, dtype

    def with_dtype(self, dtype: str) -> Column:
        """A copy of this column with the Arrow type ``dtype``.

        Parameters
        ----------
        dtype : str
            An Arrow type name (``"float64"``, ``"int32"``, ``"string"``, ...).
        """
        return Column(self.name, self.unit, self.description, dtype)

    def __repr__(self):
        return f"Column({self.name!r}, {self.unit!r}, {self.description!r}, {self.dtype!r})"


def write_table(columns: Mapping[str, np.ndarray], path: str | os.PathLike, *, schema: list[Column],
                metadata: Mapping[str, object] | None = None, nan_as_null: bool = False) -> None:
    """Write a Parquet file whose columns follow ``schema`` (order, units, descriptions, types).

    With ``nan_as_null`` NaN and None are written as nulls (no value).

    The file is written under a temporary name beside ``path`` and renamed into place, so a
    reader never sees a partial file.

    Parameters
    ----------
    columns : mapping of str to (N,) array
        One array per column of ``schema``, all of the same length.
    path : path-like
        The Parquet file to write.
    schema : list of Column
        The columns, in order, with their units, descriptions and (optional) Arrow types.
    metadata : mapping, optional
        File-level metadata (provenance); each value is stored as JSON.
    nan_as_null : bool
        Write NaN and None as nulls.

    Raises
    ------
    KeyError
        If a schema column is missing from ``columns`` or ``columns`` has one the schema lacks.
    """
    names = [c.name for c in schema]
    extra = set(columns) - set(names)
    if extra:
        raise KeyError(f"columns not in the schema: {sorted(extra)}")
    fields, arrays = [], []
    for col in schema:
        values = np.asarray(columns[col.name])
        if col.dtype is not None:
            kind = pa.type_for_alias(col.dtype)
            array = pa.array(values, type=kind, from_pandas=nan_as_null) if values.size else pa.array([], kind)
        else:
            # An empty object column (e.g. a mosaic without objects) is still a string column.
            array = pa.array(values, type=pa.string() if values.dtype == object and values.size == 0 else None,
                             from_pandas=nan_as_null)
        meta = {"unit": col.unit, "description": col.description}
        fields.append(pa.field(col.name, array.type, metadata=meta))
        arrays.append(array)
    file_meta = {k: json.dumps(v) for k, v in (metadata or {}).items()}
    table = pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=file_meta))
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def read_table_metadata(path: str | os.PathLike) -> dict[str, object]:
    """The file-level metadata written by :func:`write_table`, decoded from JSON.

    Parameters
    ----------
    path : path-like
        A Parquet file; its ``pandas`` key is left out, a value that is not JSON is returned as text.
    """
    meta = pq.read_schema(path).metadata or {}
    out = {}
    for key, value in meta.items():
        key = key.decode()
        if key == "pandas":
            continue
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value.decode(errors="replace")
    return out
