"""Decoding and georeferencing throughput on the GRAP group's real VLP-16 recording.

Prints points/s for decoding (pcap -> sensor-frame cloud), for georeferencing alone
(time resolution, crop, trajectory, rig transform) and for both, with the ratio of the
whole chain to the decoder alone. Target: georeferencing >= 2 M points/s on 2 cores.
Then georeferencing with LiDAR odometry (``odometry="icp"``: registration of every rotation,
fusion with the GNSS) beside GNSS only, in decoded points per second. Target: >= 1 M points/s.
The odometry's cost is per rotation (about 10 ms), so the rate follows the returns per rotation: the
last line is one side of the paper twin (150° field of view: a third of the GRAP rotations' returns).
Run: ``python benchmarks/bench_georef.py [--repeat N]`` (needs ../shared/realdata or $MTLS_REALDATA).
"""

from __future__ import annotations

import argparse
import os
import time
import tracemalloc
from pathlib import Path

from mtls.georef.georeference import georeference
from mtls.georef.trajectory import build_trajectory
from mtls.io.clock import recording_date
from mtls.io.gnss import read_gnss
from mtls.io.velodyne import read_velodyne
from mtls.pipeline.rigfiles import load_rig

ROOT = Path(__file__).resolve().parents[1]


def best(fn, repeat):
    out, times = None, []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    data = Path(os.environ.get("MTLS_REALDATA", ROOT.parent / "shared" / "realdata")) / "grap_mtls"
    pcap = data / "velodyne_data_20frames_sample.pcap"
    rig = load_rig(ROOT / "examples" / "rig_grap.toml")
    t_dec, rec = best(lambda: read_velodyne(pcap), args.repeat)
    track = read_gnss(data / "GNSS_Track_data_sample.txt", date=recording_date(rec))
    traj = build_trajectory(track)
    n = rec.cloud.n_points
    t_geo, (cloud, _) = best(lambda: georeference(rec, track, traj, rig), args.repeat)
    tracemalloc.start()
    georeference(rec, track, traj, rig)
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    print(f"{n:,} decoded points, {cloud.n_points:,} georeferenced; best of {args.repeat}")
    print(f"decode           {n / t_dec:>12,.0f} points/s  ({t_dec * 1e3:.1f} ms)")
    print(f"georeference     {n / t_geo:>12,.0f} points/s  ({t_geo * 1e3:.1f} ms, peak {peak:.0f} MB)"
          f"  target >= 2,000,000: {'OK' if n / t_geo >= 2e6 else 'BELOW TARGET'}")
    print(f"decode + georef  {n / (t_dec + t_geo):>12,.0f} points/s  ratio to the decoder alone "
          f"{(t_dec + t_geo) / t_dec:.2f}")
    import open3d  # noqa: F401  (imported once, outside the timing)

    t_odo, (_, qc) = best(lambda: georeference(rec, track, traj, rig, odometry="icp"), args.repeat)
    tracemalloc.start()
    georeference(rec, track, traj, rig, odometry="icp")
    peak_odo = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    o = qc["odometry"]
    print(f"georef + odometry{n / t_odo:>12,.0f} points/s  ({t_odo * 1e3:.1f} ms, peak {peak_odo:.0f} MB; "
          f"{o['registered']} of {o['rotations'] - 1} rotations registered)  target >= 1,000,000: "
          f"{'OK' if n / t_odo >= 1e6 else 'BELOW TARGET'}; {t_odo / t_geo:.1f}x GNSS only")
    import dataclasses
    import tempfile

    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    with tempfile.TemporaryDirectory() as tmp:
        cfg = preset("paper")
        simulate(dataclasses.replace(cfg, motion=dataclasses.replace(cfg.motion, sides=1)), 1, tmp)
        twin = read_velodyne(Path(tmp) / "side_1.pcap")
        t_track = read_gnss(Path(tmp) / "side_1.nmea", date=recording_date(twin))
        t_traj, t_rig = build_trajectory(t_track), load_rig(Path(tmp) / "rig.toml")
        m = twin.cloud.n_points
        g = best(lambda: georeference(twin, t_track, t_traj, t_rig), 2)[0]
        t_tw, (_, q) = best(lambda: georeference(twin, t_track, t_traj, t_rig, odometry="icp"), 2)
    print(f"twin side: {m:,} decoded points, {q['odometry']['rotations']} rotations; GNSS only {m / g:,.0f} points/s, "
          f"with odometry {m / t_tw:,.0f} points/s ({t_tw / q['odometry']['rotations'] * 1e3:.1f} ms per rotation)")


if __name__ == "__main__":
    main()
