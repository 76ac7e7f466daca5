"""Joining the views of one fruit: clusters that are one apple seen from different passes.

Two passes along the two sides of a row see the two halves of an apple; with their different RTK
errors and the gap at the fruit's rim, the halves rarely touch within DBSCAN's ε and become two
clusters, which the detector counts as two apples. This step (not in Gené-Mola et al. 2019, whose
detector it leaves unchanged when ``join = "none"``, the default) runs after the splitting and
before the false-positive filter, and joins two clusters when

1. most of their points come from different passes: the cloud's ``point_source_id`` (``mtls georef``
   and ``mtls merge`` number the recordings 1, 2, ...), or, where that column is absent or holds one
   value, the acquisition ``time``: mean times at least ``join_pass_gap_s`` (30 s) apart (a VLP-16
   mounted vertically sees a fruit for about 10 s of one pass at 0.125 m/s, its fan of ±15° sweeping
   1.3 m along the row; a fruit near the row's end, where one pass ends and the other begins, may be
   seen twice within less, and is then left unjoined);
2. one sphere explains both (:func:`fit_sphere_ls`, a geometric least-squares fit of the union): its
   RMS radial residual over *each* of the two clusters is at most ``join_rms_frac`` of the radius;
3. the fitted diameter is that of an apple (``join_diameter_min_m`` to ``join_diameter_max_m``);
4. the gap between them (the shortest distance between their points) is at most ``join_gap_frac`` of
   the fitted diameter.

Candidate pairs have centroids within ``join_diameter_max_m``. They are tried in order of the union's
residual (the best first), and each join is of the two *groups* the pair belongs to by then, checked
again as a whole: a group holds at most one cluster of each pass (pieces of one pass are never joined,
as the paper's detector leaves them), and one sphere must explain it all. The joined cluster keeps the
lowest id of its parts.

Two touching apples side by side give a union about two apples long: its sphere is too large, and they
stay apart (``tests/cluster/test_join.py``). The defaults were read off the twin (paper preset, seed 1,
77 mm Fuji, both sides, S+M2+FPr): of the pairs of detections from different passes within 12 cm, the 94
that are one apple have a union diameter of 86-128 mm (10th-90th percentile; the pass offset and the
range noise widen it), a residual of 16-24 % of the radius and a gap of 14-51 % of the diameter; the
pairs of two apples, 126 mm and more. Joining pieces of one pass that face opposite ways (tried as a
fallback without pass ids) joined 23 wrong pairs and no right one there, so one pass is never joined
with itself.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from mtls.cluster.features import group_slices

__all__ = ["JoinSettings", "SphereLS", "fit_sphere_ls", "join_views", "pair_geometry", "candidate_pairs"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class JoinSettings:
    """The join's thresholds (:class:`~mtls.params.DetectionParams` ``join*`` fields, checked there)."""

    rms_frac: float = 0.3  #: most RMS radial residual per part, as a fraction of the fitted radius
    gap_frac: float = 0.6  #: most gap between the parts, as a fraction of the fitted diameter
    diameter_min_m: float = 0.04
    diameter_max_m: float = 0.13
    pass_gap_s: float = 30.0  #: without pass ids: mean times at least this far apart are two passes

    @classmethod
    def from_params(cls, params) -> JoinSettings:
        """The settings of a :class:`~mtls.params.DetectionParams` (whose ``join`` is not ``"none"``)."""
        return cls(rms_frac=params.join_rms_frac, gap_frac=params.join_gap_frac,
                   diameter_min_m=params.join_diameter_min_m, diameter_max_m=params.join_diameter_max_m,
                   pass_gap_s=params.join_pass_gap_s)


@dataclass(frozen=True)
class SphereLS:
    """A least-squares sphere."""

    centre: np.ndarray  #: (3,), the points' frame
    radius_m: float


def fit_sphere_ls(points: np.ndarray, *, iterations: int = 10) -> SphereLS | None:
    """Geometric least-squares sphere of ``points`` (N, 3): the algebraic fit (|p|² = 2 c·p + r² - |c|²),
    refined by Gauss-Newton on the radial residuals |p - c| - r; None for fewer than 4 points or a
    degenerate set (coplanar, collinear).

    The algebraic fit alone shrinks the sphere of a noisy cap; the refinement minimises the sum of
    squared radial distances, the quantity the join's residual reads.
    """
    p = np.asarray(points, np.float64)
    if len(p) < 4:
        return None
    origin = p.mean(axis=0)
    q = p - origin
    a = np.column_stack([2 * q, np.ones(len(q))])
    sol, _, rank, _ = np.linalg.lstsq(a, (q * q).sum(axis=1), rcond=None)
    if rank < 4:
        return None
    c = sol[:3]
    r2 = sol[3] + c @ c
    if not r2 > 0:
        return None
    r = float(np.sqrt(r2))
    for _ in range(iterations):
        d = q - c
        dist = np.linalg.norm(d, axis=1)
        if np.any(dist == 0):
            break
        res = dist - r
        jac = np.column_stack([-d / dist[:, None], -np.ones(len(q))])
        step, *_ = np.linalg.lstsq(jac, -res, rcond=None)
        c = c + step[:3]
        r = r + float(step[3])
        if np.abs(step).max() < 1e-7:
            break
    if not (np.isfinite(r) and r > 0 and np.all(np.isfinite(c))):
        return None
    return SphereLS(c + origin, float(r))


def _rms(points: np.ndarray, s: SphereLS) -> float:
    return float(np.sqrt(np.mean((np.linalg.norm(points - s.centre, axis=1) - s.radius_m) ** 2)))


def _gap_m(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    small, large = (a, b) if len(a) <= len(b) else (b, a)
    return float(cKDTree(large).query(small, k=1)[0].min())


def pair_geometry(a: np.ndarray, b: np.ndarray) -> dict[str, float] | None:
    """What the join reads of two clusters' points ``a`` and ``b`` (each (N, 3)): the union's sphere
    (``diameter_m``), the RMS radial residual over each part as a fraction of the radius (``rms_frac``, the
    larger of the two) and the gap between them as a fraction of the diameter (``gap_frac``). None when no
    sphere fits."""
    s = fit_sphere_ls(np.concatenate([a, b]))
    if s is None:
        return None
    diameter = 2 * s.radius_m
    return {"diameter_m": diameter, "rms_frac": max(_rms(a, s), _rms(b, s)) / s.radius_m,
            "gap_frac": _gap_m(a, b) / diameter}


def _accept(g: dict[str, float] | None, s: JoinSettings) -> bool:
    return (g is not None and s.diameter_min_m <= g["diameter_m"] <= s.diameter_max_m
            and g["rms_frac"] <= s.rms_frac and g["gap_frac"] <= s.gap_frac)


def _majority(src: np.ndarray) -> int:
    v, n = np.unique(src, return_counts=True)
    return int(v[np.argmax(n)])  # the lowest pass on a tie


def _views(members: list[np.ndarray], source: np.ndarray | None, time_s: np.ndarray | None
           ) -> tuple[str, np.ndarray] | None:
    """("source", majority pass per cluster) or ("time", mean time per cluster); None: nothing tells passes apart."""
    if source is not None and np.unique(source).size > 1:
        src = np.asarray(source, np.int64)
        return "source", np.array([_majority(src[m]) for m in members])
    if time_s is not None:
        t = np.asarray(time_s, np.float64)
        t0 = float(t.min()) if t.size else 0.0
        return "time", np.array([float(np.mean(t[m] - t0)) for m in members])
    return None


def candidate_pairs(xyz: np.ndarray, labels: np.ndarray, settings: JoinSettings, source: np.ndarray | None = None,
                    time_s: np.ndarray | None = None) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """(cluster ids, each cluster's point indices, index pairs (P, 2) into them): the pairs the join considers,
    of different passes (see :func:`join_views` for ``source`` and ``time_s``) with centroids within
    ``settings.diameter_max_m``, in a fixed order. No pairs when nothing tells passes apart (one pass)."""
    from scipy.spatial import cKDTree

    p = np.asarray(xyz, np.float64)
    order, ids, starts = group_slices(np.asarray(labels, np.int64))
    members = [order[a:b] for a, b in zip(starts[:-1], starts[1:])]
    none = np.zeros((0, 2), np.int64)
    if ids.size < 2:
        return ids, members, none
    views = _views(members, source, time_s)
    if views is None:
        log.info("join: the cloud has neither point_source_id (of several values) nor time to tell passes apart "
                 "(one pass): no cluster joined")
        return ids, members, none
    kind, view = views
    cent = np.array([p[m].mean(axis=0) for m in members])
    pairs = cKDTree(cent).query_pairs(settings.diameter_max_m, output_type="ndarray").astype(np.int64)
    if pairs.size == 0:
        return ids, members, none
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    a, b = pairs[:, 0], pairs[:, 1]
    other = view[a] != view[b] if kind == "source" else np.abs(view[a] - view[b]) >= settings.pass_gap_s
    return ids, members, pairs[other]


def join_views(xyz: np.ndarray, labels: np.ndarray, settings: JoinSettings, source: np.ndarray | None = None,
               time_s: np.ndarray | None = None) -> np.ndarray:
    """Labels after joining the clusters that are one fruit seen from different passes (the module notes).

    Parameters
    ----------
    xyz
        (N, 3) points, metres.
    labels
        (N,) cluster id per point (< 0: none).
    settings
        The thresholds.
    source
        (N,) the pass of each point (the cloud's ``point_source_id``), or None.
    time_s
        (N,) each point's acquisition time, s, or None: what tells the passes apart where ``source`` is
        None or holds one value. With neither, nothing is joined (one pass).

    Returns
    -------
    numpy.ndarray
        int64 (N,): each joined group labelled with the lowest id of its clusters; the others unchanged.
    """
    lab = np.asarray(labels, np.int64)
    p = np.asarray(xyz, np.float64)
    ids, members, pairs = candidate_pairs(p, lab, settings, source, time_s)
    if pairs.size == 0:
        return lab
    kind, view = _views(members, source, time_s) or ("source", np.zeros(ids.size))
    scored: list[tuple[float, int, int]] = []
    for i, j in pairs.tolist():
        g = pair_geometry(p[members[i]], p[members[j]])
        if _accept(g, settings):
            assert g is not None
            scored.append((g["rms_frac"], i, j))
    scored.sort()
    group = np.arange(ids.size)  # union-find over cluster indices; the root is the group's lowest index
    points = {i: members[i] for i in range(ids.size)}
    parts = {i: [i] for i in range(ids.size)}

    def two_passes(a: list[int], b: list[int]) -> bool:  # no cluster of one group shares a pass with the other's
        va, vb = view[a][:, None], view[b][None, :]
        return bool(np.all(va != vb) if kind == "source" else np.all(np.abs(va - vb) >= settings.pass_gap_s))

    def root(i: int) -> int:
        while group[i] != i:
            group[i] = group[group[i]]
            i = int(group[i])
        return i

    n_joined = 0
    for _, i, j in scored:
        ri, rj = root(i), root(j)
        if ri == rj:
            continue
        if len(parts[ri]) + len(parts[rj]) > 2:  # a group: one cluster per pass, and one sphere for the whole
            if not two_passes(parts[ri], parts[rj]) or not _accept(pair_geometry(p[points[ri]], p[points[rj]]),
                                                                   settings):
                continue
        lo, hi = min(ri, rj), max(ri, rj)
        group[hi] = lo
        points[lo] = np.concatenate([points[lo], points.pop(hi)])
        parts[lo] += parts.pop(hi)
        n_joined += 1
    if n_joined == 0:
        return lab
    roots = np.array([root(i) for i in range(ids.size)])
    out = lab.copy()
    keep = lab >= 0
    out[keep] = ids[roots[np.searchsorted(ids, lab[keep])]]
    log.info("join: %d of %d clusters joined into others (%d candidate pairs)", n_joined, ids.size, len(scored))
    return out
