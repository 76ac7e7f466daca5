"""Exact DBSCAN on a uniform grid (numba), linear in memory.

Definitions (Ester et al. 1996, as scikit-learn implements them):

- the ε-neighbourhood of a point holds every point at distance <= ε, the point itself included;
- a point is *core* when its neighbourhood holds at least ``min_points`` points;
- clusters are the connected components of core points, two core points being
  connected when they are ε-neighbours.

So the partition of the core points is exactly scikit-learn's (tested). Cluster
labels are numbered 0, 1, ... in the order of each cluster's lowest core-point
index, which is also scikit-learn's numbering. *Border* points (not core, but
within ε of a core point) join the cluster of their **nearest** core point, ties
going to the lower core-point index: a rule that does not depend on the order of
the points (scikit-learn gives a border point to whichever cluster reaches it first).
Everything else is noise, label -1.

The grid has cells of side ε, so each point's neighbours lie in the 27 cells around
it; nothing stores neighbour lists (scikit-learn and Open3D do, and run out of
memory on a few million dense points). The core points are then joined on a finer
grid of side ε/√3, where all the core points of a cell are ε-neighbours: whole cells
are united at once, and a pair of neighbouring cells is searched only until one pair of
points within ε joins them.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt
from numba import njit, prange

# OpenMP before TBB: the TBB that some machines carry is older than numba accepts and would
# print a warning at the first parallel call; the result is the same with any layer.
numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

__all__ = ["dbscan"]


@njit(cache=True)
def _find(parent: np.ndarray, i: int) -> int:
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:  # path compression
        nxt = parent[i]
        parent[i] = root
        i = nxt
    return root


@njit(cache=True)
def _lower_bound(keys: np.ndarray, key: np.int64) -> int:
    lo, hi = 0, keys.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _cell_span(keys: np.ndarray, key_lo: np.int64, key_hi: np.int64) -> tuple[int, int]:
    """Cells with keys in [key_lo, key_hi]: a column of cells along z is one run of keys (one search, not one per cell)."""
    i0 = _lower_bound(keys, key_lo)
    i1 = i0
    while i1 < keys.shape[0] and keys[i1] <= key_hi:
        i1 += 1
    return i0, i1


@njit(cache=True, parallel=True)
def _count_neighbours(p, cell, ukeys, ustarts, dims, eps2, min_points):
    n = p.shape[0]
    core = np.zeros(n, dtype=np.bool_)
    ny, nz = dims[1], dims[2]
    for i in prange(n):
        cx, cy, cz = cell[i, 0], cell[i, 1], cell[i, 2]
        count = 0
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                base = ((cx + dx) * ny + (cy + dy)) * nz + cz
                c0, c1 = _cell_span(ukeys, base - 1, base + 1)
                for j in range(ustarts[c0], ustarts[c1]):  # the points of up to 3 cells along z, contiguous
                    d0 = p[j, 0] - p[i, 0]
                    d1 = p[j, 1] - p[i, 1]
                    d2 = p[j, 2] - p[i, 2]
                    if d0 * d0 + d1 * d1 + d2 * d2 <= eps2:
                        count += 1
            if count >= min_points:
                break
        core[i] = count >= min_points
    return core


@njit(cache=True)
def _link_fine(q, cells, ukeys, ustarts, dims, eps2):
    """Connected components of core points on a grid of side ε/√3 (any two points of one cell are
    ε-neighbours): cells are united whole, and two neighbouring cells are joined as soon as one pair of
    their points is within ε (searched only while the cells are still apart)."""
    m = q.shape[0]
    parent = np.arange(m)
    n_cells = ukeys.shape[0]
    for c in range(n_cells):
        a = ustarts[c]
        for k in range(a + 1, ustarts[c + 1]):
            parent[k] = a
    ny, nz = dims[1], dims[2]
    for c in range(n_cells):
        a0, a1 = ustarts[c], ustarts[c + 1]
        cx, cy, cz = cells[c, 0], cells[c, 1], cells[c, 2]
        for dx in range(-2, 3):
            for dy in range(-2, 3):
                base = ((cx + dx) * ny + (cy + dy)) * nz + cz
                lo_key = max(base - 2, ukeys[c] + 1)
                if lo_key > base + 2:
                    continue
                g0, g1 = _cell_span(ukeys, lo_key, base + 2)
                for g in range(g0, g1):
                    b0, b1 = ustarts[g], ustarts[g + 1]
                    ra = _find(parent, a0)
                    rb = _find(parent, b0)
                    if ra == rb:
                        continue
                    found = False
                    for i in range(a0, a1):
                        for j in range(b0, b1):
                            d0 = q[j, 0] - q[i, 0]
                            d1 = q[j, 1] - q[i, 1]
                            d2 = q[j, 2] - q[i, 2]
                            if d0 * d0 + d1 * d1 + d2 * d2 <= eps2:
                                found = True
                                break
                        if found:
                            break
                    if found:
                        if ra < rb:
                            parent[rb] = ra
                        else:
                            parent[ra] = rb
    return parent


def _core_components(local: np.ndarray, core: np.ndarray, eps: float) -> np.ndarray:
    """Component root (an index into ``local``) of every core point; -1 elsewhere."""
    idx = np.flatnonzero(core)
    out = np.full(local.shape[0], -1, np.int64)
    if idx.size == 0:
        return out
    q = local[idx]
    side = eps / np.sqrt(3.0) * (1.0 - 1e-9)
    c = np.floor((q - q.min(axis=0)) / side).astype(np.int64) + 2
    dims = c.max(axis=0) + 3
    key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    order = np.argsort(key, kind="stable")
    skey = key[order]
    ukeys, starts = np.unique(skey, return_index=True)
    ustarts = np.append(starts, skey.size).astype(np.int64)
    cells = c[order][starts]
    parent = _link_fine(np.ascontiguousarray(q[order]), np.ascontiguousarray(cells), ukeys, ustarts, dims,
                        float(eps) ** 2)
    roots = _roots(parent)  # positions in the fine-sorted order
    out[idx[order]] = idx[order][roots]
    return out


@njit(cache=True, parallel=True)
def _borders(p, cell, ukeys, ustarts, dims, eps2, core, order):
    """For each non-core point, the sorted index of its nearest core point within ε (-1 if none)."""
    n = p.shape[0]
    nearest = np.full(n, -1, dtype=np.int64)
    ny, nz = dims[1], dims[2]
    for i in prange(n):
        if core[i]:
            continue
        best = np.inf
        best_j = -1
        cx, cy, cz = cell[i, 0], cell[i, 1], cell[i, 2]
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                base = ((cx + dx) * ny + (cy + dy)) * nz + cz
                c0, c1 = _cell_span(ukeys, base - 1, base + 1)
                for j in range(ustarts[c0], ustarts[c1]):
                    if not core[j]:
                        continue
                    d0 = p[j, 0] - p[i, 0]
                    d1 = p[j, 1] - p[i, 1]
                    d2 = p[j, 2] - p[i, 2]
                    d = d0 * d0 + d1 * d1 + d2 * d2
                    if d <= eps2 and (d < best or (d == best and order[j] < order[best_j])):
                        best = d
                        best_j = j
        nearest[i] = best_j
    return nearest


def dbscan(xyz: npt.ArrayLike, *, eps_m: float, min_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Cluster points with DBSCAN.

    Parameters
    ----------
    xyz
        Points, shape (N, 3), metres (any frame; coordinates are centred internally).
    eps_m
        Neighbourhood radius ε (inclusive), > 0.
    min_points
        Neighbours (the point included) that make a point core, >= 1.

    Returns
    -------
    labels : numpy.ndarray
        int64 (N,): cluster per point, -1 for noise.
    core : numpy.ndarray
        bool (N,): core-point flags.

    References
    ----------
    Ester, M., Kriegel, H.-P., Sander, J., Xu, X. (1996). A density-based algorithm for
    discovering clusters in large spatial databases with noise. KDD-96.
    """
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if not eps_m > 0:
        raise ValueError(f"The 'eps_m' parameter of dbscan must be a float in the range (0.0, inf). Got {eps_m!r} instead.")
    if int(min_points) < 1:
        raise ValueError(f"The 'min_points' parameter of dbscan must be an int >= 1. Got {min_points!r} instead.")
    n = p.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    lo = p.min(axis=0)
    local = p - lo
    cell = np.floor(local / eps_m).astype(np.int64) + 1  # +1: neighbour offsets never go negative
    dims = cell.max(axis=0) + 2
    if float(dims[0]) * float(dims[1]) * float(dims[2]) > 2**62:
        raise ValueError("point extent too large for the grid at this eps; tile the cloud first")
    keys = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(keys, kind="stable")
    sp = np.ascontiguousarray(local[order])
    scell = np.ascontiguousarray(cell[order])
    skeys = keys[order]
    ukeys, ustarts = np.unique(skeys, return_index=True)
    ustarts = np.append(ustarts, n).astype(np.int64)
    eps2 = float(eps_m) ** 2
    core_s = _count_neighbours(sp, scell, ukeys, ustarts, dims, eps2, int(min_points))
    # roots -> labels numbered by the lowest original index of each cluster's core points
    roots = _core_components(sp, core_s, float(eps_m))
    core_idx = np.flatnonzero(core_s)
    labels_s = np.full(n, -1, np.int64)
    if core_idx.size:
        first = np.full(n, np.iinfo(np.int64).max, np.int64)
        np.minimum.at(first, roots[core_idx], order[core_idx])
        root_ids = np.unique(roots[core_idx])
        rank = np.argsort(first[root_ids], kind="stable")
        label_of_root = np.empty(n, np.int64)
        label_of_root[root_ids[rank]] = np.arange(root_ids.size)
        labels_s[core_idx] = label_of_root[roots[core_idx]]
        nearest = _borders(sp, scell, ukeys, ustarts, dims, eps2, core_s, order)
        border = nearest >= 0
        labels_s[border] = labels_s[nearest[border]]
    labels = np.empty(n, np.int64)
    labels[order] = labels_s
    core = np.empty(n, bool)
    core[order] = core_s
    return labels, core


@njit(cache=True)
def _roots(parent: np.ndarray) -> np.ndarray:
    out = np.empty(parent.shape[0], np.int64)
    for i in range(parent.shape[0]):
        out[i] = _find(parent, i)
    return out
