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

__all__ = ["POINT_FEATURES", "point_features"]

POINT_FEATURES = ("reflectance_pct", "nn_reflectance_mean_pct", "nn_reflectance_std_pct", "nn_reflectance_max_pct",
                  "nn_share_above_60pct", "nn_mean_distance_m", "nn_max_distance_m", "linearity", "planarity",
                  "sphericity", "nn_size_m")


def point_features(xyz: npt.ArrayLike, reflectance_pct: npt.ArrayLike, *, k: int = 16) -> np.ndarray:
    """The :data:`POINT_FEATURES` of each point among the given ones, float64 (N, 11).

    Parameters
    ----------
    xyz
        The candidate points, (N, 3), metres (centred internally).
    reflectance_pct
        Their reflectance, %, (N,).
    k
        Neighbours per point, the point itself included.
    """
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(reflectance_pct, dtype=np.float64)
    n = p.shape[0]
    if n == 0:
        return np.zeros((0, len(POINT_FEATURES)))
    kk = min(int(k), n)
    local = p - p.mean(axis=0)
    try:
        from pykdtree.kdtree import KDTree

        dist, nn = KDTree(local).query(local, k=kk)
    except ImportError:  # pragma: no cover - pykdtree is in the full install
        from scipy.spatial import cKDTree

        dist, nn = cKDTree(local).query(local, k=kk)
    dist = np.asarray(dist, np.float64).reshape(n, kk)
    nn = np.asarray(nn, np.int64).reshape(n, kk)
    rn = r[nn]
    q = local[nn] - local[nn].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", q, q) / kk
    ev = np.clip(np.linalg.eigvalsh(cov)[:, ::-1], 1e-12, None)  # descending
    lin = (ev[:, 0] - ev[:, 1]) / ev[:, 0]
    pla = (ev[:, 1] - ev[:, 2]) / ev[:, 0]
    sph = ev[:, 2] / ev[:, 0]
    rest = dist[:, 1:] if kk > 1 else dist
    return np.column_stack([r, rn.mean(axis=1), rn.std(axis=1), rn.max(axis=1), (rn >= 60.0).mean(axis=1),
                            rest.mean(axis=1), dist[:, -1], lin, pla, sph, np.sqrt(ev.sum(axis=1))])
