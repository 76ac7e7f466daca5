"""Fidelity checks of the twin (``mtls simulate --check``): Table 1, Table 4 point counts, detector band.

Gates (issue text, from Gené-Mola et al. 2019):

- reflectance per class (truth cloud, trees only): leaves 29.2 ± 13.6 %, trunks and
  branches 29.1 ± 15.1 %, apples 44.3 ± 16.8 % (Table 1, means of trees 1-2); the twin's
  mean within 2 points and standard deviation within 3 points;
- points per tree after georeferencing and the 4 m range cut: 400k-550k (Table 4);
- the paper's pipeline (S+M2+FPr, Table A1) on the georeferenced twin, scored against the
  boxes a labeller would draw on that cloud (:func:`~mtls.sim.compare.label_boxes`, written
  as ``labelled_boxes.csv``): Success_L 80-95 %,
  Success_ID 72-90 %, F1 0.78-0.92, and segmentation alone (S) with a clearly lower
  Success_ID than S+M2.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import PointCloud
from mtls.errors import InputError
from mtls.io import read
from mtls.sim.config import TwinConfig
from mtls.sim.scene import CLASS_APPLE, CLASS_LEAF, CLASS_WOOD

__all__ = ["TABLE1", "CALIBRATION_GATE", "calibration_gate", "ABLATIONS", "ablation_scores", "local_frame",
           "tree_region_mask", "twin_trees", "reflectance_table", "georeference_twin", "points_per_tree",
           "detection_gates", "run_checks", "format_checks", "write_checks", "checks_pass", "twin_meta"]

#: class -> (mean %, std %): Table 1, averaged over trees 1 and 2
TABLE1 = {"leaf": (28.96, 13.73), "wood": (29.10, 15.12), "apple": (44.35, 16.80)}


#: what the calibrated detector must reach on every row (three trees) of an unseen twin, trained on two trees
#: of seed 1, against S+M2+FPr on the same trees. Measured by benchmarks/quality_spread.py over seeds 2-6 of the
#: paper and dense twins (10 rows, row means): F1 0.784-0.909, trees >= 0.712, F1 gain +0.050 to +0.117,
#: precision 0.859-0.947, recall gain +0.052 to +0.165; the bounds keep a margin below each. With the FP model
#: switched off, precision is 0.672-0.780; with the splitter off, recall falls by 0.168-0.274: both fail on all
#: ten rows.
CALIBRATION_GATE = {"row_mean_f1": 0.74, "tree_f1": 0.70, "gain_f1": 0.01, "precision": 0.82,
                    "recall_loss": 0.03}


def calibration_gate(paper: dict[str, Any], calibrated: dict[str, Any]) -> bool:
    """Whether a row meets :data:`CALIBRATION_GATE`.

    ``paper`` and ``calibrated`` map ``f1``, ``precision`` and ``recall`` to per-tree values (S+M2+FPr
    and the calibrated detector on the same trees).
    """
    g = CALIBRATION_GATE
    f1 = np.asarray(calibrated["f1"], np.float64)
    return bool(f1.mean() >= g["row_mean_f1"] and f1.min() >= g["tree_f1"]
                and f1.mean() - np.mean(paper["f1"]) >= g["gain_f1"]
                and np.mean(calibrated["precision"]) >= g["precision"]
                and np.mean(calibrated["recall"]) >= np.mean(paper["recall"]) - g["recall_loss"])


#: the detectors :func:`ablation_scores` compares: S+M2+FPr, the calibrated one, and it with a stage switched off
ABLATIONS = ("paper", "calibrated", "no_split", "no_fp")


def ablation_scores(trees: list[tuple[PointCloud, Any]], model: Any) -> tuple[dict[str, dict[str, np.ndarray]],
                                                                           list[np.ndarray]]:
    """Per-tree F1, precision and recall of each detector of :data:`ABLATIONS`, and the calibrated labels.

    ``trees`` as :func:`twin_trees` gives them; ``model`` a calibrated detector. The first result maps
    each detector to ``{"f1", "precision", "recall"}`` arrays, one value per tree (what
    :func:`calibration_gate` reads).
    """
    from mtls.calibrate.learn import ablate, detect_with_models
    from mtls.cluster.detect import detect
    from mtls.evaluate.metrics import evaluate_points

    rows: dict[str, dict[str, list[float]]] = {k: {"f1": [], "precision": [], "recall": []} for k in ABLATIONS}
    labels = []
    for t, b in trees:
        calibrated = detect_with_models(t, [model, ablate(model, "split"), ablate(model, "fp")])
        runs = {"paper": detect(t).labels, **dict(zip(("calibrated", "no_split", "no_fp"), calibrated))}
        for key, lab in runs.items():
            s = evaluate_points(t.xyz, lab, b)
            for m in ("f1", "precision", "recall"):
                rows[key][m].append(getattr(s, m))
        labels.append(runs["calibrated"])
    return {k: {m: np.array(v) for m, v in r.items()} for k, r in rows.items()}, labels


def local_frame(xyz: np.ndarray, meta: dict) -> np.ndarray:
    """UTM points in the twin's scene frame (x along the row, y across, z up), from twin.json's transform."""
    rot = np.array(meta["local_to_utm"]["rotation"])
    trans = np.array(meta["local_to_utm"]["translation"])
    return (xyz - trans) @ rot


def tree_region_mask(local: np.ndarray, tree_x: list[float], spacing: float) -> np.ndarray:
    """Points over the trees' slots (half a spacing beyond the end trunks, within 1.2 m of the row, off the ground)."""
    x0, x1 = min(tree_x) - spacing / 2, max(tree_x) + spacing / 2
    return (local[:, 0] >= x0) & (local[:, 0] <= x1) & (np.abs(local[:, 1]) < 1.2) & (local[:, 2] > 0.05)


def twin_meta(twin_dir: str | Path) -> dict[str, Any]:
    """A twin folder's ``twin.json``: written last by ``mtls simulate``, it is there only beside a whole twin.

    Raises
    ------
    InputError
        For a folder without it (not a twin, or one whose simulation was interrupted: simulate it again).
    """
    path = Path(twin_dir) / "twin.json"
    if not path.is_file():
        raise InputError(f"{twin_dir}: no twin.json, so no whole twin (not an output folder of mtls simulate, or "
                         "its run was interrupted: run mtls simulate again)")
    return json.loads(path.read_text())


def twin_trees(twin_dir: str | Path, spacing_m: float, *, sides: str = "georef_side_*.las"
               ) -> list[tuple[PointCloud, Any]]:
    """Per tree of a georeferenced twin folder: (its points, both sides merged; the labeller's boxes of its apples).

    A tree's points are those within half a spacing of its trunk along the row, 1.2 m across and above the
    ground, each with its side's number in ``point_source_id`` (1, 2, as ``mtls georef`` of the two
    recordings gives them); its boxes are those of :func:`~mtls.sim.compare.label_boxes` that hold any of its
    points. ``sides``: the pattern of the sides' files in the folder (sorted).
    """
    from mtls.sim.compare import label_boxes

    d = Path(twin_dir)
    meta = twin_meta(d)
    files = sorted(d.glob(sides))
    if not files:
        raise InputError(f"{d}: no {sides} (run georeference_twin first)")
    clouds = [read(p) for p in files]
    c = PointCloud.concatenate([s.with_columns(point_source_id=np.full(s.n_points, k, np.uint16))
                                for k, s in enumerate(clouds, start=1)])
    boxes = label_boxes(c, read(d / "truth.las"))
    loc = local_frame(c.xyz, meta)
    out = []
    for x in meta["tree_x_local_m"]:
        t = c[(np.abs(loc[:, 0] - x) <= spacing_m / 2) & (np.abs(loc[:, 1]) < 1.2) & (loc[:, 2] > 0.05)]
        hit = boxes.contains(t.xyz)
        out.append((t, boxes.select(np.isin(boxes.ids, np.unique(boxes.ids[hit[hit >= 0]])))))
    return out


def reflectance_table(truth: PointCloud, meta: dict, spacing: float) -> dict[str, dict[str, float]]:
    """Mean and std of reflectance per class over the trees' returns."""
    local = local_frame(truth.xyz, meta)
    trees = tree_region_mask(local, meta["tree_x_local_m"], spacing)
    out = {}
    for name, code in (("leaf", CLASS_LEAF), ("wood", CLASS_WOOD), ("apple", CLASS_APPLE)):
        v = truth["reflectance"][trees & (truth["classification"] == code)].astype(np.float64)
        ref_m, ref_s = TABLE1[name]
        out[name] = {"n": int(v.size), "mean": float(v.mean()) if v.size else float("nan"),
                     "std": float(v.std()) if v.size else float("nan"), "paper_mean": ref_m, "paper_std": ref_s,
                     "ok": bool(v.size and abs(v.mean() - ref_m) <= 2 and abs(v.std() - ref_s) <= 3)}
    return out


def georeference_twin(twin_dir: str | Path, *, time_offset_s: float | str = "auto", odometry: str | None = None,
                      suffix: str = "") -> tuple[PointCloud, list]:
    """Georeference every side of a twin output folder and merge them; returns (cloud, QC reports).
    The sides are written as ``georef_side_<k><suffix>.las``."""
    from mtls.pipeline.georef import georeference_files

    d = Path(twin_dir)
    meta = twin_meta(d)
    epsg = meta["config"]["site"]["epsg"]
    clouds, qcs = [], []
    for k in range(1, meta["config"]["motion"]["sides"] + 1):
        out, _, qc = georeference_files(d / f"side_{k}.pcap", d / f"side_{k}.nmea", d / "rig.toml",
                                        d / f"georef_side_{k}{suffix}.las", gnss_crs=f"EPSG:{epsg}",
                                        time_offset_s=time_offset_s, odometry=odometry)
        clouds.append(read(out))
        qcs.append(qc)
    return PointCloud.concatenate(clouds), qcs


def points_per_tree(cloud: PointCloud, meta: dict, spacing: float) -> list[int]:
    """Georeferenced points within each tree's slot along the row (half a spacing either side of its trunk)."""
    local = local_frame(cloud.xyz, meta)
    base = (np.abs(local[:, 1]) < 1.2) & (local[:, 2] > 0.05)
    return [int((base & (np.abs(local[:, 0] - x) <= spacing / 2)).sum()) for x in meta["tree_x_local_m"]]


def detection_gates(cloud: PointCloud, truth_boxes, meta: dict, spacing: float) -> dict[str, Any]:
    """S and S+M2+FPr on the trees of the georeferenced twin, scored against the truth boxes."""
    from mtls.cluster.detect import detect
    from mtls.evaluate.metrics import evaluate_points

    local = local_frame(cloud.xyz, meta)
    trees = cloud[tree_region_mask(local, meta["tree_x_local_m"], spacing)]
    out: dict[str, Any] = {}
    for name, split, fp in (("S", "none", False), ("S+M2", "m2", False), ("S+M2+FPr", "m2", True)):
        res = detect(trees, split=split, fp_filter=fp)
        out[name] = evaluate_points(trees.xyz, res.labels, truth_boxes).as_dict()
    final = out["S+M2+FPr"]
    out["ok"] = bool(0.80 <= final["success_l"] <= 0.95 and 0.72 <= final["success_id"] <= 0.90
                     and 0.78 <= final["f1"] <= 0.92 and out["S"]["success_id"] < out["S+M2"]["success_id"] - 0.02)
    return out


def truth_apples(d: Path) -> int:
    return sum(1 for _ in (d / "truth_apples.csv").open()) - 1


def run_checks(twin_dir: str | Path, cfg: TwinConfig) -> dict[str, Any]:
    """All fidelity checks of a twin output folder."""
    d = Path(twin_dir)
    meta = twin_meta(d)
    spacing = cfg.scene.tree_spacing_m
    truth = read(d / "truth.las")
    table1 = reflectance_table(truth, meta, spacing)
    cloud, qcs = georeference_twin(d)
    per_tree = points_per_tree(cloud, meta, spacing)
    from mtls.io.boxes import write_boxes_csv
    from mtls.sim.compare import label_boxes

    labels = label_boxes(cloud, truth)
    write_boxes_csv(labels, d / "labelled_boxes.csv")
    gates = detection_gates(cloud, labels, meta, spacing)
    return {"table1": table1, "points_per_tree": per_tree, "gt_field": truth_apples(d), "gt_labels": len(labels),
            "points_per_tree_ok": all(400_000 <= n <= 550_000 for n in per_tree), "detection": gates,
            "clock_offsets_s": [q["time_offset_s"] for q in qcs]}


def write_checks(twin_dir: str | Path, cfg: TwinConfig) -> dict[str, Any]:
    """Run every check (:func:`run_checks`) and write them to ``<twin_dir>/checks.json``; returns them."""
    from mtls.io.atomic import atomic_path

    checks = run_checks(twin_dir, cfg)
    with atomic_path(Path(twin_dir) / "checks.json") as tmp:
        tmp.write_text(json.dumps(checks, indent=2) + "\n")
    return checks


def checks_pass(res: dict[str, Any]) -> bool:
    """Whether every gate passed: Table 1, the points per tree and the detector band."""
    return bool(all(v["ok"] for v in res["table1"].values()) and res["points_per_tree_ok"] and res["detection"]["ok"])


def format_checks(res: dict[str, Any]) -> str:
    """The checks as a text table."""
    lines = ["Table 1 (reflectance %, trees):   twin mean ± std    paper mean ± std   ok"]
    for k, v in res["table1"].items():
        lines.append(f"  {k:<6} {v['n']:>9,} returns    {v['mean']:5.1f} ± {v['std']:4.1f}      "
                     f"{v['paper_mean']:5.1f} ± {v['paper_std']:4.1f}      {'yes' if v['ok'] else 'NO'}")
    lines.append(f"Points per tree (georeferenced, <= 4 m): {', '.join(f'{n:,}' for n in res['points_per_tree'])}"
                 f"   (paper 438k-526k; gate 400k-550k: {'yes' if res['points_per_tree_ok'] else 'NO'})")
    lines.append(f"Apples: {res['gt_field']} on the trees, {res['gt_labels']} labelled (>= 5 returns in the cloud)")
    lines.append("Detector (Table A1):         Success_L  FDR_L  Success_ID  FDR_ID    F1")
    for name in ("S", "S+M2", "S+M2+FPr"):
        s = res["detection"][name]
        lines.append(f"  {name:<10} GT {s['gt']:>4}      {100 * s['success_l']:5.1f}  {100 * s['fdr_l']:5.1f}"
                     f"       {100 * s['success_id']:5.1f}   {100 * s['fdr_id']:5.1f}  {s['f1']:.3f}")
    lines.append(f"  paper band (S+M2+FPr: Success_L 80-95, Success_ID 72-90, F1 0.78-0.92; S below S+M2): "
                 f"{'yes' if res['detection']['ok'] else 'NO'}")
    return "\n".join(lines)
