"""``mtls count-views --frames DIR... --gnss TRACK... -o tracks.csv``: fruit counted across many camera views.

The mango multi-view seed's tracking (:mod:`mtls.sizing.multiview`): the detections of consecutive frames
(the masks' visible parts, or ``--boxes``) are associated with finite epipolar segments (rays clipped to
the LiDAR fruit's range, or ``--near-m``/``--far-m``), a perpendicular-distance cost with a cut-off
(``--max-distance-px``, 30), Hungarian assignment, and tracks of two or more views, triangulated.
``--time-offset estimate`` finds the camera clock's offset to the GNSS clock by minimising the mean
association error (to the projected LiDAR fruit with ``--detections``, else to the epipolar segments).
With ``--detections`` every track is matched to the LiDAR fruit and the counts are fused (a fruit both
see counts once); with ``--trees`` (trunks CSV, x_m, y_m) or ``--cloud`` (trees found in it) the counts
are per tree (``<stem>.tree_counts.csv``: lidar, camera, fused). Provenance and the offset in ``<stem>.json``.
"""

from __future__ import annotations

import argparse

from mtls.cli.options import add_shared

HELP = "count fruit across camera views (epipolar tracking, triangulation, time offset), fused with the LiDAR"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("count-views", help=HELP, description=__doc__)
    add_shared(p, "--frames", nargs="+", required=True, metavar="DIR", help="camera folders (one per side)")
    add_shared(p, "--gnss", nargs="+", required=True, metavar="TRACK",
                  help="the GNSS log of each camera folder (or one for all): the camera poses")
    add_shared(p, "--camera", nargs="+", default=None, metavar="TOML",
                  help="camera files (default: camera.toml in each frames folder)")
    src = p.add_mutually_exclusive_group()
    add_shared(src, "--masks", nargs="+", default=None, metavar="DIR|JSON",
                    help="mask folders (label images) or COCO JSON files, one per frames folder (default: the "
                         "frames folders' .npz)")
    src.add_argument("--boxes", nargs="+", default=None, metavar="CSV",
                     help="boxes per folder instead of masks: columns frame, x_min, y_min, x_max, y_max (pixels)")
    add_shared(p, "--detections", nargs="+", default=None, metavar="DIR",
                  help="mtls detect output folders or *.detections.csv: the LiDAR fruit to fuse with")
    add_shared(p, "--trees", default=None, metavar="CSV", help="trunk positions (columns x_m, y_m, UTM): per-tree "
                  "counts")
    add_shared(p, "--cloud", default=None, metavar="CLOUD",
                  help="the georeferenced row: the trees are found in it (or, with --trees, its canopy boundaries)")
    add_shared(p, "--gnss-crs", default=None, metavar="CRS", help="CRS of the tracks (default: their UTM zone)")
    add_shared(p, "--time-offset", default=None, words=("estimate",),
                  help="the camera clock minus the GNSS clock, in seconds, or 'estimate' (default: camera.toml's)")
    p.add_argument("--offset-error", choices=("auto", "lidar", "epipolar"), default="auto",
                   help="the association error the estimate minimises (auto: lidar with --detections)")
    p.add_argument("--offset-range", type=float, nargs=2, default=(-0.3, 0.3), metavar=("LOW", "HIGH"),
                   help="offsets searched, seconds (default -0.3 0.3)")
    p.add_argument("--max-distance-px", type=float, default=30.0, metavar="PX",
                   help="cut-off on the distance to an epipolar segment (default 30)")
    p.add_argument("--near-m", type=float, default=None, metavar="M",
                   help="near clip of the rays (default: from the LiDAR fruit, else 1.0)")
    p.add_argument("--far-m", type=float, default=None, metavar="M",
                   help="far clip of the rays (default: from the LiDAR fruit, else 4.0)")
    p.add_argument("--min-views", type=int, default=2, metavar="N", help="views a track needs (default 2)")
    p.add_argument("--min-area-px", type=int, default=40, metavar="PX",
                   help="smallest visible mask area that is a detection (default 40)")
    p.add_argument("--merge-m", type=float, default=0.06, metavar="M",
                   help="camera-only tracks of two sides this close are one fruit (default 0.06)")
    p.add_argument("--fruit-diameter-m", type=float, default=0.077, metavar="M",
                   help="LiDAR fruit closer than this in one visible mask are one fruit (default 0.077)")
    add_shared(p, "--out", required=True, metavar="FILE",
                  help="tracks.csv (per-tree counts in <stem>.tree_counts.csv, provenance in <stem>.json)")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.pipeline.count_views import count_views_files
    from mtls.sizing.multiview import TrackingParams

    params = TrackingParams(max_distance_px=args.max_distance_px, near_m=args.near_m, far_m=args.far_m,
                            min_views=args.min_views, min_area_px=args.min_area_px, merge_m=args.merge_m,
                            fruit_diameter_m=args.fruit_diameter_m)
    from mtls.cli.status import StageStatus

    with StageStatus("count-views", quiet=args.quiet > 0) as status:
        out, s = count_views_files(args.frames, args.gnss, args.out, cameras=args.camera, masks=args.masks,
                                   boxes=args.boxes, detections=args.detections, params=params,
                                   gnss_crs=args.gnss_crs, time_offset=args.time_offset,
                                   offset_error=args.offset_error, offset_bounds_s=tuple(args.offset_range),
                                   trees=args.trees, cloud=args.cloud, progress=status)
    if args.quiet == 0:
        off = s["time_offset_s"]
        off_txt = f"{off:.4f} s ({s['time_offset_source']})" if isinstance(off, float) else str(off)
        print(f"wrote {out}: {s['tracks']} tracks from {s['detections']} detections in {s['frames']} frames; "
              f"time offset {off_txt}; fruit: LiDAR {s['lidar']}, camera {s['camera']}, fused {s['fused']}")
    return 0
