"""LAS/LAZ read and write throughput of mtls against bare laspy on the same 1.5 M-point file.

Prints points/s for each and the ratio mtls / laspy (time). Target: mtls adds at
most 30 % (ratio <= 1.30). Peak memory (tracemalloc, Python allocations) is shown
for the mtls calls. Run: ``make bench`` or ``python benchmarks/bench_io.py [--n N]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc
from pathlib import Path

import laspy
import numpy as np

import mtls.io as mio
from mtls.cloud import PointCloud


def make_cloud(n: int, seed: int = 0) -> PointCloud:
    rng = np.random.default_rng(seed)
    xyz = np.array([336297.0, 4623494.0, 312.0]) + rng.uniform(0, [30, 3, 4], (n, 3))
    cols = {
        "reflectance": rng.uniform(0, 100, n).astype(np.float32),
        "intensity": rng.integers(0, 256, n).astype(np.uint16),
        "time": 1.2e9 + np.sort(rng.uniform(0, 240, n)),
    }
    return PointCloud(xyz, cols, crs="EPSG:25831", frame="utm", time_reference="gps")


def laspy_write(cloud: PointCloud, path: Path, compress: bool) -> None:
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets = np.floor(cloud.xyz.min(axis=0))
    header.scales = np.full(3, 1e-4)
    header.add_extra_dims([laspy.ExtraBytesParams(name="reflectance", type=np.float32)])
    header.add_crs(cloud.crs)
    las = laspy.LasData(header)
    las.x, las.y, las.z = cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]
    las.intensity = cloud["intensity"]
    las.return_number = np.ones(cloud.n_points, np.uint8)  # a valid LAS needs return numbers >= 1
    las.number_of_returns = np.ones(cloud.n_points, np.uint8)
    las.gps_time = cloud["time"] - 1e9
    las["reflectance"] = cloud["reflectance"]
    las.write(str(path), do_compress=compress)


def laspy_read(path: Path) -> np.ndarray:
    las = laspy.read(path)
    xyz = np.column_stack([las.x, las.y, las.z])
    _ = (np.asarray(las.intensity), np.asarray(las.gps_time), np.asarray(las["reflectance"]))
    return xyz


def best_of(fn, repeat: int, fresh: Path | None = None) -> float:
    """Best wall time of ``repeat`` calls; ``fresh`` is deleted before each (untimed), so writes
    create new files, as a real run does, instead of paying for freeing the previous output."""
    times = []
    for _ in range(repeat):
        if fresh is not None:
            fresh.unlink(missing_ok=True)
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_500_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cloud = make_cloud(args.n)
    print(f"{args.n:,} points, best of {args.repeat}")
    print(f"{'case':<12} {'laspy pts/s':>14} {'mtls pts/s':>14} {'ratio':>7} {'mtls peak MB':>13}")
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for ext, compress in ((".las", False), (".laz", True)):
            ref, ours = Path(tmp) / f"ref{ext}", Path(tmp) / f"ours{ext}"
            for op in ("write", "read"):
                if op == "write":
                    t_ref = best_of(lambda ref=ref, compress=compress: laspy_write(cloud, ref, compress), args.repeat,
                                    fresh=ref)
                    t_ours = best_of(lambda ours=ours: mio.write(cloud, ours), args.repeat, fresh=ours)
                    tracemalloc.start()
                    mio.write(cloud, ours)
                else:
                    t_ref = best_of(lambda ref=ref: laspy_read(ref), args.repeat)
                    t_ours = best_of(lambda ours=ours: mio.read(ours), args.repeat)
                    tracemalloc.start()
                    mio.read(ours)
                peak = tracemalloc.get_traced_memory()[1] / 1e6
                tracemalloc.stop()
                ratio = t_ours / t_ref
                worst = max(worst, ratio)
                print(f"{op + ' ' + ext:<12} {args.n / t_ref:>14,.0f} {args.n / t_ours:>14,.0f} {ratio:>7.2f} "
                      f"{peak:>13.0f}")
    print(f"worst ratio {worst:.2f} (target <= 1.30): {'OK' if worst <= 1.30 else 'OVER TARGET'}")


if __name__ == "__main__":
    main()
