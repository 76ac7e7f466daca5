"""The detector's neighbourhood stages tile by tile along the row, with the same answer as on the whole cloud.

A row is long and narrow, so it is cut along its *principal horizontal axis* u (the leading
eigenvector of the covariance of the points' x, y) into tiles of length L: tile j owns the
points whose position along the row, s = (x - x̄, y - ȳ) · u, lies in [s₀ + jL, s₀ + (j + 1)L)
(the last tile also owns s₀ + nL). A tile works on the points it owns plus a *buffer*: every
point with s within B of the tile. Since |Δs| <= the distance between two points, a point's
neighbours within r are in its tile's buffer whenever r <= B. The stages that look at
neighbours then give exactly the untiled answer:

- **Outlier removal** (:func:`tiled_mean_knn_distance`): each owned point's mean distance to its
  k nearest is computed in its tile with B = 0.25 m, and accepted when the k-th distance is
  below the point's clearance to the buffer's edge; the others are computed again with B
  doubled, until every point is accepted (a far outlier ends up with the whole cloud). The
  mean's bits depend only on the k nearest and the coordinate origin, which every tile
  shares (:func:`mtls.cluster.knn.mean_knn_distance`), so the global μ and σ, gathered over
  all tiles in the cloud's order, are those of the untiled run.
- **DBSCAN** (:func:`tiled_dbscan`), B = 2ε: a tile's count of ε-neighbours is exact for the
  points within ε of the tile, so its core flags, its ε-links between them and its border
  points' nearest core are exact there, and a tile's components are subsets of the true ones
  (a tile sees fewer points, so never a false core point). Every true link has both ends within
  ε of the tile owning one of them, so the union (a union-find over the points, through SciPy's
  connected components of the links each tile reports) is exactly the untiled partition;
  clusters are then numbered by their lowest point index, as the untiled run does.
- **Point features** of the calibrated detector (:func:`tiled_point_features`): each owned
  point's 16 nearest are searched in its tile and accepted like the outlier removal's.

Everything after DBSCAN (features, splitting, the false-positive filter, the models, merging)
runs on whole merged clusters. **Ownership of a detection**: a detection belongs to the tile
that owns its lowest-indexed point (in the detector's canonical order, :mod:`mtls.cluster.order`);
the detections are written once, for the whole cloud, in the untiled order.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mtls.cluster.dbscan import DbscanGraph, check_dbscan_args, dbscan_graph, labels_from_graph
from mtls.cluster.grid import bounds
from mtls.cluster.knn import mean_knn_distance
from mtls.params import check_number

__all__ = ["TilePlan", "plan_tiles", "tiled_mean_knn_distance", "tiled_dbscan", "tiled_point_features",
           "KNN_BUFFER_M"]

log = logging.getLogger(__name__)

KNN_BUFFER_M = 0.25  #: the first buffer of the k-NN stages (doubled for the points it does not cover)
_SLACK_M = 1e-6  #: rounding slack of s (computed relative to the row's centre: errors ~1e-12 m)


@dataclass(frozen=True)
class TilePlan:
    """Tiles of ``tile_m`` along the unit horizontal vector ``axis`` through ``centre_xy``, from ``s_min_m``."""

    tile_m: float
    axis: tuple[float, float]
    centre_xy: tuple[float, float]
    s_min_m: float
    n_tiles: int

    def along(self, xyz: np.ndarray) -> np.ndarray:
        """s, m: each point's position along the row."""
        p = np.asarray(xyz, dtype=np.float64)
        return (p[:, 0] - self.centre_xy[0]) * self.axis[0] + (p[:, 1] - self.centre_xy[1]) * self.axis[1]

    def owner(self, s: np.ndarray) -> np.ndarray:
        """int64: the tile owning each position."""
        j = np.floor((np.asarray(s) - self.s_min_m) / self.tile_m).astype(np.int64)
        return np.clip(j, 0, self.n_tiles - 1)

    def edges(self, j: int) -> tuple[float, float]:
        """[a, b) of tile j (the last tile's b is +inf, the first's a -inf: nothing falls outside)."""
        a = -np.inf if j == 0 else self.s_min_m + j * self.tile_m
        b = np.inf if j == self.n_tiles - 1 else self.s_min_m + (j + 1) * self.tile_m
        return a, b


def plan_tiles(xyz: npt.ArrayLike, tile_m: float) -> TilePlan:
    """Tiles of ``tile_m`` along the points' principal horizontal axis (its sign: first non-zero component > 0)."""
    check_number(tile_m.item() if isinstance(tile_m, np.generic) else tile_m, "tile_m", owner="plan_tiles", low=0.0,
                 low_open=True)
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return TilePlan(float(tile_m), (1.0, 0.0), (0.0, 0.0), 0.0, 1)
    centre = p[:, :2].mean(axis=0)
    d = p[:, :2] - centre
    cov = d.T @ d
    w, v = np.linalg.eigh(cov)
    u = v[:, int(np.argmax(w))]
    if u[0] < 0 or (u[0] == 0 and u[1] < 0):
        u = -u
    plan = TilePlan(float(tile_m), (float(u[0]), float(u[1])), (float(centre[0]), float(centre[1])), 0.0, 1)
    s = plan.along(p)
    n = max(1, int(np.ceil((float(s.max()) - float(s.min())) / tile_m)))
    return TilePlan(plan.tile_m, plan.axis, plan.centre_xy, float(s.min()), n)


def _slab(s: np.ndarray, a: float, b: float, buffer_m: float) -> np.ndarray:
    """Indices (ascending) of the points with s in [a - B, b + B), widened by the rounding slack."""
    return np.flatnonzero((s >= a - buffer_m - _SLACK_M) & (s < b + buffer_m + _SLACK_M))


def _clearance(s: np.ndarray, a: float, b: float, buffer_m: float) -> np.ndarray:
    """Distance along the row from each position to the nearer edge of the buffered tile, less the slack."""
    return np.minimum(s - (a - buffer_m), (b + buffer_m) - s) - 2 * _SLACK_M


def _knn_by_tiles(xyz: np.ndarray, plan: TilePlan, need: int, compute) -> list[np.ndarray]:
    """Run ``compute(slab_indices, rows) -> (values..., kth_m)`` tile by tile with growing buffers.

    ``rows`` are the positions, within the slab, of the tile's points still to answer; an answer
    is kept when its k-th distance is below the point's clearance to the buffer's edge and the
    slab holds at least ``need`` points (else the buffer doubles)."""
    n = xyz.shape[0]
    s = plan.along(xyz)
    own = plan.owner(s)
    span = float(s.max() - s.min())
    results: list[np.ndarray] = []
    for j in range(plan.n_tiles):
        todo = np.flatnonzero(own == j)
        a, b = plan.edges(j)
        buffer_m = KNN_BUFFER_M
        while todo.size:
            idx = _slab(s, a, b, buffer_m)
            whole = idx.size == n or buffer_m > span
            out = compute(idx, np.searchsorted(idx, todo))  # todo is a subset of idx, both ascending
            ok = (np.ones(todo.size, bool) if whole
                  else (out[-1] <= _clearance(s[todo], a, b, buffer_m)) & (idx.size >= need))
            if not results:
                results = [np.empty((n,) + v.shape[1:], v.dtype) for v in out[:-1]]
            for dst, v in zip(results, out[:-1]):
                dst[todo[ok]] = v[ok]
            todo = todo[~ok]
            buffer_m *= 2
    return results


def tiled_mean_knn_distance(xyz: npt.ArrayLike, k: int, plan: TilePlan) -> np.ndarray:
    """:func:`mtls.cluster.knn.mean_knn_distance`, computed tile by tile; the same bits."""
    p = np.ascontiguousarray(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    n = p.shape[0]
    if n <= int(k) + 1 or plan.n_tiles == 1:
        return mean_knn_distance(p, k)
    origin, _ = bounds(p)

    def compute(idx: np.ndarray, rows: np.ndarray):
        mean, kth = mean_knn_distance(p[idx], k, origin=origin, return_kth=True)
        return mean[rows], kth[rows]

    return _knn_by_tiles(p, plan, int(k) + 1, compute)[0]


def tiled_point_features(xyz: npt.ArrayLike, reflectance_pct: npt.ArrayLike, plan: TilePlan, *,
                         k: int = 16) -> np.ndarray:
    """:func:`mtls.cluster.pointfeatures.point_features`, computed tile by tile; the same bits."""
    from mtls.cluster.pointfeatures import point_features

    p = np.ascontiguousarray(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    r = np.asarray(reflectance_pct, dtype=np.float64)
    if p.shape[0] <= int(k) or plan.n_tiles == 1:
        return point_features(p, r, k=k)
    origin = p.mean(axis=0)  # the untiled run's centring, over every point in the same order

    def compute(idx: np.ndarray, rows: np.ndarray):
        f = point_features(p[idx], r[idx], k=k, origin=origin, rows=rows)
        return f, f[:, 6]  # nn_max_distance_m: the distance of the k-th (farthest) neighbour

    return _knn_by_tiles(p, plan, int(k), compute)[0]


def tiled_dbscan(xyz: npt.ArrayLike, plan: TilePlan, *, eps_m: float, min_points: int, core_rule: str = "at_least",
                 growth: str = "core") -> tuple[np.ndarray, np.ndarray]:
    """:func:`mtls.cluster.dbscan.dbscan`, computed tile by tile with a buffer of 2ε: the same labels and core flags."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from mtls.cluster.dbscan import dbscan

    p = np.ascontiguousarray(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    n = p.shape[0]
    check_dbscan_args(eps_m, min_points, core_rule, growth)
    if n == 0 or plan.n_tiles == 1:
        return dbscan(p, eps_m=eps_m, min_points=min_points, core_rule=core_rule, growth=growth)
    origin, _ = bounds(p)
    s = plan.along(p)
    own = plan.owner(s)
    core = np.zeros(n, bool)
    member = np.zeros(n, bool)
    nearest = np.full(n, -1, np.int64)
    links_a: list[np.ndarray] = []
    links_b: list[np.ndarray] = []
    for j in range(plan.n_tiles):
        a, b = plan.edges(j)
        idx = _slab(s, a, b, 2.0 * float(eps_m))
        if idx.size == 0:
            continue
        g = dbscan_graph(p[idx], eps_m=eps_m, min_points=min_points, core_rule=core_rule, growth=growth,
                         origin=origin)
        mine = own[idx] == j
        core[idx[mine]] = g.core[mine]
        member[idx[mine]] = g.member[mine]
        has = mine & (g.nearest >= 0)
        nearest[idx[has]] = idx[g.nearest[has]]
        m = np.flatnonzero(g.member)  # a tile's components are subsets of the true ones: link each to its root
        links_a.append(idx[m])
        links_b.append(idx[g.root[m]])
    ea = np.concatenate(links_a) if links_a else np.zeros(0, np.int64)
    eb = np.concatenate(links_b) if links_b else np.zeros(0, np.int64)
    graph = coo_matrix((np.ones(ea.size, np.int8), (ea, eb)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    root = np.where(member, comp.astype(np.int64), -1)
    log.debug("DBSCAN over %d tiles: %d points, %d core", plan.n_tiles, n, int(core.sum()))
    labels = labels_from_graph(DbscanGraph(core, member, root, nearest), growth)
    return labels, core
