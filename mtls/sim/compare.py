"""Compare a georeferenced twin cloud with the twin's truth, point by point."""

from __future__ import annotations

from typing import Any

import numpy as np

from mtls.cloud import PointCloud

__all__ = ["match_to_truth", "georef_errors", "label_boxes", "sphere_size_errors", "between_pass_offset",
           "between_pass_offsets"]


def match_to_truth(cloud: PointCloud, truth: PointCloud, *, tol_s: float = 1.5e-6) -> tuple[np.ndarray, np.ndarray]:
    """Index of each cloud point's truth return (same laser, time within ``tol_s``), -1 when none.

    The key is laser id × 10⁶ s + time since the first return: one float64 that keeps 10 ns steps for 255
    lasers over recordings up to 10⁶ s (at laser × 10¹⁰ a 64-beam sensor's key lost its 98 µs columns)."""
    base = truth["time"].min()
    key_t = truth["laser_id"].astype(np.float64) * 1e6 + (truth["time"] - base)
    key_c = cloud["laser_id"].astype(np.float64) * 1e6 + (cloud["time"] - base)
    order = np.argsort(key_t, kind="stable")
    ks = key_t[order]
    pos = np.clip(np.searchsorted(ks, key_c), 1, ks.size - 1)
    left, right = ks[pos - 1], ks[pos]
    pick = np.where(np.abs(key_c - left) <= np.abs(right - key_c), pos - 1, pos)
    ok = np.abs(ks[pick] - key_c) <= tol_s
    return np.where(ok, order[pick], -1), ok


def georef_errors(cloud: PointCloud, truth: PointCloud) -> dict[str, float]:
    """RMS 3D error and per-axis mean/std of the matched points (m), and the matched share."""
    idx, ok = match_to_truth(cloud, truth)
    err = cloud.xyz[ok] - truth.xyz[idx[ok]]
    return {"matched_share": float(ok.mean()) if ok.size else 0.0,
            "rms_3d_m": float(np.sqrt((err ** 2).sum(axis=1).mean())) if ok.any() else float("nan"),
            "mean_m": err.mean(axis=0).tolist() if ok.any() else [], "std_m": err.std(axis=0).tolist() if ok.any()
            else []}


def label_boxes(cloud: PointCloud, truth: PointCloud, *, min_points: int = 5, pad_m: float = 0.005):
    """Ground-truth boxes as a labeller draws them on the georeferenced cloud.

    The paper's boxes were placed by hand around each apple's points in the final cloud
    (so they carry its georeferencing error, and apples the scans missed are not
    labelled: GT_labels < GT_field). Here each apple with at least ``min_points``
    returns in ``cloud`` gets the axis-aligned box of those returns, padded by ``pad_m``.
    """
    from mtls.cloud import Boxes

    idx, ok = match_to_truth(cloud, truth)
    apple = np.full(cloud.n_points, -1, np.int64)
    apple[ok] = truth["apple_id"][idx[ok]]
    sel = np.flatnonzero(apple >= 0)
    ids, inv, counts = np.unique(apple[sel], return_inverse=True, return_counts=True)
    keep = counts >= min_points
    lo = np.full((ids.size, 3), np.inf)
    hi = np.full((ids.size, 3), -np.inf)
    for k in range(3):
        np.minimum.at(lo[:, k], inv, cloud.xyz[sel, k])
        np.maximum.at(hi[:, k], inv, cloud.xyz[sel, k])
    return Boxes(ids[keep], lo[keep] - pad_m, hi[keep] + pad_m, crs=cloud.crs)


def sphere_size_errors(xyz: np.ndarray, labels: np.ndarray, boxes, diameter_m: dict[int, float], *,
                       min_points_in_box: int = 10, seed: int = 0) -> dict[str, float]:
    """LiDAR diameters of the detections (RANSAC sphere fits) against the twin's true diameters.

    Each detection with a sphere fit is compared with the apple whose box holds most of its
    points (at least ``min_points_in_box``); ``diameter_m`` maps box id -> true diameter.
    Returns the number compared, the mean absolute error, the bias (LiDAR - truth) and the RMS, m.
    """
    from mtls.cluster.sphere import fit_spheres
    from mtls.evaluate.iod import overlap

    fits = fit_spheres(xyz, labels, seed=seed)
    ov = overlap(xyz, labels, boxes)
    err = []
    for det, box in zip(ov.detection_ids, ov.dominant_box(min_points_in_box)):
        fit = fits.get(int(det))
        truth = diameter_m.get(int(boxes.ids[box])) if box >= 0 else None
        if fit is not None and truth is not None:
            err.append(2 * fit.radius_m - truth)
    e = np.asarray(err)
    if e.size == 0:
        return {"n": 0, "mae_m": float("nan"), "bias_m": float("nan"), "rms_m": float("nan")}
    return {"n": int(e.size), "mae_m": float(np.abs(e).mean()), "bias_m": float(e.mean()),
            "rms_m": float(np.sqrt((e ** 2).mean()))}


def between_pass_offset(cloud_a: PointCloud, cloud_b: PointCloud, truth: PointCloud, *, radius_m: float = 0.01,
                        max_pairs: int = 500_000, seed: int = 0) -> dict[str, Any]:
    """How far apart two passes put the same surface: the mean offset between them, from the twin's truth.

    Each point of both georeferenced passes is matched to its true return (:func:`match_to_truth`); its error
    is its position minus the true one. A point of pass A whose true position has a true return of pass B
    within ``radius_m`` is a point of a surface both passes saw (the ground, a trunk's flank, a leaf seen from
    both sides of the row); for those pairs the offset is ``error_A - error_B``: where pass A puts that surface
    relative to pass B.

    Parameters
    ----------
    cloud_a, cloud_b
        Two georeferenced passes of one twin (with ``laser_id`` and ``time``, as written by mtls georef).
    truth
        The twin's ``truth.las``.
    radius_m
        How near two true returns must be to be one surface point.
    max_pairs, seed
        At most this many pairs, drawn with ``seed`` (the mean of a random half million is exact to 0.1 mm).

    Returns
    -------
    dict
        ``offset_m`` (the mean offset, A minus B, x y z), ``offset_norm_m`` (its length: the number the README
        reports), ``pairs``, ``rms_m`` (the RMS length of the per-pair offsets: noise and the offset's change
        along the pass included), ``offset_above_ground_m`` and its norm (the pairs more than 0.1 m above the
        lowest true return: the canopy, where the fruit are).
    """
    return between_pass_offsets(truth, [(cloud_a, cloud_b)], radius_m=radius_m, max_pairs=max_pairs, seed=seed)[0]


def between_pass_offsets(truth: PointCloud, pairs_of_passes: list[tuple[PointCloud, PointCloud]], *,
                         radius_m: float = 0.01, max_pairs: int = 500_000, seed: int = 0) -> list[dict[str, Any]]:
    """:func:`between_pass_offset` of each (A, B) of ``pairs_of_passes``, which hold the same points in the same
    order and differ only in their positions (the passes as the GNSS placed them, then aligned): the matching
    to the truth and the surface pairs, which depend on the true positions alone, are found once.

    Raises
    ------
    ValueError
        When a later pair does not hold the first pair's points (its ``time`` column differs).
    """
    from scipy.spatial import cKDTree

    cloud_a, cloud_b = pairs_of_passes[0]
    for a, b in pairs_of_passes[1:]:
        if not (np.array_equal(a["time"], cloud_a["time"]) and np.array_equal(b["time"], cloud_b["time"])):
            raise ValueError("between_pass_offsets: every pair must hold the first pair's points, in its order")
    ia, oka = match_to_truth(cloud_a, truth)
    ib, okb = match_to_truth(cloud_b, truth)
    ta, tb = truth.xyz[ia[oka]], truth.xyz[ib[okb]]
    dist, j = cKDTree(tb).query(ta, distance_upper_bound=radius_m) if tb.size else (np.full(len(ta), np.inf), None)
    pair = np.flatnonzero(np.isfinite(dist))
    if pair.size > max_pairs:
        pair = np.sort(np.random.default_rng(seed).choice(pair, max_pairs, replace=False))
    nan3 = [float("nan")] * 3
    if pair.size == 0:
        return [{"pairs": 0, "offset_m": nan3, "offset_norm_m": float("nan"), "rms_m": float("nan"),
                 "offset_above_ground_m": nan3, "offset_above_ground_norm_m": float("nan")} for _ in pairs_of_passes]
    assert j is not None
    above = ta[pair, 2] > truth.xyz[:, 2].min() + 0.1
    out = []
    for a, b in pairs_of_passes:
        ea, eb = a.xyz[oka][pair] - ta[pair], b.xyz[okb][j[pair]] - tb[j[pair]]
        diff = ea - eb
        mean, mean_up = diff.mean(axis=0), diff[above].mean(axis=0) if above.any() else np.full(3, np.nan)
        out.append({"pairs": int(pair.size), "offset_m": mean.tolist(), "offset_norm_m": float(np.linalg.norm(mean)),
                    "rms_m": float(np.sqrt((diff ** 2).sum(axis=1).mean())),
                    "offset_above_ground_m": mean_up.tolist(),
                    "offset_above_ground_norm_m": float(np.linalg.norm(mean_up))})
    return out
