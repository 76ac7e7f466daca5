"""``mtls convert IN OUT``: any readable cloud format to any writable one, every column kept.

``mtls convert IN... -o OUTDIR --to EXT`` converts many inputs (files, folders, glob patterns)
into OUTDIR/<stem>.<EXT>.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mtls.cli.options import add_deprecated, add_sensor_options, add_shared
from mtls.errors import UsageError

HELP = "convert a point cloud between formats"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("convert", help=HELP, description=__doc__)
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="IN OUT: the cloud to read and the file to write (its extension chooses the format); or, "
                        "with -o, the inputs: files, folders or glob patterns")
    add_shared(p, "--out", default=None, metavar="OUTDIR",
                  help="output folder (created) for several inputs, each written as <stem>.<EXT> (see --to)")
    p.add_argument("--to", default=None, metavar="EXT", help="with -o: the extension of the outputs, e.g. laz, pcd")
    add_shared(p, "--recursive", action="store_true", help="with -o: search input folders through subfolders")
    fmt = add_shared(p, "--format", dest="in_format", default=None,
                     help="read IN as this format (las, pcd, ply, text, npz, pcap) instead of by extension")
    add_deprecated(p, "--in-format", fmt)  # mtls 0.x's spelling
    p.add_argument("--out-format", default=None, metavar="FORMAT",
                   help="write OUT as this format (las, pcd, ply, text, npz) instead of by extension")
    p.add_argument("--nonfinite", choices=("error", "drop"), default="error",
                   help="what to do with points whose coordinates are NaN or infinite (default: error)")
    add_sensor_options(p)
    p.add_argument("--pcd-data", choices=("ascii", "binary", "binary_compressed"), default=None,
                   help="PCD data encoding (default binary)")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.cli.options import recording_options, run_inputs
    from mtls.io import format_for
    from mtls.pipeline.convert import convert_file
    from mtls.pipeline.inputs import expand_inputs, output_stem

    if args.out is None:
        if len(args.paths) != 2:
            raise UsageError("give IN OUT, or several inputs with -o OUTDIR --to EXT")
        pairs = [(Path(args.paths[0]), Path(args.paths[1]))]
    else:
        if not args.to:
            raise UsageError("-o OUTDIR needs --to EXT (the format of the outputs, e.g. --to laz)")
        ext = "." + args.to.lstrip(".")
        pairs = [(p, Path(args.out) / f"{output_stem(p)}{ext}") for p in expand_inputs(args.paths,
                                                                                   recursive=args.recursive)]
    options = {}
    if args.pcd_data is not None:
        if any(format_for(dst, args.out_format) != "pcd" for _, dst in pairs):
            raise UsageError("--pcd-data applies only to PCD output")
        options["data"] = args.pcd_data
    targets = dict(pairs)

    def one(src: Path) -> None:
        convert_file(src, targets[src], in_format=args.in_format, out_format=args.out_format,
                     nonfinite=args.nonfinite, read_options=recording_options(args), **options)

    return run_inputs([src for src, _ in pairs], one, desc="convert", quiet=args.quiet > 0)
