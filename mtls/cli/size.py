"""``mtls size --detections DIR --frames DIR --gnss TRACK -o sizes.csv``: fruit diameters from camera masks,
each mask matched to a LiDAR fruit, its depth from the LiDAR.

Several camera folders (one per side) go together with one GNSS log each: ``--frames camera_1 camera_2
--gnss side_1.nmea side_2.nmea``. Each folder holds ``frame_NNNN.png`` and ``camera.toml``
(``[intrinsics]``, ``[mount]``, ``[frames] time_gps_s``); masks are the twin's ``frame_NNNN.npz`` in it,
or label images (``--masks DIR``: ``frame_NNNN.npy`` / ``.png``, ids > 0), or a COCO file (``--masks
FILE.json``: RLE or polygons, an optional ``amodal_segmentation``). One row per LiDAR fruit:
``id, x_m, y_m, z_m, diameter_mask_m, diameter_chromaticity_m, diameter_scanline_m, diameter_sphere_m,
n_frames, visibility, depth_m`` (NaN where a method gave none; the sphere column is the detections'
RANSAC fit, ``mtls detect --sphere-fit``; the scan-line one needs ``--cloud``, the detections' labelled
clouds); provenance in ``sizes.json``.
"""

from __future__ import annotations

import argparse

from mtls.cli.options import add_deprecated, add_shared

HELP = "measure fruit diameters from camera masks matched to the LiDAR fruit"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("size", help=HELP, description=__doc__)
    add_shared(p, "--detections", nargs="+", required=True, metavar="DIR",
                  help="mtls detect output folders or *.detections.csv (UTM)")
    add_shared(p, "--frames", nargs="+", required=True, metavar="DIR", help="camera folders (one per side)")
    add_shared(p, "--gnss", nargs="+", required=True, metavar="TRACK",
                  help="the GNSS log of each camera folder (or one for all): the camera poses")
    add_shared(p, "--camera", nargs="+", default=None, metavar="TOML",
                  help="camera files (default: camera.toml in each frames folder)")
    add_shared(p, "--masks", nargs="+", default=None, metavar="DIR|JSON",
                  help="mask folders (label images) or COCO JSON files (RLE or polygons), one per frames folder "
                       "(default: the frames folders' .npz)")
    add_shared(p, "--time-offset", default=None, words=(),
                  help="the camera clock minus the GNSS clock, in seconds, instead of camera.toml's (mtls count-views "
                       "estimates it)")
    add_shared(p, "--gnss-crs", default=None, metavar="CRS", help="CRS of the tracks (default: their UTM zone)")
    diameter = p.add_argument("--diameter-model", dest="model", choices=("sphere", "pinhole"), default="sphere",
                              help="diameter from the silhouette: the exact sphere (default) or the seed's D = z*d/f")
    add_deprecated(p, "--model", diameter)
    p.add_argument("--depth", choices=("lidar", "image"), default="lidar",
                   help="z from the LiDAR centre (default) or the trimmed mean depth over the modal mask")
    p.add_argument("--min-visibility", type=float, default=0.6, metavar="V",
                   help="modal/amodal area below which a fruit is not sized in a frame (default 0.6)")
    p.add_argument("--max-match-px", type=float, default=20.0, metavar="PX",
                   help="farthest mask centroid from a projected LiDAR centre (default 20)")
    p.add_argument("--aggregate", choices=("median", "mean"), default="median", help="over the frames")
    p.add_argument("--correction", type=float, default=1.0, metavar="F",
                   help="per-cultivar factor on the diameters (default 1; see mtls.sizing.size.fit_correction)")
    labels = add_shared(p, "--labels", dest="cloud", nargs="+", default=None, metavar="LAS",
                        help="the detections' labelled clouds (mtls detect's *.labels.las, one per detections file): "
                             "the scan-line diameter")
    add_deprecated(p, "--cloud", labels)
    p.add_argument("--scanline-correction", type=float, default=1.0, metavar="F",
                   help="per-cultivar factor on the scan-line diameters (default 1)")
    p.add_argument("--segment", choices=("chromaticity",), default=None,
                   help="also size from masks segmented without a network: r-g chromaticity (the end-effector "
                        "seed), single unoccluded fruit only (shape area factor > 0.75)")
    p.add_argument("--calibration-frame", type=int, default=None, metavar="N",
                   help="the labelled frame the chromaticity thresholds are fitted on (default the middle one)")
    add_shared(p, "--out", required=True, metavar="FILE", help="sizes.csv (provenance beside it, .json)")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.pipeline.size import size_files
    from mtls.sizing.size import SizingParams

    params = SizingParams(min_visibility=args.min_visibility, max_match_px=args.max_match_px, model=args.model,
                          depth=args.depth, aggregate=args.aggregate, correction=args.correction)
    from mtls.cli.status import StageStatus

    with StageStatus("size", quiet=args.quiet > 0) as status:
        out, s = size_files(args.detections, args.frames, args.gnss, args.out, cameras=args.camera, masks=args.masks,
                            params=params, gnss_crs=args.gnss_crs, clouds=args.cloud,
                            scanline_correction=args.scanline_correction, segment=args.segment,
                            calibration_frame=args.calibration_frame, time_offset_s=args.time_offset,
                            progress=status)
    if args.quiet == 0:
        print(f"wrote {out}: {s['sized']} of {s['fruit']} fruit sized from {s['sized_views']} views in "
              f"{s['frames']} frames (median {s['median_views_per_sized_fruit']:.0f} views per sized fruit)")
    return 0
