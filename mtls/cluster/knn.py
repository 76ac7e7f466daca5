"""Exact mean distance to the k nearest neighbours of every point, on a uniform grid (numba).

The sparse outlier removal needs, for every point of the cloud, the mean distance to
its k nearest other points. A kd-tree answers that one query at a time; here the
queries are answered cell by cell:

1. points are sorted by a grid cell of side ``h`` (chosen from the data so that an
   occupied cell holds about k/2 points);
2. the points of the 3 x 3 x 3 cells around a cell are copied once, and every query
   of the cell computes its squared distances to them;
3. the k-th smallest is found by counting (``#{d <= t}``, a loop the compiler
   vectorises) while narrowing ``t``, starting from an upper bound carried over from the
   previous query (``kth(q) <= kth(q') + |q - q'|``, the triangle inequality);
4. the answer is exact when the k-th distance is no larger than the distance from the
   query to the boundary of the searched block; otherwise the k-th distance found (or
   the bound, if smaller) bounds the true one, and every cell meeting the ball of that
   radius is searched: the answer is then exact;
5. a point whose block holds fewer than k points takes its bound from the blocks of
   5 x 5 x 5 and 7 x 7 x 7 cells; where one cell size cannot fit the density (no k
   points within 3 cells, or more than 48 k in the block: sensor range falloff, dense
   blobs), the points are answered by an exact kd-tree (pykdtree) instead, so no cloud
   costs much more than a kd-tree would (when such points are few, the grid takes them
   too, looking up to 12 cells away, as a kd-tree is not worth building for them; only
   what is still left, such as a far outlier, goes to the tree).

The cell size only changes the speed, never the answer. Distances are the same
float64 numbers a brute-force search computes, and their square roots are summed in
ascending order: the answer's bits depend only on the point's k nearest neighbours and
the coordinate origin, not on the cell size, on which other points are present (a tile)
or on the path (grid or kd-tree). It differs from ``numpy.mean`` over the sorted
distances only by summation order (last bits).
Results do not depend on the number of threads: the work is cut into a fixed number of
chunks.
"""

from __future__ import annotations

import logging
from typing import Literal, overload

import numpy as np
import numpy.typing as npt
from numba import njit, prange

from mtls.cluster.grid import (
    MAX_CELLS_PER_AXIS,
    bounds,
    cell_keys_from,
    count_runs,
    gather_block_grown,
    seek,
    sorted_grid,
    stable_key_order,
)

__all__ = ["mean_knn_distance", "kd_tree_mean"]

log = logging.getLogger(__name__)

_N_CHUNKS = 64  #: fixed work split (not the thread count), so results never depend on the machine
_CELL_FILL = 0.5  #: points per occupied cell per neighbour sought (best of 0.25-1 on twin clouds, k = 20)
_MAX_BLOCK_PER_K = 48  #: a 3^3 block holding more than this many points per neighbour goes to the kd-tree
_RINGS = 3  #: a point with fewer than k neighbours in this many cells around it goes to the kd-tree
_RINGS_FEW = 12  #: the same when such points are few (searching 25^3 cells costs less than building the tree)


@njit(cache=True, inline="always")
def _count_le(d, m, t):
    c = 0
    for j in range(m):
        c += d[j] <= t
    return c


@njit(cache=True)
def _select(a, n, kk):
    """Quickselect: reorder ``a[:n]`` so that ``a[:kk]`` holds its ``kk`` smallest values; return the largest."""
    lo = 0
    hi = n - 1
    t = kk - 1
    while hi > lo:
        mid = (lo + hi) >> 1
        if a[mid] < a[lo]:
            a[mid], a[lo] = a[lo], a[mid]
        if a[hi] < a[lo]:
            a[hi], a[lo] = a[lo], a[hi]
        if a[mid] < a[hi]:
            a[mid], a[hi] = a[hi], a[mid]
        pivot = a[hi]  # median of three
        i = lo
        for j in range(lo, hi):
            if a[j] < pivot:
                a[i], a[j] = a[j], a[i]
                i += 1
        a[i], a[hi] = a[hi], a[i]
        if i == t:
            break
        if i < t:
            lo = i + 1
        else:
            hi = i - 1
    return a[t]


@njit(cache=True, inline="always")
def _narrow(d, m, kk, lo, c_lo, hi, c_hi, stop):
    """Shrink [lo, hi] around the ``kk``-th smallest of ``d[:m]`` (counts: ``#{d <= t}``) until the count at
    ``hi`` is ``kk`` or at most ``stop``, or the interval cannot shrink; returns (lo, c_lo, hi, c_hi)."""
    steps = 0
    while c_lo < kk < c_hi and c_hi > stop and steps < 60:
        # interpolate: on a surface the count grows about linearly with the squared distance
        t = lo + (hi - lo) * (kk - c_lo + 0.5) / (c_hi - c_lo)
        if not lo < t < hi:
            t = 0.5 * (lo + hi)
            if not lo < t < hi:
                break
        c = _count_le(d, m, t)
        if c < kk:
            lo, c_lo = t, c
        else:
            hi, c_hi = t, c
        steps += 1
    return lo, c_lo, hi, c_hi


@njit(cache=True, inline="always")
def _sum_sqrt_ascending(a, kk):
    """Sort ``a[:kk]`` (insertion sort: kk is small) and sum the square roots in ascending order, so that the
    mean does not depend on the order in which the candidates were found (cell size, tile, kd-tree)."""
    for i in range(1, kk):
        v = a[i]
        j = i - 1
        while j >= 0 and a[j] > v:
            a[j + 1] = a[j]
            j -= 1
        a[j + 1] = v
    acc = 0.0
    for j in range(kk):
        acc += np.sqrt(a[j])
    return acc


@njit(cache=True)
def _smallest(d, m, kk, bound, work):
    """The ``kk``-th smallest of ``d[:m]`` and the sum of the square roots of the ``kk`` smallest.

    ``bound`` is an upper bound of the answer known beforehand; when fewer than ``kk``
    values are <= bound, returns (-1, 0). ``work`` is scratch space of at least ``m``.
    The values <= the bound are copied to ``work`` once few enough remain, and the search
    goes on there; the sum runs over the chosen values in ascending order (canonical: the
    same bits whichever grid or tile found them).
    """
    hi = bound
    c_hi = _count_le(d, m, hi)
    if c_hi < kk:
        return -1.0, 0.0
    if c_hi == kk:
        src = d
        n = m
    else:
        lo = -1e-300  # below every squared distance: its count is 0 without counting
        c_lo = 0
        lo, c_lo, hi, c_hi = _narrow(d, m, kk, lo, c_lo, hi, c_hi, 2 * kk + 16)
        n = 0
        for j in range(m):  # keep the values <= hi, in order (branch-free)
            v = d[j]
            work[n] = v
            n += v <= hi
        src = work
        lo, c_lo, hi, c_hi = _narrow(work, n, kk, lo, c_lo, hi, c_hi, kk)
        if c_hi != kk:  # ties at the k-th distance: an exact selection
            kth = _select(work, n, kk)
            return kth, _sum_sqrt_ascending(work, kk)
    t = 0
    kth = 0.0
    for j in range(n):  # the kk values <= hi, to the front of work (in place when src is work: t <= j)
        v = src[j]
        if v <= hi:
            work[t] = v
            t += 1
            kth = max(kth, v)
    return kth, _sum_sqrt_ascending(work, kk)


@njit(cache=True, inline="always")
def _clearance2(x0, x1, x2, cx, cy, cz, r, h):
    """Squared distance from a point of cell (cx, cy, cz) to the boundary of the block of cells within ``r`` of it."""
    lim = min(min(x0 - (cx - r) * h, (cx + r + 1) * h - x0), min(x1 - (cy - r) * h, (cy + r + 1) * h - x1))
    lim = min(lim, min(x2 - (cz - r) * h, (cz + r + 1) * h - x2)) - 1e-9 * h  # rounding margin
    return lim * lim if lim > 0 else -1.0


@njit(cache=True)
def _query_ball(p, keys, columns, dims, i, h, kk, bound, d, work):
    """One query over every cell that meets the ball of squared radius ``bound`` around point ``i``.

    ``bound`` must be an upper bound of the point's k-th squared distance: every point that
    can be among its k nearest lies in those cells, so the answer is exact. Returns (-1, 0)
    when ``d`` is too small to hold the candidates.
    """
    ny = dims[1]
    nz = dims[2]
    x0 = p[i, 0]
    x1 = p[i, 1]
    x2 = p[i, 2]
    rad = np.sqrt(bound) * (1.0 + 1e-12) + 1e-12 * h
    x_lo = max(np.int64((x0 - rad) / h), 0) if x0 > rad else 0
    y_lo = max(np.int64((x1 - rad) / h), 0) if x1 > rad else 0
    z_lo = max(np.int64((x2 - rad) / h), 0) if x2 > rad else 0
    x_hi = min(np.int64((x0 + rad) / h), dims[0] - 1)
    y_hi = min(np.int64((x1 + rad) / h), ny - 1)
    z_hi = min(np.int64((x2 + rad) / h), nz - 1)
    lim = bound * (1.0 + 1e-9)
    m = 0
    for x in range(x_lo, x_hi + 1):
        gx = max(max(x * h - x0, x0 - (x + 1) * h), 0.0)
        for y in range(y_lo, y_hi + 1):
            gy = max(max(y * h - x1, x1 - (y + 1) * h), 0.0)
            g2 = gx * gx + gy * gy
            if g2 > lim:
                continue  # this column of cells lies outside the ball
            rz = np.sqrt(lim - g2) * (1.0 + 1e-12) + 1e-12 * h  # the ball's half-height over the column
            zc_lo = max(np.int64((x2 - rz) / h), z_lo) if x2 > rz else z_lo
            zc_hi = min(np.int64((x2 + rz) / h), z_hi)
            top = (x * ny + y) * nz + zc_hi
            j = seek(keys, columns, dims, x, y, zc_lo)
            while j < keys.shape[0] and keys[j] <= top:  # a column of cells is one run of sorted keys
                if m == d.shape[0]:
                    return -1.0, 0.0
                e0 = p[j, 0] - x0
                e1 = p[j, 1] - x1
                e2 = p[j, 2] - x2
                v = e0 * e0 + e1 * e1 + e2 * e2
                d[m] = v
                m += v <= lim  # only points inside the ball can be among the k nearest
                j += 1
    return _smallest(d, m, kk, lim, work)


@njit(cache=True)
def _query_ball_grown(p, keys, columns, dims, i, h, kk, bound, d, work):
    """:func:`_query_ball` with its buffers replaced by larger ones until the candidates fit.

    Returns (kth, sum of square roots, d, work)."""
    while True:
        kth, acc = _query_ball(p, keys, columns, dims, i, h, kk, bound, d, work)
        if kth >= 0:
            return kth, acc, d, work
        d = np.empty(4 * d.shape[0])
        work = np.empty(d.shape[0])


@njit(cache=True)
def _ring_bound(p, keys, columns, dims, i, cx, cy, cz, kk, r_max):
    """Upper bound of point ``i``'s k-th squared distance from the blocks of 5^3, ..., (2 r_max + 1)^3 cells
    around its cell, for a point whose 3^3 block holds fewer than k points; -1 when none holds k."""
    bx = np.empty(256)
    by = np.empty(256)
    bz = np.empty(256)
    for r in range(2, r_max + 1):
        m, bx, by, bz = gather_block_grown(p, keys, columns, dims, cx, cy, cz, r, bx, by, bz)
        if m >= kk:
            d = np.empty(m)
            for j in range(m):
                e0 = bx[j] - p[i, 0]
                e1 = by[j] - p[i, 1]
                e2 = bz[j] - p[i, 2]
                d[j] = e0 * e0 + e1 * e1 + e2 * e2
            kth, _ = _smallest(d, m, kk, np.inf, np.empty(m))
            return kth
    return -1.0


@njit(cache=True, parallel=True)
def _mean_knn_sorted(p, keys, columns, starts, cells, dims, h, kk, cell_list, max_block, max_ring, out, out_kth,
                     n_chunks):
    """Mean distance to the ``kk - 1`` nearest other points, for the points (sorted by cell key) of the cells
    in ``cell_list``, written into ``out``; -1 for the points left to a kd-tree: those of cells whose block
    holds more than ``max_block`` points, and those with fewer than ``kk`` points within ``max_ring`` cells."""
    n_cells = cell_list.shape[0]
    r_all = max(dims[0], max(dims[1], dims[2]))
    per_chunk = (n_cells + n_chunks - 1) // n_chunks
    for chunk in prange(n_chunks):
        bx = np.empty(1024)
        by = np.empty(1024)
        bz = np.empty(1024)
        d = np.empty(1024)
        work = np.empty(1024)
        big = np.empty(8192)
        big_work = np.empty(8192)
        prev = -1.0
        px = 0.0
        py = 0.0
        pz = 0.0
        for t in range(chunk * per_chunk, min(n_cells, (chunk + 1) * per_chunk)):
            c = cell_list[t]
            cx = cells[c, 0]
            cy = cells[c, 1]
            cz = cells[c, 2]
            m, bx, by, bz = gather_block_grown(p, keys, columns, dims, cx, cy, cz, 1, bx, by, bz)
            if m > max_block:  # too dense here for this cell size
                for i in range(starts[c], starts[c + 1]):
                    out[i] = -1.0
                continue
            if m < kk:  # too sparse: a bound from a few rings of cells, then the ball; or the kd-tree
                for i in range(starts[c], starts[c + 1]):
                    out[i] = -1.0
                    bound = _ring_bound(p, keys, columns, dims, i, cx, cy, cz, kk, max_ring)
                    if bound >= 0:
                        kth, acc, big, big_work = _query_ball_grown(p, keys, columns, dims, i, h, kk, bound, big,
                                                                    big_work)
                        out[i] = acc / (kk - 1)
                        out_kth[i] = kth
                continue
            if d.shape[0] < bx.shape[0]:
                d = np.empty(bx.shape[0])
                work = np.empty(bx.shape[0])
            for i in range(starts[c], starts[c + 1]):
                x0 = p[i, 0]
                x1 = p[i, 1]
                x2 = p[i, 2]
                for j in range(m):
                    e0 = bx[j] - x0
                    e1 = by[j] - x1
                    e2 = bz[j] - x2
                    d[j] = e0 * e0 + e1 * e1 + e2 * e2
                bound = np.inf
                if prev >= 0.0:
                    g = np.sqrt((x0 - px) ** 2 + (x1 - py) ** 2 + (x2 - pz) ** 2) + prev
                    bound = g * g * (1.0 + 1e-12)
                kth, acc = _smallest(d, m, kk, bound, work)
                if r_all > 1 and not (kth >= 0 and kth <= _clearance2(x0, x1, x2, cx, cy, cz, 1, h)):
                    # the ball that must hold the k nearest pokes out of the block: search exactly that ball
                    if kth < 0:  # fewer than k within the carried bound: the block's own k-th bounds it tighter
                        kth, acc = _smallest(d, m, kk, np.inf, work)
                    bound = min(bound, kth)
                    kth, acc, big, big_work = _query_ball_grown(p, keys, columns, dims, i, h, kk, bound, big, big_work)
                out[i] = acc / (kk - 1)
                out_kth[i] = kth
                prev = np.sqrt(kth)
                px = x0
                py = x1
                pz = x2
    return out


@overload
def mean_knn_distance(xyz: npt.ArrayLike, k: int, *, origin: npt.ArrayLike | None = ...,
                      return_kth: Literal[False] = ...) -> np.ndarray: ...
@overload
def mean_knn_distance(xyz: npt.ArrayLike, k: int, *, origin: npt.ArrayLike | None = ...,
                      return_kth: Literal[True]) -> tuple[np.ndarray, np.ndarray]: ...
def mean_knn_distance(xyz: npt.ArrayLike, k: int, *, origin: npt.ArrayLike | None = None,
                      return_kth: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Mean distance of each point to its ``k`` nearest other points, shape (N,), metres.

    Exact (see the module notes). With fewer than ``k + 1`` points, ``k`` becomes
    N - 1; a single point gets 0. Coordinates are taken relative to the cloud's
    minimum (or to ``origin``, at or below every point), so UTM magnitudes cost no
    precision; each mean is the sum of the k distances in ascending order, so a point's
    answer is the same bits in any subset of the cloud that holds its k nearest
    neighbours, given the same ``origin`` (what tiling needs, :mod:`mtls.cluster.tiles`).
    With ``return_kth``, also the distance to the k-th nearest (m, (N,)).
    """
    p = np.ascontiguousarray(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    n = p.shape[0]
    if n <= 1:
        return (np.zeros(n), np.zeros(n)) if return_kth else np.zeros(n)
    kk = min(int(k), n - 1) + 1  # the point itself is its own nearest neighbour, at distance 0
    lo, hi = bounds(p)
    if origin is not None:
        lo = np.asarray(origin, dtype=np.float64).reshape(3)
    extent = hi - lo
    floor_h = max(float(extent.max()) / (MAX_CELLS_PER_AXIS - 2), 1e-9)  # keys stay in range
    # first guess: points spread over the largest face of the bounding box; then scaled to about kk/3 per cell
    face = float(np.prod(np.sort(np.maximum(extent, floor_h))[1:]))
    target = max(kk * _CELL_FILL, 2.0)
    h = max(float(np.sqrt(target * face / n)), floor_h)
    for attempt in range(3):
        keys = cell_keys_from(p, h, lo, hi)
        order = stable_key_order(keys[0], int(np.prod(keys[2].astype(object))))
        per_cell = n / count_runs(keys[0][order])
        if attempt == 2 or 0.85 * target <= per_cell <= 1.25 * target or (per_cell > target and h <= floor_h):
            break
        h = max(h * float(np.sqrt(target / per_cell)), floor_h)  # counts scale with area on a surface
    g = sorted_grid(p, h, keys=keys, order=order, origin=lo)
    mean_sorted = np.empty(n)
    kth_sorted = np.empty(n)  # squared distance of the k-th nearest
    all_cells = np.arange(g.n_cells)
    r_all = int(g.dims.max())
    _mean_knn_sorted(g.points, g.keys, g.columns, g.starts, g.cells, g.dims, h, kk, all_cells, _MAX_BLOCK_PER_K * kk,
                     _RINGS, mean_sorted, kth_sorted, _N_CHUNKS)
    left = np.flatnonzero(mean_sorted < 0)
    if 0 < left.size <= max(64, n // 256):  # a few: the grid again, with no limit on the block and more rings
        cells_left = np.unique(np.searchsorted(g.starts, left, side="right") - 1)
        _mean_knn_sorted(g.points, g.keys, g.columns, g.starts, g.cells, g.dims, h, kk, cells_left, n,
                         min(r_all, _RINGS_FEW), mean_sorted, kth_sorted, _N_CHUNKS)
        left = np.flatnonzero(mean_sorted < 0)
    if left.size:  # density far from the cell size's (sensor range falloff, dense blobs, far outliers): a kd-tree
        log.debug("mean kNN distance: %d of %d points by kd-tree", left.size, n)
        mean_sorted[left], kth_sorted[left] = kd_tree_mean(g.points, g.points[left], kk)
    out = np.empty(n)
    out[g.order] = mean_sorted
    if not return_kth:
        return out
    kth = np.empty(n)
    kth[g.order] = np.sqrt(kth_sorted)
    return out, kth


def kd_tree_mean(points: np.ndarray, queries: np.ndarray, kk: int) -> np.ndarray:
    """(mean, squared k-th distance) from the kd-tree's ``kk`` nearest (the query itself first), their distances
    recomputed and summed as the grid does (squared coordinate differences, square roots summed in ascending order)."""
    try:
        from pykdtree.kdtree import KDTree

        _, idx = KDTree(points).query(queries, k=kk)
    except ImportError:  # pragma: no cover - pykdtree is in the full install
        from scipy.spatial import cKDTree

        _, idx = cKDTree(points).query(queries, k=kk, workers=-1)
    idx = np.ascontiguousarray(np.asarray(idx, dtype=np.int64).reshape(queries.shape[0], kk))
    return _canonical_means(points, queries, idx)


@njit(cache=True)
def _canonical_means(points, queries, idx):
    n, kk = idx.shape
    out = np.empty(n)
    kth = np.empty(n)
    buf = np.empty(kk)
    for i in range(n):
        for t in range(kk):
            j = idx[i, t]
            e0 = points[j, 0] - queries[i, 0]
            e1 = points[j, 1] - queries[i, 1]
            e2 = points[j, 2] - queries[i, 2]
            buf[t] = e0 * e0 + e1 * e1 + e2 * e2
        out[i] = _sum_sqrt_ascending(buf, kk) / (kk - 1)
        kth[i] = buf[kk - 1]  # sorted by the sum
    return out, kth
