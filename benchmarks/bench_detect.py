"""Speed and memory of the detector on twin clouds (S+M2+FPr, Table A1), 2 cores.

Prints, for the three georeferenced twin trees (about 1.3 M points):

- end-to-end time from a loaded cloud, per million input points (target <= 1.0 s, goal 0.5 s);
- the ratio to a straightforward baseline with the same parameters, written here:
  scikit-learn NearestNeighbors for the outlier removal, scikit-learn DBSCAN (or, for the
  Table A1 preset's dbscan.m rules, scikit-learn's radius-neighbours graph and SciPy's
  connected components), and
  per-cluster Python loops for the features (target: mtls >= 10x faster);
- peak memory per input point (tracemalloc; target <= 1 KB);
- the three trees together against the sum of each tree alone (target <= 1.15x;
  the paper's MATLAB took 2.4x).

Both sides are timed warm (imports and first calls done before the clock starts), in turns
(mtls, baseline, mtls, ...) so that a noisy machine slows both alike: best of 7 runs for mtls,
of 3 for the baseline. The per-point label arrays over the whole input are built on first
access (the baseline builds none); their cost is printed beside the main figure.

Run: ``python benchmarks/bench_detect.py`` (simulates the twin into bench_out/ the first time).
"""

from __future__ import annotations

import json
import time
import tracemalloc
from pathlib import Path

import numpy as np

from mtls.cloud import PointCloud
from mtls.cluster.detect import detect
from mtls.io import read
from mtls.params import DetectionParams

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench_out" / "twin"


def twin_trees() -> tuple[PointCloud, list[PointCloud]]:
    from mtls.pipeline.twincheck import georeference_twin, local_frame, tree_region_mask
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    cfg = preset("paper")
    if not (OUT / "georef_side_2.las").is_file():
        simulate(cfg, 1, OUT)
        georeference_twin(OUT)
    meta = json.loads((OUT / "twin.json").read_text())
    cloud = PointCloud.concatenate([read(OUT / "georef_side_1.las"), read(OUT / "georef_side_2.las")])
    local = local_frame(cloud.xyz, meta)
    trees = cloud[tree_region_mask(local, meta["tree_x_local_m"], cfg.scene.tree_spacing_m)]
    lt = local_frame(trees.xyz, meta)
    singles = [trees[np.abs(lt[:, 0] - x) <= cfg.scene.tree_spacing_m / 2] for x in meta["tree_x_local_m"]]
    return trees, singles


def baseline(cloud: PointCloud, p: DetectionParams) -> int:
    """The straightforward implementation a user would write first."""
    from scipy.spatial import ConvexHull, QhullError
    from sklearn.cluster import DBSCAN, KMeans
    from sklearn.neighbors import NearestNeighbors

    r = cloud["reflectance"].astype(float)
    above = r > p.reflectance_min_pct if p.reflectance_rule == "greater" else r >= p.reflectance_min_pct
    pts = cloud.xyz[above]
    rr = r[above]
    nn = NearestNeighbors(n_neighbors=p.sor_k + 1).fit(pts)
    d, _ = nn.kneighbors(pts)
    md = d[:, 1:].mean(axis=1)
    keep = md <= md.mean() + p.sor_alpha * md.std(ddof=1)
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
    n_det = 0
    for k in range(labels.max() + 1):
        m = labels == k
        q, rk = pts[m], rr[m]
        try:
            vol = ConvexHull(q).volume if len(q) >= 4 else 0.0
        except QhullError:
            vol = 0.0
        s = np.linalg.svd(q - q.mean(axis=0), compute_uv=False)
        psi = 27 * np.prod(s / s.sum()) if len(q) >= 3 else 0.0
        multi = vol > p.v_k1_m3 and len(q) > p.p_k1 and rk.mean() > p.r_k1_pct and psi < p.psi_k1
        kk = 1
        if multi:
            kk = 2
            if (len(q) > p.p_k2 and psi < p.psi_k2) or vol > p.v_k2_m3:
                kk = 4 if vol > p.v_k3_m3 else 3
        parts = [q] if kk == 1 else [q[KMeans(kk, n_init=p.kmeans_n_init, random_state=0).fit(q).labels_ == j]
                                      for j in range(kk)]
        for part in parts:
            try:
                v2 = ConvexHull(part).volume if len(part) >= 4 else 0.0
            except QhullError:
                v2 = 0.0
            s2 = np.linalg.svd(part - part.mean(axis=0), compute_uv=False) if len(part) >= 3 else np.array([1, 0, 0])
            psi2 = 27 * np.prod(s2 / s2.sum())
            n_det += not (psi2 < p.psi_fp or v2 > p.v_fp_m3)
    return n_det


def timed(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def interleaved(fns: dict, rounds: dict) -> dict:
    """Best time of each function, the runs taken in turns (A B A B ...) so that a noisy machine slows
    both sides alike; ``rounds[name]`` runs of each."""
    best = dict.fromkeys(fns, np.inf)
    for r in range(max(rounds.values())):
        for name, fn in fns.items():
            if r < rounds[name]:
                t0 = time.perf_counter()
                fn()
                best[name] = min(best[name], time.perf_counter() - t0)
    return best


def main() -> None:
    trees, singles = twin_trees()
    p = DetectionParams()
    n = trees.n_points
    detect(trees.select(np.arange(1000)), p)  # compile the kernels once
    baseline(trees.select(np.arange(20000)), p)  # imports and first-call costs out of the timing
    t = interleaved({"mtls": lambda: detect(trees, p), "labels": lambda: detect(trees, p).labels,
                     "baseline": lambda: baseline(trees, p)}, {"mtls": 7, "labels": 7, "baseline": 3})
    t_ours, t_labels, t_base = t["mtls"], t["labels"], t["baseline"]
    tracemalloc.start()
    detect(trees, p)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    t_sum = sum(timed(lambda s=s: detect(s, p), repeat=5) for s in singles)
    print(f"{n:,} input points (3 twin trees, both sides), {detect(trees, p).n_detections} detections")
    print(f"mtls end to end   {t_ours:.3f} s = {t_ours / n * 1e6:.3f} s per million points "
          f"(target <= 1.0, goal 0.5): {'OK' if t_ours / n * 1e6 <= 1.0 else 'OVER'}")
    print(f"baseline          {t_base:.3f} s  ->  mtls is {t_base / t_ours:.1f}x faster (target >= 10x): "
          f"{'OK' if t_base / t_ours >= 10 else 'BELOW'}")
    print(f"  with the per-point labels over all {n:,} input points built too (the baseline builds none): "
          f"{t_labels:.3f} s, {t_base / t_labels:.1f}x")
    print(f"peak memory       {peak / n:.0f} bytes per input point (target <= 1024): "
          f"{'OK' if peak / n <= 1024 else 'OVER'}")
    print(f"three together    {t_ours:.3f} s vs {t_sum:.3f} s one by one: ratio {t_ours / t_sum:.2f} "
          f"(target <= 1.15; paper 2.4): {'OK' if t_ours / t_sum <= 1.15 else 'OVER'}")


if __name__ == "__main__":
    main()
