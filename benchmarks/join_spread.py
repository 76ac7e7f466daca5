"""The join of the views of one fruit and the pass alignment on the twin: FDR_ID, Success_ID and F1 over seeds.

For each seed of the paper (or another) preset: simulate the twin, georeference its two sides, and align
them (``mtls.pipeline.georef.align_recordings``, as ``--align-passes``), keeping both (``georef_side_*``,
``aligned_side_*``) in ``--root`` (reused when there). On each variant (as the GNSS placed the sides, and
aligned) the three trees are scored (``mtls.pipeline.twincheck.twin_trees``: both sides, each with its
``point_source_id``, against the labeller's boxes) with

- ``paper``: S+M2+FPr, Table A1 (``join = "none"``), and ``paper+join``: the same with ``join = "passes"``;
- ``calibrated``: trained on trees 1-2 of ``--train-seed`` with ``join = "none"``, and ``calibrated+join``:
  trained there with the join on (the default of ``mtls train``), each on the same variant.

Prints one line per seed, variant and detector: the row's pooled Success_ID and FDR_ID (the three trees'
counts summed, Section 2.4), the row-mean F1 and the per-tree F1; ``--json`` writes every number after
each seed. One seed at a time, about 2-4 minutes each on 2 busy cores (the alignment is most of it).

    python benchmarks/join_spread.py --seeds 1 2 3 4 5 6 --root /tmp/twins --json join.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

VARIANTS = {"plain": "georef_side_*.las", "aligned": "aligned_side_*.las"}
DETECTORS = ("paper", "paper+join", "calibrated", "calibrated+join")


def build(name: str, seed: int, root: Path) -> Path:
    """The twin folder with both variants of its sides (built once)."""
    import mtls
    from mtls.io import read
    from mtls.pipeline.georef import align_recordings
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    out = root / f"{name}_{seed}"
    if (out / "aligned_side_2.las").is_file():
        return out
    if not (out / "twin.json").is_file():
        simulate(preset(name), seed, out)
    _, qcs = georeference_twin(out)
    sides = [read(out / f"georef_side_{k}.las") for k in (1, 2)]
    aligned, _ = align_recordings(sides, qcs)
    for k, c in enumerate(aligned, 1):
        mtls.write(c, out / f"aligned_side_{k}.las")
    return out


def scores(trees, detector: str, models: dict) -> dict:
    from mtls.calibrate.learn import detect_with_model
    from mtls.cluster.detect import detect
    from mtls.evaluate.metrics import evaluate_points
    from mtls.evaluate.sweep import pooled_scores
    from mtls.params import DetectionParams

    per = []
    for t, b in trees:
        if detector == "paper":
            lab = detect(t).labels
        elif detector == "paper+join":
            lab = detect(t, DetectionParams(join="passes")).labels
        else:
            lab = detect_with_model(t, models[detector])
        per.append(evaluate_points(t.xyz, lab, b).as_dict())
    row = pooled_scores(per)
    return {"success_id": row.success_id, "fdr_id": row.fdr_id, "success_l": row.success_l, "fdr_l": row.fdr_l,
            "f1_pooled": row.f1, "f1_trees": [p["f1"] for p in per],
            "f1_row_mean": float(np.mean([p["f1"] for p in per])),
            "n_detections": row.n_detections, "gt": row.gt}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--train-seed", type=int, default=1)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--detectors", nargs="+", default=list(DETECTORS), choices=list(DETECTORS))
    ap.add_argument("--root", type=Path, required=True, help="folder of the twins (kept, reused)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)

    from mtls.calibrate.learn import train
    from mtls.params import DetectionParams
    from mtls.pipeline.twincheck import twin_trees
    from mtls.sim.config import preset

    spacing = preset(args.preset).scene.tree_spacing_m
    report: dict = {"preset": args.preset, "train_seed": args.train_seed, "rows": {}}
    models: dict[str, dict] = {}
    for variant in args.variants:
        if any(d.startswith("calibrated") for d in args.detectors):
            t0 = time.perf_counter()
            tr = twin_trees(build(args.preset, args.train_seed, args.root), spacing, sides=VARIANTS[variant])[:2]
            models[variant] = {}
            for d, join in (("calibrated", "none"), ("calibrated+join", "passes")):
                if d in args.detectors:
                    models[variant][d] = train([t for t, _ in tr], [b for _, b in tr], base=DetectionParams(join=join))
            print(f"{variant}: trained on seed {args.train_seed} trees 1-2 in {time.perf_counter() - t0:.0f} s",
                  flush=True)
    for seed in args.seeds:
        folder = build(args.preset, seed, args.root)
        for variant in args.variants:
            trees = twin_trees(folder, spacing, sides=VARIANTS[variant])
            for d in args.detectors:
                s = scores(trees, d, models.get(variant, {}))
                report["rows"].setdefault(str(seed), {}).setdefault(variant, {})[d] = s
                print(f"seed {seed} {variant:<8} {d:<16} Success_ID {100 * s['success_id']:5.1f}  FDR_ID "
                      f"{100 * s['fdr_id']:5.1f}  F1 {s['f1_row_mean']:.3f} "
                      f"({' / '.join(f'{v:.3f}' for v in s['f1_trees'])})"
                      f"  {s['n_detections']} detections, {s['gt']} apples", flush=True)
        if args.json:
            args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
