"""Per-point features for a learned fruit-point classifier (replacing the single reflectance threshold).

Table A1's R_th = 60 % keeps about a quarter of a fruit's points: the rest of an apple
(its limb, where the incidence is grazing, and its half-hidden parts) returns 35-60 %,
as bright leaves do. A point's neighbourhood tells them apart better than its own
reflectance: the reflectance of its ``k`` nearest neighbours (mean, spread, maximum,
share above 60 %), how sparse the neighbourhood is (mean and largest neighbour distance,
m) and its shape (the eigenvalue features of Weinmann et al. 2015: linearity, planarity,
sphericity, and the neighbourhood's size in m).

The neighbourhoods are taken among the *candidate* points only (reflectance at least a
low floor, 35 % by default), so the features do not depend on how much dark foliage
surrounds the fruit.

References
----------
Weinmann, M., Jutzi, B., Hinz, S., Mallet, C. (2015). Semantic point cloud interpretation
based on optimal neighborhoods, relevant features and efficient classifiers. ISPRS Journal
of Photogrammetry and Remote Sensing 105, 286-304.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["POINT_FEATURES", "knn_canonical", "point_features"]

POINT_FEATURES = ("reflectance_pct", "nn_reflectance_mean_pct", "nn_reflectance_std_pct", "nn_reflectance_max_pct",
                  "nn_share_above_60pct", "nn_mean_distance_m", "nn_max_distance_m", "linearity", "planarity",
                  "sphericity", "nn_size_m")


def knn_canonical(local: np.ndarray, kk: int, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``kk`` nearest points (the point itself included) of each point of ``local`` (or of ``rows`` of it):
    (squared distances, indices), both (M, kk), ordered by (squared distance, index).

    Ties at the k-th distance go to the lower index and the squared distances are recomputed
    from the coordinates, so the answer of a point is the same in any subset that holds its
    ``kk`` nearest, in the same relative order (a tile, :mod:`mtls.cluster.tiles`), whatever the
    kd-tree's own tie-breaking.
    """
    n = local.shape[0]
    q_rows = np.arange(n) if rows is None else rows
    try:
        from pykdtree.kdtree import KDTree

        tree = KDTree(local)
    except ImportError:  # pragma: no cover - pykdtree is in the full install
        from scipy.spatial import cKDTree

        tree = cKDTree(local)
    d2_out = np.empty((q_rows.size, kk))
    nn_out = np.empty((q_rows.size, kk), np.int64)
    todo = np.arange(q_rows.size)
    extra = 4
    while todo.size:
        kq = min(kk + extra, n)
        _, nn = tree.query(local[q_rows[todo]], k=kq)
        nn = np.asarray(nn, np.int64).reshape(todo.size, kq)
        e = local[nn] - local[q_rows[todo]][:, None, :]
        d2 = e[..., 0] * e[..., 0] + e[..., 1] * e[..., 1] + e[..., 2] * e[..., 2]
        o = np.lexsort((nn, d2), axis=-1)
        d2 = np.take_along_axis(d2, o, axis=-1)
        nn = np.take_along_axis(nn, o, axis=-1)
        # a tie reaching the last candidate could hide a lower index beyond it: ask again with more
        open_tie = (d2[:, kk - 1] >= d2[:, kq - 1]) & (kq < n) if kq > kk else np.zeros(todo.size, bool)
        done = ~open_tie
        d2_out[todo[done]] = d2[done, :kk]
        nn_out[todo[done]] = nn[done, :kk]
        todo = todo[open_tie]
        extra *= 4
    return d2_out, nn_out


def point_features(xyz: npt.ArrayLike, reflectance_pct: npt.ArrayLike, *, k: int = 16,
                   origin: npt.ArrayLike | None = None, rows: np.ndarray | None = None) -> np.ndarray:
    """The :data:`POINT_FEATURES` of each point among the given ones, float64 (N, 11).

    Parameters
    ----------
    xyz
        The candidate points, (N, 3), metres.
    reflectance_pct
        Their reflectance, %, (N,).
    k
        Neighbours per point, the point itself included (ties to the lower index).
    origin
        Coordinates are taken relative to it (default: the points' mean).
    rows
        Compute the features of these points only (default all): (len(rows), 11).
    """
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(reflectance_pct, dtype=np.float64)
    n = p.shape[0]
    m = n if rows is None else len(rows)
    if n == 0 or m == 0:
        return np.zeros((0, len(POINT_FEATURES)))
    kk = min(int(k), n)
    local = p - (p.mean(axis=0) if origin is None else np.asarray(origin, dtype=np.float64).reshape(3))
    d2, nn = knn_canonical(local, kk, rows)
    dist = np.sqrt(d2)
    rn = r[nn]
    q = local[nn] - local[nn].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", q, q) / kk
    ev = np.clip(np.linalg.eigvalsh(cov)[:, ::-1], 1e-12, None)  # descending
    lin = (ev[:, 0] - ev[:, 1]) / ev[:, 0]
    pla = (ev[:, 1] - ev[:, 2]) / ev[:, 0]
    sph = ev[:, 2] / ev[:, 0]
    rest = dist[:, 1:] if kk > 1 else dist
    own = r if rows is None else r[rows]
    return np.column_stack([own, rn.mean(axis=1), rn.std(axis=1), rn.max(axis=1), (rn >= 60.0).mean(axis=1),
                            rest.mean(axis=1), dist[:, -1], lin, pla, sph, np.sqrt(ev.sum(axis=1))])
