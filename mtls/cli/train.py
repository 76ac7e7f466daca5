"""``mtls train CLOUD... --truth BOXES... -o MODEL``: calibrate the detector from labelled trees.

The model file is a skops archive that loads without running code (``model.skops``).
``mtls train --convert OLD.pkl -o NEW.skops`` converts a model file of mtls 0.1's pickle format;
it unpickles OLD, which runs any code in it: convert only files you made yourself.
"""

from __future__ import annotations

import argparse

from mtls.cli.options import add_reflectance_options, add_shared, reflectance_options
from mtls.errors import UsageError

HELP = "learn a fruit-point classifier, a false-positive model, a splitter and a merge model from labelled clouds"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("train", help=HELP, description=__doc__)
    p.add_argument("clouds", nargs="*", metavar="CLOUD", help="one labelled cloud per tree (two or more)")
    add_shared(p, "--truth", nargs="+", metavar="BOXES", help="boxes CSV (or LFuji-air folder) per cloud, same order")
    add_shared(p, "--out", required=True, metavar="FILE", help="model file to write (a file, e.g. model.skops)")
    p.add_argument("--convert", metavar="OLD", default=None,
                   help="convert OLD, a pickle model of mtls 0.1, to the current format instead of training "
                        "(unpickling runs its code: only for files you made yourself)")
    add_shared(p, "--config", default=None, metavar="TOML",
               help="TOML with a [detect] table: the base parameters (the join of the views of one fruit on, "
                    "unless it sets join = 'none')")
    add_shared(p, "--seed", type=int, default=0, help="seed of every model (default 0)")
    add_reflectance_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.params import DetectionParams, detection_params_from_toml
    from mtls.pipeline.train import train_files

    if args.convert:
        from mtls.calibrate.learn import convert_legacy_model

        if args.clouds or args.truth:
            raise UsageError("--convert takes no clouds and no --truth")
        convert_legacy_model(args.convert, args.out)
        print(f"wrote {args.out} from {args.convert}")
        return 0
    if not args.clouds or not args.truth:
        raise UsageError("give the labelled clouds and --truth (one boxes file per cloud), or --convert OLD")
    base = None  # the calibrated detector's defaults (mtls.calibrate.learn.CALIBRATED_DEFAULTS: the join on)
    if args.config:
        from mtls.calibrate.learn import CALIBRATED_DEFAULTS
        from mtls.params import load_toml, params_from_mapping

        base = detection_params_from_toml(args.config)  # checks the file and its [detect] table
        table = load_toml(args.config)["detect"]
        base = params_from_mapping(DetectionParams, {**CALIBRATED_DEFAULTS, **table}, path=args.config,
                                   table="detect")
    from mtls.cli.status import StageStatus

    with StageStatus("train", quiet=args.quiet > 0) as status:
        model = train_files(args.clouds, args.truth, args.out, base=base, seed=args.seed,
                            reflectance=reflectance_options(args), progress=status)
    p = model.params
    print(f"wrote {args.out}: fruit-point probability >= {model.point_threshold:g} (candidates R >= "
          f"{p.reflectance_min_pct:g} %), SOR alpha {p.sor_alpha:g}, eps {p.dbscan_eps_m:g} m, minPts "
          f"{p.dbscan_min_points}; cross-validated F1 {model.training['cross_validated_f1']:.3f}")
    return 0
