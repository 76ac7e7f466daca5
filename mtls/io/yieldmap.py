"""Yield maps as CSV: one row per non-empty grid cell (UTM), ``x_min_m, y_min_m, x_max_m, y_max_m, fruit``.

:func:`mtls.orchard.yieldmap.yield_grid` computes the cells; ``mtls orchard`` writes each row's
``<stem>.yield.csv`` and the report draws them.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mtls.io._files import atomic_path
from mtls.io.detections import read_table_csv

__all__ = ["YIELD_COLUMNS", "write_yield_csv", "read_yield_csv"]

YIELD_COLUMNS = ("x_min_m", "y_min_m", "x_max_m", "y_max_m", "fruit")


def write_yield_csv(path: str | os.PathLike[str], x0: npt.ArrayLike, y0: npt.ArrayLike, counts: npt.ArrayLike,
                    cell_m: float) -> Path:
    """Write the cells (lower corners ``x0``, ``y0``, side ``cell_m``) and their fruit counts; returns the path."""
    out = Path(path)
    x0, y0, counts = (np.asarray(v).ravel() for v in (x0, y0, counts))
    with atomic_path(out) as tmp:
        tmp.write_text(",".join(YIELD_COLUMNS) + "\n" + "".join(
            f"{a!r},{b!r},{a + cell_m!r},{b + cell_m!r},{int(c)}\n" for a, b, c in
            zip(x0.tolist(), y0.tolist(), counts.tolist())), encoding="utf-8")
    return out


def read_yield_csv(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The columns of a yield CSV (:data:`YIELD_COLUMNS`; ``fruit`` as int64).

    Raises
    ------
    DataFormatError
        Naming the file and line: a missing column or a value that is no number.
    """
    cols = read_table_csv(path, YIELD_COLUMNS)
    cols["fruit"] = cols["fruit"].astype(np.int64)
    return cols
