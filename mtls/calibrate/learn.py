"""Calibrating the detector from labelled trees (the paper's future work): ``mtls train``.

Table A1's thresholds encode the paper's orchard. Here a few labelled trees train four models
that replace its fixed steps, in the order the detector runs them (with the join of the views of one
fruit, :mod:`mtls.cluster.join`, between the segmentation and the cluster models when the base
parameters' ``join`` is on, as it is by default here: the cluster models then learn from joined
clusters, and the join's largest diameter and residual are chosen from the labels, see :func:`learn_join`):

1. a **fruit-point classifier** (gradient boosting on :data:`~mtls.cluster.pointfeatures.POINT_FEATURES`)
   replaces the reflectance threshold: of the *candidate* points (reflectance at least
   ``candidate_min_pct``, 35 %), those with a fruit probability of at least ``point_threshold``
   go on to the paper's outlier removal and DBSCAN (α, minPts and ε tuned);
2. a **false-positive model** (random forest on the cluster features :data:`FEATURES`: is a
   cluster fruit at all?);
3. a **splitter** (random forest: how many fruit does a fruit cluster hold, 1..``K_MAX``?), whose
   K (the largest k with P(K >= k) > ``K_THRESHOLD``) feeds the paper's seeded K-means;
4. a **merge model** (random forest on :data:`~mtls.cluster.pairs.PAIR_FEATURES`): are two nearby
   detections one fruit seen from both sides of the row?

The segmentation grid (point threshold, α, minPts, ε) is scored by leave-one-tree-out F1: each
held-out tree is scored with models that never saw it, its point probabilities included (they
come from a classifier trained on the other trees). The models are then refitted on every tree
at the best grid point.

The model file (a skops archive that loads without running code, :mod:`mtls.calibrate.modelfile`,
written atomically) records a format version, the three feature lists, the resolved parameters,
the chosen grid point, the cross-validated F1, the training-data hashes and the scikit-learn
version; :func:`load_model` checks them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mtls.calibrate.modelfile import MODEL_FORMAT, read_legacy_pickle, read_model_file, training_json, write_model_file
from mtls.cloud import Boxes, PointCloud
from mtls.cluster.detect import check_reflectance, cluster_points
from mtls.cluster.features import cluster_features, group_slices
from mtls.cluster.join import JoinSettings, candidate_pairs, join_views, pair_geometry
from mtls.cluster.order import canonical_order
from mtls.cluster.outliers import sparse_outlier_mask
from mtls.cluster.pairs import PAIR_FEATURES, merge_close, merge_pairs, pair_table
from mtls.cluster.pointfeatures import POINT_FEATURES, point_features
from mtls.cluster.split import split_clusters
from mtls.cluster.tiles import TilePlan, plan_tiles, tiled_point_features
from mtls.errors import ConfigError, DataFormatError, InputError
from mtls.evaluate.iod import overlap
from mtls.evaluate.metrics import evaluate_points
from mtls.params import DetectionParams

__all__ = ["DetectorModel", "FEATURES", "K_MAX", "CALIBRATED_DEFAULTS", "JOIN_GRID", "learn_join", "segment_points",
           "cluster_table", "cluster_targets", "train", "detect_with_model", "detect_with_models", "ablate",
           "save_model", "load_model", "convert_legacy_model", "merge_close", "MODEL_FORMAT", "CANDIDATE_MIN_PCT"]

log = logging.getLogger(__name__)

#: most fruit the splitter gives one cluster (the paper's tree stops at 4; dense orchards hold clusters of 5-9)
K_MAX = 10
#: a cluster gets a k-th fruit when the splitter gives P(K >= k) above this (see :func:`_k_from_probabilities`)
K_THRESHOLD = 0.4
#: the reflectance floor of the points the training classifies (:func:`train`'s ``candidate_min_pct``), %
CANDIDATE_MIN_PCT = 35.0
#: the base parameters of a calibrated detector where the caller gives none: the join of the views of one fruit on
CALIBRATED_DEFAULTS: dict[str, Any] = {"join": "passes"}
#: the join thresholds :func:`learn_join` chooses from: (largest diameter m, largest residual / radius)
JOIN_GRID = tuple((d, r) for d in (0.11, 0.12, 0.13, 0.14) for r in (0.2, 0.3, 0.4))
FEATURES = ("n_points", "volume_m3", "mean_reflectance_pct", "psi", "extent_x_m", "extent_y_m", "extent_z_m",
            "extent_max_m", "reflectance_std_pct", "reflectance_max_pct", "density_per_m3")


@dataclass
class DetectorModel:
    """A calibrated detector (see the module docstring for its four models)."""

    params: DetectionParams  #: outlier removal and DBSCAN as tuned; ``reflectance_min_pct`` is the candidate floor
    point_model: Any
    point_threshold: float
    fp_model: Any
    k_model: Any
    merge_model: Any | None  #: None when the training trees held no pair to learn from
    uses_time: bool  #: the merge model reads the per-point ``time`` column
    k_threshold: float = K_THRESHOLD  #: a cluster gets a k-th fruit when the splitter gives P(K >= k) above this
    features: tuple[str, ...] = FEATURES
    point_features: tuple[str, ...] = POINT_FEATURES
    pair_features: tuple[str, ...] = PAIR_FEATURES
    format_version: int = MODEL_FORMAT
    training: dict[str, Any] = field(default_factory=dict)
    sklearn_version: str = ""


def segment_points(cloud: PointCloud, params: DetectionParams, idx: np.ndarray | None = None,
                   tiles: TilePlan | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(indices of the points kept, their DBSCAN labels): threshold (or the given ``idx``), outlier removal, DBSCAN;
    the last two tile by tile when ``tiles`` is given (the same answer, :mod:`mtls.cluster.tiles`)."""
    if idx is None:
        r = check_reflectance(cloud)
        threshold = params.reflectance_min_pct
        keep = r > threshold if params.reflectance_rule == "greater" else r >= threshold
        idx = np.flatnonzero(keep)
        idx = idx[canonical_order(cloud.xyz[idx], r[idx])]
    if idx.size == 0:
        return idx, np.zeros(0, np.int64)
    idx = idx[sparse_outlier_mask(cloud.xyz[idx], k=params.sor_k, alpha=params.sor_alpha, tiles=tiles)]
    return idx, cluster_points(cloud.xyz[idx], params, tiles)


def cluster_table(xyz: np.ndarray, refl: np.ndarray, labels: np.ndarray, params: DetectionParams):
    """(cluster ids, feature matrix (C, len(FEATURES)), ClusterFeatures)."""
    f = cluster_features(xyz, refl, labels, volume_method=params.volume_method, alpha_shrink=params.alpha_shrink,
                         psi_basis=params.psi_basis)
    if len(f) == 0:
        return f.ids, np.zeros((0, len(FEATURES))), f
    order, ids, starts = group_slices(labels)
    r = refl[order]
    std = np.array([r[a:b].std() for a, b in zip(starts[:-1], starts[1:])])
    mx = np.maximum.reduceat(r, starts[:-1])
    box_vol = np.prod(np.maximum(f.extent_m, 1e-3), axis=1)
    x = np.column_stack([f.n_points, f.volume_m3, f.mean_reflectance_pct, f.psi, f.extent_m, f.extent_m.max(axis=1),
                         std, mx, f.n_points / box_vol])
    return f.ids, x, f


def cluster_targets(xyz: np.ndarray, labels: np.ndarray, ids: np.ndarray, truth: Boxes, *,
                    min_points_in_box: int = 10) -> np.ndarray:
    """Fruit per cluster: apples it hits (>= ``min_points_in_box`` points in the box), 0 when its IoD < 0.5."""
    ov = overlap(xyz, labels, truth)
    hits = np.asarray((ov.counts >= min_points_in_box).sum(axis=1)).ravel()
    k = np.where(ov.iod >= 0.5, hits, 0)
    pos = {int(c): i for i, c in enumerate(ov.detection_ids)}
    return np.array([k[pos[int(c)]] if int(c) in pos else 0 for c in ids], np.int64)


def _dominant_apple(xyz: np.ndarray, labels: np.ndarray, truth: Boxes, min_points_in_box: int = 10) -> dict[int, int]:
    """Detection id -> the box holding most of its points (-1: fewer than ``min_points_in_box`` or IoD < 0.5)."""
    ov = overlap(xyz, labels, truth)
    dom = np.where(ov.iod >= 0.5, ov.dominant_box(min_points_in_box), -1)
    return dict(zip(ov.detection_ids.tolist(), dom.tolist()))


# ---------------------------------------------------------------- the join of the views of one fruit


def _pass_columns(cloud: PointCloud, idx: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    src = np.asarray(cloud["point_source_id"], np.int64)[idx] if "point_source_id" in cloud else None
    t = np.asarray(cloud["time"], np.float64)[idx] if "time" in cloud else None
    return src, t


def _join(cloud: PointCloud, idx: np.ndarray, seg: np.ndarray, params: DetectionParams) -> np.ndarray:
    """The segmentation's labels after the join (``params.join``; unchanged when ``"none"``)."""
    if params.join == "none" or idx.size == 0:
        return seg
    src, t = _pass_columns(cloud, idx)
    return join_views(cloud.xyz[idx], seg, JoinSettings.from_params(params), src, t)


def learn_join(clouds: list[PointCloud], truths: list[Boxes], segments: list[tuple[np.ndarray, np.ndarray]],
               params: DetectionParams, grid=JOIN_GRID) -> DetectionParams:
    """``params`` with the join's largest diameter and residual chosen from the labels.

    Every pair of segmentation clusters that the join would consider with the loosest thresholds of
    ``grid`` (different passes, centroids within its largest diameter) is labelled *one apple* when
    both are dominated by the same truth box (IoD >= 0.5), and the grid point that joins the most
    such pairs less the pairs of two apples is chosen (the lowest thresholds on a tie). Unchanged when
    ``params.join`` is ``"none"`` or the trees hold no such pair. In :func:`train` the trees are all the
    training trees, the one a cross-validation fold holds out included (two thresholds, not a model).
    """
    if params.join == "none":
        return params
    rows = []  # (diameter, rms, gap, one apple)
    loose = dataclasses.replace(params, join_diameter_max_m=max(d for d, _ in grid))
    for cloud, truth, (idx, seg) in zip(clouds, truths, segments):
        if idx.size == 0:
            continue
        src, t = _pass_columns(cloud, idx)
        xyz = cloud.xyz[idx]
        dom = _dominant_apple(xyz, seg, truth)
        ids, members, pairs = candidate_pairs(xyz, seg, JoinSettings.from_params(loose), src, t)
        for i, j in pairs.tolist():
            g = pair_geometry(xyz[members[i]], xyz[members[j]])
            if g is None or g["diameter_m"] < params.join_diameter_min_m or g["gap_frac"] > params.join_gap_frac:
                continue
            a, b = int(ids[i]), int(ids[j])
            rows.append((g["diameter_m"], g["rms_frac"], dom.get(a, -1) == dom.get(b, -1) != -1))
    if not rows:
        return params
    x = np.array(rows, np.float64)
    gains = [int((x[(x[:, 0] <= d) & (x[:, 1] <= r), 2] * 2 - 1).sum()) for d, r in grid]
    d, r = grid[int(np.argmax(gains))]
    log.info("join: %d candidate pairs (%d one apple); chosen diameter <= %.3f m, residual <= %.2f (net %d joins)",
             len(rows), int(x[:, 2].sum()), d, r, max(gains))
    return dataclasses.replace(params, join_diameter_max_m=float(d), join_rms_frac=float(r))


# ---------------------------------------------------------------- the four stages


def _point_data(cloud: PointCloud, floor_pct: float, tile_m: float | None = None
                ) -> tuple[np.ndarray, np.ndarray, TilePlan | None]:
    """(indices of the candidate points, R >= ``floor_pct``; their point features; the tiles, when ``tile_m``)."""
    r = check_reflectance(cloud)
    cand = np.flatnonzero(r >= floor_pct)
    cand = cand[canonical_order(cloud.xyz[cand], r[cand])]  # the input's order must not matter (mtls.cluster.order)
    if tile_m is None or cand.size == 0:
        return cand, point_features(cloud.xyz[cand], r[cand]), None
    plan = plan_tiles(cloud.xyz[cand], tile_m)
    return cand, tiled_point_features(cloud.xyz[cand], r[cand], plan), plan


def _fit_points(x: np.ndarray, y: np.ndarray, seed: int):
    from sklearn.ensemble import HistGradientBoostingClassifier

    if len(np.unique(y)) < 2:
        raise DataFormatError("the training clouds hold no candidate point inside (or outside) a truth box: "
                              "check the truth boxes and the frame")
    return HistGradientBoostingClassifier(max_iter=200, early_stopping=False, random_state=seed).fit(x, y)


def _fit_clusters(x: np.ndarray, k: np.ndarray, seed: int):
    from sklearn.ensemble import RandomForestClassifier

    fp = RandomForestClassifier(n_estimators=150, min_samples_leaf=2, random_state=seed, n_jobs=1,
                                class_weight="balanced").fit(x, k > 0)
    fruit = k > 0
    if fruit.sum() == 0:
        raise DataFormatError("no cluster of the training data holds fruit: check the truth boxes and the frame")
    km = RandomForestClassifier(n_estimators=150, min_samples_leaf=2, random_state=seed, n_jobs=1).fit(
        x[fruit], np.clip(k[fruit], 1, K_MAX))
    return fp, km


def _fit_pairs(x: np.ndarray, y: np.ndarray, seed: int):
    from sklearn.ensemble import RandomForestClassifier

    if x.shape[0] == 0 or y.all() or not y.any():
        return None
    return RandomForestClassifier(n_estimators=150, min_samples_leaf=2, random_state=seed, n_jobs=1).fit(x, y)


def _times(cloud: PointCloud, idx: np.ndarray, uses_time: bool) -> np.ndarray | None:
    if not uses_time:
        return None
    if "time" not in cloud:
        raise DataFormatError("this model was trained on clouds with a per-point 'time' column (it tells the two "
                              f"passes of a row apart); the cloud has {cloud.column_names}")
    return np.asarray(cloud["time"], np.float64)[idx]


def _k_from_probabilities(k_model, x: np.ndarray, threshold: float) -> np.ndarray:
    """K per cluster: 1 + the number of k >= 2 with P(K >= k) > ``threshold``.

    Adding a k-th detection to a cluster gains a true positive with probability P(K >= k) and
    costs one detection; F1 = 2·TP / (detections + GT) rises when that probability exceeds F1 / 2,
    about 0.4 at the F1 the calibrated detector reaches (the most probable K under-splits
    touching groups: tested on the twins, +0.01 F1 over argmax).
    """
    prob = k_model.predict_proba(x)
    classes = np.asarray(k_model.classes_)
    survival = np.stack([prob[:, classes >= j].sum(axis=1) for j in range(2, K_MAX + 1)], axis=1)
    return (1 + (survival > threshold).sum(axis=1)).astype(np.int64)


def _split(cloud: PointCloud, idx: np.ndarray, seg: np.ndarray, x: np.ndarray, ids: np.ndarray,
           params: DetectionParams, fp_model, k_model, k_threshold: float = K_THRESHOLD) -> np.ndarray:
    """Labels (over ``idx``) after the false-positive model and the splitter."""
    if ids.size == 0:
        return seg
    keep = fp_model.predict(x).astype(bool)
    k = _k_from_probabilities(k_model, x, k_threshold) if keep.any() else np.ones(ids.size, np.int64)
    lab = np.where(np.isin(seg, ids[~keep]), -1, seg)
    return split_clusters(cloud.xyz[idx], lab, ids[keep], k[keep], seed=params.kmeans_seed,
                          n_init=params.kmeans_n_init)


def _merge(cloud: PointCloud, idx: np.ndarray, lab: np.ndarray, merge_model, uses_time: bool) -> np.ndarray:
    if merge_model is None:
        return lab
    ids, pairs, px = pair_table(cloud.xyz[idx], lab, _times(cloud, idx, uses_time))
    if pairs.size == 0:
        return lab
    return merge_pairs(lab, ids, pairs, merge_model.predict(px).astype(bool))


def _pair_targets(cloud: PointCloud, idx: np.ndarray, lab: np.ndarray, truth: Boxes, uses_time: bool):
    ids, pairs, px = pair_table(cloud.xyz[idx], lab, _times(cloud, idx, uses_time))
    dom = _dominant_apple(cloud.xyz[idx], lab, truth)
    y = np.array([dom.get(int(ids[i]), -1) == dom.get(int(ids[j]), -1) != -1 for i, j in pairs], bool)
    return px, y


@dataclass
class _Tree:
    """One training tree at one grid point."""

    idx: np.ndarray
    seg: np.ndarray
    ids: np.ndarray
    x: np.ndarray
    k: np.ndarray


def _tree_at(cloud: PointCloud, truth: Boxes, idx: np.ndarray, seg: np.ndarray, params: DetectionParams) -> _Tree:
    seg = _join(cloud, idx, seg, params)
    xyz = cloud.xyz[idx]
    ids, x, _ = cluster_table(xyz, np.asarray(cloud["reflectance"], np.float64)[idx], seg, params)
    return _Tree(idx, seg, ids, x, cluster_targets(xyz, seg, ids, truth))


def _fit_stages(clouds, truths, trees: list[_Tree], which: list[int], params: DetectionParams, uses_time: bool,
                seed: int):
    x = np.concatenate([trees[i].x for i in which])
    k = np.concatenate([trees[i].k for i in which])
    fp, km = _fit_clusters(x, k, seed)
    px, py = [], []
    for i in which:
        t = trees[i]
        lab = _split(clouds[i], t.idx, t.seg, t.x, t.ids, params, fp, km)
        a, b = _pair_targets(clouds[i], t.idx, lab, truths[i], uses_time)
        px.append(a)
        py.append(b)
    return fp, km, _fit_pairs(np.concatenate(px), np.concatenate(py), seed)


def _hash(cloud: PointCloud) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(cloud.xyz).tobytes())
    h.update(np.ascontiguousarray(cloud["reflectance"]).tobytes())
    return h.hexdigest()


def _boxes_meet(cloud: PointCloud, truth: Boxes) -> bool:
    """Whether the boxes' bounding region meets the cloud's."""
    if not len(truth):
        return False
    lo, hi = cloud.bounds
    return bool(np.all(truth.min_xyz.min(axis=0) <= hi) and np.all(truth.max_xyz.max(axis=0) >= lo))


def _no_point_in_boxes(cloud: PointCloud, truth: Boxes, n_candidates: int, floor_pct: float,
                       name: str) -> DataFormatError:
    """The error of a training cloud none of whose candidate points lies in one of its boxes."""
    lo, hi = cloud.bounds
    what = (f"{name}: none of its {n_candidates} candidate point(s) (reflectance >= {floor_pct:g} %) lies in one "
            f"of its {len(truth)} truth box(es)")
    if len(truth) and not _boxes_meet(cloud, truth):
        b_lo, b_hi = truth.min_xyz.min(axis=0), truth.max_xyz.max(axis=0)
        return DataFormatError(f"{what}; the boxes span {np.round(b_lo, 2).tolist()} .. {np.round(b_hi, 2).tolist()}"
                               f", outside the cloud's {np.round(lo, 2).tolist()} .. {np.round(hi, 2).tolist()}: "
                               f"give the boxes in the cloud's frame and CRS, each cloud with its own boxes")
    return DataFormatError(f"{what}: check that each cloud goes with its own boxes (same order) and that the "
                           f"reflectance column is in % (--reflectance-scale)")


def _no_fruit_cluster(clouds: list[PointCloud], truths: list[Boxes], trees: list[_Tree], labels: list[np.ndarray],
                      thr: float, p: DetectionParams) -> DataFormatError:
    """The error of training data whose clusters meet no truth box: what was found, per cloud, and what to check."""
    found = [f"cloud {i + 1}: {len(tree.ids)} cluster(s), {len(t)} box(es), {int(lab.sum())} candidate point(s) "
             f"in a box" for i, (t, tree, lab) in enumerate(zip(truths, trees, labels, strict=True))]
    apart = not all(_boxes_meet(c, t) for c, t in zip(clouds, truths, strict=True))
    hint = ("the boxes lie outside their cloud: give the boxes in the cloud's frame and CRS (a UTM cloud needs UTM "
            "boxes, not the twin's local ones)" if apart else
            f"the clusters found at fruit-point probability >= {thr:g} (DBSCAN eps {p.dbscan_eps_m:g} m, minPts "
            f"{p.dbscan_min_points}) hold fewer than 10 points in a box or overlap it less than half (IoD < 0.5): "
            f"check that each cloud goes with its own boxes (same order) and that the boxes were drawn on that "
            f"cloud (a georeferenced cloud carries the GNSS error: boxes at the true positions, as a twin's "
            f"truth_boxes.csv, miss its fruit by a few cm; train on the twin's truth.las), and train on more trees")
    return DataFormatError(f"no cluster of the training data holds fruit ({'; '.join(found)}): {hint}")


def train(clouds: list[PointCloud], truths: list[Boxes], *, base: DetectionParams | None = None,
          candidate_min_pct: float = CANDIDATE_MIN_PCT, point_threshold_grid=(0.4, 0.5), eps_grid=(0.02, 0.03),
          min_points_grid=(10, 15), sor_alpha_grid=(1.0, 3.0), seed: int = 0,
          names: list[str] | None = None, progress: Callable[[str], None] | None = None) -> DetectorModel:
    """Train a calibrated detector on labelled clouds (one per tree; two or more for cross-validation).

    Parameters
    ----------
    clouds, truths
        One labelled cloud per tree (reflectance in %), and its truth boxes in the same frame.
    base
        Parameters the grid does not tune (SOR k, K-means seed, feature options, the join); default
        :data:`CALIBRATED_DEFAULTS` (the join on). With ``join`` on, its largest diameter and residual are
        chosen from the labels at each grid point (:func:`learn_join`).
    candidate_min_pct
        Reflectance floor of the candidate points the point classifier sees, %.
    point_threshold_grid, eps_grid, min_points_grid, sor_alpha_grid
        The grid scored by leave-one-tree-out F1.
    seed
        Seed of every model.
    names
        Names of the clouds for the model's record.
    progress
        Called with each stage and its count: the cross-fitted point classifiers (``i / n`` trees), the
        grid points scored (``i / n``), the final models.
    """
    import sklearn

    if len(clouds) != len(truths) or not clouds:
        raise InputError("train needs one truth per cloud, and at least one cloud")
    base = dataclasses.replace(base or DetectionParams(**CALIBRATED_DEFAULTS),
                               reflectance_min_pct=float(candidate_min_pct))
    n = len(clouds)
    uses_time = all("time" in c for c in clouds)
    pts = [_point_data(c, candidate_min_pct)[:2] for c in clouds]
    labels = [t.contains(c.xyz[cand]) >= 0 for c, t, (cand, _) in zip(clouds, truths, pts)]
    for i, (c, t, lab) in enumerate(zip(clouds, truths, labels, strict=True)):
        if not lab.any():
            raise _no_point_in_boxes(c, t, pts[i][0].size, candidate_min_pct, names[i] if names else f"cloud {i + 1}")
    if n == 1:
        log.warning("one training cloud: the grid is scored on the tree the models saw (give two or more)")
    # cross-fitted point probabilities: tree i scored by a classifier trained on the others
    say = progress or (lambda stage: None)
    prob_cv = []
    for i in range(n):
        say(f"point classifiers: {i} / {n} trees")
        others = [j for j in range(n) if j != i] or [i]
        m = _fit_points(np.concatenate([pts[j][1] for j in others]), np.concatenate([labels[j] for j in others]), seed)
        prob_cv.append(m.predict_proba(pts[i][1])[:, 1] if pts[i][1].shape[0] else np.zeros(0))
    grid = [(t, e, mp, a) for t in point_threshold_grid for e in eps_grid for mp in min_points_grid
            for a in sor_alpha_grid]
    for key, values in (("point_threshold_grid", point_threshold_grid), ("eps_grid", eps_grid),
                        ("min_points_grid", min_points_grid), ("sor_alpha_grid", sor_alpha_grid)):
        if len(values) == 0:
            raise ConfigError(f"The {key!r} parameter of train must hold one or more values. Got {values!r} instead.",
                              key=key)
    best: tuple[float, float, DetectionParams, list[Any]] | None = None
    for g, (thr, eps, mp, alpha) in enumerate(grid):
        say(f"grid points: {g} / {len(grid)} scored by leave-one-tree-out F1")
        p = dataclasses.replace(base, dbscan_eps_m=float(eps), dbscan_min_points=int(mp), sor_alpha=float(alpha))
        segs = [segment_points(c, p, pts[i][0][prob_cv[i] >= thr]) for i, c in enumerate(clouds)]
        p = learn_join(clouds, truths, segs, p)
        trees = [_tree_at(c, t, *segs[i], p) for i, (c, t) in enumerate(zip(clouds, truths))]
        f1s = []
        for hold in range(n):
            others = [i for i in range(n) if i != hold] or [hold]
            k_all = np.concatenate([trees[i].k for i in others])
            if (k_all > 0).sum() < 2 or (k_all == 0).sum() < 1:
                f1s.append(0.0)
                continue
            fp, km, mm = _fit_stages(clouds, truths, trees, others, p, uses_time, seed)
            tree = trees[hold]
            lab = _merge(clouds[hold], tree.idx, _split(clouds[hold], tree.idx, tree.seg, tree.x, tree.ids, p, fp, km),
                         mm, uses_time)
            full = np.full(clouds[hold].n_points, -1, np.int64)
            full[tree.idx] = lab
            f1s.append(evaluate_points(clouds[hold].xyz, full, truths[hold]).f1)
        score = float(np.mean(f1s))
        log.info("point threshold %.2f eps %.3f minPts %d alpha %.1f: cross-validated F1 %.3f", thr, eps, mp, alpha,
                 score)
        if best is None or score > best[0]:
            best = (score, thr, p, trees)
    assert best is not None  # the grid is not empty (checked above)
    score, thr, p, trees = best
    if not any((t.k > 0).any() for t in trees):
        raise _no_fruit_cluster(clouds, truths, trees, labels, thr, p)
    if score == 0.0:  # a model comes out, but no held-out tree had a fruit found: say what the data gave
        log.warning("cross-validated F1 is 0: %s", str(_no_fruit_cluster(clouds, truths, trees, labels, thr, p))
                    .replace("no cluster of the training data holds fruit", "few clusters hold fruit", 1))
    say(f"final models on {sum(t.ids.size for t in trees):,} clusters")
    point_model = _fit_points(np.concatenate([d[1] for d in pts]), np.concatenate(labels), seed)
    # the cluster and merge models learn from the clusters the cross-fitted point probabilities gave,
    # which look like those of an unseen tree
    fp, km, mm = _fit_stages(clouds, truths, trees, list(range(n)), p, uses_time, seed)
    training = {"clouds": [{"name": (names[i] if names else f"cloud_{i}"), "sha256": _hash(c), "n_points": c.n_points,
                            "n_truth": len(t)} for i, (c, t) in enumerate(zip(clouds, truths))],
                "cross_validated_f1": score, "point_threshold": thr,
                "grid": {"point_threshold": list(point_threshold_grid), "dbscan_eps_m": list(eps_grid),
                         "dbscan_min_points": list(min_points_grid), "sor_alpha": list(sor_alpha_grid)},
                "candidate_min_pct": candidate_min_pct, "seed": seed,
                "n_clusters": int(sum(t.ids.size for t in trees))}
    return DetectorModel(params=p, point_model=point_model, point_threshold=float(thr), fp_model=fp, k_model=km,
                         merge_model=mm, uses_time=uses_time, training=training,
                         sklearn_version=sklearn.__version__)


def detect_with_model(cloud: PointCloud, model: DetectorModel, *, tile_m: float | None = None) -> np.ndarray:
    """Per-point detection ids (-1 none) from a calibrated detector; its neighbourhood stages tile by tile along
    the row with ``tile_m`` (the same answer, :mod:`mtls.cluster.tiles`)."""
    return detect_with_models(cloud, [model], tile_m=tile_m)[0]


def detect_with_models(cloud: PointCloud, models: list[DetectorModel], *,
                       tile_m: float | None = None) -> list[np.ndarray]:
    """:func:`detect_with_model` of each of ``models``, which differ only in their cluster stages (the
    false-positive, split and merge models, as :func:`ablate` gives them): the point model, the outlier removal,
    DBSCAN and the cluster table run once for all of them, and each gets the labels it would get alone.

    Raises
    ------
    ValueError
        When the models do not share their point model, point threshold and parameters.
    """
    if not models:
        return []
    first = models[0]
    if any(m.point_model is not first.point_model or m.point_threshold != first.point_threshold
           or m.params != first.params for m in models[1:]):
        raise ValueError("detect_with_models: the models must share their point model, point threshold and "
                         "parameters (ablate() gives such models)")
    empty = [np.full(cloud.n_points, -1, np.int64) for _ in models]
    cand, x, plan = _point_data(cloud, first.params.reflectance_min_pct, tile_m)
    if cand.size == 0:
        return empty
    prob = first.point_model.predict_proba(x)[:, 1]
    idx, seg = segment_points(cloud, first.params, cand[prob >= first.point_threshold], plan)
    if idx.size == 0:
        return empty
    seg = _join(cloud, idx, seg, first.params)
    ids, xc, _ = cluster_table(cloud.xyz[idx], np.asarray(cloud["reflectance"], np.float64)[idx], seg, first.params)
    out = []
    for model, labels in zip(models, empty):
        lab = _split(cloud, idx, seg, xc, ids, model.params, model.fp_model, model.k_model, model.k_threshold)
        labels[idx] = _merge(cloud, idx, lab, model.merge_model, model.uses_time)
        out.append(labels)
    return out


class _KeepAll:
    """A false-positive model that keeps every cluster."""

    classes_ = np.array([0, 1])

    def predict(self, x: np.ndarray) -> np.ndarray:
        return np.ones(len(x), np.int64)


def ablate(model: DetectorModel, stage: str) -> DetectorModel:
    """The calibrated detector with one learned stage switched off, for ablation studies.

    ``stage="split"``: every cluster is one fruit (no P(K >= k) can exceed a threshold above 1);
    ``stage="fp"``: every cluster is kept; ``stage="merge"``: no two detections are merged.
    """
    if stage == "split":
        return dataclasses.replace(model, k_threshold=1.01)
    if stage == "fp":
        return dataclasses.replace(model, fp_model=_KeepAll())
    if stage == "merge":
        return dataclasses.replace(model, merge_model=None)
    raise ValueError(f"stage must be 'split', 'fp' or 'merge'; got {stage!r}")


def save_model(model: DetectorModel, path: str | os.PathLike[str]) -> Path:
    """Write a model file (a skops archive, atomic; see :mod:`mtls.calibrate.modelfile`)."""
    from mtls.params import params_to_dict

    doc = {"params": params_to_dict(model.params), "point_model": model.point_model,
           "point_threshold": float(model.point_threshold), "fp_model": model.fp_model, "k_model": model.k_model,
           "merge_model": model.merge_model, "uses_time": bool(model.uses_time),
           "k_threshold": float(model.k_threshold), "features": list(model.features),
           "point_features": list(model.point_features), "pair_features": list(model.pair_features),
           "training": training_json(model.training), "sklearn_version": model.sklearn_version}
    return write_model_file(doc, path)


def _model_from_doc(doc: dict[str, Any], p: Path) -> DetectorModel:
    import json

    from mtls.params import params_from_mapping

    try:
        model = DetectorModel(
            params=params_from_mapping(DetectionParams, dict(doc["params"])), point_model=doc["point_model"],
            point_threshold=float(doc["point_threshold"]), fp_model=doc["fp_model"], k_model=doc["k_model"],
            merge_model=doc["merge_model"], uses_time=bool(doc["uses_time"]), k_threshold=float(doc["k_threshold"]),
            features=tuple(doc["features"]), point_features=tuple(doc["point_features"]),
            pair_features=tuple(doc["pair_features"]), format_version=MODEL_FORMAT,
            training=json.loads(doc["training"]), sklearn_version=str(doc["sklearn_version"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise DataFormatError(f"model file lacks or garbles a field ({type(exc).__name__}: {exc})", path=p) from None
    expected = (FEATURES, POINT_FEATURES, PAIR_FEATURES)
    if (model.features, model.point_features, model.pair_features) != expected:
        raise DataFormatError("the model's feature lists differ from this mtls version's: re-train it", path=p)
    return model


def load_model(path: str | os.PathLike[str]) -> DetectorModel:
    """Read a model file written by :func:`save_model`; refuses pickles and untrusted types (it runs no code)."""
    import sklearn

    p = Path(path)
    model = _model_from_doc(read_model_file(p), p)
    if model.sklearn_version != sklearn.__version__:
        log.warning("%s was trained with scikit-learn %s; this is %s", p, model.sklearn_version, sklearn.__version__)
    return model


def convert_legacy_model(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> Path:
    """Convert a format-2 pickle model file **that the user made themselves** to the current format.

    Unpickling runs the file's code: this is the one place mtls does it, behind an explicit command
    (``mtls train --convert``).
    """
    old = read_legacy_pickle(src)
    try:
        model = dataclasses.replace(old, format_version=MODEL_FORMAT)
    except TypeError:
        raise DataFormatError("the pickle does not hold an mtls DetectorModel", path=src) from None
    return save_model(model, dst)
