"""Sphere fit per detection: RANSAC on 4-point samples, then an algebraic least-squares refit.

Gives a LiDAR diameter and a centre that, unlike the centroid of the visible cap, lies at
the fruit's centre. The algebraic fit solves |p|² = 2 c·p + (r² - |c|²) linearly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SphereFit", "fit_sphere", "fit_spheres"]


@dataclass(frozen=True)
class SphereFit:
    centre: np.ndarray  #: (3,)
    radius_m: float
    inliers: int
    rms_m: float


def _algebraic(p: np.ndarray) -> tuple[np.ndarray, float]:
    a = np.column_stack([2 * p, np.ones(len(p))])
    b = (p * p).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:3]
    r2 = sol[3] + c @ c
    return c, float(np.sqrt(r2)) if r2 > 0 else float("nan")


#: distances computed at once when scoring the samples (samples x points)
_SCORE_BLOCK = 1 << 20


def _exact_spheres(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centres (S, 3), radii (S,)) of the spheres through each sample of 4 points (S, 4, 3): the algebraic fit's
    system solved exactly; a degenerate sample (4 points on a plane) gives the least-squares answer, as
    :func:`_algebraic` does, and a radius of NaN when it has none."""
    a = np.concatenate([2 * samples, np.ones(samples.shape[:2] + (1,))], axis=2)
    b = (samples * samples).sum(axis=2)
    try:
        sol = np.linalg.solve(a, b[..., None])[..., 0]
    except np.linalg.LinAlgError:  # one singular sample: each on its own
        sol = np.stack([np.linalg.lstsq(a[i], b[i], rcond=None)[0] for i in range(len(a))])
    c = sol[:, :3]
    r2 = sol[:, 3] + (c * c).sum(axis=1)
    with np.errstate(invalid="ignore"):
        return c, np.where(r2 > 0, np.sqrt(np.where(r2 > 0, r2, 0.0)), np.nan)


def fit_sphere(points: np.ndarray, *, seed: int = 0, iterations: int = 200, inlier_m: float = 0.01,
               radius_range_m: tuple[float, float] = (0.015, 0.08)) -> SphereFit | None:
    """RANSAC sphere fit of ``points`` (N, 3); None when no plausible sphere is found."""
    p = np.asarray(points, np.float64)
    if len(p) < 8:
        return None
    origin = p.mean(axis=0)
    q = p - origin
    rng = np.random.default_rng(seed)
    # the 4-point samples drawn one by one, as a loop would draw them; their spheres solved and scored together
    samples = q[np.stack([rng.choice(len(q), 4, replace=False) for _ in range(iterations)])]
    centres, radii = _exact_spheres(samples)
    plausible = np.flatnonzero((radii >= radius_range_m[0]) & (radii <= radius_range_m[1]))
    best_in, best_n = None, -1
    step = max(1, _SCORE_BLOCK // len(q))
    for a in range(0, plausible.size, step):  # the first sample with the most inliers, in blocks of samples
        k = plausible[a:a + step]
        d = np.linalg.norm(q[None, :, :] - centres[k, None, :], axis=2)
        inl = np.abs(d - radii[k, None]) <= inlier_m
        n = inl.sum(axis=1)
        j = int(np.argmax(n))
        if n[j] > best_n:
            best_in, best_n = inl[j], int(n[j])
    if best_in is None or best_in.sum() < 8:
        return None
    c, r = _algebraic(q[best_in])
    if not (radius_range_m[0] <= r <= radius_range_m[1]):
        return None
    res = np.linalg.norm(q[best_in] - c, axis=1) - r
    return SphereFit(c + origin, r, int(best_in.sum()), float(np.sqrt((res ** 2).mean())))


def fit_spheres(xyz: np.ndarray, labels: np.ndarray, *, seed: int = 0) -> dict[int, SphereFit]:
    """A sphere per detection id (those the fit accepts)."""
    from mtls.cluster.features import group_slices

    order, ids, starts = group_slices(np.asarray(labels, np.int64))
    out = {}
    for i, d in enumerate(ids):
        fit = fit_sphere(xyz[order[starts[i]:starts[i + 1]]], seed=seed + int(d))
        if fit is not None:
            out[int(d)] = fit
    return out
