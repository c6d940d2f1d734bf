"""The tile grid of a survey run and the owner rule.

A mosaic is cut into square cores of ``size`` pixels (the last row and column may be
smaller); each tile is processed from its core plus a ``halo`` on every side, clipped to
the mosaic. A source belongs to the tile whose core holds its centroid: pixel ``i`` spans
``[i - 0.5, i + 0.5)`` (0-based, docs/conventions.md), so the core ``[x0, x1)`` owns the
centroids with ``x0 - 0.5 <= x < x1 - 0.5``. The cores partition the mosaic, hence every
source has exactly one owner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Tile", "make_tiles"]


@dataclass(frozen=True)
class Tile:
    """One tile: its core, the region read around it (core + halo) and the mosaic's size.

    Coordinates are 0-based pixels of the full mosaic, half-open ``[x0, x1)``.
    """

    index: int
    x0: int
    y0: int
    x1: int
    y1: int
    halo: int
    nx: int
    ny: int

    @property
    def name(self) -> str:
        return f"tile-{self.index:05d}"

    @property
    def read_box(self) -> tuple[int, int, int, int]:
        """``(x0, y0, x1, y1)`` of the region read: the core plus the halo, clipped to the mosaic."""
        h = self.halo
        return max(self.x0 - h, 0), max(self.y0 - h, 0), min(self.x1 + h, self.nx), min(self.y1 + h, self.ny)

    def owns(self, x, y) -> np.ndarray:
        """True for centroids (mosaic pixels) inside this tile's core.

        Parameters
        ----------
        x, y : float or array
            Centroids, 0-based mosaic pixels; those a hair outside the mosaic count as on its edge.

        Returns
        -------
        bool array
            Of the shape of ``x`` and ``y``.
        """
        ix, iy = np.floor(np.asarray(x) + 0.5), np.floor(np.asarray(y) + 0.5)
        # Centroids a hair outside the mosaic belong to the edge tiles.
        ix, iy = np.clip(ix, 0, self.nx - 1), np.clip(iy, 0, self.ny - 1)
        return (ix >= self.x0) & (ix < self.x1) & (iy >= self.y0) & (iy < self.y1)


def make_tiles(nx: int, ny: int, size: int, halo: int) -> list[Tile]:
    """The tiles covering an ``nx`` x ``ny`` mosaic, row by row from (0, 0).

    Parameters
    ----------
    nx, ny : int
        Width and height of the mosaic, pixels.
    size : int
        Side of the tiles' cores, pixels (the last column and row may be smaller).
    halo : int
        Pixels read around each core, on every side (clipped to the mosaic).
    """
    tiles = []
    for y0 in range(0, ny, size):
        for x0 in range(0, nx, size):
            tiles.append(Tile(len(tiles), x0, y0, min(x0 + size, nx), min(y0 + size, ny), halo, nx, ny))
    return tiles
