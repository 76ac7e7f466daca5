"""The outlier removal's exact mean k-NN distance (mtls.cluster.knn) against SciPy's cKDTree, 2 cores.

Clouds: the twin's points above R_th (the detector's real input), the same with one point
3 km away, and four synthetic ones that a single grid cell size fits badly or well: a dense
blob in a sparse box, a scanner's 1/r² range falloff, a uniform volume and a plane. Both sides are timed warm, in
turns, best of 5; the answers are compared (largest difference printed). Target: no cloud slower than
the kd-tree.

Run: ``python benchmarks/bench_knn.py`` (simulates the twin into bench_out/ the first time).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from mtls.cluster.knn import mean_knn_distance
from mtls.params import DetectionParams


def clouds() -> dict[str, np.ndarray]:
    from bench_detect import twin_trees

    trees, _ = twin_trees()
    r = np.asarray(trees["reflectance"], dtype=float)
    rng = np.random.default_rng(0)
    rad = np.exp(rng.uniform(0, np.log(100), 200_000))
    ang = rng.uniform(0, 2 * np.pi, rad.size)
    twin = trees.xyz[r >= DetectionParams().reflectance_min_pct]
    return {
        "twin, R >= R_th": twin,
        "twin + one point 3 km off": np.concatenate([twin, twin[:1] + [3000.0, 0.0, 0.0]]),
        "dense blob + sparse box": np.concatenate([rng.normal(0, 0.05, (50_000, 3)), rng.uniform(-5, 5, (50_000, 3))]),
        "1/r^2 range falloff": np.c_[rad * np.cos(ang), rad * np.sin(ang), rng.normal(0, 0.3, rad.size)],
        "uniform volume": rng.uniform(0, 10, (200_000, 3)),
        "plane": np.c_[rng.uniform(0, 20, (200_000, 2)), np.zeros(200_000)],
    }


def main(k: int = 20) -> None:
    mean_knn_distance(np.random.default_rng(1).random((500, 3)), k)  # compile
    worst = 0.0
    for name, pts in clouds().items():
        local = pts - pts.mean(axis=0)
        best = {"mtls": np.inf, "kd": np.inf}
        for _ in range(5):
            t0 = time.perf_counter()
            ours = mean_knn_distance(pts, k)
            best["mtls"] = min(best["mtls"], time.perf_counter() - t0)
            t0 = time.perf_counter()
            d, _ = cKDTree(local).query(local, k=k + 1, workers=-1)
            best["kd"] = min(best["kd"], time.perf_counter() - t0)
        ratio = best["mtls"] / best["kd"]
        worst = max(worst, ratio)
        print(f"{name:24s} {len(pts):>8,} pts  mtls {best['mtls'] * 1e3:7.1f} ms  cKDTree {best['kd'] * 1e3:7.1f} ms  "
              f"time ratio {ratio:.2f}  largest difference {np.abs(ours - d[:, 1:].mean(axis=1)).max():.1e} m")
    print(f"worst time ratio to the kd-tree {worst:.2f} (target <= 1): {'OK' if worst <= 1 else 'OVER'}")


if __name__ == "__main__":
    main()
