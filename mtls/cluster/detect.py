"""The apple detector of Gené-Mola et al. (2019): segmentation, splitting, false-positive removal.

Stages (Fig. 3 of the paper):

1. segmentation: reflectance threshold R >= R_th, sparse outlier removal, DBSCAN;
2. splitting: K per cluster (M1, M2 or M3), K-means;
3. (not in the paper, off by default: ``join = "none"``) joining the clusters that are one fruit seen
   from different passes or directions (:mod:`mtls.cluster.join`);
4. false-positive removal on the split (and joined) clusters' features.

:func:`detect` keeps every stage: the per-point labels after segmentation, after
splitting and after filtering (for the inliers, and over the whole input cloud on
first access, -1 for points that no cluster holds), the features of each stage's
clusters, K per segmentation cluster and the time of each step.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numba import njit

from mtls.cloud import PointCloud
from mtls.cluster.dbscan import dbscan
from mtls.cluster.falsepos import false_positive_mask
from mtls.cluster.features import ClusterFeatures, cluster_features
from mtls.cluster.join import JoinSettings, join_views
from mtls.cluster.order import canonical_order
from mtls.cluster.outliers import sparse_outlier_mask
from mtls.cluster.split import SplitMethod, predict_k_combined, predict_k_projections, predict_k_tree, split_clusters
from mtls.cluster.tiles import TilePlan, plan_tiles, tiled_dbscan
from mtls.describe import guess_reflectance_scale
from mtls.errors import DataFormatError
from mtls.params import DetectionParams
from mtls.reflectance import threshold_warning

__all__ = ["DetectionResult", "detect", "check_reflectance", "check_reflectance_scale", "cluster_points",
           "STAGE_PARAMS", "stage_key", "DetectorPoints", "DetectorSegments", "DetectorSplit", "detector_points",
           "detector_segments", "detector_split", "detector_join", "detector_result"]

log = logging.getLogger(__name__)


@dataclass
class DetectionResult:
    """Everything a detection run produced; ``labels`` and ``detections`` are the final answer.

    The per-point labels over the whole input (``labels``, ``labels_segmentation``,
    ``labels_split``, ``inlier_mask``) are built from the inliers' labels the first time they
    are read, then kept: a run that only needs the detections never writes arrays the size
    of the input cloud.
    """

    params: DetectionParams
    split: SplitMethod
    fp_filter: bool
    n_input: int
    threshold_mask: np.ndarray  #: bool (N,): R >= R_th
    inlier_index: np.ndarray  #: int64 (M,): input index of each point kept by the threshold and the outlier removal
    inlier_labels_segmentation: np.ndarray  #: int64 (M,): DBSCAN cluster of each inlier (-1 noise)
    inlier_labels_split: np.ndarray  #: int64 (M,): after K-means splitting (and the join, when ``params.join``)
    inlier_labels: np.ndarray  #: int64 (M,): final detection id of each inlier (-1 none)
    features_segmentation: ClusterFeatures
    k_predicted: np.ndarray  #: int64 (C_seg,): K per segmentation cluster
    features_split: ClusterFeatures  #: the clusters the filter judged (after the join, when ``params.join``)
    detections: ClusterFeatures  #: the final detections (rows of features_split kept by the filter)
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def n_detections(self) -> int:
        return len(self.detections)

    def _over_input(self, inlier_values: np.ndarray) -> np.ndarray:
        out = np.full(self.n_input, -1, np.int64)
        out[self.inlier_index] = inlier_values
        return out

    @cached_property
    def inlier_mask(self) -> np.ndarray:
        """bool (N,): kept by the threshold and the outlier removal."""
        out = np.zeros(self.n_input, bool)
        out[self.inlier_index] = True
        return out

    @cached_property
    def labels_segmentation(self) -> np.ndarray:
        """int64 (N,): DBSCAN cluster per input point (-1 none)."""
        return self._over_input(self.inlier_labels_segmentation)

    @cached_property
    def labels_split(self) -> np.ndarray:
        """int64 (N,): cluster per input point after K-means splitting (-1 none)."""
        return self._over_input(self.inlier_labels_split)

    @cached_property
    def labels(self) -> np.ndarray:
        """int64 (N,): final detection id per input point (-1 none)."""
        return self._over_input(self.inlier_labels)


def check_reflectance(cloud: PointCloud) -> np.ndarray:
    """The cloud's ``reflectance`` column as float64 %, after checking it is usable.

    Raises
    ------
    DataFormatError
        When the column is missing (saying how to map intensity), holds NaN or
        negative values, or looks like 0-1 fractions or 0-255 counts instead of %.
    """
    return np.asarray(_checked_reflectance(cloud), dtype=np.float64)


def _checked_reflectance(cloud: PointCloud) -> np.ndarray:
    """The reflectance column as stored (no float64 copy of a float32 column), checked as in check_reflectance."""
    if "reflectance" not in cloud:
        hint = ""
        if "intensity" in cloud:
            scale = guess_reflectance_scale(cloud["intensity"])
            hint = (f"; the cloud has 'intensity' ({scale} scale): map it explicitly, e.g. "
                    "cloud.with_columns(reflectance=cloud['intensity'] * 100 / 255) or, on the command line, "
                    "`--reflectance-from intensity --reflectance-scale 0.392` (VLP-16 reflectivity 0-100 is already "
                    "%: scale 1)")
        raise DataFormatError(f"the detector needs a 'reflectance' column in %; the cloud has "
                              f"{cloud.column_names}{hint}")
    r = np.asarray(cloud["reflectance"])
    scale = guess_reflectance_scale(r)
    if scale == "invalid":
        n_nan = int((~np.isfinite(r)).sum())
        n_neg = int((r < 0).sum())
        raise DataFormatError(f"reflectance holds {n_nan} NaN/infinite and {n_neg} negative value(s); expected % >= 0")
    if r.size:
        check_reflectance_scale(scale, float(r.max()), float(np.mean(r > 100)))
    return r


def check_reflectance_scale(scale: str, max_value: float, share_above_100: float) -> None:
    """Raise :class:`~mtls.errors.DataFormatError` unless a reflectance column of this scale
    (:func:`mtls.describe.reflectance_scale_from`) is usable as %."""
    if scale == "invalid":
        raise DataFormatError("reflectance holds NaN/infinite or negative values; expected % >= 0")
    if scale == "fraction" and max_value > 0:
        raise DataFormatError(f"reflectance looks like 0-1 fractions (max {max_value:.3g}); expected %: "
                              "multiply by 100")
    if scale in ("byte", "uint16"):
        raise DataFormatError(f"reflectance looks like raw {scale} counts (max {max_value:.0f}, "
                              f"{100 * share_above_100:.0f} % above 100); expected %: rescale it (--reflectance-scale),"
                              f" or, for VLP-16 reflectivity whose retro-reflectors read 101-255, accept them with "
                              f"--reflectance-max 255")


def _update_features(f_seg: ClusterFeatures, k: np.ndarray, xyz: np.ndarray, r: np.ndarray, labels: np.ndarray,
                     fopts: dict) -> ClusterFeatures:
    """Features after splitting: the unsplit clusters keep their rows, only the new sub-clusters are computed."""
    split_ids = f_seg.ids[k > 1]
    new_ids_mask = np.isin(labels, split_ids) | (labels > f_seg.ids.max(initial=-1))
    sub = np.where(new_ids_mask, labels, -1)
    f_new = cluster_features(xyz, r, sub, **fopts)
    keep = f_seg.select(k <= 1)
    merged = [np.concatenate([getattr(keep, name), getattr(f_new, name)])
              for name in ClusterFeatures.__dataclass_fields__]
    f = ClusterFeatures(*merged)
    return f.select(np.argsort(f.ids, kind="stable"))


@njit(cache=True)
def _gather_kept(xyz: np.ndarray, r: np.ndarray, keep_words: np.ndarray,
                 n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices, coordinates and reflectance (float64) of the kept points, reading the mask 8 points at a time."""
    m = 0
    for w in range(keep_words.shape[0]):
        word = keep_words[w]
        while word:  # one byte per point, 0 or 1
            m += word & 1
            word >>= 8
    idx = np.empty(m, np.int64)
    sub = np.empty((m, 3))
    sub_r = np.empty(m)
    t = 0
    for w in range(keep_words.shape[0]):
        word = keep_words[w]
        i = 8 * w
        while word:
            if word & 1 and i < n:
                idx[t] = i
                sub[t, 0] = xyz[i, 0]
                sub[t, 1] = xyz[i, 1]
                sub[t, 2] = xyz[i, 2]
                sub_r[t] = r[i]
                t += 1
            word >>= 8
            i += 1
    return idx, sub, sub_r


def _threshold(xyz: np.ndarray, r: np.ndarray, r_min: float,
               rule: str = "greater") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """R > R_th mask (``rule="greater"``, the public code's ``ptCloud_all_xyz(:,4) > thresh``; R >= R_th with
    ``"greater_equal"``), and the kept points' indices, coordinates and reflectance (float64 %) as contiguous
    copies. The column is compared as stored (float32 against a float64 threshold, as NumPy always does)."""
    n = r.shape[0]
    padded = np.zeros(-(-n // 8) * 8, bool)
    (np.greater if rule == "greater" else np.greater_equal)(r, r_min, out=padded[:n])
    if sys.byteorder != "little":  # the word scan reads point 8w + b from byte b
        idx = np.flatnonzero(padded[:n])
        return padded[:n], idx, np.ascontiguousarray(xyz[idx], dtype=np.float64), r[idx].astype(np.float64)
    # a column that is a view with strides (a text reader's, a PCD's) gathered from a copy: one compiled scan for
    # float32 and one for float64 reflectance, not one more for every layout
    idx, sub, sub_r = _gather_kept(xyz, np.ascontiguousarray(r), padded.view(np.uint64), n)
    return padded[:n], idx, sub, sub_r


def cluster_points(xyz: np.ndarray, params: DetectionParams, tiles: TilePlan | None = None) -> np.ndarray:
    """DBSCAN labels with the detector's parameters, tile by tile when ``tiles`` is given (the same labels)."""
    opts: dict[str, Any] = dict(eps_m=params.dbscan_eps_m, min_points=params.dbscan_min_points,
                                core_rule=params.dbscan_core_rule,
                growth=params.dbscan_growth)
    return (dbscan(xyz, **opts) if tiles is None else tiled_dbscan(xyz, tiles, **opts))[0]


def _empty_features() -> ClusterFeatures:
    return cluster_features(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64))


#: the parameters each stage reads (a sweep reuses a stage's result while its own and upstream values stay)
STAGE_PARAMS: dict[str, tuple[str, ...]] = {
    "points": ("reflectance_min_pct", "reflectance_rule", "sor_k", "sor_alpha"),
    "segments": ("dbscan_min_points", "dbscan_eps_m", "dbscan_core_rule", "dbscan_growth", "volume_method",
                 "alpha_shrink", "psi_basis"),
    "split": ("v_k1_m3", "p_k1", "r_k1_pct", "psi_k1", "p_k2", "psi_k2", "v_k2_m3", "v_k3_m3", "m1_pixel_m",
              "m1_kernel_px", "m1_sigma_px", "kmeans_seed", "kmeans_n_init"),
    "fp_filter": ("join", "join_rms_frac", "join_gap_frac", "join_diameter_min_m", "join_diameter_max_m",
                  "join_pass_gap_s", "psi_fp", "r_fp_pct", "v_fp_m3"),
}


def stage_key(params: DetectionParams, stage: str) -> tuple:
    """The values of ``stage``'s parameters and of every stage above it (see :data:`STAGE_PARAMS`)."""
    names: list[str] = []
    for name, fields in STAGE_PARAMS.items():
        names.extend(fields)
        if name == stage:
            return tuple(getattr(params, f) for f in names)
    raise ValueError(f"unknown stage {stage!r}; stages: {list(STAGE_PARAMS)}")


@dataclass(frozen=True)
class DetectorPoints:
    """The first stage: the points kept by the threshold (in canonical order) and by the outlier removal."""

    n_input: int
    threshold_mask: np.ndarray  #: bool (N,)
    n_threshold: int
    index: np.ndarray  #: int64 (M,): input index of each inlier
    xyz: np.ndarray  #: float64 (M, 3)
    reflectance_pct: np.ndarray  #: float64 (M,)
    tiles: TilePlan | None
    timings_s: dict[str, float]
    source: np.ndarray | None = None  #: int64 (M,): each inlier's pass (``point_source_id``), None without one
    time_s: np.ndarray | None = None  #: float64 (M,): each inlier's ``time``, None without one


@dataclass(frozen=True)
class DetectorSegments:
    """The second stage: DBSCAN clusters of the inliers and their features."""

    labels: np.ndarray  #: int64 (M,)
    features: ClusterFeatures
    timings_s: dict[str, float]


@dataclass(frozen=True)
class DetectorSplit:
    """The third stage: K per cluster and the clusters after K-means."""

    method: SplitMethod
    k: np.ndarray  #: int64 (C_seg,)
    labels: np.ndarray  #: int64 (M,)
    features: ClusterFeatures
    timings_s: dict[str, float]


def _feature_options(params: DetectionParams) -> dict:
    return dict(volume_method=params.volume_method, alpha_shrink=params.alpha_shrink, psi_basis=params.psi_basis)


def detector_points(cloud: PointCloud, params: DetectionParams, *, tile_m: float | None = None,
                    progress: Callable[[str], None] | None = None) -> DetectorPoints:
    """Stage 1 of :func:`detect`: the reflectance threshold and the sparse outlier removal."""
    n = cloud.n_points
    r = _checked_reflectance(cloud) if n else np.zeros(0)
    why = threshold_warning(cloud, float(params.reflectance_min_pct))  # the reader's statement, read back
    if why is not None:
        log.warning("%s", why)
    if progress is not None:
        progress("threshold")
    t = time.perf_counter()
    keep, idx_t, xyz_t, r_t = _threshold(cloud.xyz, r, float(params.reflectance_min_pct), params.reflectance_rule)
    if idx_t.size:  # every later step sees the same sequence, whatever the input's order (mtls.cluster.order)
        o = canonical_order(xyz_t, r_t)
        idx_t, xyz_t, r_t = idx_t[o], xyz_t[o], r_t[o]
    timings = {"threshold": time.perf_counter() - t}
    plan = plan_tiles(xyz_t, tile_m) if tile_m is not None and idx_t.size else None
    if progress is not None:
        progress("outliers")
    t = time.perf_counter()
    inl = (sparse_outlier_mask(xyz_t, k=params.sor_k, alpha=params.sor_alpha, tiles=plan) if idx_t.size
           else np.zeros(0, bool))
    idx, sub_xyz, sub_r = idx_t[inl], xyz_t[inl], r_t[inl]
    timings["outliers"] = time.perf_counter() - t
    source = np.asarray(cloud["point_source_id"], np.int64)[idx] if "point_source_id" in cloud else None
    time_s = np.asarray(cloud["time"], np.float64)[idx] if "time" in cloud else None
    return DetectorPoints(n, keep, int(idx_t.size), idx, sub_xyz, sub_r, plan, timings, source, time_s)


def detector_segments(points: DetectorPoints, params: DetectionParams, *,
                      progress: Callable[[str], None] | None = None) -> DetectorSegments:
    """Stage 2 of :func:`detect`: DBSCAN and the segmentation clusters' features."""
    if progress is not None:
        progress("dbscan")
    t = time.perf_counter()
    lab = cluster_points(points.xyz, params, points.tiles) if points.index.size else np.zeros(0, np.int64)
    timings = {"dbscan": time.perf_counter() - t}
    if progress is not None:
        progress("features")
    t = time.perf_counter()
    f = (cluster_features(points.xyz, points.reflectance_pct, lab, **_feature_options(params)) if points.index.size
         else _empty_features())
    timings["features"] = time.perf_counter() - t
    return DetectorSegments(lab, f, timings)


def detector_split(points: DetectorPoints, segments: DetectorSegments, params: DetectionParams,
                   split: SplitMethod | str, *, progress: Callable[[str], None] | None = None,
                   memo: dict | None = None) -> DetectorSplit:
    """Stage 3 of :func:`detect`: K per cluster (M1, M2, M3 or none) and the K-means split.

    ``memo``: a dict the caller keeps across calls on the same cloud (a sweep): M1's K of a cluster
    made of the same input points is taken from it (:func:`~mtls.cluster.split.predict_k_projections`).
    """
    method = SplitMethod.parse(split)
    if progress is not None:
        progress("split")
    t = time.perf_counter()
    sub_xyz, sub_r, lab_seg, f_seg = points.xyz, points.reflectance_pct, segments.labels, segments.features
    if method is SplitMethod.NONE or len(f_seg) == 0:
        k = np.ones(len(f_seg), np.int64)
    elif method is SplitMethod.M2:
        k = predict_k_tree(f_seg, params)
    elif method is SplitMethod.M1:
        k = predict_k_projections(sub_xyz, sub_r, lab_seg, f_seg, params, memo=memo, point_ids=points.index)
    else:
        k = predict_k_combined(sub_xyz, sub_r, lab_seg, f_seg, params, memo=memo, point_ids=points.index)
    if (k > 1).any():
        lab_split = split_clusters(sub_xyz, lab_seg, f_seg.ids, k, seed=params.kmeans_seed, n_init=params.kmeans_n_init,
                                   memo=memo, point_ids=points.index)
        f_split = _update_features(f_seg, k, sub_xyz, sub_r, lab_split, _feature_options(params))
    else:
        lab_split, f_split = lab_seg, f_seg
    return DetectorSplit(method, k, lab_split, f_split, {"split": time.perf_counter() - t})


def detector_join(points: DetectorPoints, split: DetectorSplit, params: DetectionParams, *,
                  progress: Callable[[str], None] | None = None) -> tuple[np.ndarray, ClusterFeatures, float]:
    """The join of :func:`detect` (``params.join``, :mod:`mtls.cluster.join`): (labels, features, seconds);
    the split's own when ``join = "none"`` or nothing joins."""
    if params.join == "none" or len(split.features) < 2:
        return split.labels, split.features, 0.0
    if progress is not None:
        progress("join")
    t = time.perf_counter()
    lab = join_views(points.xyz, split.labels, JoinSettings.from_params(params), points.source, points.time_s)
    if np.array_equal(lab, split.labels):
        return split.labels, split.features, time.perf_counter() - t
    f = split.features
    joined = np.setdiff1d(f.ids, np.unique(lab[lab >= 0]))  # ids that went into a lower one
    grown = np.unique(lab[np.isin(split.labels, joined)])  # the ids that took them
    sub = np.where(np.isin(lab, grown), lab, -1)
    f_new = cluster_features(points.xyz, points.reflectance_pct, sub, **_feature_options(params))
    keep = f.select(~np.isin(f.ids, np.concatenate([joined, grown])))
    merged = [np.concatenate([getattr(keep, name), getattr(f_new, name)])
              for name in ClusterFeatures.__dataclass_fields__]
    out = ClusterFeatures(*merged)
    return lab, out.select(np.argsort(out.ids, kind="stable")), time.perf_counter() - t


def detector_result(points: DetectorPoints, segments: DetectorSegments, split: DetectorSplit,
                    params: DetectionParams, *, fp_filter: bool = True,
                    progress: Callable[[str], None] | None = None) -> DetectionResult:
    """Stage 4 of :func:`detect`: the join (when ``params.join``), the false-positive filter, and the result of
    the stages before them."""
    lab_split, f_split, t_join = detector_join(points, split, params, progress=progress)
    if progress is not None:
        progress("fp_filter")
    t = time.perf_counter()
    if fp_filter and len(f_split):
        drop = false_positive_mask(f_split, params)
        lab_final = np.where(np.isin(lab_split, f_split.ids[drop]), -1, lab_split)
        dets = f_split.select(~drop)
    else:
        lab_final, dets = lab_split, f_split
    timings = {**points.timings_s, **segments.timings_s, **split.timings_s,
               **({"join": t_join} if params.join != "none" else {}), "fp_filter": time.perf_counter() - t}
    log.info("%d points: %d above R_th, %d inliers, %d clusters, %d after split, %d detections",
             points.n_input, points.n_threshold, points.index.size, len(segments.features), len(f_split), len(dets))
    return DetectionResult(
        params=params, split=split.method, fp_filter=fp_filter, n_input=points.n_input,
        threshold_mask=points.threshold_mask, inlier_index=points.index,
        inlier_labels_segmentation=segments.labels, inlier_labels_split=lab_split, inlier_labels=lab_final,
        features_segmentation=segments.features, k_predicted=split.k, features_split=f_split, detections=dets,
        timings_s=timings,
    )


def detect(
    cloud: PointCloud,
    params: DetectionParams | None = None,
    *,
    split: SplitMethod | str = SplitMethod.M2,
    fp_filter: bool = True,
    progress: Callable[[str], None] | None = None,
    tile_m: float | None = None,
) -> DetectionResult:
    """Detect apples in a cloud with reflectance in %.

    The four stages are also public (:func:`detector_points`, :func:`detector_segments`,
    :func:`detector_split`, :func:`detector_result`), so that a sweep runs each once per distinct
    setting of its parameters (:data:`STAGE_PARAMS`) and of those above it.

    Parameters
    ----------
    cloud
        Points (any metric frame; UTM in the paper) with a ``reflectance`` column in %.
    params
        Detector parameters (Table A1 by default).
    split
        ``"none"`` (S), ``"m1"``, ``"m2"`` (default, the paper's choice) or ``"m3"``.
    fp_filter
        Apply the false-positive filter (FPr).
    progress
        Called with the name of each step as it starts.
    tile_m
        Run the outlier removal and DBSCAN tile by tile along the row, tiles of this length
        (:mod:`mtls.cluster.tiles`): the same result, in bounded working memory.

    Returns
    -------
    DetectionResult

    Raises
    ------
    DataFormatError
        For a missing or unusable reflectance column (see :func:`check_reflectance`).

    References
    ----------
    Gené-Mola et al. (2019), Biosystems Engineering 187, Sections 2.3.1-2.3.3, Appendix A.
    """
    params = params or DetectionParams()
    method = SplitMethod.parse(split)
    pts = detector_points(cloud, params, tile_m=tile_m, progress=progress)
    seg = detector_segments(pts, params, progress=progress)
    spl = detector_split(pts, seg, params, method, progress=progress)
    return detector_result(pts, seg, spl, params, fp_filter=fp_filter, progress=progress)
