"""Yield maps: fruit counts on a regular grid (UTM cells), written as CSV."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mtls.io.atomic import atomic_path

__all__ = ["yield_grid", "write_yield_csv"]


def yield_grid(fruit_xyz: npt.ArrayLike, *, cell_m: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cell x0, cell y0, count) of every non-empty cell of side ``cell_m`` (cells aligned to multiples of it)."""
    if not cell_m > 0:
        raise ValueError(f"cell_m must be > 0; got {cell_m!r}")
    p = np.asarray(fruit_xyz, np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
    ij = np.floor(p[:, :2] / cell_m).astype(np.int64)
    cells, counts = np.unique(ij, axis=0, return_counts=True)
    return cells[:, 0] * cell_m, cells[:, 1] * cell_m, counts


def write_yield_csv(path: str | os.PathLike[str], x0: np.ndarray, y0: np.ndarray, counts: np.ndarray,
                    cell_m: float) -> Path:
    out = Path(path)
    with atomic_path(out) as tmp:
        tmp.write_text("x_min_m,y_min_m,x_max_m,y_max_m,fruit\n" + "".join(
            f"{a!r},{b!r},{a + cell_m!r},{b + cell_m!r},{int(c)}\n" for a, b, c in
            zip(x0.tolist(), y0.tolist(), counts.tolist())))
    return out
