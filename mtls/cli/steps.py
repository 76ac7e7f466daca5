"""``mtls steps CLOUD --truth BOXES``: the per-step table (S, S+M1..M3, with and without FPr), with times."""

from __future__ import annotations

import argparse

from mtls.cli.options import add_reflectance_options, reflectance_options
from mtls.pipeline.evaluate import EVALUATE_DEFAULTS

HELP = "per-step detection table (Table 2 of the paper)"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("steps", help=HELP, description=__doc__)
    p.add_argument("clouds", nargs="+", metavar="CLOUD",
                   help="clouds with reflectance (%%): files, folders or glob patterns")
    p.add_argument("--truth", required=True, nargs="+", metavar="BOXES",
                   help="boxes CSV or LFuji-air ground-truth folder: one for all inputs, one per input, or a folder "
                        "of <stem>.csv files matched to the inputs by stem")
    p.add_argument("--recursive", "-r", action="store_true", help="search input folders through their subfolders")
    p.add_argument("--config", default=None, metavar="TOML", help="TOML with a [detect] table (default Table A1)")
    p.add_argument("-o", "--out", default=None, metavar="FILE", help="also write the rows to this JSON file")
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    p.add_argument("--min-truth-points", type=int, default=EVALUATE_DEFAULTS["min_truth_points"], metavar="N",
                   help="leave out the truth boxes holding fewer than N of the cloud's points (as a pipeline's "
                        "[evaluate] min_truth_points; default %(default)s: every box counts)")
    add_reflectance_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.cli.options import run_inputs
    from mtls.cli.status import StageStatus
    from mtls.evaluate.steps import format_step_table
    from mtls.params import DetectionParams, detection_params_from_toml
    from mtls.pipeline.inputs import expand_inputs, match_truth
    from mtls.pipeline.steps import steps_file, write_steps

    params = detection_params_from_toml(args.config) if args.config else DetectionParams()
    inputs = expand_inputs(args.clouds, recursive=args.recursive)
    truths = dict(zip(map(str, inputs), match_truth(inputs, args.truth)))
    results = {}

    def one(path) -> None:
        with StageStatus("steps", quiet=args.quiet > 0 or len(inputs) > 1) as status:
            rows = steps_file(path, truths[str(path)], params, min_truth_points=args.min_truth_points,
                              reflectance=reflectance_options(args), progress=status)
        if len(inputs) > 1:
            print(path)
        print(format_step_table(rows, markdown=args.markdown), flush=True)
        results[str(path)] = rows

    code = run_inputs(inputs, one, desc="steps", quiet=args.quiet > 0)
    if args.out and results:
        write_steps(args.out, next(iter(results.values())) if len(inputs) == 1 else results)
    return code
