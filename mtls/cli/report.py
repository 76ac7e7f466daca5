"""``mtls report DIR -o report.html``: one self-contained HTML page from an mtls output folder.

DIR is the output folder of mtls detect, evaluate (a folder holding scores.json), steps, sweep,
georef, orchard or run (the pipeline). The page holds the inputs and their provenance, counts per
input and per tree, the scores and Table 2, the sweep's plots, reflectance per class, the cluster
features, georeferencing QC and a 3D view; every script and image is inline (no network when
viewed), with PNG fallbacks for the interactive plots.
"""

from __future__ import annotations

import argparse

from mtls.cli.options import add_shared

HELP = "write a self-contained HTML report of an output folder"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("report", help=HELP, description=__doc__)
    p.add_argument("folder", metavar="DIR", help="an output folder of mtls")
    add_shared(p, "--out", default=None, metavar="FILE", help="the HTML page (default DIR/report.html)")
    add_shared(p, "--markdown", default=None, help="also write the report as Markdown")
    p.add_argument("--title", default=None, help="the page's title")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.cli.status import StageStatus
    from mtls.report.build import write_report

    with StageStatus("report", quiet=args.quiet > 0) as status:  # the report's sections: its time so far
        status(f"building the report of {args.folder}")
        path = write_report(args.folder, args.out, markdown=args.markdown, title=args.title)
    print(f"report: {path} ({path.stat().st_size / 1e6:.1f} MB)", flush=True)
    return 0
