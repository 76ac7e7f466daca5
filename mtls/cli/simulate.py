"""``mtls simulate [--config twin.toml | --preset NAME] --seed N -o DIR [--check]``: the digital twin."""

from __future__ import annotations

import argparse
import logging

from mtls.cli.options import add_shared

HELP = "simulate the MTLS rig in an orchard row: raw pcap/NMEA files plus their truth"
log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("simulate", help=HELP, description=__doc__)
    add_shared(p, "--config", default=None, metavar="TOML",
               help="twin TOML ([scene], [scanner], [motion], [gnss], [camera], [site])")
    p.add_argument("--preset", default=None,
                   choices=("paper", "tiny", "green", "dense", "row", "rocking", "paper-camera", "paper-skin"),
                   help="start from a preset (default: paper, the three trees of Gené-Mola et al. 2019; row: 30 "
                        "such trees; rocking: the paper's run on rough ground, 0.5 deg roll and pitch at 0.7 Hz; "
                        "paper-camera: with a 1280 x 960 camera; paper-skin: each apple brighter on its outer side, "
                        "less reflectance noise per return)")
    add_shared(p, "--seed", type=int, default=1, help="seed of every random choice of the twin (default 1)")
    add_shared(p, "--out", required=True, metavar="OUTDIR",
               help="output folder (created): side_k.pcap, side_k.nmea, rig.toml, truth files, twin.json")
    p.add_argument("--ros2-bag", action="store_true",
                   help="also write each side as a ROS 2 bag, side_k_ros2/ (PointCloud2 + NavSatFix + Imu, as a rig "
                        "whose drivers decode on board records it)")
    p.add_argument("--check", action="store_true",
                   help="then georeference, detect and print the fidelity gates (Table 1, Table 4, detector band)")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.cli.status import StageStatus
    from mtls.sim.config import load_twin_config
    from mtls.sim.twin import simulate

    cfg = load_twin_config(args.config, preset_name=args.preset)
    with StageStatus("simulate", quiet=args.quiet > 0) as status:
        res = simulate(cfg, args.seed, args.out, progress=status)
    if args.ros2_bag:
        from mtls.sim.rosbag2 import write_pass_bag

        for side in range(1, cfg.motion.sides + 1):
            bag = write_pass_bag(res.out_dir, side, crs=f"EPSG:{cfg.site.epsg}")
            if args.quiet == 0:
                print(f"wrote {bag}")
    if args.quiet == 0:
        print(f"wrote {len(res.files)} files to {res.out_dir}: {res.counts['apples']} apples, "
              f"{res.counts['returns']:,} returns in the truth cloud")
    if args.check:
        from mtls.pipeline.twincheck import checks_pass, format_checks, write_checks

        checks = write_checks(res.out_dir, cfg)
        print(format_checks(checks))
        return 0 if checks_pass(checks) else 1
    return 0
