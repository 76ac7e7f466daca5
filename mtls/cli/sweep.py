"""``mtls sweep INPUT... --truth BOXES... --grid sweep.toml -o DIR``: the detector over a grid of settings.

The grid (TOML) names any [detect] key, the split method and the FP filter:

    detect.reflectance_min_pct = [50, 55, 60, 65, 70]
    detect.dbscan_eps_m = [0.02, 0.03, 0.04]
    split = ["m1", "m2", "m3"]
    fp_filter = [true, false]

A range {min = A, max = B, step = S} is a grid; without a step it needs --random N --seed S, which
draws N combinations (uniform over ranges and lists). --param KEY=START:STOP:STEP (or KEY=A,B,C)
adds a key from the command line; without --grid or --param the sweep is Fig. 7a's: R_th 40-80 %
by 2.5, the FP filter off.

Each stage runs once per distinct setting of its parameters and of those before it (threshold and
outlier removal, DBSCAN, the split, the FP filter). Writes DIR/results.csv (a row per combination
and input, and the pooled row per combination), best.toml (loadable by mtls detect --config),
sweep.json (settings, provenance), report.md and report.html. A combination that fails is marked
failed and the others go on (exit code 1).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mtls.cli.options import add_input_options, add_reflectance_options, add_shared, reflectance_options
from mtls.enums import Assignment, SplitMethod

HELP = "sweep detector settings against truth boxes (cached stages, report)"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("sweep", help=HELP, description=__doc__)
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="clouds with reflectance (%%): files, folders, patterns")
    add_shared(p, "--truth", required=True, nargs="+", metavar="BOXES",
                  help="boxes CSV or LFuji-air ground-truth folder: one for all inputs, one per input, or a folder "
                       "of <stem>.csv files matched to the inputs by stem")
    add_shared(p, "--out", required=True, metavar="OUTDIR", help="output folder (created)")
    p.add_argument("--grid", metavar="TOML", help="the grid: lists, ranges or fixed values per key")
    p.add_argument("--param", action="append", default=[], metavar="KEY=SPEC",
                   help="a swept key: KEY=START:STOP:STEP (inclusive) or KEY=A,B,C; repeatable")
    p.add_argument("--random", type=int, default=None, metavar="N", help="draw N combinations instead of the grid")
    add_shared(p, "--seed", default=None, help="seed of --random (required with it)")
    add_shared(p, "--config", default=None, metavar="TOML",
                  help="base settings: its [detect] table, and split / fp_filter at the top")
    add_shared(p, "--split", choices=SplitMethod.choices(), default=None,
                  help="split method where the grid does not sweep it (default: --config's, else m2)")
    add_shared(p, "--no-fp-filter", action="store_true", help="FP filter off where the grid does not sweep it")
    add_shared(p, "--assignment", choices=Assignment.choices(), default="paper",
                  help="scoring rule (as mtls evaluate; default paper)")
    add_shared(p, "--min-points-in-box", type=int, default=10, metavar="N",
                  help="points of a detection inside a box to hit it (default 10)")
    add_shared(p, "--workers", type=int, default=None, metavar="N",
                  help="run the tasks in N local processes (default: a pool sized to the machine; 1: here)")
    add_shared(p, "--scheduler", default=None, metavar="ADDRESS",
                  help="run the tasks on an existing dask.distributed cluster (its workers see the same files)")
    add_reflectance_options(p)
    add_input_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    import sys

    from mtls.errors import UsageError
    from mtls.pipeline.inputs import expand_inputs, match_truth
    from mtls.pipeline.sweep import plan_combinations, run_sweep

    if args.seed is not None and args.random is None:
        raise UsageError("--seed is the seed of --random N; give --random too")
    grid, combos = plan_combinations(args.grid, args.param, config=args.config, split=args.split,
                                     fp_filter=False if args.no_fp_filter else None, random=args.random,
                                     seed=args.seed)
    inputs = expand_inputs(args.inputs, recursive=args.recursive)
    truths = match_truth(inputs, args.truth)
    bar = _bar(len(combos) * len(inputs), quiet=args.quiet > 0)
    try:
        result = run_sweep(inputs, truths, combos, out_dir=args.out, grid=grid, workers=args.workers,
                           scheduler=args.scheduler, reflectance=reflectance_options(args),
                           min_points_in_box=args.min_points_in_box, assignment=args.assignment,
                           progress=bar.update if bar else None)
    finally:
        if bar:
            bar.close()
    html = Path(args.out) / "report.html"  # written with the set
    if result.best is not None:
        b = result.pooled[result.best.index]
        print(f"best of {len(combos)} combination(s) on {len(inputs)} input(s): {result.best.label()}: F1 "
              f"{b['f1']:.3f} (precision {b['precision']:.3f}, recall {b['recall']:.3f}); {args.out}/best.toml")
    print(f"report: {html}", flush=True)
    if result.failed:
        for err in sorted({r["error"] for r in result.failed})[:5]:
            print(f"mtls: error: {err}", file=sys.stderr)
        n = len({r["combination"] for r in result.failed})
        print(f"mtls: error: {n} of {len(combos)} combination(s) failed on some input (marked in results.csv and "
              f"the report)", file=sys.stderr)
        return 2 if len(inputs) == 1 and len(result.failed) == len(result.rows) else 1
    return 0


class _Bar:
    """A tqdm bar over the sweep's runs (combinations x inputs), on a terminal only."""

    def __init__(self, total: int) -> None:
        import sys

        from tqdm import tqdm

        self._bar = tqdm(total=total, desc="sweep", unit="run", file=sys.stderr)

    def update(self, done: int, total: int) -> None:
        self._bar.update(done - self._bar.n)

    def close(self) -> None:
        self._bar.close()


def _bar(total: int, *, quiet: bool) -> _Bar | None:
    import sys

    return None if quiet or not sys.stderr.isatty() else _Bar(total)
