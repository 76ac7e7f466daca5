"""``mtls detect INPUT... -o OUTDIR``: the apple detector on each input, four outputs per input.

Inputs are files, folders (``--recursive`` for subfolders) and glob patterns. An input whose four
outputs exist and whose run.json records the same input SHA-256, parameters (or model file) and
mtls version is skipped (``--force`` redoes it). At the end a table gives each input's status,
seconds, detections and error, also written as OUTDIR/batch.json; each failure's traceback is in
OUTDIR/failed/<stem>.log.
"""

from __future__ import annotations

import argparse
import logging

from mtls.cli.options import (
    add_batch_options,
    add_input_options,
    add_reflectance_options,
    add_shared,
    progress,
    reflectance_options,
    report_batch,
)
from mtls.enums import LabelsForm, SplitMethod

HELP = "detect fruit in point clouds (Gené-Mola et al. 2019)"
log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("detect", help=HELP, description=__doc__)
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="clouds with a reflectance column in %% (UTM metres): files, folders or glob patterns")
    add_shared(p, "--out", required=True, metavar="OUTDIR",
                  help="output folder (created): <stem>.detections.csv/.geojson, .labels.las, .run.json per input")
    add_shared(p, "--config", metavar="TOML",
                  help="TOML file whose [detect] table overrides Table A1 and may set split and fp_filter, the "
                       "defaults of --split and --no-fp-filter (also accepted at the top level, as a sweep's "
                       "best.toml writes them)")
    add_shared(p, "--split", choices=SplitMethod.choices(), default=None,
                  help="cluster splitting: none, M1 Gaussian projections, M2 decision tree, M3 both (default: "
                       "--config's split, else m2)")
    add_shared(p, "--no-fp-filter", action="store_true", help="skip the false-positive filter")
    add_shared(p, "--model", default=None, metavar="MODEL",
                  help="a calibrated detector from mtls train (a .skops file; replaces --split and --config)")
    add_shared(p, "--labels", metavar="FORM", choices=LabelsForm.choices(), default=LabelsForm.CANDIDATES.value,
               help="what <stem>.labels.las holds: candidates (default), the points past the reflectance threshold "
                    "with their source_index into the input and its SHA-256, as large as the answer (the commands "
                    "that read labels read the input for the other points where they need them; mtls labels "
                    "expand rebuilds the full copy); all, every input point and column, a second copy of the cloud")
    p.add_argument("--sphere-fit", action="store_true",
                   help="add a RANSAC sphere fit per fruit (centre and diameter, m)")
    p.add_argument("--tile-m", type=float, default=None, metavar="L",
                   help="cut each cloud along the row into tiles of L m (LAS/LAZ read in chunks, never whole): "
                        "the same outputs as an untiled run, in bounded memory")
    p.add_argument("--memory-gb", type=float, default=None, metavar="GB",
                   help="tile by itself (10 m tiles) when an untiled run's estimated memory exceeds this "
                        "(default 60 %% of RAM; the estimate is logged)")
    p.add_argument("--chunk-points", type=int, default=None, metavar="N",
                   help="points per chunk when a tiled run reads LAS/LAZ (default: from the memory budget)")
    add_reflectance_options(p)
    add_input_options(p)
    add_batch_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from functools import partial

    from mtls.pipeline.batch import run_batch
    from mtls.pipeline.detect import DetectJob, detect_settings
    from mtls.pipeline.inputs import expand_inputs

    params, split, fp_filter = detect_settings(args.config, split=args.split,
                                               fp_filter=False if args.no_fp_filter else None)
    job = DetectJob(out_dir=str(args.out), params=params, split=split, fp_filter=fp_filter,  # checks every value
                    model_path=args.model, sphere_fit=args.sphere_fit, reflectance=reflectance_options(args),
                    tile_m=args.tile_m, memory_gb=args.memory_gb, chunk_points=args.chunk_points,
                    labels=args.labels)
    if args.model:
        from mtls.calibrate.learn import load_model

        load_model(args.model)  # a bad model file is a usage error before any input runs
    inputs = expand_inputs(args.inputs, recursive=args.recursive)
    from mtls.cli.status import StageStatus
    from mtls.pipeline.files import stage_reporter

    if len(inputs) == 1 and not args.scheduler:  # one input runs here: its stages on the status line
        with StageStatus("detect", quiet=args.quiet > 0) as status, stage_reporter(status):
            report = run_batch(inputs, job, out_dir=args.out, workers=1, force=args.force)
    else:
        report = run_batch(inputs, job, out_dir=args.out, workers=args.workers, scheduler=args.scheduler,
                           force=args.force, progress=partial(progress, desc="detect", quiet=args.quiet > 0))
    return report_batch(report, args.out, quiet=args.quiet > 0)
