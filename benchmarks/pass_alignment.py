"""Pass-to-pass alignment on the paper twin: the offset between the two sides before and after, seeds 1-5.

For each seed the paper preset is simulated (into ``bench_out/align/paper_<seed>``, reused when there), its two
sides georeferenced one by one (``mtls.pipeline.twincheck.georeference_twin``), and the offset between them
measured from the twin's truth on the surface points both saw (:func:`mtls.sim.compare.between_pass_offset`):
the mean offset (its length), and the same over the points more than 0.1 m above the ground (the canopy). Then
the second side is aligned onto the first (:func:`mtls.georef.align.align_passes`, the defaults, bounded by the
tracks' stated GST σ) and measured again. ``--perfect`` adds the twin with perfect positions (GNSS σ 0: no
between-pass error), which the alignment must not make worse.

Targets (issue 25): from about 1.4 cm to at most 0.4 cm on every seed; the perfect twin not made worse.

``--method spheres`` registers on the fruit both sides see instead (:mod:`mtls.georef.spheres`), ``--across``
corrects across the row too.

Run: ``python benchmarks/pass_alignment.py [--seeds 1 2 3 4 5] [--perfect | --perfect-only] [--method spheres]
[--across]`` (about 2 minutes a seed on 2 cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def measure(folder: Path, params: Any = None) -> dict:
    from mtls.georef.align import align_passes
    from mtls.io import read
    from mtls.pipeline.georef import _sigmas
    from mtls.sim.compare import between_pass_offset

    truth = read(folder / "truth.las")
    sides = [read(folder / f"georef_side_{k}.las") for k in (1, 2)]
    qcs = [json.loads((folder / f"georef_side_{k}.qc.json").read_text())["qc"] for k in (1, 2)]
    before = between_pass_offset(sides[0], sides[1], truth)
    t = time.perf_counter()
    aligned, report = align_passes(sides, sigmas_m=_sigmas(qcs), params=params)
    took = time.perf_counter() - t
    after = between_pass_offset(aligned[0], aligned[1], truth)
    p = report["passes"][0]
    return {"before_cm": before["offset_norm_m"] * 100, "after_cm": after["offset_norm_m"] * 100,
            "before_canopy_cm": before["offset_above_ground_norm_m"] * 100,
            "after_canopy_cm": after["offset_above_ground_norm_m"] * 100, "applied": p["applied"],
            "reason": p["reason"], "align_s": took, "fruit_pairs": p.get("fruit_pairs")}


def twin(seed: int, perfect: bool) -> Path:
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    folder = ROOT / "bench_out" / "align" / f"paper{'_perfect' if perfect else ''}_{seed}"
    if not (folder / "georef_side_2.las").is_file():
        cfg = preset("paper")
        if perfect:
            cfg = dataclasses.replace(cfg, gnss=dataclasses.replace(cfg.gnss, sigma_h_m=0.0, sigma_v_m=0.0))
        simulate(cfg, seed, folder)
        georeference_twin(folder)
    return folder


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--perfect", action="store_true", help="also the twin with perfect positions")
    ap.add_argument("--perfect-only", action="store_true", help="only the twin with perfect positions")
    ap.add_argument("--method", choices=("icp", "spheres"), default="icp", help="AlignParams.method")
    ap.add_argument("--across", action="store_true", help="AlignParams(correct_across_row=True)")
    args = ap.parse_args()
    from mtls.georef.align import AlignParams

    params = AlignParams(method=args.method, correct_across_row=args.across)
    rows = []
    for perfect in ([True] if args.perfect_only else [False, True] if args.perfect else [False]):
        for seed in args.seeds:
            r = measure(twin(seed, perfect), params)
            rows.append((perfect, seed, r))
            name = "perfect" if perfect else "paper"
            pairs = "" if r["fruit_pairs"] is None else f", {r['fruit_pairs']} fruit pairs"
            print(f"{name} seed {seed}: offset {r['before_cm']:.2f} -> {r['after_cm']:.2f} cm "
                  f"(canopy {r['before_canopy_cm']:.2f} -> {r['after_canopy_cm']:.2f}), "
                  f"{'aligned' if r['applied'] else 'not aligned: ' + str(r['reason'])}"
                  f"{pairs}, {r['align_s']:.0f} s",
                  flush=True)
    for perfect in sorted({p for p, _, _ in rows}):
        sel = [r for p, _, r in rows if p == perfect]
        b, a = np.array([r["before_cm"] for r in sel]), np.array([r["after_cm"] for r in sel])
        bc, ac = np.array([r["before_canopy_cm"] for r in sel]), np.array([r["after_canopy_cm"] for r in sel])
        print(f"{'perfect' if perfect else 'paper'}: mean {b.mean():.2f} -> {a.mean():.2f} cm, worst after "
              f"{a.max():.2f} cm (target {'not worse' if perfect else '<= 0.40'}); canopy {bc.mean():.2f} -> "
              f"{ac.mean():.2f} cm")


if __name__ == "__main__":
    main()
