"""``mtls steps CLOUD --truth BOXES``: the per-step table (S, S+M1..M3, with and without FPr), with times."""

from __future__ import annotations

import argparse
import json

from mtls.cli.options import add_reflectance_options, read_cloud

HELP = "per-step detection table (Table 2 of the paper)"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("steps", help=HELP, description=__doc__)
    p.add_argument("cloud", help="cloud with reflectance (%%)")
    p.add_argument("--truth", required=True, metavar="BOXES", help="boxes CSV or LFuji-air ground-truth folder")
    p.add_argument("--config", default=None, metavar="TOML", help="TOML with a [detect] table (default Table A1)")
    p.add_argument("-o", "--out", default=None, metavar="FILE", help="also write the rows to this JSON file")
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    add_reflectance_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mtls.evaluate.steps import format_step_table, step_table
    from mtls.io._files import atomic_path
    from mtls.io.boxes import read_boxes_csv, read_lfuji_boxes
    from mtls.params import DetectionParams, detection_params_from_toml

    params = detection_params_from_toml(args.config) if args.config else DetectionParams()
    truth = read_lfuji_boxes(args.truth) if Path(args.truth).is_dir() else read_boxes_csv(args.truth)
    rows = step_table(read_cloud(args.cloud, args), truth, params)
    print(format_step_table(rows, markdown=args.markdown))
    if args.out:
        with atomic_path(args.out) as tmp:
            tmp.write_text(json.dumps(rows, indent=2) + "\n")
    return 0
