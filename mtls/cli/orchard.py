"""``mtls orchard CLOUD... --detections DIR -o OUTDIR``: trees, per-tree tallies and per-fruit tables of rows.

For each cloud (a georeferenced row) and its ``DIR/<stem>.detections.csv`` from ``mtls detect``: the
trees are found in the cloud (ground, trunks, boundaries; ``--trees CSV`` gives the trunks instead,
columns x_m, y_m), every detection gets its tree, and OUTDIR holds ``<stem>.trees.csv/.geojson``,
``<stem>.fruit.csv/.geojson`` and ``<stem>.orchard.json``; ``block.csv`` sums the rows (trees, fruit,
fruit per tree) and the block (``block.partial.csv`` when some rows failed).
"""

from __future__ import annotations

import argparse

from mtls.cli.options import add_input_options

HELP = "trees, per-tree counts, sizes and canopy, and per-fruit tables of rows"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("orchard", help=HELP, description=__doc__)
    p.add_argument("clouds", nargs="+", metavar="CLOUD", help="georeferenced rows: files, folders or glob patterns")
    p.add_argument("--detections", required=True, metavar="DIR",
                   help="the output folder of mtls detect (<stem>.detections.csv for each cloud)")
    p.add_argument("-o", "--out", required=True, metavar="OUTDIR",
                   help="output folder (created): <stem>.trees.csv/.geojson, <stem>.fruit.csv/.geojson, block.csv")
    p.add_argument("--trees", default=None, metavar="CSV",
                   help="known trunk positions (columns x_m, y_m, UTM) instead of finding them (one cloud)")
    add_input_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mtls.cli.options import run_inputs
    from mtls.errors import UsageError
    from mtls.io._files import atomic_path
    from mtls.orchard.tally import block_summary
    from mtls.pipeline.inputs import expand_inputs, output_stem
    from mtls.pipeline.orchard import orchard_file

    inputs = expand_inputs(args.clouds, recursive=args.recursive)
    if args.trees and len(inputs) > 1:
        raise UsageError("--trees gives the trunks of one row: give one cloud with it")
    det_dir = Path(args.detections)
    missing = [p for p in inputs if not (det_dir / f"{output_stem(p)}.detections.csv").is_file()]
    if missing:
        raise UsageError(f"no detections for {', '.join(str(p) for p in missing)} in {det_dir} "
                         f"(expected <stem>.detections.csv: run mtls detect -o {det_dir} first)")
    tallies = {}

    def one(path) -> None:
        res = orchard_file(path, det_dir / f"{output_stem(path)}.detections.csv", args.out, trees_csv=args.trees)
        tallies[res["stem"]] = res["trees"]
        if args.quiet == 0:
            fruit = sum(t["fruit"] for t in res["trees"])
            print(f"{path}: {len(res['trees'])} trees, {fruit} fruit -> {res['paths']['trees_csv']}", flush=True)

    code = run_inputs(inputs, one, desc="orchard", quiet=args.quiet > 0)
    if tallies:
        rows = block_summary(tallies)
        name = "block.csv" if len(tallies) == len(inputs) else "block.partial.csv"  # never a silent partial sum
        with atomic_path(Path(args.out) / name) as tmp:
            tmp.write_text("row,trees,fruit,fruit_per_tree\n" + "".join(
                f"{r['row']},{r['trees']},{r['fruit']},{r['fruit_per_tree']!r}\n" for r in rows), encoding="utf-8")
        if code:
            print(f"{name} sums {len(tallies)} of {len(inputs)} row(s): the failed rows are missing")
    return code
