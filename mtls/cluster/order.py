"""A canonical order of points: the detector's answer must not depend on the order of its input.

DBSCAN numbers clusters by their lowest point index, K-means draws its initial centres by index
and floating-point sums follow the order of their terms, so a cloud read from a file in another
order (another tile cut, another writer, a shuffled export) could give other detections. The
detector therefore sorts the points it works on by (x, y, z, reflectance) first: every later
step sees the same sequence whatever order the input had. Points equal in all four keys are
interchangeable, so their relative order cannot change any output.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["canonical_order"]


@njit(cache=True)
def _less(xyz: np.ndarray, r: np.ndarray, a: int, b: int) -> bool:
    for k in range(3):
        if xyz[a, k] != xyz[b, k]:
            return xyz[a, k] < xyz[b, k]
    return r[a] < r[b]


@njit(cache=True)
def _sort_runs(order: np.ndarray, xyz: np.ndarray, r: np.ndarray) -> None:
    """Within each run of equal x (after a sort by x), sort by (y, z, r) in place (insertion sort: runs are short)."""
    n = order.size
    start = 0
    while start < n:
        stop = start + 1
        x0 = xyz[order[start], 0]
        while stop < n and xyz[order[stop], 0] == x0:
            stop += 1
        for i in range(start + 1, stop):
            v = order[i]
            j = i - 1
            while j >= start and _less(xyz, r, v, order[j]):
                order[j + 1] = order[j]
                j -= 1
            order[j + 1] = v
        start = stop


def canonical_order(xyz: np.ndarray, values: np.ndarray | None = None) -> np.ndarray:
    """Indices that sort the points by x, then y, then z, then ``values`` (e.g. reflectance).

    Equal to ``np.lexsort((values, z, y, x))`` up to the order of points equal in every key,
    and several times faster (one sort by x, then the short runs of equal x sorted in a compiled pass).
    """
    p = np.ascontiguousarray(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    r = np.zeros(p.shape[0]) if values is None else np.ascontiguousarray(np.asarray(values, dtype=np.float64))
    order = np.argsort(p[:, 0]).astype(np.int64)  # ties are put in order by _sort_runs
    _sort_runs(order, p, r)
    return order
