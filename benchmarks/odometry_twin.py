"""The detector on the rocking twin, georeferenced with GNSS only and with LiDAR odometry (issue 16, item 3).

Simulates the ``rocking`` preset (the paper's experiment on rough ground: roll and pitch 0.5°, a 0.2° yaw
wobble at 0.7 Hz, both sides, the paper's RTK error) and the smooth ``paper`` twin, georeferences each
side with and without ``odometry="icp"``, and prints the RMS georeferencing error against the truth and
S+M2+FPr (Table A1) scored against the boxes a labeller would draw on that cloud (as ``mtls simulate
--check``) and against the true apple boxes (which also count where the fruit is, not only whether it
is found: the fix's bias and the rocking move the points out of them).
Run: ``python benchmarks/odometry_twin.py [--seed N] [--out DIR]`` (about 5 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from mtls.io import read
from mtls.io.boxes import read_boxes_csv
from mtls.pipeline.twincheck import detection_gates, georeference_twin
from mtls.sim.compare import georef_errors, label_boxes
from mtls.sim.config import preset
from mtls.sim.twin import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=None, help="folder for the twins (default: a temporary one)")
    args = ap.parse_args()
    root = Path(args.out or tempfile.mkdtemp(prefix="mtls_odometry_"))
    print(f"{'twin':<9} {'georef':<16} {'RMS error':>10}  labelled boxes: {'Success_L':>9} {'Success_ID':>10} {'F1':>6}"
          f"  true boxes: {'F1':>6}")
    for name in ("rocking", "paper"):
        cfg = preset(name)
        d = root / name
        simulate(cfg, args.seed, d)
        truth = read(d / "truth.las")
        boxes = read_boxes_csv(d / "truth_boxes.csv")
        meta = json.loads((d / "twin.json").read_text())
        for label, odometry in (("GNSS only", None), ("GNSS + odometry", "icp")):
            cloud, _ = georeference_twin(d, odometry=odometry, suffix="" if odometry is None else "_icp")
            err = georef_errors(cloud, truth)["rms_3d_m"]
            s = detection_gates(cloud, label_boxes(cloud, truth), meta, cfg.scene.tree_spacing_m)["S+M2+FPr"]
            f1_true = detection_gates(cloud, boxes, meta, cfg.scene.tree_spacing_m)["S+M2+FPr"]["f1"]
            print(f"{name:<9} {label:<16} {err * 100:>8.2f} cm  {'':16}{s['success_l']:>9.3f} {s['success_id']:>10.3f} "
                  f"{s['f1']:>6.3f}  {'':12}{f1_true:>6.3f}")


if __name__ == "__main__":
    main()
