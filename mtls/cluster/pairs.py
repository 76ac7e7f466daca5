"""Pairs of nearby detections, and merging those that are one fruit seen twice.

The two sides of a row see the two halves of an apple as separate clusters whose
centroids lie a few centimetres apart (more where the two passes' RTK errors disagree),
and touching apples lie about a diameter apart: a fixed centroid distance cannot tell
them apart. :func:`pair_table` describes every pair of detections whose centroids lie
within :data:`PAIR_RADIUS_M` by their separation (3D, vertical, horizontal), their sizes,
the extent of their union and, where the cloud has per-point acquisition time, how far
apart in time they were scanned (one pass never sees both halves of a fruit); a learned
classifier decides which pairs to merge (:func:`merge_pairs`). :func:`merge_close` is the
plain distance rule.
"""

from __future__ import annotations

import numpy as np

from mtls.cluster.features import group_slices

__all__ = ["PAIR_FEATURES", "PAIR_RADIUS_M", "pair_table", "merge_pairs", "merge_close"]

PAIR_RADIUS_M = 0.12
PAIR_FEATURES = ("distance_m", "dz_m", "dxy_m", "n_points_min", "n_points_max", "time_apart_s", "union_extent_max_m",
                 "union_extent_mid_m", "extent_max_larger_m", "extent_max_smaller_m")


def _stats(xyz: np.ndarray, labels: np.ndarray, time_s: np.ndarray | None):
    order, ids, starts = group_slices(labels)
    counts = np.diff(starts)
    seg = np.repeat(np.arange(ids.size), counts)
    ps = xyz[order]
    origin = ps.min(axis=0) if ps.size else np.zeros(3)
    local = ps - origin
    sums = np.stack([np.bincount(seg, weights=local[:, k], minlength=ids.size) for k in range(3)], axis=1)
    cent = sums / np.maximum(counts, 1)[:, None]
    if time_s is not None and ids.size:
        t = np.asarray(time_s, np.float64)[order]
        t_mean = np.bincount(seg, weights=t - t.min(), minlength=ids.size) / np.maximum(counts, 1)
    else:
        t_mean = np.zeros(ids.size)
    if ids.size:
        lo = np.stack([np.minimum.reduceat(local[:, k], starts[:-1]) for k in range(3)], axis=1)
        hi = np.stack([np.maximum.reduceat(local[:, k], starts[:-1]) for k in range(3)], axis=1)
    else:
        lo = hi = np.zeros((0, 3))
    return ids, counts, cent, t_mean, lo, hi


def pair_table(xyz: np.ndarray, labels: np.ndarray, time_s: np.ndarray | None = None,
               radius_m: float = PAIR_RADIUS_M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(detection ids, index pairs (P, 2) into them, features (P, len(PAIR_FEATURES))).

    ``time_s`` is the per-point acquisition time; without it ``time_apart_s`` is 0.
    """
    from scipy.spatial import cKDTree

    ids, counts, cent, t_mean, lo, hi = _stats(np.asarray(xyz, np.float64), np.asarray(labels, np.int64), time_s)
    empty = (ids, np.zeros((0, 2), np.int64), np.zeros((0, len(PAIR_FEATURES))))
    if ids.size < 2:
        return empty
    pairs = cKDTree(cent).query_pairs(radius_m, output_type="ndarray").astype(np.int64)
    if pairs.size == 0:
        return empty
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]  # a fixed order, whatever the tree's
    a, b = pairs[:, 0], pairs[:, 1]
    d = cent[a] - cent[b]
    union = np.maximum(hi[a], hi[b]) - np.minimum(lo[a], lo[b])
    ea = (hi[a] - lo[a]).max(axis=1)
    eb = (hi[b] - lo[b]).max(axis=1)
    x = np.column_stack([np.linalg.norm(d, axis=1), np.abs(d[:, 2]), np.hypot(d[:, 0], d[:, 1]),
                         np.minimum(counts[a], counts[b]), np.maximum(counts[a], counts[b]),
                         np.abs(t_mean[a] - t_mean[b]), union.max(axis=1), np.sort(union, axis=1)[:, 1],
                         np.maximum(ea, eb), np.minimum(ea, eb)])
    return ids, pairs, x


def merge_pairs(labels: np.ndarray, ids: np.ndarray, pairs: np.ndarray, merge: np.ndarray) -> np.ndarray:
    """Union the detections of the pairs flagged in ``merge``; each group keeps its lowest id."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    sel_pairs = pairs[np.asarray(merge, bool)]
    if sel_pairs.size == 0:
        return labels
    g = coo_matrix((np.ones(len(sel_pairs)), (sel_pairs[:, 0], sel_pairs[:, 1])), shape=(ids.size, ids.size))
    _, comp = connected_components(g, directed=False)
    first = np.full(comp.max() + 1, np.iinfo(np.int64).max)
    np.minimum.at(first, comp, ids)
    out = labels.copy()
    sel = labels >= 0
    out[sel] = first[comp[np.searchsorted(ids, labels[sel])]]
    return out


def merge_close(xyz: np.ndarray, labels: np.ndarray, distance_m: float) -> np.ndarray:
    """Union clusters whose centroids lie within ``distance_m`` (the lowest id survives)."""
    if distance_m <= 0:
        return labels
    ids, pairs, x = pair_table(xyz, labels, radius_m=distance_m)
    if pairs.size == 0:
        return labels
    return merge_pairs(labels, ids, pairs, x[:, 0] <= distance_m)
