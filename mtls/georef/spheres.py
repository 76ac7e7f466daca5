"""Between-pass offsets from fruit: one sphere fitted to the two caps of an apple seen from both sides.

Registration of raw surfaces seen from opposite sides of a row pulls opposite faces of trunks, fruit and leaf
clusters together (a bias of a few millimetres). A sphere whose centre and radius are shared by the cap one
pass sees and the cap the other pass sees does not depend on the side: the translation of the second pass
that puts both caps on one sphere is the offset between the passes at that fruit. With a few dozen fruit
seen from both sides along a row, their offsets give a smooth correction along it.

1. Bright caps, the detector's first steps (Gené-Mola et al. 2019): the points at or past ``reflectance_min_pct``
   linked within ``link_m`` (single linkage, the components with ``min_cap_points``), kept when no wider than
   ``max_cap_m``: per pass, the bright side of each fruit it sees.
2. Pairs: a cap of the first pass and one of the second pass whose centroids lie within ``pair_tol_m`` of each
   other along the row and in height (after the current estimate of the offset), on their own sides across the
   row and ``cap_gap_m`` apart across it (the two bright faces of one fruit, one per side); each cap in one pair.
3. Each pair's fit: the points of both passes within ``neighbourhood_m`` of the pair's midpoint, Gauss-Newton
   with a Tukey weight (``tukey_m``) on the radial residual, for the sphere's centre and radius and the
   translation of the second pass's points (7 unknowns). A fit whose radius is not a fruit's
   (``radius_range_m``) is dropped.
4. The offsets along the row: at knots every ``knot_m``, a Tukey-weighted mean of the pairs' offsets with a
   Gaussian weight along the row (``smooth_m``); the pairing runs again with that estimate (``rounds``).

Across the row the fit is weaker than along it and in height: the radius and the across-row offset trade
(the two caps face away from each other). The caller decides which components to apply.

No file is read or written here.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

__all__ = ["SphereSettings", "SphereOffsets", "bright_caps", "fit_pair", "sphere_offsets"]


@dataclass(frozen=True, kw_only=True)
class SphereSettings:
    """Settings of :func:`sphere_offsets` (lengths in metres; see the module notes)."""

    reflectance_min_pct: float = 60.0  #: R_th of the paper's Table A1
    link_m: float = 0.02
    min_cap_points: int = 15
    max_cap_m: float = 0.12
    pair_tol_m: tuple[float, ...] = (0.06, 0.03, 0.03)  #: per round
    cap_gap_m: tuple[float, float] = (0.01, 0.12)
    neighbourhood_m: float = 0.065
    #: the points a pair's fit uses: those of the neighbourhood at or past this reflectance (0: all)
    fit_reflectance_min_pct: float = 0.0
    tukey_m: float = 0.012
    radius_range_m: tuple[float, float] = (0.025, 0.055)
    min_fit_points: int = 20
    knot_m: float = 0.25
    smooth_m: float = 0.5
    outlier_m: float = 0.015  #: Tukey width of the pairs' offsets about the smooth estimate


@dataclass(frozen=True)
class SphereOffsets:
    """The pairs' fits and the smooth offsets along the row (frame: the caller's, relative to its origin)."""

    s_m: np.ndarray  #: (P,) each pair's position along the row
    offset_m: np.ndarray  #: (P, 3) translation of the second pass that puts its cap on the pair's sphere
    radius_m: np.ndarray  #: (P,)
    weight: np.ndarray  #: (P,) the pair's weight in the last smoothing (0: an outlier)
    knots_m: np.ndarray  #: (K,) knots along the row
    knot_offset_m: np.ndarray  #: (K, 3) smooth offset at each knot
    knot_support: np.ndarray  #: (K,) summed weight of the pairs near each knot

    def at(self, s: np.ndarray) -> np.ndarray:
        """The smooth offset at positions ``s`` along the row (linear between knots, held at the ends)."""
        return np.column_stack([np.interp(s, self.knots_m, self.knot_offset_m[:, i]) for i in range(3)])


def _components(xyz: np.ndarray, link_m: float, min_points: int) -> list[np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(xyz)
    if n == 0:
        return []
    pairs = cKDTree(xyz).query_pairs(link_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    k, labels = connected_components(graph, directed=False)
    counts = np.bincount(labels, minlength=k)
    order = np.argsort(labels, kind="stable")
    starts = np.r_[0, np.cumsum(counts)]
    return [order[starts[j]:starts[j + 1]] for j in range(k) if counts[j] >= min_points]


def bright_caps(xyz: np.ndarray, reflectance: np.ndarray, s: SphereSettings) -> np.ndarray:
    """(C, 3) centroids of one pass's bright caps (step 1)."""
    keep = np.flatnonzero(np.asarray(reflectance) >= s.reflectance_min_pct)
    p = xyz[keep]
    out = [p[idx].mean(axis=0) for idx in _components(p, s.link_m, s.min_cap_points)
           if float((p[idx].max(axis=0) - p[idx].min(axis=0)).max()) <= s.max_cap_m]
    return np.asarray(out, np.float64).reshape(-1, 3)


def fit_pair(pa: np.ndarray, pb: np.ndarray, centre: np.ndarray, radius: float, offset: np.ndarray, *,
             tukey_m: float, iterations: int = 25,
             radius_range_m: tuple[float, float] = (0.015, 0.07)) -> tuple[np.ndarray, float, np.ndarray] | None:
    """One sphere through the points ``pa`` and the points ``pb`` moved by an unknown translation.

    Returns (centre, radius, translation of ``pb``), or None when the fit leaves ``radius_range_m`` or too few
    points of either set carry weight."""
    na = len(pa)
    c, r, d = np.asarray(centre, float).copy(), float(radius), np.asarray(offset, float).copy()
    q = np.vstack([pa, pb])
    for width in (max(3 * tukey_m, 0.03), tukey_m):  # coarse to fine: a start a few cm off still converges
        got = _gauss_newton(q, na, c, r, d, width, iterations, radius_range_m)
        if got is None:
            return None
        c, r, d = got
    return c, r, d


def _gauss_newton(q: np.ndarray, na: int, c: np.ndarray, r: float, d: np.ndarray, tukey_m: float, iterations: int,
                  radius_range_m: tuple[float, float]) -> tuple[np.ndarray, float, np.ndarray] | None:
    for _ in range(iterations):
        moved = q.copy()
        moved[na:] += d
        diff = moved - c
        dist = np.linalg.norm(diff, axis=1)
        u = diff / np.maximum(dist, 1e-12)[:, None]
        res = dist - r
        w = np.where(np.abs(res) < tukey_m, (1.0 - (res / tukey_m) ** 2) ** 2, 0.0)
        if (w[:na] > 0).sum() < 8 or (w[na:] > 0).sum() < 8:
            return None
        jac = np.zeros((len(q), 7))
        jac[:, :3], jac[:, 3], jac[na:, 4:] = -u, -1.0, u[na:]
        sw = np.sqrt(w)
        step = np.linalg.lstsq(jac * sw[:, None], -res * sw, rcond=None)[0]
        c, r, d = c + step[:3], r + float(step[3]), d + step[4:]
        if not radius_range_m[0] < r < radius_range_m[1]:
            return None
        if float(np.abs(step).max()) < 1e-7:
            break
    return c, r, d


def _smooth(s_pairs: np.ndarray, off: np.ndarray, prev: np.ndarray | None, knots: np.ndarray,
            st: SphereSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(knot offsets, knot support, pair weights): a Tukey-weighted, Gaussian-along-the-row mean about ``prev``."""
    centre = np.median(off, axis=0) if prev is None else prev
    w = np.ones(len(off))
    est = np.tile(centre, (len(knots), 1))
    support = np.zeros(len(knots))
    for _ in range(5):
        g = np.exp(-0.5 * ((knots[:, None] - s_pairs[None, :]) / st.smooth_m) ** 2)  # (K, P)
        gw = g * w[None, :]
        support = gw.sum(axis=1)
        est = np.where(support[:, None] > 1e-9, gw @ off / np.maximum(support, 1e-12)[:, None], est)
        at_pairs = np.column_stack([np.interp(s_pairs, knots, est[:, i]) for i in range(3)])
        res = np.linalg.norm(off - at_pairs, axis=1)
        w = np.where(res < st.outlier_m, (1.0 - (res / st.outlier_m) ** 2) ** 2, 0.0)
    return est, support, w


def sphere_offsets(ref_xyz: np.ndarray, ref_reflectance: np.ndarray, mov_xyz: np.ndarray,
                   mov_reflectance: np.ndarray, axis: np.ndarray,
                   settings: SphereSettings | None = None) -> SphereOffsets | None:
    """The offset of the moving pass to the reference along the row, from fruit both passes see.

    Parameters
    ----------
    ref_xyz, mov_xyz
        (N, 3) points of the two passes, in one local frame (metres).
    ref_reflectance, mov_reflectance
        Their reflectance, %.
    axis
        (2,) unit vector of the row in the horizontal plane.
    settings
        :class:`SphereSettings`.

    Returns
    -------
    SphereOffsets or None
        None when no fruit is paired.
    """
    from scipy.spatial import cKDTree

    st = settings or SphereSettings()
    along = np.array([axis[0], axis[1], 0.0])
    across = np.array([-axis[1], axis[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    ca, cb = bright_caps(ref_xyz, ref_reflectance, st), bright_caps(mov_xyz, mov_reflectance, st)
    if len(ca) == 0 or len(cb) == 0:
        return None
    fa = np.flatnonzero(np.asarray(ref_reflectance) >= st.fit_reflectance_min_pct)
    fb = np.flatnonzero(np.asarray(mov_reflectance) >= st.fit_reflectance_min_pct)
    ref_fit, mov_fit = ref_xyz[fa], mov_xyz[fb]
    ta, tb = cKDTree(ref_fit), cKDTree(mov_fit)
    lo = float(min((ca @ along).min(), (cb @ along).min()))
    hi = float(max((ca @ along).max(), (cb @ along).max()))
    knots = np.arange(lo, hi + st.knot_m, st.knot_m)
    est: np.ndarray | None = None
    result: SphereOffsets | None = None
    for tol in st.pair_tol_m:
        shift = np.zeros((len(cb), 3)) if est is None else np.column_stack(
            [np.interp(cb @ along, knots, est[:, i]) for i in range(3)])
        cbs = cb + shift
        pa2, pb2 = np.column_stack([ca @ along, ca @ up]), np.column_stack([cbs @ along, cbs @ up])
        xa, xb = ca @ across, cbs @ across
        dist, idx = cKDTree(pb2).query(pa2, k=4, distance_upper_bound=tol)
        cand = []
        for i in range(len(ca)):
            ok = [int(j) for dd, j in zip(dist[i], idx[i])
                  if np.isfinite(dd) and st.cap_gap_m[0] < abs(xa[i] - xb[j]) < st.cap_gap_m[1]]
            if ok:
                cand.append((i, ok[0]))
        if not cand:
            return result
        side = np.sign(np.median([xa[i] - xb[j] for i, j in cand]))
        cand = [(i, j) for i, j in cand if np.sign(xa[i] - xb[j]) == side]
        used = Counter(j for _, j in cand)
        cand = [(i, j) for i, j in cand if used[j] == 1]
        s_list, off_list, rad_list = [], [], []
        for i, j in cand:
            mid = (ca[i] + cbs[j]) / 2
            na = ta.query_ball_point(mid, st.neighbourhood_m)
            nb = tb.query_ball_point(mid - shift[j], st.neighbourhood_m)
            if len(na) < st.min_fit_points or len(nb) < st.min_fit_points:
                continue
            fit = fit_pair(ref_fit[na], mov_fit[nb], mid, 0.035, shift[j], tukey_m=st.tukey_m)
            if fit is None or not st.radius_range_m[0] < fit[1] < st.radius_range_m[1]:
                continue
            s_list.append(float(fit[0] @ along))
            off_list.append(fit[2])
            rad_list.append(fit[1])
        if not off_list:
            return result
        s_p, off = np.asarray(s_list), np.asarray(off_list)
        est, support, w = _smooth(s_p, off, None if est is None else
                                  np.column_stack([np.interp(s_p, knots, est[:, i]) for i in range(3)]).mean(axis=0),
                                  knots, st)
        result = SphereOffsets(s_m=s_p, offset_m=off, radius_m=np.asarray(rad_list), weight=w, knots_m=knots,
                               knot_offset_m=est, knot_support=support)
    return result
