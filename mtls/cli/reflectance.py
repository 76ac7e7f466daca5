"""``mtls reflectance LABELLED_CLOUD -o DIR``: Table 1 (per-class reflectance) as CSV and Fig. 7b as PNG."""

from __future__ import annotations

import argparse

from mtls.cli.options import add_reflectance_options, read_cloud

HELP = "reflectance statistics per class of a labelled cloud"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("reflectance", help=HELP, description=__doc__)
    p.add_argument("cloud", help="labelled cloud with reflectance (%%), e.g. the twin's truth.las")
    p.add_argument("-o", "--out", required=True, metavar="OUTDIR",
                   help="output folder (created): reflectance.csv, reflectance.png")
    p.add_argument("--class-column", default="classification", metavar="COLUMN",
                   help="the column holding the class codes (default classification)")
    p.add_argument("--classes", default="5:leaves,64:trunks,65:apples", metavar="CODE:NAME,...",
                   help="class codes and their names (default 5:leaves,64:trunks,65:apples)")
    p.add_argument("--threshold", type=float, default=60.0, metavar="PCT", help="R_th line on the plot, %% (default 60)")
    add_reflectance_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mtls.evaluate.reflectance import reflectance_by_class
    from mtls.pipeline.figures import plot_reflectance, write_reflectance_csv

    names = {int(k): v for k, v in (pair.split(":") for pair in args.classes.split(","))}
    cloud = read_cloud(args.cloud, args)
    rows = reflectance_by_class(cloud, class_column=args.class_column, names=names)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_reflectance_csv(rows, out / "reflectance.csv")
    plot_reflectance(cloud, rows, out / "reflectance.png", class_column=args.class_column, threshold_pct=args.threshold)
    for r in rows:
        print(f"{r['class']:<8} {r['n']:>10,}  {r['mean_pct']:6.2f} ± {r['std_pct']:5.2f} %")
    return 0
