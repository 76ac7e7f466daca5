"""``mtls train CLOUD... --truth BOXES... -o MODEL``: calibrate the detector from labelled trees."""

from __future__ import annotations

import argparse

HELP = "learn a fruit-point classifier, a false-positive model, a splitter and a merge model from labelled clouds"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("train", help=HELP, description=__doc__)
    p.add_argument("clouds", nargs="+", metavar="CLOUD", help="one labelled cloud per tree (two or more)")
    p.add_argument("--truth", nargs="+", required=True, metavar="BOXES", help="boxes CSV per cloud, same order")
    p.add_argument("-o", "--out", required=True, metavar="MODEL", help="model file to write")
    p.add_argument("--config", default=None, help="TOML with a [detect] table: the base parameters")
    p.add_argument("--seed", type=int, default=0)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mtls.cluster.learn import save_model, train
    from mtls.io import read
    from mtls.io.boxes import read_boxes_csv, read_lfuji_boxes
    from mtls.params import DetectionParams, detection_params_from_toml

    if len(args.truth) != len(args.clouds):
        raise ValueError(f"{len(args.clouds)} cloud(s) but {len(args.truth)} truth file(s): give one per cloud")
    base = detection_params_from_toml(args.config) if args.config else DetectionParams()
    clouds = [read(c) for c in args.clouds]
    truths = [read_lfuji_boxes(t) if Path(t).is_dir() else read_boxes_csv(t) for t in args.truth]
    model = train(clouds, truths, base=base, seed=args.seed, names=[Path(c).name for c in args.clouds])
    save_model(model, args.out)
    p = model.params
    print(f"wrote {args.out}: fruit-point probability >= {model.point_threshold:g} (candidates R >= "
          f"{p.reflectance_min_pct:g} %), SOR alpha {p.sor_alpha:g}, eps {p.dbscan_eps_m:g} m, minPts "
          f"{p.dbscan_min_points}; cross-validated F1 {model.training['cross_validated_f1']:.3f}")
    return 0
