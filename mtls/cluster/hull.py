"""Convex-hull volumes of many small point sets at once (numba), checked against Qhull.

The detector needs the hull volume V of every cluster (hundreds per tree, 15 to a
few thousand points each). SciPy's ``ConvexHull`` spends most of its time per call
outside Qhull's algorithm, and holds the GIL, so the volumes are computed here by an
incremental hull over all clusters in parallel:

1. an initial tetrahedron from extreme points (a flat or degenerate set has volume 0,
   as Qhull refuses it);
2. each further point, in order of decreasing distance from the tetrahedron's centre,
   is skipped when no face sees it by more than a tolerance of 1e-13 of the set's
   extent (the point is inside or on the hull), otherwise the faces that see it are
   removed and the horizon edges joined to it;
3. V is the sum of the signed tetrahedra from an interior point to the faces.

Any inconsistency (a horizon that is not one closed loop, a face array that overflows,
a negative volume) flags the set, and the caller computes it with Qhull instead, so the
answer is Qhull's to rounding on every input (tested on random, degenerate and twin
clusters).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["convex_hull_volume", "convex_hull_volumes"]

_TOL = 1e-13


def convex_hull_volume(points: np.ndarray) -> float:
    """Volume of the convex hull by Qhull, m³; 0 for fewer than 4 points or a flat/degenerate set."""
    if points.shape[0] < 4:
        return 0.0
    from scipy.spatial import ConvexHull, QhullError

    try:
        return float(ConvexHull(points - points.mean(axis=0)).volume)
    except (QhullError, ValueError):
        return 0.0


@njit(cache=True)
def _plane(p, a, b, c):
    ux, uy, uz = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
    vx, vy, vz = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    if norm == 0.0:
        return 0.0, 0.0, 0.0, 0.0, False
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    return nx, ny, nz, nx * p[a, 0] + ny * p[a, 1] + nz * p[a, 2], True


@njit(cache=True)
def _hull_volume(p):
    """Hull volume of one centred set (n, 3); returns (volume, ok)."""
    n = p.shape[0]
    if n < 4:
        return 0.0, True
    ext = 0.0
    for ax in range(3):
        ext = max(ext, p[:, ax].max() - p[:, ax].min())
    if ext == 0.0:
        return 0.0, True
    tol = _TOL * ext
    # initial simplex: extreme x, farthest from it, farthest from that line, farthest from that plane
    i0 = 0
    for i in range(n):
        if p[i, 0] < p[i0, 0]:
            i0 = i
    i1, best = i0, -1.0
    for i in range(n):
        d = (p[i, 0] - p[i0, 0]) ** 2 + (p[i, 1] - p[i0, 1]) ** 2 + (p[i, 2] - p[i0, 2]) ** 2
        if d > best:
            best, i1 = d, i
    if best <= tol * tol:
        return 0.0, True
    ux, uy, uz = p[i1, 0] - p[i0, 0], p[i1, 1] - p[i0, 1], p[i1, 2] - p[i0, 2]
    i2, best = i0, -1.0
    for i in range(n):
        wx, wy, wz = p[i, 0] - p[i0, 0], p[i, 1] - p[i0, 1], p[i, 2] - p[i0, 2]
        cx, cy, cz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        d = cx * cx + cy * cy + cz * cz
        if d > best:
            best, i2 = d, i
    if np.sqrt(best) / np.sqrt(ux * ux + uy * uy + uz * uz) <= tol:
        return 0.0, True
    nx, ny, nz, off, good = _plane(p, i0, i1, i2)
    if not good:
        return 0.0, True
    i3, best = i0, -1.0
    for i in range(n):
        d = abs(nx * p[i, 0] + ny * p[i, 1] + nz * p[i, 2] - off)
        if d > best:
            best, i3 = d, i
    if best <= tol:
        return 0.0, True
    # interior point: centre of the tetrahedron
    cx = (p[i0, 0] + p[i1, 0] + p[i2, 0] + p[i3, 0]) / 4.0
    cy = (p[i0, 1] + p[i1, 1] + p[i2, 1] + p[i3, 1]) / 4.0
    cz = (p[i0, 2] + p[i1, 2] + p[i2, 2] + p[i3, 2]) / 4.0

    max_f = 2 * n + 64  # a hull of n points has at most 2n - 4 faces; dead ones are compacted away
    face = np.empty((max_f, 3), np.int64)
    # planes as separate arrays (a dead face gets offset +inf, so it never sees a point): the test of
    # a point against every face is then one loop the compiler vectorises
    pnx = np.empty(max_f)  # entries from n_f on are never read
    pny = np.empty(max_f)
    pnz = np.empty(max_f)
    poff = np.empty(max_f)
    alive = np.empty(max_f, np.bool_)
    n_f = 0
    quads = ((i0, i1, i2), (i0, i1, i3), (i0, i2, i3), (i1, i2, i3))
    for t in range(4):
        a, b, c = quads[t]
        fx, fy, fz, fo, good = _plane(p, a, b, c)
        if fx * cx + fy * cy + fz * cz - fo > 0.0:  # orient outwards (the centre below every face)
            b, c = c, b
            fx, fy, fz, fo = -fx, -fy, -fz, -fo
        face[n_f, 0], face[n_f, 1], face[n_f, 2] = a, b, c
        pnx[n_f], pny[n_f], pnz[n_f], poff[n_f] = fx, fy, fz, fo
        alive[n_f] = True
        n_f += 1

    n_alive = 4
    # farthest points first: most of the others then fall inside early
    dist = np.empty(n)
    for i in range(n):
        dist[i] = -((p[i, 0] - cx) ** 2 + (p[i, 1] - cy) ** 2 + (p[i, 2] - cz) ** 2)
    order = np.argsort(dist)
    vis = np.empty(max_f, np.int64)
    edges = np.empty((96, 2), np.int64)  # grown when a point sees more faces
    hor = np.empty((96, 2), np.int64)
    stamp = np.full(n, -1, np.int64)
    for oi in range(n):
        q = order[oi]
        if q == i0 or q == i1 or q == i2 or q == i3:
            continue
        qx, qy, qz = p[q, 0], p[q, 1], p[q, 2]
        n_see = 0
        for f in range(n_f):
            n_see += pnx[f] * qx + pny[f] * qy + pnz[f] * qz - poff[f] > tol
        if n_see == 0:
            continue  # inside (or on) the hull so far
        n_vis = 0
        for f in range(n_f):
            if pnx[f] * qx + pny[f] * qy + pnz[f] * qz - poff[f] > tol:
                vis[n_vis] = f
                n_vis += 1
        # horizon: directed edges of visible faces whose reverse is not on a visible face
        if 3 * n_vis > edges.shape[0]:
            edges = np.empty((6 * n_vis, 2), np.int64)
            hor = np.empty((6 * n_vis, 2), np.int64)
        n_e = 0
        for v in range(n_vis):
            f = vis[v]
            for s in range(3):
                edges[n_e, 0] = face[f, s]
                edges[n_e, 1] = face[f, (s + 1) % 3]
                n_e += 1
        n_h = 0
        for e in range(n_e):
            a, b = edges[e, 0], edges[e, 1]
            inner = False
            for g in range(n_e):
                if edges[g, 0] == b and edges[g, 1] == a:
                    inner = True
                    break
            if not inner:
                hor[n_h, 0], hor[n_h, 1] = a, b
                n_h += 1
        # a closed loop: every vertex starts exactly one horizon edge and ends exactly one
        if n_h < 3:
            return 0.0, False
        for e in range(n_h):
            starts = 0
            ends = 0
            for g in range(n_h):
                if hor[g, 0] == hor[e, 0]:
                    starts += 1
                if hor[g, 1] == hor[e, 0]:
                    ends += 1
            if starts != 1 or ends != 1:
                return 0.0, False
        # one disk, not several: Euler's F = 2·V - B - 2 for a triangulated disk of V vertices, B on its rim
        n_vert = 0
        for v in range(n_vis):
            f = vis[v]
            for s in range(3):
                w = face[f, s]
                if stamp[w] != oi:
                    stamp[w] = oi
                    n_vert += 1
        if n_vis != 2 * n_vert - n_h - 2:
            return 0.0, False
        for v in range(n_vis):
            alive[vis[v]] = False
            poff[vis[v]] = np.inf
        n_alive += n_h - n_vis
        if n_f + n_h > max_f or n_f > 2 * n_alive + 64:  # compact the face arrays (dead faces cost every scan)
            m = 0
            for f in range(n_f):
                if alive[f]:
                    face[m] = face[f]
                    pnx[m], pny[m], pnz[m], poff[m] = pnx[f], pny[f], pnz[f], poff[f]
                    alive[m] = True
                    m += 1
            for f in range(m, n_f):
                alive[f] = False
                poff[f] = np.inf
            n_f = m
            if n_f + n_h > max_f:
                return 0.0, False
        for e in range(n_h):
            a, b = hor[e, 0], hor[e, 1]
            fx, fy, fz, fo, good = _plane(p, a, b, q)
            face[n_f, 0], face[n_f, 1], face[n_f, 2] = a, b, q
            if good:
                pnx[n_f], pny[n_f], pnz[n_f], poff[n_f] = fx, fy, fz, fo
            else:  # a sliver: it sees nothing; the tetrahedra sum still closes the surface
                pnx[n_f], pny[n_f], pnz[n_f], poff[n_f] = 0.0, 0.0, 0.0, np.inf
            alive[n_f] = True
            n_f += 1
    vol = 0.0
    for f in range(n_f):
        if not alive[f]:
            continue
        a, b, c = face[f, 0], face[f, 1], face[f, 2]
        ax, ay, az = p[a, 0] - cx, p[a, 1] - cy, p[a, 2] - cz
        bx, by, bz = p[b, 0] - cx, p[b, 1] - cy, p[b, 2] - cz
        qx, qy, qz = p[c, 0] - cx, p[c, 1] - cy, p[c, 2] - cz
        det = ax * (by * qz - bz * qy) - ay * (bx * qz - bz * qx) + az * (bx * qy - by * qx)
        if det < -1e-9 * ext ** 3:
            return 0.0, False
        vol += det
    vol /= 6.0
    bbox = (p[:, 0].max() - p[:, 0].min()) * (p[:, 1].max() - p[:, 1].min()) * (p[:, 2].max() - p[:, 2].min())
    if vol < 0.0 or vol > bbox * (1.0 + 1e-9):
        return 0.0, False
    return vol, True


@njit(cache=True, parallel=True)
def _volumes(local, starts):
    c = starts.shape[0] - 1
    vol = np.zeros(c)
    ok = np.ones(c, np.bool_)
    for i in prange(c):
        pts = local[starts[i]:starts[i + 1]]
        m = pts.shape[0]
        cen = np.empty((m, 3))
        for ax in range(3):
            mu = pts[:, ax].mean()
            for j in range(m):
                cen[j, ax] = pts[j, ax] - mu
        vol[i], ok[i] = _hull_volume(cen)
    return vol, ok


def convex_hull_volumes(points: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Convex-hull volume of each group ``points[starts[i]:starts[i + 1]]``, m³.

    Parameters
    ----------
    points
        float64 (N, 3), grouped by set (the coordinates should be local, not UTM).
    starts
        int64 (C + 1,), the offsets of the groups, ending with N.

    Returns
    -------
    numpy.ndarray
        float64 (C,): 0 for sets of fewer than 4 points or flat ones (as SciPy's
        ``ConvexHull`` raising ``QhullError``); the sets the incremental hull flags are
        computed with Qhull.
    """
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    st = np.ascontiguousarray(starts, dtype=np.int64)
    if st.size < 2:
        return np.zeros(0)
    vol, ok = _volumes(p, st)
    for i in np.flatnonzero(~ok):
        vol[i] = convex_hull_volume(p[st[i]:st[i + 1]])
    return vol
