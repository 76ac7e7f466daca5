"""The twin's error profile: why each false positive and each missed apple of a detector happened, from the truth.

Section 2.4 of Gené-Mola et al. (2019) counts two kinds of identification error: false positives (FP_ID =
FP_L + ΣN_m: detections with IoD < 0.5, and second detections of an apple already identified) and missed
apples (GT - TP_ID). The twin knows, for every point of the cloud, the apple it hit (or the leaf, wood or
ground), the pass that saw it and the incidence on the fruit; :func:`classify_errors` uses that to give each
error one cause, with the same matching as :func:`mtls.evaluate.metrics.score_overlap` (the causes of the
false positives add up to its FP_ID, the missed apples to GT - TP_ID).

False positives (``FP_CAUSES``):

- ``other_pass``: a second detection of an identified apple whose points come from the other pass than the
  detection it was matched by (the two hemispheres of one fruit, seen from the two sides of the row);
- ``kmeans_split``: a second detection cut by the splitter (K-means) from the same DBSCAN cluster as the
  matched one;
- ``same_pass_fragment``: a second detection from the same pass but another DBSCAN cluster (a fruit's bright
  points broken into pieces, by a leaf in front of it or by the gaps between them);
- ``neighbour``: a second detection whose points are mostly another apple's (touching fruit, overlapping boxes);
- ``no_fruit``: IoD < 0.5 and under a fifth of its points on fruit (bright leaves, wood);
- ``fruit_with_leaves``: IoD < 0.5 but a fifth or more of its points on fruit (a fragment mixed with leaves);
- ``unlabelled_fruit``: most of its points on fruit that has no box (too few points to be labelled);
- ``thin``: IoD >= 0.5 but no box holds ``min_points_in_box`` of its points.

Missed apples (``MISS_CAUSES``, the first that applies):

- ``few_returns``: fewer than ``min_cluster_points`` returns in the cloud at all (occluded);
- ``few_bright``: enough returns, but fewer than ``min_cluster_points`` past the reflectance threshold;
- ``outlier_removal``: enough bright points, but fewer left after the sparse outlier removal;
- ``not_clustered``: no DBSCAN cluster holds ``min_points_in_box`` of its points;
- ``fp_filter``: the cluster holding most of its points was removed by the false-positive filter;
- ``in_other_detection``: a positive detection holds it but identifies another apple (not split apart);
- ``diluted``: a detection holds it but its IoD is below the threshold (leaf points in it);
- ``other``: none of these (the matching gave its detection to another apple).

:func:`repeat_noise` measures a spinning LiDAR's per-return reflectance noise from a recording of a still scene
(the real VLP-16 of the GRAP sample: 2.3 units, the twin's apples: 0.32 × the albedo), and
:func:`incidence_cosine` the incidence of the twin's returns on their fruit.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse.csgraph import maximum_bipartite_matching

from mtls.cloud import Boxes
from mtls.evaluate.iod import overlap
from mtls.evaluate.metrics import IOD_THRESHOLD

__all__ = ["FP_CAUSES", "MISS_CAUSES", "ErrorProfile", "classify_errors", "incidence_cosine", "detector_stages",
           "repeat_noise"]

FP_CAUSES = ("other_pass", "kmeans_split", "same_pass_fragment", "neighbour", "no_fruit", "fruit_with_leaves",
             "unlabelled_fruit", "thin")
MISS_CAUSES = ("few_returns", "few_bright", "outlier_removal", "not_clustered", "fp_filter", "in_other_detection",
               "diluted", "other")

CLASS_APPLE = 65  # mtls.sim.scene.CLASS_APPLE (the truth cloud's classification)


@dataclass
class ErrorProfile:
    """Each identification error of one scored cloud, with its cause.

    ``false_positives`` and ``missed`` hold one dict per error (``cause`` and what led to it); ``apples`` one
    dict per labelled apple (its returns per pass, bright returns per pass, and whether it was identified).
    """

    gt: int
    tp_id: int
    fp_l: int
    multi_detections: int
    false_positives: list[dict[str, Any]] = field(default_factory=list)
    missed: list[dict[str, Any]] = field(default_factory=list)
    apples: list[dict[str, Any]] = field(default_factory=list)

    @property
    def fp_id(self) -> int:
        return self.fp_l + self.multi_detections

    def fp_counts(self) -> dict[str, int]:
        """False positives per cause (every cause of :data:`FP_CAUSES`, zeros included)."""
        c = Counter(f["cause"] for f in self.false_positives)
        return {k: int(c.get(k, 0)) for k in FP_CAUSES}

    def miss_counts(self) -> dict[str, int]:
        """Missed apples per cause (every cause of :data:`MISS_CAUSES`)."""
        c = Counter(m["cause"] for m in self.missed)
        return {k: int(c.get(k, 0)) for k in MISS_CAUSES}


def _mode(values: np.ndarray) -> int:
    """The most frequent value (the smallest among ties); -1 for none."""
    if values.size == 0:
        return -1
    u, c = np.unique(values, return_counts=True)
    return int(u[np.argmax(c)])


def classify_errors(xyz: npt.ArrayLike, boxes: Boxes, *, apple_id: npt.ArrayLike, point_class: npt.ArrayLike,
                    pass_id: npt.ArrayLike, bright: npt.ArrayLike, inlier: npt.ArrayLike,
                    labels_segmentation: npt.ArrayLike, labels_split: npt.ArrayLike, labels: npt.ArrayLike,
                    removed_by: dict[int, str] | None = None, cos_incidence: npt.ArrayLike | None = None,
                    min_points_in_box: int = 10, iod_threshold: float = IOD_THRESHOLD,
                    min_cluster_points: int = 16, rim_cos: float = 0.5) -> ErrorProfile:
    """Give each identification false positive and each missed apple of ``labels`` its cause.

    Parameters
    ----------
    xyz
        Points, (N, 3), in the boxes' frame.
    boxes
        The labelled apples (box id = the apple's id in ``apple_id``).
    apple_id
        The apple each point hit, from the truth (-1: not an apple), int (N,).
    point_class
        The truth class of each point (65 apple, 5 leaf, 64 wood, 2 ground), int (N,).
    pass_id
        The pass (side of the row) of each point, int (N,).
    bright
        Past the detector's reflectance threshold, bool (N,).
    inlier
        Kept by the threshold and the sparse outlier removal, bool (N,).
    labels_segmentation, labels_split, labels
        The detector's cluster of each point after DBSCAN, after the split (and join), and its final detection
        (-1 none), int (N,) each.
    removed_by
        For each cluster of ``labels_split`` the false-positive filter removed, which rules removed it (text).
    cos_incidence
        The cosine of the incidence of each point on its apple (NaN elsewhere): the share of a missed apple's
        bright points on its rim (cosine below ``rim_cos``) is reported.
    min_points_in_box, iod_threshold
        The scoring's (Section 2.4 and the public code: 10 points, IoD 0.5).
    min_cluster_points
        Points an apple needs to make a DBSCAN cluster (minPts + 1 with the public code's rule).

    Returns
    -------
    ErrorProfile
        Its ``fp_l``, ``multi_detections`` and ``tp_id`` equal :func:`mtls.evaluate.metrics.evaluate_points`'s.
    """
    p = np.asarray(xyz, np.float64).reshape(-1, 3)
    aid = np.asarray(apple_id, np.int64)
    cls = np.asarray(point_class, np.int64)
    pas = np.asarray(pass_id, np.int64)
    brt = np.asarray(bright, bool)
    inl = np.asarray(inlier, bool)
    seg = np.asarray(labels_segmentation, np.int64)
    spl = np.asarray(labels_split, np.int64)
    lab = np.asarray(labels, np.int64)
    cosi = np.full(p.shape[0], np.nan) if cos_incidence is None else np.asarray(cos_incidence, np.float64)
    removed_by = removed_by or {}
    ov = overlap(p, lab, boxes)
    counts = ov.counts.tocsr()
    hits = counts.multiply(counts >= min_points_in_box).tocsr()
    hits.eliminate_zeros()
    positive = ov.iod >= iod_threshold
    hits_any = np.asarray(hits.sum(axis=1)).ravel() > 0 if len(ov.detection_ids) else np.zeros(0, bool)
    candidates = np.flatnonzero(positive & hits_any)
    det_box = np.full(ov.detection_ids.size, -1, np.int64)  # the box each detection identifies
    if candidates.size:
        graph = sparse.csr_matrix((hits[candidates] > 0).astype(np.int8))
        match = maximum_bipartite_matching(graph, perm_type="column")
        det_box[candidates] = match
    box_det = np.full(len(boxes), -1, np.int64)
    box_det[det_box[det_box >= 0]] = np.flatnonzero(det_box >= 0)
    box_ids = np.asarray(boxes.ids, np.int64)
    labelled = set(box_ids.tolist())
    order = np.argsort(lab, kind="stable")
    starts = np.searchsorted(lab[order], ov.detection_ids)
    members = [order[s:s + n] for s, n in zip(starts, ov.n_points)]

    def info(d: int) -> dict[str, Any]:
        pts = members[d]
        a = aid[pts]
        return {"detection": int(ov.detection_ids[d]), "n_points": int(pts.size), "iod": float(ov.iod[d]),
                "pass": _mode(pas[pts]), "apple": _mode(a[a >= 0]), "segment": _mode(seg[pts]),
                "fruit_share": float((cls[pts] == CLASS_APPLE).mean()), "class": _mode(cls[pts])}

    fps: list[dict[str, Any]] = []
    for d in range(ov.detection_ids.size):
        if det_box[d] >= 0:
            continue
        row = info(d)
        if not positive[d]:
            if row["fruit_share"] >= 0.5 and row["apple"] >= 0 and row["apple"] not in labelled:
                row["cause"] = "unlabelled_fruit"
            elif row["fruit_share"] >= 0.2:
                row["cause"] = "fruit_with_leaves"
            else:
                row["cause"] = "no_fruit"
        elif not hits_any[d]:
            row["cause"] = "thin"
        else:  # a second detection: the box it hits most is identified by another detection
            hit_row = hits[d].toarray().ravel()
            b = int(np.argmax(hit_row))
            m = int(box_det[b])
            other = info(m)
            row["box"] = int(box_ids[b])
            row["matched_detection"] = other["detection"]
            if row["apple"] != int(box_ids[b]):
                row["cause"] = "neighbour"
            elif row["pass"] != other["pass"]:
                row["cause"] = "other_pass"
            elif row["segment"] == other["segment"]:
                row["cause"] = "kmeans_split"
            else:
                row["cause"] = "same_pass_fragment"
        fps.append(row)

    # the labelled apples: identified or missed, and why
    apple_order = np.argsort(aid, kind="stable")
    a_sorted = aid[apple_order]
    lo = np.searchsorted(a_sorted, box_ids, "left")
    hi = np.searchsorted(a_sorted, box_ids, "right")
    passes = sorted(set(pas.tolist()))
    removed = set(removed_by)
    apples, missed = [], []
    for j, (bid, s, e) in enumerate(zip(box_ids, lo, hi)):
        pts = apple_order[s:e]
        bpts = pts[brt[pts]]
        row = {"apple": int(bid), "returns": int(pts.size), "bright": int(bpts.size),
               "returns_per_pass": {int(k): int((pas[pts] == k).sum()) for k in passes},
               "bright_per_pass": {int(k): int((pas[bpts] == k).sum()) for k in passes},
               "rim_share_bright": float(np.mean(cosi[bpts] < rim_cos)) if bpts.size else float("nan"),
               "identified": bool(box_det[j] >= 0)}
        apples.append(row)
        if box_det[j] >= 0:
            continue
        cause = "other"
        in_box = counts[:, j].toarray().ravel()
        segs = seg[pts]
        seg_best = np.bincount(segs[segs >= 0]).max() if (segs >= 0).any() else 0
        spl_ids = spl[pts]
        if pts.size < min_cluster_points:
            cause = "few_returns"
        elif bpts.size < min_cluster_points:
            cause = "few_bright"
        elif int(inl[pts].sum()) < min_cluster_points:
            cause = "outlier_removal"
        elif seg_best < min_points_in_box:
            cause = "not_clustered"
        elif (spl_ids >= 0).any() and _mode(spl_ids[spl_ids >= 0]) in removed and \
                (in_box.size == 0 or in_box.max() < min_points_in_box):
            cause = "fp_filter"
            row["removed_by"] = removed_by[_mode(spl_ids[spl_ids >= 0])]
        elif in_box.size and in_box.max() >= min_points_in_box:
            d = int(np.argmax(in_box))
            cause = "in_other_detection" if positive[d] else "diluted"
            row["detection"] = int(ov.detection_ids[d])
        missed.append({**row, "cause": cause})
    n_pos = int(hits_any[positive].sum()) if positive.size else 0
    tp_id = int((det_box >= 0).sum())
    fp_l = int((~positive).sum()) + int((positive & ~hits_any).sum())
    return ErrorProfile(gt=len(boxes), tp_id=tp_id, fp_l=fp_l, multi_detections=n_pos - tp_id,
                        false_positives=fps, missed=missed, apples=apples)


def incidence_cosine(xyz_local: npt.ArrayLike, centre_local: npt.ArrayLike, laser_elevation_deg: npt.ArrayLike,
                     pass_y_m: npt.ArrayLike, pass_direction: npt.ArrayLike, lidar_height_m: float) -> np.ndarray:
    """The cosine of each point's incidence on its sphere, from the twin's straight, level passes.

    In the scene's frame (x along the row, y across, z up) the VLP-16 of a pass runs along the line
    ``y = pass_y_m``, ``z = lidar_height_m``, its scan plane upright and across the row; a laser of elevation
    ω looks ω ahead of that plane, so the point's origin lies ``direction · tan ω · ρ`` behind it along x,
    ρ its distance from the line. Rows of ``centre_local`` are each point's sphere centre.
    """
    q = np.asarray(xyz_local, np.float64).reshape(-1, 3)
    c = np.asarray(centre_local, np.float64).reshape(-1, 3)
    dy = q[:, 1] - np.asarray(pass_y_m, np.float64)
    dz = q[:, 2] - lidar_height_m
    rho = np.hypot(dy, dz)
    dx = np.asarray(pass_direction, np.float64) * np.tan(np.deg2rad(np.asarray(laser_elevation_deg, np.float64))) * rho
    ray = np.column_stack([dx, dy, dz])
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    n = q - c
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return np.abs(np.sum(ray * n, axis=1))


def detector_stages(result: Any, params: Any) -> dict[str, Any]:
    """What :func:`classify_errors` needs of a :class:`mtls.cluster.detect.DetectionResult`: its labels per stage,
    the threshold and inlier masks, and which rules of the false-positive filter removed each removed cluster."""
    f = result.features_split
    rules = {"psi": f.psi < params.psi_fp, "r": f.mean_reflectance_pct < params.r_fp_pct,
             "v": f.volume_m3 > params.v_fp_m3}
    removed = {}
    if result.fp_filter:
        for k, cid in enumerate(f.ids):
            why = [name for name, m in rules.items() if m[k]]
            if why:
                removed[int(cid)] = "+".join(why)
    return {"bright": result.threshold_mask, "inlier": result.inlier_mask,
            "labels_segmentation": result.labels_segmentation, "labels_split": result.labels_split,
            "labels": result.labels, "removed_by": removed}


def repeat_noise(laser_id: npt.ArrayLike, azimuth_deg: npt.ArrayLike, range_m: npt.ArrayLike,
                 reflectance: npt.ArrayLike, frame: npt.ArrayLike, *, max_dazimuth_deg: float = 0.05,
                 max_drange_m: float = 0.01, range_limits_m: tuple[float, float] = (0.5, 4.0),
                 levels: tuple[float, ...] = (0.0, 20.0, 40.0, 60.0, 101.0)) -> dict[str, Any]:
    """A spinning LiDAR's per-return reflectance noise, from a recording of a scene that does not move.

    Each return of rotation ``f`` is paired with the return of rotation ``f + 1`` of the same laser nearest in
    azimuth; a pair within ``max_dazimuth_deg`` and ``max_drange_m`` saw the same spot of the same surface, so
    the difference of its two reflectances is twice the noise of one return: the noise is the standard deviation
    of the differences over √2 (an upper bound: what moves between the two firings is in it too).

    Returns
    -------
    dict
        ``pairs``, ``sd`` (all pairs), ``sd_mad`` (1.4826 × the median absolute difference over √2), and
        ``by_level``: per reflectance band [lo, hi) of the pair's mean, ``n``, ``sd`` and ``relative`` (sd over
        the band's mean reflectance).
    """
    lid = np.asarray(laser_id, np.int64)
    az = np.asarray(azimuth_deg, np.float64)
    rng = np.asarray(range_m, np.float64)
    ref = np.asarray(reflectance, np.float64)
    fr = np.asarray(frame, np.int64)
    near = (rng >= range_limits_m[0]) & (rng <= range_limits_m[1])
    diffs, means = [], []
    for f in np.unique(fr[near])[:-1]:
        for la in np.unique(lid[near]):
            a = np.flatnonzero(near & (fr == f) & (lid == la))
            b = np.flatnonzero(near & (fr == f + 1) & (lid == la))
            if a.size == 0 or b.size == 0:
                continue
            b = b[np.argsort(az[b], kind="stable")]
            pos = np.searchsorted(az[b], az[a])
            left, right = b[np.clip(pos - 1, 0, b.size - 1)], b[np.clip(pos, 0, b.size - 1)]
            j = np.where(np.abs(az[left] - az[a]) <= np.abs(az[right] - az[a]), left, right)
            ok = (np.abs(az[j] - az[a]) <= max_dazimuth_deg) & (np.abs(rng[j] - rng[a]) <= max_drange_m)
            diffs.append(ref[a[ok]] - ref[j[ok]])
            means.append((ref[a[ok]] + ref[j[ok]]) / 2)
    d = np.concatenate(diffs) if diffs else np.zeros(0)
    m = np.concatenate(means) if means else np.zeros(0)
    nan = float("nan")
    out: dict[str, Any] = {"pairs": int(d.size), "sd": float(d.std() / np.sqrt(2)) if d.size else nan,
                           "sd_mad": float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2)) if d.size
                           else nan, "by_level": []}
    for lo, hi in zip(levels[:-1], levels[1:]):
        s = (m >= lo) & (m < hi)
        sd = float(d[s].std() / np.sqrt(2)) if s.any() else nan
        out["by_level"].append({"lo": lo, "hi": hi, "n": int(s.sum()), "sd": sd,
                                "relative": sd / float(m[s].mean()) if s.any() and m[s].mean() > 0 else nan})
    return out
