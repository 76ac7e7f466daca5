"""The apple detector of Gené-Mola et al. (2019): segmentation, splitting, false-positive removal.

Stages (Fig. 3 of the paper):

1. segmentation: reflectance threshold R >= R_th, sparse outlier removal, DBSCAN;
2. splitting: K per cluster (M1, M2 or M3), K-means;
3. false-positive removal on the split clusters' features.

:func:`detect` keeps every stage: the per-point labels after segmentation, after
splitting and after filtering (over the whole input cloud, -1 for points that no
cluster holds), the features of each stage's clusters, K per segmentation
cluster and the time of each step.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mtls.cloud import PointCloud
from mtls.cluster.dbscan import dbscan
from mtls.cluster.falsepos import false_positive_mask
from mtls.cluster.features import ClusterFeatures, cluster_features
from mtls.cluster.outliers import sparse_outlier_mask
from mtls.cluster.split import (SplitMethod, predict_k_combined, predict_k_projections, predict_k_tree,
                                split_clusters)
from mtls.describe import guess_reflectance_scale
from mtls.errors import DataFormatError
from mtls.params import DetectionParams

__all__ = ["DetectionResult", "detect", "check_reflectance"]

log = logging.getLogger(__name__)


@dataclass
class DetectionResult:
    """Everything a detection run produced; ``labels`` and ``detections`` are the final answer."""

    params: DetectionParams
    split: SplitMethod
    fp_filter: bool
    n_input: int
    threshold_mask: np.ndarray  #: bool (N,): R >= R_th
    inlier_mask: np.ndarray  #: bool (N,): kept by the threshold and the outlier removal
    labels_segmentation: np.ndarray  #: int64 (N,): DBSCAN clusters
    labels_split: np.ndarray  #: int64 (N,): after K-means splitting
    labels: np.ndarray  #: int64 (N,): final detection id per point (-1 none)
    features_segmentation: ClusterFeatures
    k_predicted: np.ndarray  #: int64 (C_seg,): K per segmentation cluster
    features_split: ClusterFeatures
    detections: ClusterFeatures  #: the final detections (rows of features_split kept by the filter)
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def n_detections(self) -> int:
        return len(self.detections)


def check_reflectance(cloud: PointCloud) -> np.ndarray:
    """The cloud's ``reflectance`` column as float64 %, after checking it is usable.

    Raises
    ------
    DataFormatError
        When the column is missing (saying how to map intensity), holds NaN or
        negative values, or looks like 0-1 fractions or 0-255 counts instead of %.
    """
    if "reflectance" not in cloud:
        hint = ""
        if "intensity" in cloud:
            scale = guess_reflectance_scale(cloud["intensity"])
            hint = (f"; the cloud has 'intensity' ({scale} scale): map it explicitly, e.g. "
                    "cloud.with_columns(reflectance=cloud['intensity'] * 100 / 255) or `--reflectance-from intensity "
                    "--reflectance-scale 0.392` (VLP-16 reflectivity 0-100 is already %: scale 1)")
        raise DataFormatError(f"the detector needs a 'reflectance' column in %; the cloud has {cloud.column_names}{hint}")
    r = np.asarray(cloud["reflectance"], dtype=np.float64)
    scale = guess_reflectance_scale(r)
    if scale == "invalid":
        n_nan = int((~np.isfinite(r)).sum())
        n_neg = int((r < 0).sum())
        raise DataFormatError(f"reflectance holds {n_nan} NaN/infinite and {n_neg} negative value(s); expected % >= 0")
    if scale == "fraction" and r.max() > 0:
        raise DataFormatError(f"reflectance looks like 0-1 fractions (max {r.max():.3g}); expected %: multiply by 100")
    if scale in ("byte", "uint16"):
        raise DataFormatError(f"reflectance looks like raw {scale} counts (max {r.max():.0f}, "
                              f"{100 * np.mean(r > 100):.0f} % above 100); expected %: rescale it")
    return r


def _update_features(f_seg: ClusterFeatures, k: np.ndarray, xyz: np.ndarray, r: np.ndarray, labels: np.ndarray,
                     fopts: dict) -> ClusterFeatures:
    """Features after splitting: the unsplit clusters keep their rows, only the new sub-clusters are computed."""
    split_ids = f_seg.ids[k > 1]
    new_ids_mask = np.isin(labels, split_ids) | (labels > f_seg.ids.max(initial=-1))
    sub = np.where(new_ids_mask, labels, -1)
    f_new = cluster_features(xyz, r, sub, **fopts)
    keep = f_seg.select(k <= 1)
    merged = [np.concatenate([getattr(keep, name), getattr(f_new, name)]) for name in ClusterFeatures.__dataclass_fields__]
    f = ClusterFeatures(*merged)
    return f.select(np.argsort(f.ids, kind="stable"))


def _empty_features() -> ClusterFeatures:
    return cluster_features(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64))


def detect(
    cloud: PointCloud,
    params: DetectionParams | None = None,
    *,
    split: SplitMethod | str = SplitMethod.M2,
    fp_filter: bool = True,
    progress: Callable[[str], None] | None = None,
) -> DetectionResult:
    """Detect apples in a cloud with reflectance in %.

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
    n = cloud.n_points
    timings: dict[str, float] = {}

    def step(name: str) -> float:
        if progress is not None:
            progress(name)
        return time.perf_counter()

    r = check_reflectance(cloud) if n else np.zeros(0)
    t = step("threshold")
    keep = r >= params.reflectance_min_pct
    idx = np.flatnonzero(keep)
    timings["threshold"] = time.perf_counter() - t

    t = step("outliers")
    xyz = cloud.xyz
    inl = sparse_outlier_mask(xyz[idx], k=params.sor_k, alpha=params.sor_alpha) if idx.size else np.zeros(0, bool)
    idx = idx[inl]
    inlier_mask = np.zeros(n, bool)
    inlier_mask[idx] = True
    timings["outliers"] = time.perf_counter() - t

    t = step("dbscan")
    seg = np.full(n, -1, np.int64)
    if idx.size:
        lab, _ = dbscan(xyz[idx], eps_m=params.dbscan_eps_m, min_points=params.dbscan_min_points)
        seg[idx] = lab
    timings["dbscan"] = time.perf_counter() - t

    t = step("features")
    fopts = dict(volume_method=params.volume_method, alpha_shrink=params.alpha_shrink, psi_basis=params.psi_basis)
    sub_xyz, sub_r = xyz[idx], r[idx]
    f_seg = cluster_features(sub_xyz, sub_r, seg[idx], **fopts) if idx.size else _empty_features()
    timings["features"] = time.perf_counter() - t

    t = step("split")
    if method is SplitMethod.NONE or len(f_seg) == 0:
        k = np.ones(len(f_seg), np.int64)
    elif method is SplitMethod.M2:
        k = predict_k_tree(f_seg, params)
    elif method is SplitMethod.M1:
        k = predict_k_projections(sub_xyz, sub_r, seg[idx], f_seg, params)
    else:
        k = predict_k_combined(sub_xyz, sub_r, seg[idx], f_seg, params)
    split_labels = seg.copy()
    if (k > 1).any():
        split_labels[idx] = split_clusters(sub_xyz, seg[idx], f_seg.ids, k, seed=params.kmeans_seed,
                                           n_init=params.kmeans_n_init)
        f_split = _update_features(f_seg, k, sub_xyz, sub_r, split_labels[idx], fopts)
    else:
        f_split = f_seg
    timings["split"] = time.perf_counter() - t

    t = step("fp_filter")
    final = split_labels.copy()
    if fp_filter and len(f_split):
        drop = false_positive_mask(f_split, params)
        dropped_ids = f_split.ids[drop]
        sub = final[idx]  # only the inliers carry labels
        final[idx[np.isin(sub, dropped_ids)]] = -1
        dets = f_split.select(~drop)
    else:
        dets = f_split
    timings["fp_filter"] = time.perf_counter() - t
    log.info("%d points: %d above R_th, %d inliers, %d clusters, %d after split, %d detections",
             n, int(keep.sum()), idx.size, len(f_seg), len(f_split), len(dets))
    return DetectionResult(
        params=params, split=method, fp_filter=fp_filter, n_input=n, threshold_mask=keep, inlier_mask=inlier_mask,
        labels_segmentation=seg, labels_split=split_labels, labels=final, features_segmentation=f_seg,
        k_predicted=k, features_split=f_split, detections=dets, timings_s=timings,
    )
