"""A cached sweep against the same combinations run as separate detector calls, on the paper twin's three trees.

The grid: R_th {50, 55, 60, 65, 70} % x ε {0.02, 0.03, 0.04} m (the issue's example values) x split
{none, M1, M2, M3} (the four splitters of Table 2) = 60 combinations, FP filter on, scored against
boxes labelled on the cloud as a person would.

- cached: :func:`mtls.evaluate.sweep.sweep_cloud` (threshold and outlier removal once per R_th,
  DBSCAN once per (R_th, ε), M1's K once per distinct cluster, the FP filter on the split clusters);
- separate: for each combination :func:`mtls.cluster.detect.detect` and
  :func:`mtls.evaluate.metrics.evaluate_points` on the whole cloud, as a script would.

Both run in this process, warm (every kernel compiled before the clock starts), and must give
the same scores for every combination (checked). In turns, best of three each; prints the ratio
(target >= 4x) and the seconds per combination of each. Run: ``python benchmarks/bench_sweep.py`` (simulates the twin
into bench_out/ the first time; 2 cores).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_detect import twin_trees  # noqa: E402

from mtls.cluster.detect import detect  # noqa: E402
from mtls.evaluate.metrics import evaluate_points  # noqa: E402
from mtls.evaluate.sweep import expand_grid, parse_grid, sweep_cloud  # noqa: E402
from mtls.io import read  # noqa: E402
from mtls.sim.compare import label_boxes  # noqa: E402

GRID = {"detect": {"reflectance_min_pct": [50, 55, 60, 65, 70], "dbscan_eps_m": [0.02, 0.03, 0.04]},
        "split": ["none", "m1", "m2", "m3"]}
ROUNDS = 3


def main() -> int:
    trees, _ = twin_trees()
    truth = label_boxes(trees, read(ROOT / "bench_out" / "twin" / "truth.las"))
    combos = expand_grid(parse_grid(GRID))
    print(f"{trees.n_points:,} points, {len(truth)} labelled apples, {len(combos)} combinations")
    sweep_cloud(trees, truth, combos[:3])  # warm: every kernel compiled, caches of the libraries filled

    cached_runs, separate_runs = [], []
    for _ in range(ROUNDS):  # in turns, so that a noisy machine slows both alike; the best of each is kept
        t0 = time.perf_counter()
        rows = sweep_cloud(trees, truth, combos)
        cached_runs.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        separate = []
        for c in combos:
            res = detect(trees, c.params, split=c.split, fp_filter=c.fp_filter)
            separate.append(evaluate_points(trees.xyz, res.labels, truth))
        separate_runs.append(time.perf_counter() - t0)
    cached_s, separate_s = min(cached_runs), min(separate_runs)
    print("runs (s): cached " + ", ".join(f"{t:.1f}" for t in cached_runs) + "; separate "
          + ", ".join(f"{t:.1f}" for t in separate_runs))

    for c, row, s in zip(combos, rows, separate):
        same = (row["tp_id"], row["fp_id"], row["tp_l"], row["fp_l"], row["n_detections"]) == \
            (s.tp_id, s.fp_id, s.tp_l, s.fp_l, s.n_detections)
        if not same:
            raise SystemExit(f"combination {c.index} ({c.label()}) differs: {row} vs {s}")
    ran = [st for r in rows for st in r["stages_run"]]
    best = max(rows, key=lambda r: r["f1"])
    print(f"stages run by the cached sweep: points {ran.count('points')}, segments {ran.count('segments')}, "
          f"split {ran.count('split')}, fp_filter {ran.count('fp_filter')} (every score equal to the separate calls)")
    print(f"best: {combos[best['combination']].label()}: F1 {best['f1']:.3f}")
    print(f"cached sweep: {cached_s:.1f} s ({cached_s / len(combos):.3f} s per combination)")
    print(f"separate detector calls: {separate_s:.1f} s ({separate_s / len(combos):.3f} s per combination)")
    print(f"ratio separate / cached: {separate_s / cached_s:.2f}x (target >= 4x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
