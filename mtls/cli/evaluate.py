"""``mtls evaluate LABELS.las --truth BOXES.csv``: localisation and identification scores (Section 2.4)."""

from __future__ import annotations

import argparse
import json

HELP = "score detections against ground-truth boxes"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("evaluate", help=HELP, description=__doc__)
    p.add_argument("labels", nargs="+", metavar="LABELS",
                   help="clouds with a detection_id column (mtls detect's .labels.las): files, folders (their "
                        "*.labels.las) or glob patterns")
    p.add_argument("--truth", required=True, nargs="+", metavar="BOXES",
                   help="boxes CSV or LFuji-air ground-truth folder: one for all inputs, one per input, or a folder "
                        "of <stem>.csv files matched to the inputs by stem")
    p.add_argument("-o", "--out", metavar="FILE",
                   help="also write the scores to this JSON file (with several inputs: an object by input)")
    p.add_argument("--recursive", "-r", action="store_true", help="search input folders through their subfolders")
    p.add_argument("--assignment", choices=("paper", "one_to_one", "public_code"), default="paper",
                   help="paper: Section 2.4 (multi-detections as the surplus over a maximum matching); "
                        "one_to_one: Hungarian matching, each box and detection used once; public_code: the "
                        "authors' MATLAB scoring (greedy row and column maxima) (default paper)")
    p.add_argument("--min-points-in-box", type=int, default=10, metavar="N",
                   help="points of a detection that must lie in a box for it to hit the box (default 10)")
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mtls.cli.options import run_inputs
    from mtls.errors import DataFormatError
    from mtls.evaluate.metrics import evaluate_points
    from mtls.io import read
    from mtls.io.atomic import atomic_path
    from mtls.io.boxes import read_boxes_csv, read_lfuji_boxes
    from mtls.pipeline.inputs import expand_inputs, match_truth

    inputs = expand_inputs(args.labels, recursive=args.recursive, suffix=".labels.las")
    truths = dict(zip(map(str, inputs), match_truth(inputs, args.truth)))
    results = {}

    def one(path) -> None:
        cloud = read(path)
        if "detection_id" not in cloud:
            raise DataFormatError(f"no 'detection_id' column (columns: {cloud.column_names}); run mtls detect "
                                  f"first", path=path)
        truth_path = Path(truths[str(path)])
        truth = read_lfuji_boxes(truth_path) if truth_path.is_dir() else read_boxes_csv(truth_path)
        scores = evaluate_points(cloud.xyz, cloud["detection_id"], truth, assignment=args.assignment,
                                 min_points_in_box=args.min_points_in_box)
        if len(inputs) > 1:
            print(path)
        print(scores.table(), flush=True)
        results[str(path)] = scores.as_dict()

    code = run_inputs(inputs, one, desc="evaluate", quiet=args.quiet > 0)
    if args.out and results:
        doc = next(iter(results.values())) if len(inputs) == 1 else results
        with atomic_path(args.out) as tmp:
            tmp.write_text(json.dumps(doc, indent=2) + "\n")
    return code
