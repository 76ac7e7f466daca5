"""``mtls convert IN OUT``: any readable cloud format to any writable one, every column kept."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from mtls.errors import UsageError

HELP = "convert a point cloud between formats"
log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("convert", help=HELP, description=__doc__)
    p.add_argument("input", metavar="IN", help="the cloud to read (any format mtls reads)")
    p.add_argument("output", metavar="OUT", help="the file to write; its extension chooses the format")
    p.add_argument("--in-format", default=None, metavar="FORMAT",
                   help="read IN as this format (las, pcd, ply, text, npz, pcap) instead of by extension")
    p.add_argument("--out-format", default=None, metavar="FORMAT",
                   help="write OUT as this format (las, pcd, ply, text, npz) instead of by extension")
    p.add_argument("--nonfinite", choices=("error", "drop"), default="error",
                   help="what to do with points whose coordinates are NaN or infinite (default: error)")
    p.add_argument("--pcd-data", choices=("ascii", "binary", "binary_compressed"), default=None,
                   help="PCD data encoding (default binary)")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.io import format_for, read, write

    options = {}
    if args.pcd_data is not None:
        if format_for(args.output, args.out_format) != "pcd":
            raise UsageError("--pcd-data applies only to PCD output")
        options["data"] = args.pcd_data
    cloud = read(args.input, format=args.in_format, nonfinite=args.nonfinite)
    if args.output == args.input or (Path(args.output).exists() and Path(args.output).samefile(args.input)):
        raise UsageError(f"OUT is IN ({args.input}): write to another file")
    out = write(cloud, args.output, format=args.out_format, **options)
    log.info("wrote %d points with columns %s to %s", cloud.n_points, cloud.column_names, out)
    return 0
