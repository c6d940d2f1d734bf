"""Parquet tables with units and descriptions in the field metadata.

Every column written by galsurvey carries ``unit``, ``description`` and, where it has one, ``ucd``
(its IVOA Unified Content Descriptor) in its Parquet field metadata; file-level metadata
(provenance) goes in the schema's metadata as JSON. The same header is also written the way
astropy writes Parquet (``table_meta_yaml``, ``table::len::<column>``), so that
``astropy.table.Table.read(path)`` gives the units, descriptions, UCDs (``col.meta["ucd"]``) and
provenance (``table.meta``). astropy's reader has no masked values: there a null float is NaN and a
null string is the text ``"None"``; :func:`read_table` gives masked columns instead.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

__all__ = ["Column", "read_table", "read_table_metadata", "write_table"]

#: File-metadata keys that are astropy's header, not galsurvey's provenance.
_ASTROPY_KEYS = ("table_meta_yaml", "table::len::")


class Column:
    """Name, unit, description, (optionally) Arrow type and UCD of a table column.

    ``unit`` is ``""`` for dimensionless columns. With a ``dtype`` (an Arrow type name such
    as ``"float64"``, ``"int64"``, ``"string"``) the writer casts to it and refuses values
    that do not fit; without one the type is inferred. ``ucd`` is the IVOA UCD1+ of the
    column (``"pos.eq.ra;meta.main"``), ``""`` where none is given.
    """

    __slots__ = ("name", "unit", "description", "dtype", "ucd")

    def __init__(self, name: str, unit: str, description: str, dtype: str | None = None, ucd: str = ""):
        self.name, self.unit, self.description, self.dtype, self.ucd = name, unit, description, dtype, ucd

    def with_dtype(self, dtype: str) -> Column:
        """A copy of this column with the Arrow type ``dtype``.

        Parameters
        ----------
        dtype : str
            An Arrow type name (``"float64"``, ``"int32"``, ``"string"``, ...).
        """
        return Column(self.name, self.unit, self.description, dtype, self.ucd)

    def with_ucd(self, ucd: str) -> Column:
        """A copy of this column with the UCD ``ucd``."""
        return Column(self.name, self.unit, self.description, self.dtype, ucd)

    def __repr__(self):
        return f"Column({self.name!r}, {self.unit!r}, {self.description!r}, {self.dtype!r}, {self.ucd!r})"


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
        meta = {"unit": col.unit, "description": col.description, **({"ucd": col.ucd} if col.ucd else {})}
        fields.append(pa.field(col.name, array.type, metadata=meta))
        arrays.append(array)
    file_meta = {k: json.dumps(v) for k, v in (metadata or {}).items()}
    file_meta.update(_astropy_header(schema, arrays, metadata or {}))
    table = pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=file_meta))
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def _astropy_header(schema: list[Column], arrays: list[pa.Array], metadata: Mapping[str, object]) -> dict:
    """The file-metadata keys with which astropy's Parquet reader finds units, descriptions, UCDs and
    ``table.meta`` (``table_meta_yaml``) and the width of each string column (``table::len::<name>``).

    astropy's YAML header is the columns' block followed by the ``meta`` block; the first depends only on the schema
    and the column types (a string column is ``string`` whatever its width), so it is made once per schema, and
    only the provenance is dumped for each file."""
    from astropy.table import Table
    from astropy.table.meta import get_yaml_from_table

    out, columns = {}, []
    for col, array in zip(schema, arrays, strict=True):
        if pa.types.is_string(array.type) or pa.types.is_large_string(array.type):
            width = max(1, pc.max(pc.utf8_length(array)).as_py() or 0) if len(array) else 1
            out[f"table::len::{col.name}"] = str(width)
            dtype = "U1"
        else:
            dtype = np.dtype(array.type.to_pandas_dtype()).str
        columns.append((col.name, col.unit, col.description, col.ucd, dtype))
    lines = _columns_yaml(tuple(columns))
    if metadata:
        lines = [*lines, *get_yaml_from_table(Table(meta=dict(metadata)))[1:]]  # after its empty 'datatype: []'
    out["table_meta_yaml"] = "\n".join(lines)
    return out


@lru_cache(maxsize=16)
def _columns_yaml(columns: tuple) -> tuple[str, ...]:
    """astropy's YAML lines of an empty table with these ``(name, unit, description, ucd, dtype)`` columns."""
    from astropy.table import Table
    from astropy.table.meta import get_yaml_from_table

    header = Table()
    for name, unit, description, ucd, dtype in columns:
        header[name] = np.zeros(0, dtype)
        header[name].unit = unit or None
        header[name].description = description
        if ucd:
            header[name].meta["ucd"] = ucd
    return tuple(get_yaml_from_table(header))


def read_table(path: str | os.PathLike):
    """A Parquet file or dataset written by :func:`write_table`, as an astropy table: nulls masked,
    units, descriptions and UCDs (``col.meta["ucd"]``) on the columns, the provenance in ``table.meta``.

    Parameters
    ----------
    path : path-like
        A Parquet file, or a directory of them (a catalog's ``catalog.parquet/``; hidden files are skipped).

    Returns
    -------
    astropy.table.Table
    """
    import astropy.units as u
    import pyarrow.dataset as ds
    from astropy.table import MaskedColumn, Table

    path = Path(path)
    files = sorted(p for p in path.glob("*.parquet") if not p.name.startswith((".", "_"))) if path.is_dir() \
        else [path]
    if not files:
        raise FileNotFoundError(f"{path} holds no Parquet files")
    data = ds.dataset([str(f) for f in files], format="parquet").to_table()
    schema = pq.read_schema(files[0])
    table = Table(meta=read_table_metadata(files[0]))
    for name in data.column_names:
        values = data[name].combine_chunks()
        meta = {k.decode(): v.decode() for k, v in (schema.field(name).metadata or {}).items()}
        mask = values.is_null().to_numpy(zero_copy_only=False)
        filled = values.fill_null("" if pa.types.is_string(values.type) else 0) if mask.any() else values
        array = filled.to_numpy(zero_copy_only=False)
        column = MaskedColumn(array.astype(str) if pa.types.is_string(values.type) else array, name=name, mask=mask,
                              description=meta.get("description"),
                              meta={"ucd": meta["ucd"]} if meta.get("ucd") else {})
        if meta.get("unit"):
            column.unit = u.Unit(meta["unit"], parse_strict="warn")
        table.add_column(column)
    return table


def read_table_metadata(path: str | os.PathLike) -> dict[str, object]:
    """The file-level metadata written by :func:`write_table`, decoded from JSON.

    Parameters
    ----------
    path : path-like
        A Parquet file; its ``pandas`` key and astropy's header are left out, a value that is not JSON is
        returned as text.
    """
    meta = pq.read_schema(path).metadata or {}
    out = {}
    for key, value in meta.items():
        key = key.decode()
        if key == "pandas" or key.startswith(_ASTROPY_KEYS):
            continue
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value.decode(errors="replace")
    return out
