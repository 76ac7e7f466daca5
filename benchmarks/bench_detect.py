"""Speed and memory of the detector on twin clouds (S+M2+FPr, Table A1), 2 cores.

Prints, for the three georeferenced twin trees (about 1.3 M points):

- end-to-end time from a loaded cloud, per million input points (target <= 1.0 s, goal 0.5 s);
- the ratio to a straightforward baseline with the same parameters, in ``baseline_detect.py``:
  scikit-learn NearestNeighbors for the outlier removal, scikit-learn DBSCAN (or, for the
  Table A1 preset's dbscan.m rules, scikit-learn's radius-neighbours graph and SciPy's
  connected components), and
  per-cluster Python loops for the features, the split and the false-positive filter (its R̄_FP
  test was missing until 2026-12-22: 455 detections against mtls' 454 at R_th 60 %, 2 and 2 at
  30 %) (target: mtls >= 10x faster);
- peak memory per input point (tracemalloc; target <= 1 KB);
- the three trees together against the sum of each tree alone (target <= 1.15x;
  the paper's MATLAB took 2.4x).

Both sides are timed warm (imports and first calls done before the clock starts), in turns
(mtls, baseline, mtls, ...) so that a noisy machine slows both alike: best of 7 runs for mtls,
of 3 for the baseline. The per-point label arrays over the whole input are built on first
access (the baseline builds none); their cost is printed beside the main figure.

With ``--process`` (issue 28: target mtls >= 8x) it times whole processes instead, on the same
trees written once to bench_out/detect_process/trees.las: a fresh ``python -m mtls -q detect
trees.las -o OUT --config detect_r30.toml`` (its ``[detect]`` table sets ``reflectance_min_pct``,
R_th, to ``--threshold-pct``, default 30) against a fresh ``python benchmarks/baseline_detect.py``
(the same baseline as a user's script: laspy read, threshold, outlier removal, DBSCAN, the
per-cluster loops, and the candidates' labels LAS with ``detection_id`` and ``source_index`` plus
a detections CSV written with laspy and csv; mtls also writes its GeoJSON and run.json and hashes
the input). In turns, after one untimed round of each (page cache, numba's cache), best of
``--rounds`` (3); each process's peak RSS; the floors (``python -c pass``, ``import
mtls.cli.main``, the baseline's imports); and where a fresh mtls process's time goes, step by step.
Measured 2026-12-22 on the 2 shared cores (load average about 1), R_th 30 % (667,497 of the
1.38 M points past it; 2 detections on both sides), three runs: mtls 2.39-2.50 s, peak RSS 0.37 GB;
baseline 15.5-15.9 s, 2.22-2.43 GB: **6.2-6.7x** (target 8x: not met). Of mtls' process: interpreter and
``import mtls.cli.main`` 0.06 s, the detect pipeline's imports 0.37-0.38 s (numba 0.25 s), LAS read
0.50-0.56 s, numba cache load 0.09 s, the detector 0.97-1.03 s (the k-NN outlier removal of the
667 k candidates 0.69 s), the four outputs 0.15-0.16 s, the command line's bookkeeping about
0.2 s. The baseline's imports alone take 1.32-1.37 s; without either side's imports the ratio
is 5.8-6.3x, so the gap is not the interpreter start: 8x needs mtls at 1.94-1.99 s.

Run: ``python benchmarks/bench_detect.py`` (simulates the twin into bench_out/ the first time);
``python benchmarks/bench_detect.py --process --threshold-pct 30`` (about 90 s).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from baseline_detect import baseline_detections

from mtls.cloud import PointCloud
from mtls.cluster.detect import detect
from mtls.io import read
from mtls.params import DetectionParams

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench_out" / "twin"
HERE = Path(__file__).resolve().parent
PROCESS_TARGET = 8.0  #: issue 28: mtls detect's process at least 8x faster than the baseline's
#: what the baseline's process imports (``baseline_detect.py``), and mtls' command line
BASELINE_IMPORTS = ("import numpy, scipy.spatial, scipy.sparse.csgraph, sklearn.cluster, sklearn.neighbors, "
                    "laspy")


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
    """The straightforward implementation a user would write first (``baseline_detect.py``): its detections."""
    return len(baseline_detections(cloud.xyz, cloud["reflectance"], p)[2])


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


#: runs argv[2:] as its child and writes "seconds max_rss_kib exit_code" to argv[1]: the child's peak RSS is its
#: own (a child forked straight from this benchmark, holding the cloud, would count the benchmark's pages in its
#: ru_maxrss: Linux keeps the high-water mark across exec)
_WRAP = """import os, sys, time
t = time.perf_counter()
pid = os.fork()
if pid == 0:
    os.execv(sys.argv[2], sys.argv[2:])
_, status, usage = os.wait4(pid, 0)
dt = time.perf_counter() - t
with open(sys.argv[1], "w") as fh:
    fh.write(f"{dt!r} {usage.ru_maxrss} {os.waitstatus_to_exitcode(status)}")
"""


def run_process(cmd: list[str]) -> tuple[float, int]:
    """Wall time (s) and peak RSS (bytes) of a fresh process running ``cmd``; raises if it fails."""
    with tempfile.TemporaryDirectory() as tmp, open(Path(tmp) / "err", "w+b") as err:
        res = Path(tmp) / "res"
        subprocess.run([sys.executable, "-c", _WRAP, str(res), *cmd], stdout=subprocess.DEVNULL, stderr=err,
                       check=True)
        dt, rss_kib, code = res.read_text().split()
        if int(code) != 0:
            err.seek(0)
            raise RuntimeError(f"{cmd[:4]} exited {code}: {err.read().decode(errors='replace')[-2000:]}")
    return float(dt), int(rss_kib) * 1024  # ru_maxrss is in KiB on Linux


def best_process(cmd: list[str], repeat: int) -> tuple[float, int]:
    runs = [run_process(cmd) for _ in range(repeat)]
    return min(t for t, _ in runs), max(m for _, m in runs)


#: a fresh process doing mtls detect's steps one by one, as ``mtls detect`` does them (prints JSON seconds)
_BREAKDOWN = """
import json, sys, time
t = {}
t0 = time.perf_counter()
import mtls.cli.main
t["import mtls.cli.main"] = time.perf_counter() - t0
t1 = time.perf_counter()
import numpy as np
from mtls.io import read
from mtls.params import detection_params_from_toml
from mtls.pipeline.files import detect_file
from mtls.cluster.detect import detect
t["import the detect pipeline"] = time.perf_counter() - t1
src, out, toml = sys.argv[1:4]
p = detection_params_from_toml(toml)
t1 = time.perf_counter()
pc = read(src)
t["read the LAS"] = time.perf_counter() - t1
t1 = time.perf_counter()
detect(pc.select(np.arange(2000)), p)
t["numba cache load + first calls (2,000 points)"] = time.perf_counter() - t1
t1 = time.perf_counter()
paths = detect_file(src, out, p, cloud=pc)
whole = time.perf_counter() - t1
run = json.loads(paths["run"].read_text())
t["detect"] = sum(run["timings_s"].values())
t["write the 4 outputs (+ wait for the SHA-256)"] = whole - t["detect"]
t["total in the process"] = time.perf_counter() - t0
print(json.dumps(t))
"""


def time_imports(code: str, repeat: int = 3) -> float:
    return best_process([sys.executable, "-c", code], repeat)[0]


def process_main(threshold_pct: float, rounds: int) -> None:
    """Whole processes on a LAS of the twin trees: ``mtls detect`` against ``baseline_detect.py``, in turns."""
    from mtls.io import write

    trees, _ = twin_trees()
    work = ROOT / "bench_out" / "detect_process"
    work.mkdir(parents=True, exist_ok=True)
    las = work / "trees.las"
    if not las.is_file():
        write(trees, las)
    toml = work / f"detect_r{threshold_pct:g}.toml"
    toml.write_text(f"[detect]\nreflectance_min_pct = {threshold_pct!r}\n", encoding="utf-8")
    p = DetectionParams(reflectance_min_pct=threshold_pct)
    out_m, out_b = work / "out_mtls", work / "out_baseline"
    mtls_cmd = [sys.executable, "-m", "mtls", "-q", "detect", str(las), "-o", str(out_m), "--config", str(toml)]
    base_cmd = [sys.executable, str(HERE / "baseline_detect.py"), str(las), str(out_b),
                json.dumps(dataclasses.asdict(p))]
    times: dict[str, list[float]] = {"mtls": [], "baseline": []}
    peaks: dict[str, int] = {"mtls": 0, "baseline": 0}
    for r in range(rounds + 1):  # round 0 warms the page cache and numba's (untimed)
        for name, cmd, out in (("mtls", mtls_cmd, out_m), ("baseline", base_cmd, out_b)):
            shutil.rmtree(out, ignore_errors=True)  # mtls skips an input whose outputs are there
            dt, peak = run_process(cmd)
            if r:
                times[name].append(dt)
                peaks[name] = max(peaks[name], peak)
    n_m = sum(1 for _ in (out_m / "trees.detections.csv").open()) - 1
    n_b = sum(1 for _ in (out_b / "trees.detections.csv").open()) - 1
    size_m = sum(f.stat().st_size for f in out_m.iterdir() if f.name.startswith("trees."))
    size_b = sum(f.stat().st_size for f in out_b.iterdir())
    t_m, t_b = min(times["mtls"]), min(times["baseline"])
    print(f"{trees.n_points:,} input points (3 twin trees, both sides), R_th {threshold_pct:g} %: "
          f"{int((trees['reflectance'] > threshold_pct).sum()):,} past it; whole processes, best of {rounds} in turns")
    print(f"mtls detect       {t_m:.3f} s (runs {', '.join(f'{t:.2f}' for t in times['mtls'])}), "
          f"peak RSS {peaks['mtls'] / 2**30:.2f} GB, {n_m} detections, outputs {size_m / 1e6:.1f} MB")
    print(f"baseline process  {t_b:.3f} s (runs {', '.join(f'{t:.2f}' for t in times['baseline'])}), "
          f"peak RSS {peaks['baseline'] / 2**30:.2f} GB, {n_b} detections, outputs {size_b / 1e6:.1f} MB")
    ratio = t_b / t_m
    print(f"  -> mtls is {ratio:.2f}x faster as a process (target >= {PROCESS_TARGET:g}x): "
          f"{'OK' if ratio >= PROCESS_TARGET else 'BELOW'}")
    t_py = time_imports("pass")
    t_cli = time_imports("import mtls.cli.main")
    t_imp = time_imports(BASELINE_IMPORTS)
    print(f"floors: python -c pass {t_py:.3f} s; python -c 'import mtls.cli.main' {t_cli:.3f} s; "
          f"the baseline's imports {t_imp:.3f} s")
    print(f"  with both processes' import time taken off: {(t_b - t_imp) / (t_m - t_cli):.2f}x")
    shutil.rmtree(out_m, ignore_errors=True)
    res = subprocess.run([sys.executable, "-c", _BREAKDOWN, str(las), str(out_m), str(toml)],
                         capture_output=True, text=True, check=True)
    stages = json.loads(res.stdout.strip().splitlines()[-1])
    print("where a fresh mtls process's time goes (one run, the steps mtls detect takes):")
    for k, v in stages.items():
        print(f"  {k:48s} {v:.3f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--process", action="store_true",
                    help="time whole processes on a LAS: mtls detect against baseline_detect.py")
    ap.add_argument("--threshold-pct", type=float, default=30.0, help="R_th of --process (default 30)")
    ap.add_argument("--rounds", type=int, default=3, help="timed runs of each side with --process (default 3)")
    args = ap.parse_args()
    if args.process:
        process_main(args.threshold_pct, args.rounds)
        return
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
