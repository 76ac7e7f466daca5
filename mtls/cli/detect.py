"""``mtls detect INPUT... -o OUTDIR``: the apple detector on each input, four outputs per input."""

from __future__ import annotations

import argparse
import logging

from mtls.cli.options import add_reflectance_options, read_cloud, run_inputs

HELP = "detect fruit in point clouds (Gené-Mola et al. 2019)"
log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("detect", help=HELP, description=__doc__)
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="clouds with a reflectance column in %% (UTM metres)")
    p.add_argument("-o", "--out", required=True, metavar="OUTDIR",
                   help="output folder (created): <stem>.detections.csv/.geojson, .labels.las, .run.json per input")
    p.add_argument("--config", metavar="TOML", help="TOML file whose [detect] table overrides Table A1")
    p.add_argument("--split", choices=("none", "m1", "m2", "m3"), default="m2",
                   help="cluster splitting: none, M1 Gaussian projections, M2 decision tree, M3 both (default m2)")
    p.add_argument("--no-fp-filter", action="store_true", help="skip the false-positive filter")
    p.add_argument("--model", default=None, metavar="MODEL",
                   help="a calibrated detector from mtls train (a .skops file; replaces --split and --config)")
    p.add_argument("--sphere-fit", action="store_true",
                   help="add a RANSAC sphere fit per fruit (centre and diameter, m)")
    add_reflectance_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.cluster.files import detect_file
    from mtls.params import DetectionParams, detection_params_from_toml

    params = detection_params_from_toml(args.config) if args.config else DetectionParams()
    model = None
    if args.model:
        from mtls.cluster.learn import load_model

        model = load_model(args.model)

    def one(path: str) -> None:
        out = detect_file(path, args.out, params, split=args.split, fp_filter=not args.no_fp_filter, model=model,
                          sphere_fit=args.sphere_fit, cloud=read_cloud(path, args))
        log.info("%s -> %s", path, out["csv"])

    return run_inputs(args.inputs, one, desc="detect", quiet=args.quiet > 0)
