"""The straightforward apple detector a user would write first, with numpy, SciPy, scikit-learn and laspy.

``bench_detect.py`` times it against mtls: in its own process (``--process``), this file runs as a
script on a LAS cloud, as a user's script would::

    python benchmarks/baseline_detect.py CLOUD.las OUTDIR PARAMS_JSON

It reads the cloud with laspy, keeps the points past the reflectance threshold, removes the sparse
outliers (scikit-learn NearestNeighbors), clusters them (scikit-learn DBSCAN, or for the public
``dbscan.m`` rules scikit-learn's radius-neighbours graph and SciPy's connected components), splits
and filters the clusters with per-cluster Python loops (SciPy's ConvexHull, numpy's SVD,
scikit-learn's KMeans), and writes what ``mtls detect`` writes of the answer: ``<stem>.labels.las``
(the points past the threshold, every column, with ``detection_id`` and ``source_index``) and
``<stem>.detections.csv`` (one row per fruit: centroid, points, volume, mean reflectance).
``PARAMS_JSON`` holds the detector's parameters (``DetectionParams`` field names).

It imports nothing of mtls, so that its process pays only its own libraries' imports.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull, QhullError


def _volume(q: np.ndarray) -> float:
    try:
        return float(ConvexHull(q).volume) if len(q) >= 4 else 0.0
    except QhullError:
        return 0.0


def baseline_detections(xyz: np.ndarray, reflectance: np.ndarray, p: Any) -> tuple[np.ndarray, np.ndarray, list]:
    """The detector, step by step.

    Returns
    -------
    above
        Indices of the points past the reflectance threshold.
    detection_id
        int32 per point of ``above``: its fruit (0, 1, ...), -1 for none.
    parts
        Per fruit, the indices (into ``above``) of its points.
    """
    from sklearn.cluster import DBSCAN, KMeans
    from sklearn.neighbors import NearestNeighbors

    r = np.asarray(reflectance, dtype=float)
    mask = r > p.reflectance_min_pct if p.reflectance_rule == "greater" else r >= p.reflectance_min_pct
    above = np.flatnonzero(mask)
    pts = xyz[above]
    rr = r[above]
    nn = NearestNeighbors(n_neighbors=p.sor_k + 1).fit(pts)
    d, _ = nn.kneighbors(pts)
    md = d[:, 1:].mean(axis=1)
    keep = np.flatnonzero(md <= md.mean() + p.sor_alpha * md.std(ddof=1))
    pts, rr = pts[keep], rr[keep]
    need = p.dbscan_min_points + (1 if p.dbscan_core_rule == "more_than" else 0)
    if p.dbscan_growth == "core":
        labels = DBSCAN(eps=p.dbscan_eps_m, min_samples=need).fit(pts).labels_
    else:  # the public dbscan.m: the eps-connected component (of points with a neighbour) around a core point
        from scipy.sparse.csgraph import connected_components

        graph = NearestNeighbors(radius=p.dbscan_eps_m).fit(pts).radius_neighbors_graph(pts, mode="connectivity")
        degree = np.asarray(graph.sum(axis=1)).ravel()  # the point itself included
        _, comp = connected_components(graph, directed=False)
        with_core = np.unique(comp[degree >= need])
        kept = np.isin(comp, with_core) & (degree >= 2)
        labels = np.full(len(pts), -1)
        labels[kept] = np.unique(comp[kept], return_inverse=True)[1]
    detection_id = np.full(len(above), -1, dtype=np.int32)
    parts_out = []
    for k in range(labels.max() + 1):
        idx = np.flatnonzero(labels == k)
        q, rk = pts[idx], rr[idx]
        vol = _volume(q)
        s = np.linalg.svd(q - q.mean(axis=0), compute_uv=False)
        psi = 27 * np.prod(s / s.sum()) if len(q) >= 3 else 0.0
        multi = vol > p.v_k1_m3 and len(q) > p.p_k1 and rk.mean() > p.r_k1_pct and psi < p.psi_k1
        kk = 1
        if multi:
            kk = 2
            if (len(q) > p.p_k2 and psi < p.psi_k2) or vol > p.v_k2_m3:
                kk = 4 if vol > p.v_k3_m3 else 3
        if kk == 1:
            parts = [idx]
        else:
            km = KMeans(kk, n_init=p.kmeans_n_init, random_state=0).fit(q).labels_
            parts = [idx[km == j] for j in range(kk)]
        for part in parts:
            q2 = pts[part]
            v2 = _volume(q2)
            s2 = np.linalg.svd(q2 - q2.mean(axis=0), compute_uv=False) if len(q2) >= 3 else np.array([1, 0, 0])
            psi2 = 27 * np.prod(s2 / s2.sum())
            if not (psi2 < p.psi_fp or rr[part].mean() < p.r_fp_pct or v2 > p.v_fp_m3):
                members = keep[part]  # into ``above``
                detection_id[members] = len(parts_out)
                parts_out.append(members)
    return above, detection_id, parts_out


def main(cloud_path: str, out_dir: str, params_json: str) -> None:
    import laspy

    p = SimpleNamespace(**json.loads(params_json))
    las = laspy.read(cloud_path)
    xyz = np.column_stack([las.x, las.y, las.z])
    r = np.asarray(las["reflectance"])
    above, detection_id, parts = baseline_detections(xyz, r, p)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(cloud_path).stem
    labels = laspy.LasData(las.header)
    labels.points = las.points[above]
    labels.add_extra_dims([laspy.ExtraBytesParams("detection_id", np.int32),
                           laspy.ExtraBytesParams("source_index", np.uint32)])
    labels.detection_id = detection_id
    labels.source_index = above.astype(np.uint32)
    labels.write(out / f"{stem}.labels.las")
    rows = []
    for i, members in enumerate(parts):
        q = xyz[above[members]]
        c = q.mean(axis=0)
        rows.append([i, f"{c[0]:.4f}", f"{c[1]:.4f}", f"{c[2]:.4f}", len(q), f"{_volume(q):.3e}",
                     f"{r[above[members]].astype(float).mean():.2f}"])
    with open(out / f"{stem}.detections.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["detection_id", "x", "y", "z", "n_points", "volume_m3", "mean_reflectance"])
        w.writerows(rows)


if __name__ == "__main__":
    main(*sys.argv[1:4])
