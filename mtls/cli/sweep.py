"""``mtls sweep CLOUD --truth BOXES -o DIR``: precision, recall, F1 against R_th (Fig. 7a), CSV and PNG."""

from __future__ import annotations

import argparse

from mtls.cli.options import add_reflectance_options, read_cloud

HELP = "sweep the reflectance threshold (before FP removal)"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("sweep", help=HELP, description=__doc__)
    p.add_argument("cloud", help="cloud with reflectance (%%)")
    p.add_argument("--truth", required=True, metavar="BOXES", help="boxes CSV or LFuji-air ground-truth folder")
    p.add_argument("-o", "--out", required=True, metavar="OUTDIR", help="output folder (created): sweep.csv, sweep.png")
    p.add_argument("--from", dest="start", type=float, default=40.0, metavar="PCT", help="first R_th, %% (default 40)")
    p.add_argument("--to", dest="stop", type=float, default=80.0, metavar="PCT", help="last R_th, %% (default 80)")
    p.add_argument("--step", type=float, default=2.5, metavar="PCT", help="R_th step, %% (default 2.5)")
    p.add_argument("--split", choices=("none", "m1", "m2", "m3"), default="m2", help="cluster splitting (default m2)")
    p.add_argument("--config", default=None, metavar="TOML", help="TOML with a [detect] table for the other parameters")
    add_reflectance_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from mtls.evaluate.sweep import threshold_sweep
    from mtls.io.boxes import read_boxes_csv, read_lfuji_boxes
    from mtls.params import DetectionParams, detection_params_from_toml
    from mtls.pipeline.figures import plot_sweep, write_sweep_csv

    params = detection_params_from_toml(args.config) if args.config else DetectionParams()
    truth = read_lfuji_boxes(args.truth) if Path(args.truth).is_dir() else read_boxes_csv(args.truth)
    ths = np.arange(args.start, args.stop + 1e-9, args.step)
    rows = threshold_sweep(read_cloud(args.cloud, args), truth, ths, params=params, split=args.split)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_sweep_csv(rows, out / "sweep.csv")
    plot_sweep(rows, out / "sweep.png")
    best = max(rows, key=lambda r: r["f1"])
    print(f"best R_th {best['reflectance_min_pct']:g} %: F1 {best['f1']:.3f} (precision {best['precision']:.3f}, "
          f"recall {best['recall']:.3f})")
    return 0
