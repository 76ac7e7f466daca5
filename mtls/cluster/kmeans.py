"""Seeded K-means for small clusters: k-means++ seeding, Lloyd iterations, best of ``n_init`` (numba).

The splitter calls K-means on hundreds of small clusters (K = 2..4, tens to hundreds
of points); scikit-learn's per-call overhead dominates there, so this compiled
version runs the same algorithm (k-means++ seeding with the greedy
``2 + log K`` candidate trials is *not* used: plain k-means++, as in the paper's MATLAB
``kmeans``) with every random number drawn up front by the caller (:func:`mtls.cluster.split.split_clusters`
draws them from ``numpy.random.default_rng(seed + cluster id)``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["kmeans_runs"]


@njit(cache=True, inline="always")
def _d2(p, i, c, j):
    d0 = p[i, 0] - c[j, 0]
    d1 = p[i, 1] - c[j, 1]
    d2 = p[i, 2] - c[j, 2]
    return d0 * d0 + d1 * d1 + d2 * d2


@njit(cache=True)
def kmeans_runs(p, k, uniforms, max_iter):
    """Labels of the best of ``uniforms.shape[0]`` k-means++/Lloyd runs on centred points ``p`` (N > k);
    run r draws its seeding from ``uniforms[r, :k]``."""
    n = p.shape[0]
    n_init = uniforms.shape[0]
    best_inertia = np.inf
    best = np.zeros(n, np.int64)
    labels = np.zeros(n, np.int64)
    for r in range(n_init):
        centres = np.empty((k, 3))
        # k-means++: first centre uniform, then proportional to the squared distance
        first = min(int(uniforms[r, 0] * n), n - 1)
        centres[0] = p[first]
        d2 = np.empty(n)
        for i in range(n):
            d2[i] = _d2(p, i, centres, 0)
        for c in range(1, k):
            total = d2.sum()
            target = uniforms[r, c] * total
            acc = 0.0
            pick = n - 1
            for i in range(n):
                acc += d2[i]
                if acc >= target:
                    pick = i
                    break
            centres[c] = p[pick]
            for i in range(n):
                dd = _d2(p, i, centres, c)
                if dd < d2[i]:
                    d2[i] = dd
        for _ in range(max_iter):
            changed = False
            for i in range(n):
                bd = np.inf
                bc = 0
                for c in range(k):
                    dd = _d2(p, i, centres, c)
                    if dd < bd:
                        bd = dd
                        bc = c
                if labels[i] != bc:
                    labels[i] = bc
                    changed = True
            sums = np.zeros((k, 3))
            cnt = np.zeros(k)
            for i in range(n):
                for ax in range(3):
                    sums[labels[i], ax] += p[i, ax]
                cnt[labels[i]] += 1
            for c in range(k):
                if cnt[c] > 0:
                    for ax in range(3):
                        centres[c, ax] = sums[c, ax] / cnt[c]
            if not changed:
                break
        inertia = 0.0
        for i in range(n):
            inertia += _d2(p, i, centres, labels[i])
        if inertia < best_inertia:
            best_inertia = inertia
            best[:] = labels
    return best

