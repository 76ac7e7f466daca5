"""The twin's error profile (issue 25, item 3): the cause of each false positive and each missed apple of S+M2+FPr.

For each seed a paper twin is simulated (``--perfect``: the GNSS with σ 0, no position error at all; a
``--scene`` / ``--scanner`` override as JSON makes a variant) into ``--root`` (kept, reused), both sides
georeferenced, and each of its three trees scored as the README's spread tables score them
(:func:`mtls.pipeline.twincheck.twin_trees`: both sides with their ``point_source_id``, the labeller's boxes).
Every point is matched to its true return (:func:`mtls.sim.compare.match_to_truth`): which apple (or leaf,
wood, ground), which pass, the incidence on the fruit. :func:`mtls.sim.errorprofile.classify_errors` then gives
each identification false positive and each missed apple of S+M2+FPr (Table A1) its cause.

Printed per seed (three trees pooled) beside the paper's real scans (Tables 2 and 3, tree 3 and trees 1-3):
the scores, FP_ID by cause, the missed apples by cause, and the figures that tell the twin from the real
scans: the share of the apples on the trees that can be labelled (GT_labels / GT_field: 96 % in the paper),
the multi-detections after segmentation alone (S: ΣN_m = 0 on tree 3) and after S+M2+FPr (4, 2 and 0), the
share of the apples' returns past R_th (Table 1's N(44.3, 16.8): 17.5 % above 60 %), and how many labelled
apples are seen by both passes (returns, and a cluster's worth of bright points, from each side).

    python benchmarks/twin_error_profile.py --seeds 1 --perfect --root /tmp/twins --json profile.json
    python benchmarks/twin_error_profile.py --seeds 1 --perfect --scene '{"leaf_area_density_m2_m3": 8.6}'

About 3 minutes a new twin on 2 busy cores, then 1 minute a seed.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

#: Gené-Mola et al. (2019): Table 3 (trees 1-3: GT_field, GT_labels, FP_L, FP_ID -> ΣN_m) and Table 2 (tree 3, S)
PAPER = {"gt_field": (139, 145, 139), "gt_labels": (133, 138, 136), "fp_l": (12, 13, 13), "fp_id": (16, 15, 13),
         "tp_id": (110, 109, 112), "tp_l": (116, 118, 119), "s_tree3": {"tp_l": 119, "tp_id": 100, "fp_l": 16,
                                                                        "fp_id": 16}}


def twin_config(perfect: bool, overrides: dict):
    from mtls.sim.config import preset

    cfg = preset("paper")
    if perfect:
        cfg = dataclasses.replace(cfg, gnss=dataclasses.replace(cfg.gnss, sigma_h_m=0.0, sigma_v_m=0.0))
    for table, values in overrides.items():
        cfg = dataclasses.replace(cfg, **{table: dataclasses.replace(getattr(cfg, table), **values)})
    return cfg


def build(seed: int, perfect: bool, overrides: dict, root: Path) -> Path:
    """The twin folder, simulated and georeferenced once (named by its settings)."""
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.twin import simulate

    tag = hashlib.sha256(json.dumps(overrides, sort_keys=True).encode()).hexdigest()[:8] if overrides else "default"
    out = root / f"paper_{'perfect' if perfect else 'gnss'}_{tag}_{seed}"
    if not (out / "twin.json").is_file():
        simulate(twin_config(perfect, overrides), seed, out)
    if not (out / "georef_side_2.las").is_file():
        georeference_twin(out)
    return out


def point_truth(cloud, truth, meta: dict, apples_local: dict[int, np.ndarray]) -> dict[str, np.ndarray]:
    """Per point of a georeferenced cloud: its true apple, class, pass and incidence on the fruit."""
    from mtls.io.velodyne import ELEVATION_DEG
    from mtls.pipeline.twincheck import local_frame
    from mtls.sim.compare import match_to_truth
    from mtls.sim.errorprofile import incidence_cosine

    idx, ok = match_to_truth(cloud, truth)
    j = np.maximum(idx, 0)
    aid = np.where(ok, truth["apple_id"][j], -1).astype(np.int64)
    cls = np.where(ok, truth["classification"][j], 0).astype(np.int64)
    side = np.asarray(cloud["point_source_id"], np.int64)
    cos = np.full(cloud.n_points, np.nan)
    a = np.flatnonzero(aid >= 0)
    if a.size:
        mo = meta["config"]["motion"]
        loc = local_frame(truth.xyz[j[a]], meta)
        centre = np.array([apples_local[int(k)] for k in aid[a]])
        y = np.where(side[a] == 1, -mo["row_distance_m"], mo["row_distance_m"])
        direction = np.where(side[a] == 1, 1.0, -1.0)
        elev = ELEVATION_DEG[truth["laser_id"][j[a]].astype(np.int64) % 16]
        cos[a] = incidence_cosine(loc, centre, elev, y, direction, mo["lidar_height_m"])
    return {"apple_id": aid, "point_class": cls, "pass_id": side, "cos_incidence": cos}


def rereflect(cloud, truth, meta: dict, pt: dict, apples_local: dict[int, np.ndarray], scanner: dict, seed: int):
    """The cloud with its apple returns' reflectance drawn again by the twin's model with ``scanner`` overrides.

    The scene, the rays and every other return stay as simulated: what ``mtls simulate`` writes with those
    settings, up to the random draws of the noise (which are the generator's, seeded here by ``seed``)."""
    from mtls.pipeline.twincheck import local_frame
    from mtls.sim.compare import match_to_truth
    from mtls.sim.config import ScannerConfig
    from mtls.sim.scanner import reflectance_model
    from mtls.sim.scene import CLASS_APPLE

    cfg = dataclasses.replace(ScannerConfig(**meta["config"]["scanner"]), **scanner)
    a = np.flatnonzero(pt["apple_id"] >= 0)
    idx, _ = match_to_truth(cloud, truth)
    q = local_frame(truth.xyz[idx[a]], meta)
    centre = np.array([apples_local[int(k)] for k in pt["apple_id"][a]])
    normals = (q - centre) / np.linalg.norm(q - centre, axis=1, keepdims=True)
    outward = np.zeros_like(normals)
    outward[:, 1] = np.where(centre[:, 1] >= 0, 1.0, -1.0)  # the scene's y: across the row
    refl = np.asarray(cloud["reflectance"], np.float32).copy()
    refl[a] = reflectance_model(np.full(a.size, CLASS_APPLE), pt["apple_id"][a], pt["cos_incidence"][a], cfg,
                                np.random.default_rng(seed), int(meta["seed"]), normals, outward)
    return cloud.with_columns(reflectance=refl)


def profile_folder(folder: Path, rescan: dict | None = None) -> dict:
    from mtls.cluster.detect import detect
    from mtls.evaluate.metrics import evaluate_points
    from mtls.io import read
    from mtls.params import DetectionParams
    from mtls.pipeline.twincheck import local_frame, reflectance_table, tree_region_mask, twin_meta, twin_trees
    from mtls.sim.errorprofile import classify_errors, detector_stages

    meta = twin_meta(folder)
    truth = read(folder / "truth.las")
    with (folder / "truth_apples.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    xyz = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows])
    loc = local_frame(xyz, meta)
    apples_local = {int(r["id"]): loc[k] for k, r in enumerate(rows)}
    gt_field = np.bincount([int(r["tree"]) for r in rows], minlength=len(meta["tree_x_local_m"]))
    params = DetectionParams()
    spacing = meta["config"]["scene"]["tree_spacing_m"]
    out: dict = {"trees": [], "table1": reflectance_table(truth, meta, spacing)}
    if rescan:  # Table 1 of the apples' returns drawn again (every return on the trees)
        tl = local_frame(truth.xyz, meta)
        on = tree_region_mask(tl, meta["tree_x_local_m"], spacing) & (truth["classification"] == 65)
        sub = truth[on].with_columns(point_source_id=truth["side"][on])
        pt = point_truth(sub, truth, meta, apples_local)
        r = np.asarray(rereflect(sub, truth, meta, pt, apples_local, rescan, 999)["reflectance"], np.float64)
        ref_m, ref_s = out["table1"]["apple"]["paper_mean"], out["table1"]["apple"]["paper_std"]
        out["table1"]["apple"].update(n=int(r.size), mean=float(r.mean()), std=float(r.std()),
                                      ok=bool(abs(r.mean() - ref_m) <= 2 and abs(r.std() - ref_s) <= 3))
    for k, (t, boxes) in enumerate(twin_trees(folder, meta["config"]["scene"]["tree_spacing_m"])):
        pt = point_truth(t, truth, meta, apples_local)
        if rescan:
            t = rereflect(t, truth, meta, pt, apples_local, rescan, 1000 * int(meta["seed"]) + k)
        res = detect(t)
        seg_only = detect(t, split="none", fp_filter=False)
        prof = classify_errors(t.xyz, boxes, **pt, **detector_stages(res, params))
        s = evaluate_points(t.xyz, res.labels, boxes).as_dict()
        s_seg = evaluate_points(t.xyz, seg_only.labels, boxes).as_dict()
        assert (prof.tp_id, prof.fp_id) == (s["tp_id"], s["fp_id"]), (prof.tp_id, prof.fp_id, s)
        fruit = pt["point_class"] == 65
        own_ids = [int(r["id"]) for r in rows if int(r["tree"]) == k]
        own = np.isin(pt["apple_id"], own_ids)
        both_ret = sum(all(v >= 5 for v in a["returns_per_pass"].values()) for a in prof.apples)
        both_bright = sum(all(v >= 16 for v in a["bright_per_pass"].values()) for a in prof.apples)
        out["trees"].append({
            "scores": s, "scores_s": s_seg, "fp": prof.fp_counts(), "missed": prof.miss_counts(),
            "gt_field": int(gt_field[k]), "gt_labels_own": int(np.isin(own_ids, boxes.ids).sum()),
            "points": int(t.n_points), "fruit_bright_share": float((t["reflectance"][fruit & own] > 60).mean()),
            "apples_both_returns": int(both_ret), "apples_both_bright": int(both_bright),
            "returns_per_apple_median": float(np.median([a["returns"] for a in prof.apples])),
            "false_positives": prof.false_positives, "missed_apples": prof.missed})
    return out


def summary(name: str, prof: dict) -> list[str]:
    """The seed's lines: twin against the paper's real scans (trees 1-3 of Table 3; S: tree 3 of Table 2)."""
    from mtls.evaluate.metrics import score_counts
    from mtls.evaluate.sweep import pooled_scores

    tr = prof["trees"]
    row = pooled_scores([t["scores"] for t in tr])
    seg = pooled_scores([t["scores_s"] for t in tr])
    gt = sum(t["scores"]["gt"] for t in tr)
    paper = score_counts(gt=sum(PAPER["gt_labels"]), tp_l=sum(PAPER["tp_l"]), fp_l=sum(PAPER["fp_l"]),
                         tp_id=sum(PAPER["tp_id"]), fp_id=sum(PAPER["fp_id"]))
    fp = {k: sum(t["fp"][k] for t in tr) for k in tr[0]["fp"]}
    ms = {k: sum(t["missed"][k] for t in tr) for k in tr[0]["missed"]}
    labelled = sum(t["gt_labels_own"] for t in tr)
    field_n = sum(t["gt_field"] for t in tr)
    both_ret = sum(t["apples_both_returns"] for t in tr)
    both_bright = sum(t["apples_both_bright"] for t in tr)
    bright = 100 * np.mean([t["fruit_bright_share"] for t in tr])
    rows = [
        ("S+M2+FPr Success_L / FDR_L %", f"{100 * row.success_l:.1f} / {100 * row.fdr_l:.1f}",
         f"{100 * paper.success_l:.1f} / {100 * paper.fdr_l:.1f}"),
        ("S+M2+FPr Success_ID / FDR_ID % / F1", f"{100 * row.success_id:.1f} / {100 * row.fdr_id:.1f} / {row.f1:.3f}",
         f"{100 * paper.success_id:.1f} / {100 * paper.fdr_id:.1f} / {paper.f1:.3f}"),
        ("GT_labels, detections", f"{gt}, {row.n_detections}", f"{paper.gt}, {paper.n_detections}"),
        ("FP_L, ΣN_m (S+M2+FPr)", f"{row.fp_l}, {row.multi_detections}",
         f"{sum(PAPER['fp_l'])}, {sum(PAPER['fp_id']) - sum(PAPER['fp_l'])}"),
        ("S alone: FP_L, ΣN_m per tree", f"{seg.fp_l / len(tr):.1f}, {seg.multi_detections / len(tr):.1f}",
         "16, 0 (tree 3)"),
        ("labelled / on the trees", f"{labelled} / {field_n} ({100 * labelled / max(field_n, 1):.1f} %)",
         (f"{sum(PAPER['gt_labels'])} / {sum(PAPER['gt_field'])} "
          f"({100 * sum(PAPER['gt_labels']) / sum(PAPER['gt_field']):.1f} %)")),
        ("points per tree", ", ".join(format(t["points"], ",") for t in tr), "438,260 / 460,847 / 526,136"),
        *((f"Table 1 {k}: mean ± sd %", f"{v['mean']:.1f} ± {v['std']:.1f}{'' if v['ok'] else ' (gate: NO)'}",
           f"{v['paper_mean']:.1f} ± {v['paper_std']:.1f}") for k, v in prof["table1"].items()),
        ("fruit returns past R_th 60 %", f"{bright:.1f} %", "17.5 % (Table 1's N(44.3, 16.8))"),
        ("labelled apples seen by both passes", f"{both_ret} (>= 5 returns each), {both_bright} (>= 16 bright each)",
         "not given"),
    ]
    lines = [f"{name}:  {'':<38} {'twin':<44} paper (real scans)"]
    lines += [f"  {a:<44} {b:<44} {c}" for a, b, c in rows]
    lines.append("  FP_ID by cause: " + ", ".join(f"{k} {v}" for k, v in fp.items() if v))
    lines.append(f"  missed ({gt - row.tp_id}) by cause: " + ", ".join(f"{k} {v}" for k, v in ms.items() if v))
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--perfect", action="store_true", help="the GNSS with σ 0 (perfect positions)")
    ap.add_argument("--scene", type=json.loads, default={}, help="SceneConfig overrides, JSON")
    ap.add_argument("--scanner", type=json.loads, default={}, help="ScannerConfig overrides, JSON")
    ap.add_argument("--rescan", type=json.loads, default={},
                    help="ScannerConfig overrides, JSON: draw the apples' reflectance of the built twin again with "
                         "them (same scene and rays; e.g. the paper-skin preset's, mtls.sim.config.PAPER_SKIN)")
    ap.add_argument("--root", type=Path, default=Path("bench_out/profile"))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    overrides = {k: v for k, v in (("scene", args.scene), ("scanner", args.scanner)) if v}
    report: dict = {"perfect": args.perfect, "overrides": overrides, "rescan": args.rescan, "seeds": {}}
    for seed in args.seeds:
        folder = build(seed, args.perfect, overrides, args.root)
        prof = profile_folder(folder, args.rescan or None)
        report["seeds"][str(seed)] = prof
        print("\n".join(summary(f"seed {seed}", prof)), flush=True)
        if args.json:
            args.json.write_text(json.dumps(report))
    print("\n".join(spread_table(report["seeds"])))
    return 0


def spread_table(seeds: dict[str, dict]) -> list[str]:
    """The README's spread line per seed (S+M2+FPr: the row's pooled Success_ID and FDR_ID, the row-mean F1, and
    ΣN_m), and their mean ± sd over the seeds."""
    from mtls.evaluate.sweep import pooled_scores

    lines, cols = ["seed | Success_ID % | FDR_ID % | F1 (row mean) | ΣN_m | FP_L"], []
    for seed, prof in seeds.items():
        row = pooled_scores([t["scores"] for t in prof["trees"]])
        f1 = float(np.mean([t["scores"]["f1"] for t in prof["trees"]]))
        cols.append((100 * row.success_id, 100 * row.fdr_id, f1, row.multi_detections, row.fp_l))
        lines.append(f"{seed} | {cols[-1][0]:.1f} | {cols[-1][1]:.1f} | {f1:.3f} | {row.multi_detections} | {row.fp_l}")
    if len(cols) > 1:
        a = np.array(cols, float)
        m, sd = a.mean(axis=0), a.std(axis=0, ddof=1)
        lines.append(f"mean ± sd | {m[0]:.1f} ± {sd[0]:.1f} | {m[1]:.1f} ± {sd[1]:.1f} | {m[2]:.3f} ± {sd[2]:.3f} | "
                     f"{m[3]:.1f} | {m[4]:.1f}")
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
