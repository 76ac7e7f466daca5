"""``mtls georef --lidar REC.pcap --gnss TRACK --rig rig.toml -o cloud.las``: a UTM cloud and its QC report.

Several recordings (both sides of a row, a row in parts) go into one cloud:
``--lidar side_1.pcap side_2.pcap --gnss side_1.nmea side_2.nmea`` (one GNSS log per recording, or one
for all), or ``--manifest recordings.csv`` (columns ``lidar,gnss``, a row per recording). Each point's
recording is its LAS ``point_source_id`` (1, 2, ... in the order given); the QC report has one entry per recording.

With ``--align-passes`` several recordings of one row are aligned: every pass after the first is
registered onto the first on what both see (ground, trunks, the canopy's outline and the leaves seen from both
sides), a smooth correction along the row bounded by the GNSS's stated accuracy (the tracks' GST σ, or
``--gnss-sigma-m``); the QC report gives each pass's correction, the residual before and after and the overlap
used, or why a pass was left as it was. Off by default (``--no-align-passes``, the paper's exact chain): on the
paper twin the alignment does not yet meet its targets (README, Pass alignment).
"""

from __future__ import annotations

import argparse
import datetime as dt

from mtls.cli.options import add_sensor_options, add_shared
from mtls.enums import AlignMethod, GnssFormat, Odometry

HELP = "georeference a LiDAR recording with a GNSS track and the rig geometry"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("georef", help=HELP, description=__doc__)
    p.add_argument("--lidar", nargs="+", metavar="REC",
                   help="Velodyne recordings (pcap, pcapng, raw payloads) or ROS 1/2 bags (.bag, .db3, .mcap: "
                        "Velodyne packets or any driver's PointCloud2); several: one cloud")
    add_shared(p, "--gnss", nargs="+", metavar="TRACK",
                  help="NMEA log, GRAP track text, CSV or a bag (NavSatFix or NMEA sentences): one per recording, "
                       "or one for all")
    p.add_argument("--manifest", metavar="CSV",
                   help="instead of --lidar/--gnss: a CSV with columns lidar,gnss, one recording per row (paths "
                        "relative to the manifest's folder)")
    p.add_argument("--rig", required=True, metavar="TOML",
                   help="rig TOML (examples/rig_grap.toml, examples/rig_paper.toml)")
    add_shared(p, "--out", required=True, metavar="FILE",
                  help="output cloud file (.las/.laz or any writable format); the QC report goes beside it "
                       "(<FILE>.qc.json)")
    p.add_argument("--crs", default=None, help="output CRS (default: the track's, e.g. EPSG:25831)")
    p.add_argument("--gnss-format", choices=GnssFormat.choices(), default="auto",
                   help="format of TRACK (default: from its content)")
    add_shared(p, "--gnss-crs", default=None, metavar="CRS",
                  help="CRS of the track (GRAP text: EPSG:25831; NMEA: its UTM zone)")
    p.add_argument("--date", type=dt.date.fromisoformat, default=None,
                   help="UTC date of the track (default: from the VLP-16's $GPRMC)")
    add_shared(p, "--time-offset", dest="time_offset_s", default=0.0,
               help="the LiDAR clock minus the GNSS clock, in seconds (a point taken at LiDAR time t gets the "
                    "track's pose at t - S), or 'auto' (measured through the PC clocks; default 0)")
    p.add_argument("--max-gap-s", type=float, default=1.0, metavar="S",
                   help="longest GNSS gap to interpolate across, s (default 1)")
    p.add_argument("--smooth-window", type=int, default=1, metavar="N",
                   help="moving average over N fixes (default 1: none; GRAP: 15)")
    p.add_argument("--heading-deg", type=float, default=None, metavar="DEG",
                   help="fixed heading, degrees counter-clockwise from east (default: from the track)")
    p.add_argument("--imu", default=None, metavar="CSV",
                   help="attitude CSV (time, roll_deg, pitch_deg, yaw_deg) or a bag of sensor_msgs/Imu")
    p.add_argument("--rtk-only", action="store_true", help="keep only RTK fixed/float fixes")
    p.add_argument("--vertical-offsets", action="store_true",
                   help="apply the sensor's per-laser vertical offsets (the manual's, where it gives them)")
    add_sensor_options(p)
    p.add_argument("--lidar-topic", default=None, metavar="TOPIC",
                   help="the LiDAR topic of a bag (Velodyne packets or PointCloud2; default: its only one)")
    p.add_argument("--gnss-topic", default=None, metavar="TOPIC",
                   help="the GNSS topic of a bag given as --gnss (NavSatFix or nmea_msgs/Sentence; default: its only "
                        "one)")
    p.add_argument("--imu-topic", default=None, metavar="TOPIC",
                   help="the sensor_msgs/Imu topic of the --imu bag, or of the --lidar bag when --imu is not given")
    p.add_argument("--odometry", choices=Odometry.choices(), default="none",
                   help="'icp': register consecutive rotations (LiDAR odometry) and fuse them with the GNSS fixes "
                        "(and --imu): roll, pitch and motion the track misses; GNSS alone, with a warning, where it "
                        "cannot be trusted (default none)")
    p.add_argument("--odometry-config", metavar="TOML", default=None,
                   help="registration and fusion settings: an [odometry] table of mtls.georef.odometry.OdometryParams "
                        "fields")
    add_shared(p, "--align-passes", default=None,
               help="register each recording onto the first (default off: the paper's exact chain)")
    add_shared(p, "--gnss-sigma-m", nargs=2, metavar=("H", "V"), default=None,
               help="the GNSS's 1-sigma accuracy, horizontal per axis and vertical, m, bounding the alignment "
                        "(default: from the tracks' GST sentences)")
    add_shared(p, "--align-method", default=None, choices=AlignMethod.choices())
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.cli.status import StageStatus
    from mtls.errors import UsageError
    from mtls.pipeline.georef import georeference_inputs, odometry_params_from_toml, qc_summary

    if args.manifest:
        if args.lidar or args.gnss:
            raise UsageError("--manifest replaces --lidar and --gnss: give one or the other")
        from mtls.pipeline.inputs import read_manifest

        args.lidar, args.gnss = read_manifest(args.manifest)
    elif not args.lidar or not args.gnss:
        raise UsageError("give --lidar REC... and --gnss TRACK..., or --manifest CSV")
    from mtls.params import GeorefOptions

    offset: float | str = args.time_offset_s
    try:
        offset = float(offset)
    except (TypeError, ValueError):
        pass  # "auto", or a bad value GeorefOptions names
    # the values checked where the pipeline's [georef] table is (mtls.params.GeorefOptions)
    GeorefOptions(crs=args.crs, gnss_format=args.gnss_format, gnss_crs=args.gnss_crs, date=args.date,
                  time_offset_s=offset, max_gap_s=args.max_gap_s, smooth_window=args.smooth_window,
                  heading_deg=args.heading_deg, imu=args.imu, odometry=args.odometry)
    from mtls.io.bags import is_bag
    from mtls.io.gnss import check_gnss_file

    for track in args.gnss:  # a recording given as a log is named now, not after every recording is read
        if not is_bag(track):
            check_gnss_file(track)
    options = dict(crs=args.crs, gnss_format=args.gnss_format, gnss_crs=args.gnss_crs, date=args.date,
                   time_offset_s=offset, max_gap_s=args.max_gap_s, smooth_window=args.smooth_window,
                   heading_deg=args.heading_deg, imu=args.imu,
                   fix_filter=("rtk_fixed", "rtk_float") if args.rtk_only else None,
                   vertical_offsets=args.vertical_offsets, sensor=args.sensor, calibration=args.calibration,
                   metadata=args.metadata,
                   lidar_topic=args.lidar_topic, gnss_topic=args.gnss_topic, imu_topic=args.imu_topic,
                   odometry=None if args.odometry == "none" else args.odometry,
                   odometry_params=odometry_params_from_toml(args.odometry_config))
    if args.align_passes is not None:
        options["align"] = args.align_passes
    if args.gnss_sigma_m is not None or args.align_method is not None:
        from mtls.georef.align import AlignParams

        sigma = args.gnss_sigma_m or (None, None)
        options["align_params"] = AlignParams(sigma_h_m=sigma[0], sigma_v_m=sigma[1],
                                              method=args.align_method or "icp")
    with StageStatus("georef", quiet=args.quiet > 0) as status:
        out, qc_path, qc = georeference_inputs(args.lidar, args.gnss, args.rig, args.out, progress=status, **options)
    if args.quiet == 0:
        print(f"wrote {out} and {qc_path}")
        print(qc_summary(qc))
    return 0
