"""``mtls reflectance LABELLED_CLOUD -o DIR``: Table 1 (per-class reflectance) as CSV and Fig. 7b as PNG."""

from __future__ import annotations

import argparse

from mtls.cli.options import add_reflectance_options, add_shared, reflectance_options

HELP = "reflectance statistics per class of a labelled cloud"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("reflectance", help=HELP, description=__doc__)
    p.add_argument("cloud", help="labelled cloud with reflectance (%%), e.g. the twin's truth.las")
    add_shared(p, "--out", required=True, metavar="OUTDIR",
                  help="output folder (created): reflectance.csv, reflectance.png")
    p.add_argument("--class-column", default="classification", metavar="COLUMN",
                   help="the column holding the class codes (default classification)")
    p.add_argument("--classes", default="5:leaves,64:trunks,65:apples", metavar="CODE:NAME,...",
                   help="class codes and their names (default 5:leaves,64:trunks,65:apples)")
    p.add_argument("--threshold", type=float, default=60.0, metavar="PCT",
                   help="R_th line on the plot, %% (default 60)")
    add_reflectance_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.pipeline.reflectance import reflectance_files

    names = {int(k): v for k, v in (pair.split(":") for pair in args.classes.split(","))}
    from mtls.cli.status import StageStatus

    with StageStatus("reflectance", quiet=args.quiet > 0) as status:  # its time so far on a terminal
        status("reading and summing the classes")
        rows = reflectance_files(args.cloud, args.out, names=names, class_column=args.class_column,
                                 threshold_pct=args.threshold, reflectance=reflectance_options(args))
    for r in rows:
        print(f"{r['class']:<8} {r['n']:>10,}  {r['mean_pct']:6.2f} ± {r['std_pct']:5.2f} %")
    return 0
