"""Points sorted by the cells of a uniform grid: the neighbour searches of the detector (numba).

A cell's key is ``(x * ny + y) * nz + z`` for its integer index (x, y, z) from the
cloud's minimum corner, so the cells of one (x, y) column form one run of sorted keys:
the points of a block of cells along z are found with one binary search per column.
Coordinates become relative to the minimum corner, so UTM magnitudes cost no precision.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit

from mtls.errors import InputError

# OpenMP before TBB: the TBB that some machines carry is older than numba accepts and would
# print a warning at the first parallel call; the result is the same with any layer.
# (numba.config sets its attributes from the environment at import: mypy cannot see them)
numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]  # type: ignore[attr-defined]

__all__ = ["SortedGrid", "cell_keys_from", "sorted_grid", "stable_key_order"]

MAX_CELLS_PER_AXIS = 2**20  #: keys stay below 2**60


@njit(cache=True, inline="always")
def lower_bound(a, v):
    """First index of sorted ``a`` whose value is >= ``v``."""
    lo = 0
    hi = a.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def bounds(p):
    """Minimum and maximum corner of points (N >= 1, 3); NumPy's axis reductions are slower on (N, 3)."""
    lo0, lo1, lo2 = p[0, 0], p[0, 1], p[0, 2]
    hi0, hi1, hi2 = lo0, lo1, lo2
    for i in range(p.shape[0]):
        lo0 = min(lo0, p[i, 0])
        lo1 = min(lo1, p[i, 1])
        lo2 = min(lo2, p[i, 2])
        hi0 = max(hi0, p[i, 0])
        hi1 = max(hi1, p[i, 1])
        hi2 = max(hi2, p[i, 2])
    return np.array([lo0, lo1, lo2]), np.array([hi0, hi1, hi2])


@njit(cache=True)
def cell_keys_from(p, h, lo, hi):
    """Cell key of every point, the grid's origin and its dimensions (cells per axis), for cells of side ``h``
    from the origin ``lo`` (at or below every point; :func:`bounds` gives the cloud's own) to ``hi`` (the
    points' maximum corner). With the whole cloud's ``lo``, the cells and the relative coordinates of a
    tile's points are those of the whole cloud's grid (:mod:`mtls.cluster.tiles`)."""
    dims = np.ones(3, np.int64)
    for a in range(3):
        dims[a] = np.int64((hi[a] - lo[a]) / h) + 1  # the cell of the largest coordinate is the last
    lo0, lo1, lo2 = lo[0], lo[1], lo[2]
    ny = dims[1]
    nz = dims[2]
    keys = np.empty(p.shape[0], np.int64)
    for i in range(p.shape[0]):
        cx = np.int64((p[i, 0] - lo0) / h)
        cy = np.int64((p[i, 1] - lo1) / h)
        cz = np.int64((p[i, 2] - lo2) / h)
        keys[i] = (cx * ny + cy) * nz + cz
    return keys, lo, dims


@njit(cache=True)
def count_runs(sorted_keys):
    """Number of distinct values in a sorted array (occupied cells)."""
    if sorted_keys.shape[0] == 0:
        return 0
    runs = 1
    for t in range(1, sorted_keys.shape[0]):
        runs += sorted_keys[t] != sorted_keys[t - 1]
    return runs


@njit(cache=True)
def gather_sorted(p, lo, keys, order, dims):
    """Points relative to ``lo`` in key order, their keys, the start of each occupied cell and its (x, y, z) index."""
    n = p.shape[0]
    sp = np.empty((n, 3))
    sk = np.empty(n, np.int64)
    for t in range(n):
        i = order[t]
        for a in range(3):
            sp[t, a] = p[i, a] - lo[a]
        sk[t] = keys[i]
    n_cells = count_runs(sk)
    starts = np.empty(n_cells + 1, np.int64)
    cells = np.empty((n_cells, 3), np.int64)
    c = 0
    for t in range(n):
        if t == 0 or sk[t] != sk[t - 1]:
            starts[c] = t
            key = sk[t]
            cells[c, 2] = key % dims[2]
            cells[c, 1] = (key // dims[2]) % dims[1]
            cells[c, 0] = key // (dims[1] * dims[2])
            c += 1
    starts[n_cells] = n
    return sp, sk, starts, cells


@njit(cache=True)
def column_table(keys, dims):
    """First sorted point of every (x, y) column (``x * ny + y``), then N: the start of a column in one lookup."""
    n_col = dims[0] * dims[1]
    nz = dims[2]
    table = np.empty(n_col + 1, np.int64)
    j = 0
    for col in range(n_col + 1):
        while j < keys.shape[0] and keys[j] < col * nz:
            j += 1
        table[col] = j
    return table


@njit(cache=True, inline="always")
def seek(keys, columns, dims, x, y, z):
    """First sorted point whose key is >= that of cell (x, y, z): a table lookup and a short scan along the
    column, or a binary search when the grid has no column table."""
    key = (x * dims[1] + y) * dims[2] + z
    if columns.shape[0] == 0:
        return lower_bound(keys, key)
    col = x * dims[1] + y
    j = columns[col]
    end = columns[col + 1]
    while j < end and keys[j] < key:
        j += 1
    return j


@njit(cache=True)
def gather_block(p, keys, columns, dims, cx, cy, cz, r, bx, by, bz):
    """Copy the points of the cells within ``r`` of cell (cx, cy, cz) into bx, by, bz (as many as fit).

    Returns how many points the block holds (all counted, also those that did not fit).
    """
    ny = dims[1]
    nz = dims[2]
    cap = bx.shape[0]
    m = 0
    for x in range(max(cx - r, 0), min(cx + r, dims[0] - 1) + 1):
        for y in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
            base = (x * ny + y) * nz
            top = base + min(cz + r, nz - 1)
            j = seek(keys, columns, dims, x, y, max(cz - r, 0))
            while j < keys.shape[0] and keys[j] <= top:
                if m < cap:
                    bx[m] = p[j, 0]
                    by[m] = p[j, 1]
                    bz[m] = p[j, 2]
                m += 1
                j += 1
    return m


@njit(cache=True)
def gather_block_grown(p, keys, columns, dims, cx, cy, cz, r, bx, by, bz):
    """:func:`gather_block`, with the buffers replaced by larger ones when the block does not fit.

    Returns (count, bx, by, bz)."""
    m = gather_block(p, keys, columns, dims, cx, cy, cz, r, bx, by, bz)
    if m > bx.shape[0]:
        bx = np.empty(2 * m)
        by = np.empty(2 * m)
        bz = np.empty(2 * m)
        m = gather_block(p, keys, columns, dims, cx, cy, cz, r, bx, by, bz)
    return m, bx, by, bz


class SortedGrid:
    """Points sorted by grid cell.

    Attributes
    ----------
    side_m : float
        Cell side.
    order : numpy.ndarray
        int64 (N,): input index of each sorted point.
    points : numpy.ndarray
        float64 (N, 3): sorted points, relative to the cloud's minimum corner.
    keys : numpy.ndarray
        int64 (N,): sorted cell keys.
    starts : numpy.ndarray
        int64 (C + 1,): first sorted point of each occupied cell, then N.
    cells : numpy.ndarray
        int64 (C, 3): (x, y, z) index of each occupied cell.
    dims : numpy.ndarray
        int64 (3,): cells per axis.
    columns : numpy.ndarray
        int64 (nx * ny + 1,): first sorted point of each (x, y) column (see :func:`seek`); empty
        when that table would be much larger than the cloud (then columns are binary-searched).
    """

    __slots__ = ("side_m", "order", "points", "keys", "starts", "cells", "dims", "columns")

    def __init__(self, side_m, order, points, keys, starts, cells, dims, columns):
        self.side_m = side_m
        self.order = order
        self.points = points
        self.keys = keys
        self.starts = starts
        self.cells = cells
        self.dims = dims
        self.columns = columns

    @property
    def n_cells(self) -> int:
        return int(self.starts.size - 1)


def stable_key_order(keys: np.ndarray, n_keys: int) -> np.ndarray:
    """Indices that sort ``keys`` (ints in [0, n_keys)), ties in input order: the same on every machine.

    When ``n_keys * N`` fits in int64, one sort of the distinct values ``key * N + index``
    (faster than NumPy's stable argsort, and any sort algorithm gives the same answer).
    """
    n = keys.shape[0]
    if n_keys * n < 2**62:
        combined = keys * n + np.arange(n)
        combined.sort()
        return combined % n
    return np.argsort(keys, kind="stable")


def sorted_grid(xyz: np.ndarray, side_m: float, *, keys=None, order=None, origin=None) -> SortedGrid:
    """Sort points (float64, (N, 3), N >= 1) by the cells of side ``side_m``.

    ``keys`` may pass ``cell_keys_from(xyz, side_m, lo, hi)`` and ``order`` its :func:`stable_key_order`
    when already computed. ``origin`` fixes the grid's corner (default: the points' minimum);
    it must be at or below every point.
    """
    p = np.ascontiguousarray(xyz, dtype=np.float64)
    lo, hi = bounds(p)
    if origin is not None:
        lo = np.asarray(origin, dtype=np.float64).reshape(3)
    if float((hi - lo).max()) / side_m >= MAX_CELLS_PER_AXIS - 1:
        raise InputError(f"cloud extent too large for cells of {side_m:g} m; tile the cloud first")
    k, lo, dims = keys if keys is not None else cell_keys_from(p, side_m, lo, hi)
    if order is None:
        order = stable_key_order(k, int(np.prod(dims.astype(object))))
    sp, sk, starts, cells = gather_sorted(p, lo, k, order, dims)
    n_col = int(dims[0]) * int(dims[1])
    columns = column_table(sk, dims) if n_col <= 8 * p.shape[0] + 2**20 else np.zeros(0, np.int64)
    return SortedGrid(float(side_m), order, sp, sk, starts, cells, dims, columns)
