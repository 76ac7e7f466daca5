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

The authors' public code clusters with Daszykowski's ``dbscan.m`` instead, which differs twice
(``core_rule="more_than"``, ``growth="connected"``; the detector's Table A1 default): a point is
core with at least minPts + 1 points within ε ("more than minPts", as the paper says), and a
cluster grows from every point it reaches that has a neighbour, core or not, so a cluster is
the whole ε-connected component around a core point (tested against a line-by-line port).

The grid has cells of side ε, so each point's neighbours lie in the 27 cells around
it; the points of those cells are copied once per cell and every point of the cell counts
its neighbours among them in one vectorised loop. Nothing stores neighbour lists
(scikit-learn and Open3D do, and run out of memory on a few million dense points). The core points are then joined on a
finer grid of side ε/√3, where all the core points of a cell are ε-neighbours: whole cells
are united at once, and a pair of neighbouring cells is searched only until one pair of
points within ε joins them. The neighbouring cells are found by walking one pointer per
offset along the sorted cell keys, not by a search per cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit, prange

from mtls.cluster.grid import MAX_CELLS_PER_AXIS, bounds, gather_block_grown, seek, sorted_grid
from mtls.errors import InputError

__all__ = ["DbscanGraph", "dbscan", "dbscan_graph", "labels_from_graph", "check_dbscan_args"]

_N_CHUNKS = 64  #: fixed work split, so nothing depends on the thread count

# the 13 (dx, dy, dz_low, dz_high) offsets of the fine cells after a cell in key order, within 2 cells
_FORWARD = np.array([(0, 0, 1, 2)] + [(0, dy, -2, 2) for dy in (1, 2)]
                    + [(dx, dy, -2, 2) for dx in (1, 2) for dy in range(-2, 3)], dtype=np.int64)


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


@njit(cache=True, parallel=True)
def _core_flags(p, keys, columns, starts, cells, dims, eps2, min_points, n_chunks):
    """Core flag of every sorted point: at least ``min_points`` points (itself included) within ε."""
    core = np.zeros(p.shape[0], dtype=np.bool_)
    n_cells = starts.shape[0] - 1
    per_chunk = (n_cells + n_chunks - 1) // n_chunks
    for chunk in prange(n_chunks):
        bx = np.empty(1024)
        by = np.empty(1024)
        bz = np.empty(1024)
        for c in range(chunk * per_chunk, min(n_cells, (chunk + 1) * per_chunk)):
            cx = cells[c, 0]
            cy = cells[c, 1]
            cz = cells[c, 2]
            m, bx, by, bz = gather_block_grown(p, keys, columns, dims, cx, cy, cz, 1, bx, by, bz)
            for i in range(starts[c], starts[c + 1]):
                x0 = p[i, 0]
                x1 = p[i, 1]
                x2 = p[i, 2]
                count = 0
                for j in range(m):
                    e0 = bx[j] - x0
                    e1 = by[j] - x1
                    e2 = bz[j] - x2
                    count += e0 * e0 + e1 * e1 + e2 * e2 <= eps2
                core[i] = count >= min_points
    return core


@njit(cache=True)
def _link_fine(q, keys, starts, cells, dims, eps2, forward):
    """Connected components of the cells of core points on a grid of side ε/√3 (any two points of one cell
    are ε-neighbours, so a cell is united whole): two neighbouring cells are joined as soon as one pair of
    their points is within ε (searched only while the cells are still apart). Returns the root cell of
    every cell."""
    n_cells = starts.shape[0] - 1
    parent = np.arange(n_cells)
    first_key = np.empty(n_cells, np.int64)
    for c in range(n_cells):
        first_key[c] = keys[starts[c]]
    ny = dims[1]
    nz = dims[2]
    n_off = forward.shape[0]
    ptr = np.zeros(n_off, np.int64)  # per offset, the first cell not below its last target: targets only grow
    for c in range(n_cells):
        a0 = starts[c]
        a1 = starts[c + 1]
        cx = cells[c, 0]
        cy = cells[c, 1]
        cz = cells[c, 2]
        ra = _find(parent, c)
        for o in range(n_off):
            x = cx + forward[o, 0]
            y = cy + forward[o, 1]
            if x >= dims[0] or y < 0 or y >= ny:
                continue
            base = (x * ny + y) * nz
            t_lo = base + max(cz + forward[o, 2], 0)
            t_hi = base + min(cz + forward[o, 3], nz - 1)
            g = ptr[o]
            while g < n_cells and first_key[g] < t_lo:
                g += 1
            ptr[o] = g
            while g < n_cells and first_key[g] <= t_hi:
                rb = _find(parent, g)
                if ra != rb:
                    b0 = starts[g]
                    b1 = starts[g + 1]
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
                            ra = rb
                g += 1
    return parent


@njit(cache=True)
def _roots(parent: np.ndarray) -> np.ndarray:
    out = np.empty(parent.shape[0], np.int64)
    for i in range(parent.shape[0]):
        out[i] = _find(parent, i)
    return out


@njit(cache=True)
def _number_components(roots, input_index, n):
    """Label 0, 1, ... of each core point's component, in the order of each component's lowest input index."""
    first = np.full(n, np.iinfo(np.int64).max, np.int64)
    for t in range(roots.shape[0]):
        first[roots[t]] = min(first[roots[t]], input_index[t])
    # components in order of their first input index: walk the input indices once
    root_at = np.full(n, -1, np.int64)
    for r in range(n):
        if first[r] < np.iinfo(np.int64).max:
            root_at[first[r]] = r
    label_of_root = np.full(n, -1, np.int64)
    next_label = 0
    for i in range(n):
        if root_at[i] >= 0:
            label_of_root[root_at[i]] = next_label
            next_label += 1
    out = np.empty(roots.shape[0], np.int64)
    for t in range(roots.shape[0]):
        out[t] = label_of_root[roots[t]]
    return out


def _core_components(q: np.ndarray, eps: float) -> np.ndarray:
    """Component of every core point (given in any order): the position of its component's first point."""
    side = eps / np.sqrt(3.0) * (1.0 - 1e-9)
    g = sorted_grid(q, side, origin=np.zeros(3))  # q is relative to the grid origin already: no second rounding
    parent = _link_fine(g.points, g.keys, g.starts, g.cells, g.dims, float(eps) ** 2, _FORWARD)
    root_cell = _roots(parent)
    # every point -> the first (fine-sorted) point of its root cell -> that point's input position
    first_point = g.starts[:-1][root_cell]
    out = np.empty(q.shape[0], np.int64)
    out[g.order] = g.order[np.repeat(first_point, np.diff(g.starts))]
    return out


@njit(cache=True, parallel=True)
def _borders(p, keys, columns, starts, cells, dims, eps2, core, order, n_chunks):
    """For each non-core point, the sorted index of its nearest core point within ε (-1 if none);
    ties go to the lower input index."""
    nearest = np.full(p.shape[0], -1, dtype=np.int64)
    n_cells = starts.shape[0] - 1
    ny = dims[1]
    nz = dims[2]
    per_chunk = (n_cells + n_chunks - 1) // n_chunks
    for chunk in prange(n_chunks):
        for c in range(chunk * per_chunk, min(n_cells, (chunk + 1) * per_chunk)):
            cx = cells[c, 0]
            cy = cells[c, 1]
            cz = cells[c, 2]
            for i in range(starts[c], starts[c + 1]):
                if core[i]:
                    continue
                best = np.inf
                best_j = -1
                for x in range(max(cx - 1, 0), min(cx + 1, dims[0] - 1) + 1):
                    for y in range(max(cy - 1, 0), min(cy + 1, ny - 1) + 1):
                        base = (x * ny + y) * nz
                        top = base + min(cz + 1, nz - 1)
                        j = seek(keys, columns, dims, x, y, max(cz - 1, 0))
                        while j < keys.shape[0] and keys[j] <= top:
                            if core[j]:
                                d0 = p[j, 0] - p[i, 0]
                                d1 = p[j, 1] - p[i, 1]
                                d2 = p[j, 2] - p[i, 2]
                                d = d0 * d0 + d1 * d1 + d2 * d2
                                if d <= eps2 and (d < best or (d == best and order[j] < order[best_j])):
                                    best = d
                                    best_j = j
                            j += 1
                nearest[i] = best_j
    return nearest


@dataclass(frozen=True)
class DbscanGraph:
    """DBSCAN's graph, in input order, before clusters are numbered (what tiles merge, :mod:`mtls.cluster.tiles`).

    Attributes
    ----------
    core : numpy.ndarray
        bool (N,): core points.
    member : numpy.ndarray
        bool (N,): points of the ε-connected components that make clusters: the core points
        (``growth="core"``), or every point with a neighbour (``"connected"``).
    root : numpy.ndarray
        int64 (N,): for a member, the input index of a member of its component (-1 otherwise).
    nearest : numpy.ndarray
        int64 (N,): for a non-core point, the input index of its nearest core point within ε,
        ties to the lower index (-1 when none, and always with ``growth="connected"``).
    """

    core: np.ndarray
    member: np.ndarray
    root: np.ndarray
    nearest: np.ndarray


def check_dbscan_args(eps_m: float, min_points: int, core_rule: str, growth: str) -> int:
    """Check the arguments of :func:`dbscan` (a ValueError naming the bad one); the neighbours a core point needs."""
    if not eps_m > 0:
        raise ValueError(
            f"The 'eps_m' parameter of dbscan must be a float in the range (0.0, inf). Got {eps_m!r} instead."
        )
    if int(min_points) < 1:
        raise ValueError(f"The 'min_points' parameter of dbscan must be an int >= 1. Got {min_points!r} instead.")
    if core_rule not in ("at_least", "more_than"):
        raise ValueError(f"core_rule must be 'at_least' or 'more_than'; got {core_rule!r}")
    if growth not in ("core", "connected"):
        raise ValueError(f"growth must be 'core' or 'connected'; got {growth!r}")
    return int(min_points) + (1 if core_rule == "more_than" else 0)


def dbscan_graph(xyz: npt.ArrayLike, *, eps_m: float, min_points: int, core_rule: str = "at_least",
                 growth: str = "core", origin: npt.ArrayLike | None = None) -> DbscanGraph:
    """Core flags, components and border links of DBSCAN (see :func:`dbscan` for the parameters).

    ``origin`` (at or below every point; default the points' minimum) is the grid's corner:
    coordinates are taken relative to it, so a tile given the whole cloud's origin computes
    every distance to the same bits as the whole cloud does.
    """
    p = np.ascontiguousarray(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    need = check_dbscan_args(eps_m, min_points, core_rule, growth)
    n = p.shape[0]
    empty = np.zeros(0, np.int64)
    if n == 0:
        return DbscanGraph(np.zeros(0, bool), np.zeros(0, bool), empty, empty)
    lo, hi = bounds(p)
    if origin is not None:
        lo = np.asarray(origin, dtype=np.float64).reshape(3)
    if float((hi - lo).max()) / (eps_m / np.sqrt(3.0)) >= MAX_CELLS_PER_AXIS - 1:
        raise InputError("point extent too large for the grid at this eps; tile the cloud first")
    g = sorted_grid(p, float(eps_m), origin=lo)
    eps2 = float(eps_m) ** 2
    core_s = _core_flags(g.points, g.keys, g.columns, g.starts, g.cells, g.dims, eps2, need, _N_CHUNKS)
    if growth == "connected":  # dbscan.m: every reached point with a neighbour (2 points within eps) grows a cluster
        member_s = _core_flags(g.points, g.keys, g.columns, g.starts, g.cells, g.dims, eps2, 2, _N_CHUNKS) | core_s
    else:
        member_s = core_s
    member_idx = np.flatnonzero(member_s)
    root_s = np.full(n, -1, np.int64)
    if member_idx.size:
        root_s[member_idx] = member_idx[_core_components(g.points[member_idx], float(eps_m))]
    nearest_s = np.full(n, -1, np.int64)
    if growth == "core" and member_idx.size:
        nearest_s = _borders(g.points, g.keys, g.columns, g.starts, g.cells, g.dims, eps2, core_s, g.order, _N_CHUNKS)

    def to_input(values_s: np.ndarray, index: bool) -> np.ndarray:
        out = np.empty(n, values_s.dtype)
        out[g.order] = np.where(values_s >= 0, g.order[np.maximum(values_s, 0)], -1) if index else values_s
        return out

    return DbscanGraph(to_input(core_s, False), to_input(member_s, False), to_input(root_s, True),
                       to_input(nearest_s, True))


def labels_from_graph(graph: DbscanGraph, growth: str) -> np.ndarray:
    """Cluster labels 0, 1, ... in the order of each cluster's lowest index (see :func:`dbscan`), -1 noise.

    Only the partition of ``graph.member`` by ``graph.root`` matters, not which member is a root.
    """
    n = graph.core.size
    labels = np.full(n, -1, np.int64)
    if growth == "connected":
        idx = np.flatnonzero(graph.member)
        with_core = np.zeros(n, bool)
        with_core[graph.root[graph.core]] = True
        idx = idx[with_core[graph.root[idx]]]
        if idx.size:
            labels[idx] = _number_components(graph.root[idx], idx, n)
        return labels
    idx = np.flatnonzero(graph.core)
    if idx.size:
        labels[idx] = _number_components(graph.root[idx], idx, n)
        border = graph.nearest >= 0
        labels[border] = labels[graph.nearest[border]]
    return labels


def dbscan(xyz: npt.ArrayLike, *, eps_m: float, min_points: int, core_rule: str = "at_least",
           growth: str = "core") -> tuple[np.ndarray, np.ndarray]:
    """Cluster points with DBSCAN (Ester et al.), or as the authors' public dbscan.m (Daszykowski) does.

    Parameters
    ----------
    xyz
        Points, shape (N, 3), metres (any frame; coordinates are centred internally).
    eps_m
        Neighbourhood radius ε (inclusive), > 0.
    min_points
        Neighbours (the point included) that make a point core, >= 1.
    core_rule
        ``"at_least"`` (Ester, scikit-learn): core with at least ``min_points`` points within ε, itself
        included; ``"more_than"`` (the paper's text, "more than minPts points", and the public
        ``dbscan.m``: ``length(ind) >= k+1``): at least ``min_points + 1``.
    growth
        ``"core"`` (Ester): clusters are the ε-connected components of the core points, border points
        join their nearest core point; ``"connected"`` (the public ``dbscan.m``): a cluster grows from
        every point it reaches that has a neighbour, core or not, so it is the whole ε-connected
        component (of the points with at least one neighbour) around a core point. Every point of
        such a component gets the cluster; components without a core point are noise.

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
    graph = dbscan_graph(xyz, eps_m=eps_m, min_points=min_points, core_rule=core_rule, growth=growth)
    return labels_from_graph(graph, growth), graph.core
