"""``mtls orchard CLOUD... --detections DIR -o OUTDIR``: trees, per-tree tallies and per-fruit tables of rows.

For each cloud (a georeferenced row) and its ``DIR/<stem>.detections.csv`` from ``mtls detect``: the
trees are found in the cloud (ground, trunks, boundaries; ``--trees CSV`` gives the trunks instead,
columns x_m, y_m), every detection gets its tree (``--truth BOXES``: and every labelled fruit, the
``truth_fruit`` column), and OUTDIR holds ``<stem>.trees.csv/.geojson``,
``<stem>.fruit.csv/.geojson``, ``<stem>.yield.csv`` (fruit per 1 m UTM cell) and
``<stem>.orchard.json``; ``block.csv`` sums the rows (trees, fruit,
fruit per tree) and the block (``block.partial.csv`` when some rows failed).

The rows run as a batch (as mtls detect's): ``--workers N`` local processes or ``--scheduler`` a Dask
cluster; a row whose outputs exist and record the same cloud, detections and trunks (SHA-256) and mtls
version is skipped (``--force`` redoes it); OUTDIR/batch.json and OUTDIR/failed/<stem>.log as detect's.
"""

from __future__ import annotations

import argparse

from mtls.cli.options import add_batch_options, add_input_options, add_shared

HELP = "trees, per-tree counts, sizes and canopy, and per-fruit tables of rows"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("orchard", help=HELP, description=__doc__)
    p.add_argument("clouds", nargs="+", metavar="CLOUD", help="georeferenced rows: files, folders or glob patterns")
    add_shared(p, "--detections", required=True, metavar="DIR",
                  help="the output folder of mtls detect (<stem>.detections.csv for each cloud)")
    add_shared(p, "--out", required=True, metavar="OUTDIR",
                  help="output folder (created): <stem>.trees.csv/.geojson, <stem>.fruit.csv/.geojson, "
                       "<stem>.yield.csv, block.csv")
    add_shared(p, "--trees", default=None, metavar="CSV",
                  help="known trunk positions (columns x_m, y_m, UTM) instead of finding them (one cloud)")
    add_shared(p, "--truth", default=None, metavar="BOXES",
               help="the labelled fruit (a boxes CSV, one cloud): <stem>.trees.csv gains truth_fruit per tree, "
                    "assigned as the detections are")
    add_input_options(p)
    add_batch_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from functools import partial
    from pathlib import Path

    from mtls.cli.options import progress, report_batch
    from mtls.errors import UsageError
    from mtls.pipeline.batch import run_batch
    from mtls.pipeline.inputs import expand_inputs, output_stem
    from mtls.pipeline.orchard import OrchardJob, check_detections, write_block

    inputs = expand_inputs(args.clouds, recursive=args.recursive)
    if args.trees and len(inputs) > 1:
        raise UsageError("--trees gives the trunks of one row: give one cloud with it")
    if args.truth and len(inputs) > 1:
        raise UsageError("--truth gives the labelled fruit of one row: give one cloud with it")
    check_detections(inputs, args.detections)
    job = OrchardJob(str(args.out), str(Path(args.detections)), trees_csv=args.trees, truth=args.truth)
    report = run_batch(inputs, job, out_dir=args.out, workers=args.workers, scheduler=args.scheduler,
                       force=args.force, progress=partial(progress, desc="orchard", quiet=args.quiet > 0))
    code = report_batch(report, args.out, quiet=args.quiet > 0)
    done = [output_stem(item.input) for item in report.items if item.status != "failed"]
    block = write_block(args.out, done, n_rows=len(inputs))
    if block is not None and code:
        print(f"{block.name} sums {len(done)} of {len(inputs)} row(s): the failed rows are missing")
    return code
