"""Cluster features of Gené-Mola et al. (2019), Section 2.3.2.2: V, P, R̄ and Ψ.

- P: number of points of the cluster.
- R̄: mean reflectance of its points, %.
- V: volume enclosed by its boundary points, m³. The public MATLAB code
  (``CCfeatureExtraction.m``) calls ``boundary(P, 0)``, whose shrink factor 0 is the
  convex hull: the default here. ``volume_method="alpha_shape"`` gives a tighter,
  MATLAB ``boundary``-like alpha shape (see :func:`alpha_shape_volume`).
- Ψ = 27·λ1n·λ2n·λ3n with the λ normalised to sum 1 (1 for a sphere, 0 for a plane
  or a line). The paper's text says eigenvalues of the cluster's covariance; the
  public code normalises the *singular values* of the centred points (square roots
  of the eigenvalues), and Table A1's Ψ thresholds were tuned with it, so
  ``psi_basis="singular_values"`` is the default and ``"eigenvalues"`` the option.
  Clusters of fewer than 3 points get Ψ = 0 (the code's [1, 0, 0]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mtls.cluster.hull import convex_hull_volume, convex_hull_volumes

__all__ = ["ClusterFeatures", "cluster_features", "convex_hull_volume", "alpha_shape_volume", "group_slices"]


@dataclass(frozen=True)
class ClusterFeatures:
    """Features of each cluster, one row per cluster id (all arrays have the same length C)."""

    ids: np.ndarray  #: cluster id (the label in the per-point column), int64 (C,)
    n_points: np.ndarray  #: P, int64 (C,)
    centroid: np.ndarray  #: mean position, float64 (C, 3), same frame as the points
    extent_m: np.ndarray  #: bounding-box edge lengths, float64 (C, 3)
    volume_m3: np.ndarray  #: V, float64 (C,)
    mean_reflectance_pct: np.ndarray  #: R̄, float64 (C,)
    psi: np.ndarray  #: Ψ, float64 (C,)

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def select(self, mask: npt.ArrayLike) -> "ClusterFeatures":
        """Rows selected by a mask or index."""
        m = np.asarray(mask)
        return ClusterFeatures(*(getattr(self, f)[m] for f in self.__dataclass_fields__))


def group_slices(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sort points by label once: returns (order, unique non-negative labels, start offsets incl. end)."""
    order = np.argsort(labels, kind="stable")
    sl = labels[order]
    first = np.searchsorted(sl, 0, "left")
    order = order[first:]
    sl = sl[first:]
    ids, starts = np.unique(sl, return_index=True)
    return order, ids.astype(np.int64), np.append(starts, sl.size).astype(np.int64)


def alpha_shape_volume(points: np.ndarray, shrink: float = 0.5) -> float:
    """Volume of an alpha shape between the convex hull (``shrink`` 0) and the tightest single region (1).

    The Delaunay tetrahedra are kept when their circumradius is at most
    α = α_crit + (1 - shrink)·(α_max - α_crit), where α_max is the largest
    circumradius (the hull) and α_crit the smallest α that still leaves every point
    on a kept tetrahedron, the spirit of MATLAB's ``boundary(P, shrink)``; it is an
    approximation of it, not a copy.
    """
    if points.shape[0] < 4:
        return 0.0
    from scipy.spatial import Delaunay, QhullError

    p = points - points.mean(axis=0)
    try:
        tri = Delaunay(p)
    except (QhullError, ValueError):
        return 0.0
    t = p[tri.simplices]  # (T, 4, 3)
    a = t[:, 1] - t[:, 0]
    b = t[:, 2] - t[:, 0]
    c = t[:, 3] - t[:, 0]
    vol = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0
    ok = vol > 1e-18
    if not ok.any():
        return 0.0
    # circumradius: |a|²(b×c) + |b|²(c×a) + |c|²(a×b) over 12·vol
    num = (np.sum(a * a, 1)[:, None] * np.cross(b, c) + np.sum(b * b, 1)[:, None] * np.cross(c, a)
           + np.sum(c * c, 1)[:, None] * np.cross(a, b))
    r = np.full(vol.shape, np.inf)
    r[ok] = np.linalg.norm(num[ok], axis=1) / (12.0 * vol[ok])
    # α_crit: every vertex keeps its smallest-radius tetrahedron
    best = np.full(p.shape[0], np.inf)
    for k in range(4):
        np.minimum.at(best, tri.simplices[:, k], r)
    alpha_crit = float(best[np.isfinite(best)].max()) if np.isfinite(best).any() else float(r[ok].max())
    alpha_max = float(r[ok].max())
    alpha = alpha_crit + (1.0 - shrink) * (alpha_max - alpha_crit)
    return float(vol[ok & (r <= alpha)].sum())


def _psi_batch(centred_moments: np.ndarray, counts: np.ndarray, basis: str) -> np.ndarray:
    """Ψ from per-cluster scatter matrices (C, 3, 3)."""
    lam = np.linalg.eigvalsh(centred_moments)  # ascending, ∝ variances along the principal axes
    lam = np.clip(lam, 0.0, None)
    vals = np.sqrt(lam) if basis == "singular_values" else lam
    total = vals.sum(axis=1)
    psi = np.zeros(vals.shape[0])
    good = (total > 0) & (counts >= 3)
    norm = vals[good] / total[good, None]
    psi[good] = 27.0 * norm.prod(axis=1)
    return psi


def cluster_features(
    xyz: npt.ArrayLike,
    reflectance_pct: npt.ArrayLike,
    labels: npt.ArrayLike,
    *,
    volume_method: str = "convex_hull",
    alpha_shrink: float = 0.5,
    psi_basis: str = "singular_values",
) -> ClusterFeatures:
    """Compute V, P, R̄, Ψ (plus centroid and extent) for every cluster label >= 0.

    Parameters
    ----------
    xyz
        Points, shape (N, 3), metres.
    reflectance_pct
        Reflectance per point, %, shape (N,).
    labels
        Cluster id per point, -1 for none, shape (N,).
    volume_method, alpha_shrink, psi_basis
        See the module docstring.

    Returns
    -------
    ClusterFeatures
        Rows in increasing cluster id.
    """
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(reflectance_pct, dtype=np.float64)
    lab = np.asarray(labels, dtype=np.int64)
    order, ids, starts = group_slices(lab)
    c = ids.size
    if c == 0:
        e = np.zeros(0)
        return ClusterFeatures(ids, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), e, e.copy(), e.copy())
    counts = np.diff(starts)
    seg = np.repeat(np.arange(c), counts)
    ps = p[order]
    origin = ps.min(axis=0)
    local = ps - origin
    sums = np.stack([np.bincount(seg, weights=local[:, k], minlength=c) for k in range(3)], axis=1)
    mean_local = sums / counts[:, None]
    centred = local - mean_local[seg]
    mom = np.empty((c, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            v = np.bincount(seg, weights=centred[:, i] * centred[:, j], minlength=c)
            mom[:, i, j] = v
            mom[:, j, i] = v
    psi = _psi_batch(mom, counts, psi_basis)
    mean_r = np.bincount(seg, weights=r[order], minlength=c) / counts
    lo = np.stack([np.minimum.reduceat(local[:, k], starts[:-1]) for k in range(3)], axis=1)
    hi = np.stack([np.maximum.reduceat(local[:, k], starts[:-1]) for k in range(3)], axis=1)
    if volume_method == "alpha_shape":
        volume = np.array([alpha_shape_volume(local[starts[i]:starts[i + 1]], alpha_shrink) for i in range(c)])
    else:
        volume = convex_hull_volumes(local, starts)
    return ClusterFeatures(ids, counts.astype(np.int64), mean_local + origin, hi - lo, volume, mean_r, psi)
