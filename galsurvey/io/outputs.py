"""Outputs that appear whole or not at all.

A product is built under a hidden partial name beside its final path and renamed into place
when complete; a failed or killed run leaves no half-written product under the final name
(only the hidden partial, which the next run removes).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from pathlib import Path

from ..errors import InputError, OutputExistsError

__all__ = ["atomic_output", "sha256_file", "sha256_json"]


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, overwrite: bool = False, directory: bool = False,
                  replaceable=None):
    """Yield a partial path to build ``path`` in; rename it to ``path`` on success.

    Parameters
    ----------
    path : path
        The final product (a file, or a directory if ``directory``).
    overwrite : bool
        Replace an existing ``path`` (only once the new product is complete).
    directory : bool
        Create the partial path as an empty directory.
    replaceable : callable, optional
        For ``overwrite``: ``replaceable(path)`` must be true for an existing ``path`` to be
        replaced (e.g. "is a galsurvey stamp store"), so that ``--overwrite`` never deletes
        something that is not ours. By default a file may replace a file only.

    Raises
    ------
    OutputExistsError
        If ``path`` exists and ``overwrite`` is False.
    InputError
        If the parent directory does not exist.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path} already exists; choose another output or pass overwrite",
                                arguments=("overwrite",))
    if path.exists():
        allowed = replaceable(path) if replaceable is not None else (path.is_file() and not directory)
        if not allowed:
            raise OutputExistsError(f"{path} exists and is not a galsurvey product of this kind; "
                                    f"overwrite will not replace it: choose another output", arguments=("overwrite",))
    if not path.parent.is_dir():
        raise InputError(f"cannot write {path}: directory {path.parent} does not exist")
    partial = path.with_name(f".{path.name}.partial")
    _remove(partial)
    if directory:
        partial.mkdir()
    try:
        yield partial
    except BaseException:
        _remove(partial)
        raise
    if path.exists():
        old = path.with_name(f".{path.name}.old")
        _remove(old)
        os.replace(path, old)
        try:
            os.replace(partial, path)
        except BaseException:
            os.replace(old, path)
            raise
        _remove(old)
    else:
        os.replace(partial, path)


def sha256_json(document) -> str:
    """Hex SHA-256 of a JSON-serializable document: its JSON with sorted keys (values JSON cannot write, such as
    paths, as their text).

    Parameters
    ----------
    document : dict or other JSON-serializable value
    """
    return hashlib.sha256(json.dumps(document, sort_keys=True, default=str).encode()).hexdigest()


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's contents.

    Parameters
    ----------
    path : path-like
        The file, read in 1 MiB blocks.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
