"""``mtls info FILE...``: points, bounds, columns with min/max, CRS, time span, reflectance scale; for a ROS 1/2
bag (.bag, .db3, .mcap), its topics, message types, counts and time spans (with --sensor or --calibration: its
LiDAR topic decoded, as a cloud)."""

from __future__ import annotations

import argparse
import json
import sys

from mtls.cli.options import add_sensor_options, add_shared, recording_options, run_inputs

HELP = "describe point-cloud files"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("info", help=HELP, description=__doc__)
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="point-cloud files (.las .laz .pcd .ply .txt .xyz .csv .npz, VLP-16 .pcap .pcapng .bag), "
                        "folders or glob patterns")
    add_shared(p, "--format", default=None, metavar="FORMAT",
                  help="read every file as this format (las, pcd, ply, text, npz, pcap) instead of by extension")
    add_sensor_options(p)
    p.add_argument("--json", action="store_true", help="print JSON (one object per file in a list)")
    add_shared(p, "--recursive", action="store_true", help="search folders given as FILE through their subfolders")
    return p


def _text(path: str, d: dict) -> str:
    lines = [f"{path}", f"  points      {d['n_points']:,}"]
    if d["bounds"]:
        lo, hi = d["bounds"]["min"], d["bounds"]["max"]
        for k, axis in enumerate("xyz"):
            lines.append(f"  {axis}           {lo[k]:.4f} .. {hi[k]:.4f}  (span {hi[k] - lo[k]:.4f} m)")
    lines.append(f"  crs         {d['crs_name'] or 'none'}" + (f" ({d['crs']})" if d["crs"] else ""))
    lines.append(f"  frame       {d['frame']}")
    if "time" in d:
        t = d["time"]
        extra = f", starts {t['start_gps_iso']}" if "start_gps_iso" in t else ""
        lines.append(f"  time        {t['start_s']:.6f} .. {t['end_s']:.6f} s ({t['reference']}, "
                     f"{t['duration_s']:.3f} s{extra})")
    if "reflectance_scale" in d:
        lines.append(f"  reflectance scale looks like: {d['reflectance_scale']}")
    if "reflectance_stated" in d:
        st = d["reflectance_stated"]
        lines.append(f"  reflectance stated by the reader: {st.get('scale')} ({st.get('sensor')}): {st.get('meaning')}")
    elif "intensity_scale" in d:
        lines.append(f"  no reflectance column; intensity scale looks like: {d['intensity_scale']}")
    lines.append("  columns:")
    for name, c in d["columns"].items():
        rng = f"{c['min']} .. {c['max']}" if "min" in c else "(empty)"
        lines.append(f"    {name:<20} {c['dtype']:<8} {rng}")
    return "\n".join(lines)


def _bag(path: str) -> dict:
    """A bag's topics: type, message count, first and last stamp (ROS time, s)."""
    import dataclasses

    from mtls.io.bags import bag_topics

    return {"path": path, "kind": "bag", "topics": [dataclasses.asdict(t) for t in bag_topics(path)]}


def _bag_text(d: dict) -> str:
    import datetime as dt

    lines = [d["path"], f"  bag with {len(d['topics'])} topic(s):"]
    for t in d["topics"]:
        span = ""
        if t["start_s"] is not None:
            start = dt.datetime.fromtimestamp(t["start_s"], dt.timezone.utc).isoformat(timespec="milliseconds")
            span = f"  {start} + {t['end_s'] - t['start_s']:.3f} s"
        lines.append(f"    {t['topic']:<28} {t['msgtype']:<34} {t['count']:>8,} msgs{span}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from mtls.describe import describe
    from mtls.io import read

    results = []

    def one(path: str) -> None:
        from mtls.io.bags import is_bag

        if is_bag(path) and not recording_options(args):
            d = _bag(path)
            results.append(d)
            if not args.json:
                print(_bag_text(d), flush=True)
            return
        from mtls.pipeline.convert import recording_read_options

        d = describe(read(path, format=args.format, **recording_read_options(path, args.format,
                                                                             recording_options(args))))
        d["path"] = path
        results.append(d)
        if not args.json:
            print(_text(path, d), flush=True)

    from mtls.pipeline.inputs import CLOUD_EXTENSIONS, expand_inputs

    files = [str(p) for p in expand_inputs(args.files, recursive=args.recursive,
                                           extensions=CLOUD_EXTENSIONS + (".pcap", ".pcapng", ".bag", ".db3",
                                                                          ".mcap"))]
    code = run_inputs(files, one, desc="info", quiet=args.quiet > 0)
    if args.json:
        json.dump(results, sys.stdout, indent=2)
        sys.stdout.write("\n")
    return code
