"""F1 of the paper detector and the calibrated detector over twin seeds: the spread the tests' bounds rest on.

For each orchard preset: simulate and georeference the twin of ``--train-seed``, train the calibrated
detector on its first two trees (the paper's protocol), then score every tree of the twins of
``--seeds`` with S+M2+FPr (Table A1), with the calibrated detector, and with two broken calibrated
detectors (splitter off: every cluster one fruit; FP model off: every cluster kept), which the
tests' bounds must reject. Prints one line per seed and a summary; ``--json`` writes every number.

    python benchmarks/quality_spread.py --orchard paper dense --seeds 2 3 4 5 6 --json spread.json

Takes about a minute per seed and orchard on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def twin(name: str, seed: int, root: Path) -> Path:
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    out = root / f"{name}_{seed}"
    simulate(preset(name), seed, out)
    georeference_twin(out)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--orchard", nargs="+", default=["paper", "dense"], help="twin presets")
    ap.add_argument("--train-seed", type=int, default=1, help="seed of the twin the model is trained on")
    ap.add_argument("--seeds", type=int, nargs="+", default=[2, 3, 4, 5, 6], help="seeds of the test twins")
    ap.add_argument("--json", type=Path, help="write every number here")
    args = ap.parse_args(argv)

    from mtls.calibrate.learn import train
    from mtls.pipeline.twincheck import ABLATIONS, ablation_scores, calibration_gate, twin_trees
    from mtls.provenance import software_versions
    from mtls.sim.config import preset

    report: dict = {"software": software_versions(), "train_seed": args.train_seed, "orchards": {}}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for name in args.orchard:
            spacing = preset(name).scene.tree_spacing_m
            t0 = time.perf_counter()
            train_trees = twin_trees(twin(name, args.train_seed, root), spacing)[:2]
            model = train([t for t, _ in train_trees], [b for _, b in train_trees])
            print(f"{name}: trained on seed {args.train_seed} trees 1-2 in {time.perf_counter() - t0:.0f} s",
                  flush=True)
            seeds = {}
            for seed in args.seeds:
                folder = twin(name, seed, root)
                s, _ = ablation_scores(twin_trees(folder, spacing), model)
                seeds[seed] = {k: {m: v.tolist() for m, v in r.items()} for k, r in s.items()}
                f1 = {k: s[k]["f1"] for k in ABLATIONS}
                print(f"  seed {seed}: S+M2+FPr {' '.join(f'{v:.3f}' for v in f1['paper'])} (mean "
                      f"{f1['paper'].mean():.3f})  calibrated {' '.join(f'{v:.3f}' for v in f1['calibrated'])} "
                      f"(mean {f1['calibrated'].mean():.3f})  splitter off {f1['no_split'].mean():.3f}  "
                      f"FP model off {f1['no_fp'].mean():.3f}; precision paper {s['paper']['precision'].mean():.3f} "
                      f"calibrated {s['calibrated']['precision'].mean():.3f} FP off "
                      f"{s['no_fp']['precision'].mean():.3f}; gate: "
                      + ", ".join(f"{k} {'pass' if calibration_gate(s['paper'], s[k]) else 'fail'}"
                                  for k in ABLATIONS[1:]), flush=True)
            summary = {}
            for key in ABLATIONS:
                per_tree = np.array([seeds[s][key]["f1"] for s in args.seeds])
                means = per_tree.mean(axis=1)
                summary[key] = {"tree_min": float(per_tree.min()), "tree_max": float(per_tree.max()),
                                "row_mean_min": float(means.min()), "row_mean_max": float(means.max()),
                                "row_mean_mean": float(means.mean()), "row_mean_std": float(means.std(ddof=1))}
            gain = np.array([np.mean(seeds[s]["calibrated"]["f1"]) - np.mean(seeds[s]["paper"]["f1"])
                             for s in args.seeds])
            summary["gain"] = {"min": float(gain.min()), "max": float(gain.max()), "mean": float(gain.mean())}
            report["orchards"][name] = {"seeds": seeds, "summary": summary}
            print(f"  {name} over seeds {args.seeds}:")
            for key in ABLATIONS:
                v = summary[key]
                print(f"    {key:<10} row mean {v['row_mean_min']:.3f}-{v['row_mean_max']:.3f} "
                      f"({v['row_mean_mean']:.3f} ± {v['row_mean_std']:.3f}), "
                      f"trees {v['tree_min']:.3f}-{v['tree_max']:.3f}")
            print(f"    gain of the calibrated row mean {gain.min():+.3f} to {gain.max():+.3f} "
                  f"(mean {gain.mean():+.3f})", flush=True)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
