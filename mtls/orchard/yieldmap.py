"""Yield maps: fruit counts on a regular grid (UTM cells); :mod:`mtls.io.yieldmap` writes and reads them."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["yield_grid", "CELL_M"]

CELL_M = 1.0  #: the yield map's cell side, metres (``mtls orchard``'s per-row maps)


def yield_grid(fruit_xyz: npt.ArrayLike, *, cell_m: float = CELL_M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cell x0, cell y0, count) of every non-empty cell of side ``cell_m`` (cells aligned to multiples of it)."""
    if not cell_m > 0:
        raise ValueError(f"cell_m must be > 0; got {cell_m!r}")
    p = np.asarray(fruit_xyz, np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
    ij = np.floor(p[:, :2] / cell_m).astype(np.int64)
    cells, counts = np.unique(ij, axis=0, return_counts=True)
    return cells[:, 0] * cell_m, cells[:, 1] * cell_m, counts
