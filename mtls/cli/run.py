"""``mtls run PIPELINE.toml [-o OUTDIR]``: raw recordings to results in one command (see mtls.pipeline.pipeline).

The stages (georef, detect, evaluate and the per-step table when truth is given, the report) take
the options of the commands they replace, in the TOML's ``[georef]``, ``[detect]`` and
``[evaluate]`` tables. Run again, a stage whose inputs and parameters did not change is not
redone, and says so (``--force`` redoes every stage).
"""

from __future__ import annotations

import argparse
import sys

from mtls.cli.options import add_shared

HELP = "run a pipeline TOML: georef -> detect -> evaluate -> report, each stage cached"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("run", help=HELP, description=__doc__)
    p.add_argument("pipeline", metavar="PIPELINE.toml",
                   help="the pipeline (examples/quickstart.toml, examples/demo.toml: their paths are relative to "
                        "their folder, so copy one into a twin's folder made by 'mtls simulate')")
    add_shared(p, "--out", default=None, metavar="OUTDIR", help="output folder (default: the TOML's 'out')")
    add_shared(p, "--force", action="store_true", help="redo every stage, current or not")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.cli.status import StageStatus
    from mtls.pipeline.files import stage_reporter
    from mtls.pipeline.pipeline import load_pipeline

    pipe = load_pipeline(args.pipeline, out=args.out)

    def stage(msg: str) -> None:  # each stage's start and cache verdict as a line, the steps on the status line
        if args.quiet == 0:
            print(msg, file=sys.stderr, flush=True)

    with StageStatus("run", quiet=args.quiet > 0) as status, stage_reporter(status):
        res = pipe.run(force=args.force, progress=stage, status=status)
    if args.quiet == 0:
        summary = f"wrote {res.report} and {res.report_html}: {res.detections} detections"
        if res.scores is not None:
            s = res.scores
            summary += (f"; F1 {s['f1']:.3f}, Success_L {100 * s['success_l']:.1f} %, "
                        f"Success_ID {100 * s['success_id']:.1f} %")
        print(summary)
    return 0
