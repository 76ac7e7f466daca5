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
from numba import njit

from mtls.cloud import DetectionTable
from mtls.cluster.hull import convex_hull_volume, convex_hull_volumes

__all__ = ["ClusterFeatures", "cluster_features", "convex_hull_volume", "alpha_shape_volume", "group_slices",
           "detection_table", "pass_columns"]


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

    def select(self, mask: npt.ArrayLike) -> ClusterFeatures:
        """Rows selected by a mask or index."""
        m = np.asarray(mask)
        return ClusterFeatures(*(getattr(self, f)[m] for f in self.__dataclass_fields__))


@njit(cache=True)
def _group_compact(labels, n_ids):
    """Counting sort of labels in [-1, n_ids): stable order of the labelled points, ids, group starts."""
    counts = np.zeros(n_ids, np.int64)
    for i in range(labels.shape[0]):
        if labels[i] >= 0:
            counts[labels[i]] += 1
    ids = np.flatnonzero(counts > 0).astype(np.int64)
    starts = np.zeros(ids.shape[0] + 1, np.int64)
    fill = np.full(n_ids, -1, np.int64)
    for g in range(ids.shape[0]):
        starts[g + 1] = starts[g] + counts[ids[g]]
        fill[ids[g]] = starts[g]
    order = np.empty(starts[-1], np.int64)
    for i in range(labels.shape[0]):
        lab = labels[i]
        if lab >= 0:
            order[fill[lab]] = i
            fill[lab] += 1
    return order, ids, starts


def group_slices(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sort points by label once: returns (order, unique non-negative labels, start offsets incl. end).

    ``order`` lists the points of each label in input order (a stable sort); labels < 0 are left out.
    """
    lab = np.ascontiguousarray(labels, dtype=np.int64)
    top = int(lab.max(initial=-1))
    if top < 4 * lab.size + 1024:  # compact ids (detector labels): a counting sort
        return _group_compact(lab, top + 1)
    order = np.argsort(lab, kind="stable")
    sl = lab[order]
    first = np.searchsorted(sl, 0, "left")
    order = order[first:]
    sl = sl[first:]
    ids, starts = np.unique(sl, return_index=True)
    return order, ids.astype(np.int64), np.append(starts, sl.size).astype(np.int64)


@njit(cache=True)
def _grouped_moments(p, r, order, starts):
    """Per group: local points (relative to the grouped points' minimum), origin, mean, scatter matrix,
    bounding box and mean reflectance, summed in point order (as ``numpy.bincount`` does)."""
    m = order.shape[0]
    c = starts.shape[0] - 1
    origin = np.full(3, np.inf)
    for t in range(m):
        for a in range(3):
            origin[a] = min(origin[a], p[order[t], a])
    local = np.empty((m, 3))
    for t in range(m):
        for a in range(3):
            local[t, a] = p[order[t], a] - origin[a]
    mean = np.zeros((c, 3))
    mom = np.zeros((c, 3, 3))
    lo = np.empty((c, 3))
    hi = np.empty((c, 3))
    mean_r = np.zeros(c)
    for g in range(c):
        a0 = starts[g]
        a1 = starts[g + 1]
        cnt = a1 - a0
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        sr = 0.0
        for a in range(3):
            lo[g, a] = local[a0, a]
            hi[g, a] = local[a0, a]
        for t in range(a0, a1):
            s0 += local[t, 0]
            s1 += local[t, 1]
            s2 += local[t, 2]
            sr += r[order[t]]
            for a in range(3):
                lo[g, a] = min(lo[g, a], local[t, a])
                hi[g, a] = max(hi[g, a], local[t, a])
        mean[g, 0] = s0 / cnt
        mean[g, 1] = s1 / cnt
        mean[g, 2] = s2 / cnt
        mean_r[g] = sr / cnt
        for i in range(3):
            for j in range(i, 3):
                acc = 0.0
                for t in range(a0, a1):
                    acc += (local[t, i] - mean[g, i]) * (local[t, j] - mean[g, j])
                mom[g, i, j] = acc
                mom[g, j, i] = acc
    return local, origin, mean, mom, lo, hi, mean_r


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
    p = np.ascontiguousarray(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    r = np.ascontiguousarray(reflectance_pct, dtype=np.float64)
    order, ids, starts = group_slices(np.asarray(labels, dtype=np.int64))
    c = ids.size
    if c == 0:
        e = np.zeros(0)
        return ClusterFeatures(ids, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), e, e.copy(), e.copy())
    counts = np.diff(starts)
    local, origin, mean_local, mom, lo, hi, mean_r = _grouped_moments(p, r, order, starts)
    psi = _psi_batch(mom, counts, psi_basis)
    if volume_method == "alpha_shape":
        volume = np.array([alpha_shape_volume(local[starts[i]:starts[i + 1]], alpha_shrink) for i in range(c)])
    else:
        volume = convex_hull_volumes(local, starts)
    return ClusterFeatures(ids, counts.astype(np.int64), mean_local + origin, hi - lo, volume, mean_r, psi)


def detection_table(f: ClusterFeatures, extra: dict[str, np.ndarray] | None = None) -> DetectionTable:
    """The detections as a :class:`~mtls.cloud.DetectionTable`: one row per cluster with
    :data:`~mtls.cloud.DETECTION_COLUMNS` (plus the ``extra`` columns, one value per cluster)."""
    rows = []
    for i in range(len(f)):
        row = {
            "id": int(f.ids[i]), "x_m": float(f.centroid[i, 0]), "y_m": float(f.centroid[i, 1]),
            "z_m": float(f.centroid[i, 2]), "n_points": int(f.n_points[i]), "volume_m3": float(f.volume_m3[i]),
            "mean_reflectance_pct": float(f.mean_reflectance_pct[i]), "psi": float(f.psi[i]),
            "extent_x_m": float(f.extent_m[i, 0]), "extent_y_m": float(f.extent_m[i, 1]),
            "extent_z_m": float(f.extent_m[i, 2]),
        }
        for k, v in (extra or {}).items():
            row[k] = v[i].item() if hasattr(v[i], "item") else v[i]
        rows.append(row)
    return DetectionTable(rows)


def pass_columns(source: np.ndarray, labels: np.ndarray, ids: np.ndarray) -> dict[str, np.ndarray]:
    """Which passes (recordings: the cloud's ``point_source_id``) each detection's points come from.

    Parameters
    ----------
    source
        (N,) the pass of each point.
    labels
        (N,) each point's detection id (< 0: none).
    ids
        The detections' ids, in the order of the table's rows.

    Returns
    -------
    dict
        ``pass_id`` (int64: the pass holding most of the detection's points, the lowest on a tie; -1 for an id
        without points) and ``n_passes`` (int64: how many passes hold any of them; 2 for a fruit seen from
        both sides of a row).
    """
    lab = np.asarray(labels, np.int64)
    src = np.asarray(source, np.int64)
    pos = {int(d): i for i, d in enumerate(np.asarray(ids, np.int64))}
    pass_id = np.full(len(pos), -1, np.int64)
    n_passes = np.zeros(len(pos), np.int64)
    best: dict[int, int] = {}
    keep = lab >= 0
    pairs, counts = np.unique(np.column_stack([lab[keep], src[keep]]), axis=0, return_counts=True)
    for (det, pas), n in zip(pairs.tolist(), counts.tolist()):  # sorted by detection, then pass
        i = pos.get(det)
        if i is None:
            continue
        if n > best.get(i, 0):
            pass_id[i], best[i] = pas, n
        n_passes[i] += 1
    return {"pass_id": pass_id, "n_passes": n_passes}
