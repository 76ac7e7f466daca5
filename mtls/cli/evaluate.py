"""``mtls evaluate LABELS.las --truth BOXES.csv``: localisation and identification scores (Section 2.4)."""

from __future__ import annotations

import argparse

from mtls.cli.options import add_shared
from mtls.pipeline.evaluate import ASSIGNMENTS, EVALUATE_DEFAULTS

HELP = "score detections against ground-truth boxes"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("evaluate", help=HELP, description=__doc__)
    p.add_argument("labels", nargs="+", metavar="LABELS",
                   help="clouds with a detection_id column (mtls detect's .labels.las): files, folders (their "
                        "*.labels.las) or glob patterns")
    add_shared(p, "--truth", required=True, nargs="+", metavar="BOXES",
                  help="boxes CSV or LFuji-air ground-truth folder: one for all inputs, one per input, or a folder "
                       "of <stem>.csv files matched to the inputs by stem")
    add_shared(p, "--out", metavar="FILE",
                  help="also write the scores to this JSON file (with several inputs: an object by input)")
    add_shared(p, "--recursive", action="store_true", help="search input folders through their subfolders")
    add_shared(p, "--assignment", choices=ASSIGNMENTS, default=EVALUATE_DEFAULTS["assignment"],
                  help="paper: Section 2.4 (multi-detections as the surplus over a maximum matching); "
                       "one_to_one: Hungarian matching, each box and detection used once; public_code: the "
                       "authors' MATLAB scoring (greedy row and column maxima) (default %(default)s)")
    add_shared(p, "--min-points-in-box", type=int, default=EVALUATE_DEFAULTS["min_points_in_box"], metavar="N",
                  help="points of a detection that must lie in a box for it to hit the box (default %(default)s)")
    add_shared(p, "--min-truth-points", type=int, default=EVALUATE_DEFAULTS["min_truth_points"], metavar="N",
                  help="leave out the truth boxes holding fewer than N of the cloud's points (as a pipeline's "
                       "[evaluate] min_truth_points; default %(default)s: every box counts)")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.cli.options import run_inputs
    from mtls.pipeline.evaluate import evaluate_labels, write_scores
    from mtls.pipeline.inputs import expand_inputs, match_truth

    inputs = expand_inputs(args.labels, recursive=args.recursive, suffix=".labels.las")
    truths = dict(zip(map(str, inputs), match_truth(inputs, args.truth)))
    results = {}

    def one(path) -> None:
        scores = evaluate_labels(path, truths[str(path)], assignment=args.assignment,
                                 min_points_in_box=args.min_points_in_box, min_truth_points=args.min_truth_points)
        if len(inputs) > 1:
            print(path)
        print(scores.table(), flush=True)
        results[str(path)] = scores

    code = run_inputs(inputs, one, desc="evaluate", quiet=args.quiet > 0)
    if args.out and results:
        write_scores(args.out, next(iter(results.values())) if len(inputs) == 1 else results)
    return code
