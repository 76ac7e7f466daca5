"""Per-tree counts with and without the join of the views of one fruit: zero-intercept slope and R² against the truth.

The row of ``tests/sim/test_orchard_trees.py`` (the tiny preset, 12 trees of 30 ± 12 apples, 1 m apart, both
sides, seed 11): simulated and georeferenced into ``--root`` once, each side with its ``point_source_id``; the
trees found in the cloud (``mtls.orchard.trees.find_trees``) and matched to the twin's trunks; S+M2+FPr with
``join = "none"`` and ``"passes"``, on the sides as the GNSS placed them and (``--aligned``) registered onto the
first (``mtls.pipeline.georef.align_recordings``); prints the counts per tree and
``mtls.orchard.tally.count_regression`` of each. About a minute, plus the twin (a minute) once.

    python benchmarks/join_counts.py --root /tmp/twins --aligned
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, required=True, help="folder of the twin (kept, reused)")
    ap.add_argument("--aligned", action="store_true", help="also with both sides aligned")
    args = ap.parse_args(argv)

    import mtls.io as mio
    from mtls.cluster.detect import detect
    from mtls.orchard.tally import count_regression
    from mtls.orchard.trees import find_trees
    from mtls.params import DetectionParams
    from mtls.pipeline.georef import align_recordings
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    d = args.root / "varied_row"
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, n_trees=12, tree_spacing_m=1.0,
                                                             apples_per_tree=30, apples_per_tree_sd=12),
                              motion=dataclasses.replace(cfg.motion, sides=2))
    if not (d / "twin.json").is_file():
        simulate(cfg, 11, d)
    if not (d / "georef_side_2.las").is_file():
        georeference_twin(d)
    sides = [mio.read(d / f"georef_side_{k}.las") for k in (1, 2)]
    variants = {"as placed": sides}
    if args.aligned:
        variants["aligned"] = align_recordings(sides, [{}, {}])[0]
    meta = json.loads((d / "twin.json").read_text())
    rot, trans = np.array(meta["local_to_utm"]["rotation"]), np.array(meta["local_to_utm"]["translation"])
    trunks = np.array([rot @ [x, 0.0, 0.0] + trans for x in meta["tree_x_local_m"]])[:, :2]
    apples = np.genfromtxt(d / "truth_apples.csv", delimiter=",", names=True)
    true = np.bincount(apples["tree"].astype(int), minlength=len(trunks))
    for name, ss in variants.items():
        cloud = mio.PointCloud.concatenate([s.with_columns(point_source_id=np.full(s.n_points, k, np.uint16))
                                            for k, s in enumerate(ss, start=1)])
        rows = find_trees(cloud.xyz)
        match = np.linalg.norm(rows.trunk_xy[:, None] - trunks[None], axis=2).argmin(axis=1)
        for join in ("none", "passes"):
            det = detect(cloud, DetectionParams(join=join)).detections
            tree = rows.tree_of(det.centroid)
            counts = np.zeros(len(trunks), np.int64)
            np.add.at(counts, match[tree[tree >= 0]], 1)
            slope, r2 = count_regression(true, counts)
            print(f"{name}, join {join}: true {true.tolist()}, LiDAR {counts.tolist()}: slope {slope:.3f}, "
                  f"R² {r2:.3f} ({len(det)} detections)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
