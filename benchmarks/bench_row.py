"""Orchard scale on a 30-tree twin row (``mtls simulate --preset row``), both sides in one cloud, 2 cores.

Prints:

- georeferencing of both recordings into one cloud: seconds and points, as LAS and as LAZ (lazrs'
  parallel compressor on every core) side by side: time and size;
- the bytes each command writes per input point: georef (LAS, LAZ), ``mtls detect`` (its default labels,
  the candidates past the threshold, and ``--labels all``, the full copy), and georef + detect against the
  georeferenced cloud's own bytes (target <= 1.2x);
- ``mtls detect`` untiled against tiled, with ``--memory-gb`` set to a quarter of the untiled
  run's measured peak RSS: the peak RSS of each run (target: tiled <= the budget + 10 %), the wall
  time tiled / untiled (target <= 1.3) and whether the outputs are the same bytes (they must be);
- end-to-end points per second of georef + untiled detect (target >= 3 M points/s), each run twice and
  the best run taken, beside what the machine alone costs: writing the two output files' bytes from a
  ready buffer, and starting two interpreters with the libraries loaded;
- ``mtls run`` streaming (issue 28: one process, the row written in the background while the detector takes the
  points past R_th from the stream) from the raw pcaps + GNSS to detections at the paper defaults (``join =
  "none"``), best of 3: points per second (target >= 3 M points/s), its wall time against the machine's floor
  measured in the same run, reading the raw pcaps once plus writing the georeferenced cloud's bytes once from a
  ready buffer (target <= 1.5x), its peak RSS against the georeferenced cloud's size in memory (target <= 1.5x;
  the georef stage reads the pcaps chunk by chunk, twice, so the row is never whole in memory:
  :mod:`mtls.pipeline.georef_stream`), with the part of it that is the interpreter's own (an interpreter that
  only imports the libraries), and whether its outputs are the bytes of the two commands;
- ``mtls detect`` on the existing cloud against ``mtls convert`` of it to LAS (reading it and writing as much):
  target <= 1.3x;
- a folder of 8 clouds (the row cut into 8 pieces along its axis) through ``mtls detect`` with
  ``--workers 1`` and ``--workers 2``: the speed-up (target >= 1.7x) and the overhead per input
  (wall time x workers - the inputs' own seconds, per input); once as users run it (one worker's
  compiled kernels use both cores, two workers one core each) and once with one core a process
  (``NUMBA_NUM_THREADS=1``: the batch runner's own scaling).

Every run is a fresh ``mtls`` process (its peak RSS is the process's ``ru_maxrss``), so the numba
cache is warm but nothing else is shared. Run: ``python benchmarks/bench_row.py`` (simulates the
row into bench_out/row the first time: several minutes); ``--preset paper --quick`` runs the same
measurements on the paper's 3-tree twin in a minute or two, without the 8-cloud folder (``--quick``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench_out" / "row"
_WRAP = ("import resource, sys\nfrom mtls.cli.main import main\nrc = main(sys.argv[1:])\n"
         "print('MAXRSS_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\nsys.exit(rc)\n")


def mtls(*args: object, threads: str | None = None) -> tuple[float, int, str]:
    """(wall seconds, peak RSS bytes, stderr) of one ``mtls`` process (``threads``: its NUMBA_NUM_THREADS)."""
    import os

    env = dict(os.environ, **({"NUMBA_NUM_THREADS": threads} if threads else {}))
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", _WRAP, *map(str, args)], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"mtls {' '.join(map(str, args))} failed:\n{r.stderr}")
    rss = int(r.stderr.rsplit("MAXRSS_KB", 1)[1].split()[0]) * 1024
    return wall, rss, r.stderr


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.name.endswith((".detections.csv", ".detections.geojson", ".labels.las"))}


RUNS = 2  #: each end-to-end command runs this often; the best run counts (this machine's timings vary ~30 %)


def _runs(values: list[float]) -> str:
    return " / ".join(f"{v:.1f}" for v in values)


def _write_floor(n_bytes: int) -> list[float]:
    """Seconds to write ``n_bytes`` of a ready buffer to a file beside the outputs (the page cache, as the
    outputs are written), once per run: the part of an end-to-end run that is the machine's, not mtls's."""
    buf = np.ones(n_bytes // 8, np.float64)  # touched before timing: only the file write is measured
    times = []
    for _ in range(RUNS):
        path = OUT / "floor.bin"
        t = time.perf_counter()
        with path.open("wb") as fh:
            fh.write(memoryview(buf).cast("B"))
        times.append(time.perf_counter() - t)
        path.unlink()
    return times


def _startup() -> list[float]:
    """Seconds for a bare ``mtls --version``-like start: the interpreter importing what a command imports."""
    code = "import numpy, scipy, numba, laspy, pyproj, mtls.cli.main"
    times = []
    for _ in range(RUNS):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True)
        times.append(2 * (time.perf_counter() - t))
    return times


def _written(folder: Path) -> int:
    """Bytes of the files a command wrote into ``folder`` (its outputs, their records and batch.json)."""
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="row", help="the twin (default row, the 30-tree row; paper: 3 trees)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="leave out the folder of 8 clouds")
    opts = ap.parse_args()
    global OUT
    if opts.preset != "row":
        OUT = OUT.parent / f"row_{opts.preset}"
    twin = OUT / "twin"
    if not (twin / "rig.toml").is_file():
        print(f"simulating the {opts.preset} twin (once) ...", flush=True)
        mtls("-q", "simulate", "--preset", opts.preset, "--seed", opts.seed, "-o", twin)
    sides = sorted(twin.glob("side_*.pcap"))
    row = OUT / "row.las"

    def georef(dst: Path) -> float:
        return mtls("-q", "georef", "--lidar", *sides, "--gnss", *[p.with_suffix(".nmea") for p in sides], "--rig",
                    twin / "rig.toml", "-o", dst, "--time-offset", "auto")[0]

    geo, geo_laz = [], []
    for _ in range(RUNS):  # in turns: the machine's drift reaches both alike
        geo.append(georef(row))
        geo_laz.append(georef(OUT / "row.laz"))
    t_geo = min(geo)
    import laspy

    with laspy.open(row) as f:
        n = int(f.header.point_count)
    las_b, laz_b = row.stat().st_size, (OUT / "row.laz").stat().st_size
    print(f"georef: {n / 1e6:.1f} M points in {_runs(geo)} s ({n / t_geo / 1e6:.2f} M points/s, the best run)")
    print(f"georef -o row.las / row.laz side by side: LAS {_runs(geo)} s, {las_b / 1e6:.1f} MB "
          f"({las_b / n:.1f} B/point); LAZ {_runs(geo_laz)} s, {laz_b / 1e6:.1f} MB ({laz_b / n:.1f} B/point): "
          f"{laz_b / las_b:.2f}x the size in {min(geo_laz) / t_geo:.2f}x the time")

    for d in ("whole", "tiled", "w1", "w2", "pieces"):
        shutil.rmtree(OUT / d, ignore_errors=True)
    whole = []
    for _ in range(RUNS):
        shutil.rmtree(OUT / "whole", ignore_errors=True)
        whole.append(mtls("-q", "detect", row, "-o", OUT / "whole")[:2])
    t_whole, rss_whole = min(w[0] for w in whole), max(w[1] for w in whole)
    print(f"detect untiled: {_runs([w[0] for w in whole])} s")
    shutil.rmtree(OUT / "all", ignore_errors=True)
    t_all = mtls("-q", "detect", row, "-o", OUT / "all", "--labels", "all")[0]
    det_b, all_b = _written(OUT / "whole"), _written(OUT / "all")
    lab_b = (OUT / "whole" / "row.labels.las").stat().st_size
    run_counts = json.loads((OUT / "whole" / "row.run.json").read_text())["counts"]
    print(f"bytes written per input point: georef {las_b / n:.2f} (LAS), {laz_b / n:.2f} (LAZ); detect "
          f"{det_b / n:.2f} (labels: the {run_counts['labelled_points']:,} candidates, "
          f"{run_counts['labelled_points'] / n:.2%} of the points, {lab_b / n:.2f}), detect --labels all "
          f"{all_b / n:.2f} ({t_all:.1f} s); georef + detect {(las_b + det_b) / n:.2f} = "
          f"{(las_b + det_b) / las_b:.3f}x the georeferenced cloud's own bytes (target <= 1.2; with --labels all "
          f"{(las_b + all_b) / las_b:.3f}x)")
    budget = rss_whole / 4
    tiled = []
    for _ in range(RUNS):
        shutil.rmtree(OUT / "tiled", ignore_errors=True)
        tiled.append(mtls("-q", "detect", row, "-o", OUT / "tiled", "--memory-gb", f"{budget / 2**30:.4f}")[:2])
    t_tiled, rss_tiled = min(t[0] for t in tiled), max(t[1] for t in tiled)
    same = digests(OUT / "whole") == digests(OUT / "tiled")
    run = json.loads((OUT / "tiled" / "row.run.json").read_text())["execution"]
    print(f"detect untiled: {t_whole:.1f} s, peak RSS {rss_whole / 2**30:.2f} GB "
          f"(estimated {run['memory_estimate_bytes'] / 2**30:.2f} GB)")
    print(f"detect tiled (--memory-gb {budget / 2**30:.2f}, {run['tile_m']:g} m tiles, {run['chunks']} chunks of "
          f"{run['chunk_points']:,} points): {t_tiled:.1f} s, peak RSS {rss_tiled / 2**30:.2f} GB = "
          f"{rss_tiled / budget:.2f} x the budget (target <= 1.10); wall tiled / untiled {t_tiled / t_whole:.2f} "
          f"(target <= 1.3); outputs identical: {same}")
    print(f"georef + detect: {n / (t_geo + t_whole) / 1e6:.2f} M points/s end to end, best runs (target >= 3, "
          f"{n / 3e6:.1f} s)")
    out_bytes = row.stat().st_size + (OUT / "whole" / "row.labels.las").stat().st_size
    t_io = _write_floor(out_bytes)
    print(f"of which no code can save: writing the two output files' {out_bytes / 1e9:.2f} GB as one buffer here "
          f"takes {_runs(t_io)} s, {min(t_io) / (n / 3e6):.0%} of that budget; two interpreters with the "
          f"libraries loaded {_runs(_startup())} s")

    _streamed_run(twin, sides, row, n, OUT / "whole")
    if opts.quick:
        return
    # 8 clouds: the row cut along its axis
    import mtls.io as mio
    from mtls.cluster.tiles import plan_tiles

    cloud = mio.read(row)
    plan = plan_tiles(cloud.xyz[::50], 1.0)
    s = plan.along(cloud.xyz)
    edges = np.quantile(s, np.linspace(0, 1, 9))
    pieces = OUT / "pieces"
    pieces.mkdir()
    for k in range(8):
        sel = (s >= edges[k]) & ((s < edges[k + 1]) if k < 7 else (s <= edges[k + 1]))
        mio.write(cloud[np.flatnonzero(sel)], pieces / f"piece{k}.las")
    del cloud
    for threads in (None, "1"):
        walls = {}
        for w in (1, 2):
            shutil.rmtree(OUT / f"w{w}", ignore_errors=True)
            walls[w], _, _ = mtls("-q", "detect", pieces, "-o", OUT / f"w{w}", "--workers", w, threads=threads)
        items = json.loads((OUT / "w2" / "batch.json").read_text())["items"]
        own = sum(i["seconds"] for i in items)
        overhead = (walls[2] * 2 - own) / len(items)
        how = ("each process's kernels on its share of the cores (1 worker: both)" if threads is None else
               "NUMBA_NUM_THREADS=1: one core a process, the runner's own scaling")
        print(f"8 clouds of {n / 8e6:.1f} M points, {how}: 1 worker {walls[1]:.1f} s, 2 workers {walls[2]:.1f} s: "
              f"speed-up {walls[1] / walls[2]:.2f}x (target >= 1.7); overhead {overhead:.2f} s per input; outputs "
              f"identical: {digests(OUT / 'w1') == digests(OUT / 'w2')}")


def _run_to(marker: Path, *args: object) -> tuple[float, float, int, int]:
    """One ``mtls`` process: (wall seconds, seconds until ``marker`` appeared, the process's peak RSS then, its peak
    RSS at the end), the peak read from /proc (VmHWM) as it runs."""
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", _WRAP, *map(str, args)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    status = Path(f"/proc/{proc.pid}/status")
    t_marker, hwm, hwm_marker = None, 0, 0
    while proc.poll() is None:
        try:
            hwm = max(hwm, next(int(line.split()[1]) * 1024 for line in status.read_text().splitlines()
                                if line.startswith("VmHWM")))
        except (OSError, StopIteration, ValueError):
            pass
        if t_marker is None and marker.exists():
            t_marker, hwm_marker = time.perf_counter() - t, hwm
        time.sleep(0.02)
    wall = time.perf_counter() - t
    err = proc.stderr.read() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"mtls {' '.join(map(str, args))} failed:\n{err}")
    rss = int(err.rsplit("MAXRSS_KB", 1)[1].split()[0]) * 1024
    return wall, (t_marker if t_marker is not None else wall), (hwm_marker or rss), rss


def _read_floor(paths: list[Path]) -> float:
    """Seconds to read ``paths`` once into a ready buffer (``cat``-style, from the page cache as a run reads them)."""
    size = max(p.stat().st_size for p in paths)
    buf = bytearray(size)
    t = time.perf_counter()
    for p in paths:
        with p.open("rb", buffering=0) as fh:
            fh.readinto(buf)
    return time.perf_counter() - t


def _interpreter_rss() -> int:
    """Peak RSS of an interpreter that imports what ``mtls run`` imports and does nothing (the floor under any
    run's peak: the libraries' code and data, before a kernel is loaded)."""
    # VmHWM, not ru_maxrss: Linux carries a child's ru_maxrss over from its parent's RSS at the fork
    code = ("import numpy, scipy, numba, laspy, pyproj, mtls.cli.main, mtls.pipeline.pipeline\n"
            "print([line for line in open('/proc/self/status') if line.startswith('VmHWM')][0].split()[1])")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return int(out.split()[-1]) * 1024


def _cloud_bytes_in_memory(row: Path) -> int:
    """The georeferenced cloud's size in memory (float64 xyz and its columns, as read), from its header."""
    import mtls.io as mio

    head = mio.read(row).select(slice(0, 1000))
    per = head.xyz.itemsize * 3 + sum(v.itemsize for v in head.columns.values())
    import laspy

    with laspy.open(row) as f:
        return per * int(f.header.point_count)


def _streamed_run(twin: Path, sides: list[Path], row: Path, n: int, two_commands: Path) -> None:
    """``mtls run`` from the raw recordings to detections, best of 3, against the floor (see the module docstring)."""
    toml = OUT / "run.toml"
    toml.write_text("[input]\n" + f"lidar = {json.dumps([str(p.resolve()) for p in sides])}\n"
                    f"gnss = {json.dumps([str(p.with_suffix('.nmea').resolve()) for p in sides])}\n"
                    f"rig = {json.dumps(str((twin / 'rig.toml').resolve()))}\n"
                    '[georef]\ntime_offset_s = "auto"\n[detect]\njoin = "none"\n')
    runs, floors = [], []
    las_b = row.stat().st_size
    buf = np.ones(las_b // 8 + 1, np.float64)
    for _ in range(3):  # in turns with the floor: the machine's drift reaches both alike
        shutil.rmtree(OUT / "run", ignore_errors=True)
        runs.append(_run_to(OUT / "run" / "detect" / "row.run.json", "-q", "run", toml, "--out", OUT / "run"))
        t_read = _read_floor(sides)
        path = OUT / "floor.bin"
        t = time.perf_counter()
        with path.open("wb") as fh:
            fh.write(memoryview(buf).cast("B")[:las_b])
        floors.append(t_read + time.perf_counter() - t)
        path.unlink()
    t_run = min(r[1] for r in runs)
    rss, rss_all = max(r[2] for r in runs), max(r[3] for r in runs)
    floor = min(floors)
    mem = _cloud_bytes_in_memory(row)
    # the labels name their source by path (here another folder): the detections and the row compared
    same = ({k: v for k, v in digests(OUT / "run" / "detect").items() if not k.endswith(".labels.las")} ==
            {k: v for k, v in digests(two_commands).items() if not k.endswith(".labels.las")}) and \
        hashlib.sha256((OUT / "run" / "georef" / "row.las").read_bytes()).digest() == \
        hashlib.sha256(row.read_bytes()).digest()
    base = _interpreter_rss()
    print(f"mtls run streaming (pcap + GNSS -> detections, paper defaults): detections written after "
          f"{_runs([r[1] for r in runs])} s, {n / t_run / 1e6:.2f} M points/s, the best run (target >= 3); the whole "
          f"run with its report {_runs([r[0] for r in runs])} s (peak RSS {rss_all / 2**30:.2f} GB); floor (reading "
          f"the pcaps once + writing "
          f"the cloud's {las_b / 1e9:.2f} GB once from a ready buffer) {_runs(floors)} s: {t_run / floor:.2f}x the "
          f"floor (target <= 1.5); peak RSS to the detections {rss / 2**30:.2f} GB = {rss / mem:.2f}x the "
          f"georeferenced cloud in "
          f"memory ({mem / 2**30:.2f} GB; target <= 1.5; of which the interpreter with mtls's libraries imported "
          f"{base / 2**30:.2f} GB = {base / mem:.2f}x); row and detections the bytes of georef + detect: {same}")
    conv, det = [], []
    for _ in range(3):
        out = OUT / "conv.las"
        conv.append(mtls("-q", "convert", row, out)[0])
        out.unlink()
        shutil.rmtree(OUT / "det3", ignore_errors=True)
        det.append(mtls("-q", "detect", row, "-o", OUT / "det3")[0])
    print(f"mtls detect {_runs(det)} s against mtls convert of the same cloud {_runs(conv)} s: "
          f"{min(det) / min(conv):.2f}x (target <= 1.3)")


if __name__ == "__main__":
    main()
