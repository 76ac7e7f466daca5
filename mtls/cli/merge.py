"""``mtls merge CLOUD... -o OUT``: clouds that share a CRS into one file (both sides of a row, a row in parts).

Each point's source is kept in ``point_source_id`` (1, 2, ... in the order of the inputs). Clouds that all
have that column keep it when it tells them apart (no value in two of them: files of mtls georef of
different recordings); a column that does not (LAS files of another tool, all 0) is replaced by the
input's number (one number per input and former value where an input holds several), with a warning.
``--align-passes`` (off by default: the clouds may be parts of a row rather than passes of it) registers each
cloud after the first onto the first, as ``mtls georef`` does with several recordings of one row, and prints
each pass's correction, residual before and after and overlap, or why a pass was left as it was; the report
goes into the merged file's provenance.

Clouds in different CRSs are refused (reproject first); clouds with
different columns are refused unless ``--columns common`` keeps the columns they share.
"""

from __future__ import annotations

import argparse

from mtls.cli.options import add_input_options, add_shared
from mtls.enums import AlignMethod

HELP = "merge clouds that share a CRS into one file"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("merge", help=HELP, description=__doc__)
    p.add_argument("clouds", nargs="+", metavar="CLOUD", help="the clouds: files, folders or glob patterns")
    add_shared(p, "--out", required=True, metavar="FILE", help="the merged cloud file to write")
    p.add_argument("--columns", choices=("same", "common"), default="same",
                   help="same: every cloud must have the same columns (default); common: keep the shared ones")
    p.add_argument("--no-source-column", action="store_true",
                   help="do not add point_source_id (the number of each point's input)")
    add_shared(p, "--align-passes", default=False,
               help="the clouds are passes of one row: register each onto the first before merging (default off)")
    add_shared(p, "--gnss-sigma-m", nargs=2, metavar=("H", "V"), default=None,
               help="the GNSS's 1-sigma accuracy, horizontal per axis and vertical, m, bounding the alignment "
                        "(default 0.02 0.03: RTK fixed)")
    add_shared(p, "--align-method", default=None, choices=AlignMethod.choices())
    add_input_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mtls.pipeline.inputs import expand_inputs
    from mtls.pipeline.merge import merge_files

    inputs = expand_inputs(args.clouds, recursive=args.recursive)
    from mtls.cli.status import StageStatus

    with StageStatus("merge", quiet=args.quiet > 0) as status:  # its time so far on a terminal
        status(f"merging {len(inputs)} cloud(s) into {Path(args.out).name}")
        params = None
        if args.gnss_sigma_m is not None or args.align_method is not None:
            from mtls.georef.align import AlignParams

            sigma = args.gnss_sigma_m or (None, None)
            params = AlignParams(sigma_h_m=sigma[0], sigma_v_m=sigma[1], method=args.align_method or "icp")
        out, report = merge_files(inputs, args.out, columns=args.columns,
                                  source_column=None if args.no_source_column else "point_source_id",
                                  align=args.align_passes, align_params=params)
    if args.quiet == 0:
        print(f"wrote {out} from {len(inputs)} cloud(s)")
        if report is not None:
            from mtls.georef.align import alignment_summary

            print(alignment_summary(report))
    return 0
