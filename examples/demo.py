"""The `make demo` job: the whole pipeline on the built-in digital twin, with a Markdown report.

1. simulate the paper's experiment (three Fuji trees, both row sides; reused when the
   output folder already holds the same configuration and seed);
2. georeference each side's VLP-16 pcap with its RTK-GNSS log and the rig (``mtls georef``);
3. label the apples as a person would on that cloud (boxes around each apple's returns);
4. detect the apples with the paper's pipeline (``mtls detect``, S+M2+FPr, Table A1);
5. evaluate (``mtls evaluate``), the per-step table (``mtls steps``), per-tree counts;
6. if the real GRAP recording is at hand, georeference it too;

and write ``<out>/report.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from mtls import __version__
from mtls.cli.main import main as mtls_cli
from mtls.cloud import PointCloud
from mtls.evaluate.steps import format_step_table, step_table
from mtls.io import read, write
from mtls.io.boxes import write_boxes_csv
from mtls.sim.check import local_frame, points_per_tree, reflectance_table, tree_region_mask
from mtls.sim.compare import label_boxes
from mtls.sim.config import preset
from mtls.sim.twin import simulate, tree_of_points


def cli(*args: str) -> None:
    rc = mtls_cli(["-q", *args])
    if rc:
        raise SystemExit(f"mtls {' '.join(args)} failed with exit code {rc}")


def twin(out: Path, seed: int):
    cfg = preset("paper")
    meta_path = out / "twin.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        if meta.get("seed") == seed and meta.get("config") == json.loads(json.dumps(cfg.as_dict())):
            return cfg, meta, False
    simulate(cfg, seed, out)
    return cfg, json.loads(meta_path.read_text()), True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("demo_out"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--realdata", type=Path, default=Path("../shared/realdata"))
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    times = {}

    t0 = time.perf_counter()
    cfg, meta, fresh = twin(out / "twin", args.seed)
    times["simulate" if fresh else "simulate (reused)"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    clouds, qcs = [], []
    for k in range(1, cfg.motion.sides + 1):
        dst = out / f"georef_side_{k}.las"
        cli("georef", "--lidar", str(out / "twin" / f"side_{k}.pcap"), "--gnss", str(out / "twin" / f"side_{k}.nmea"),
            "--rig", str(out / "twin" / "rig.toml"), "-o", str(dst), "--gnss-crs", f"EPSG:{cfg.site.epsg}",
            "--time-offset-s", "auto")
        clouds.append(read(dst))
        qcs.append(json.loads((out / f"georef_side_{k}.qc.json").read_text())["qc"])
    orchard = PointCloud.concatenate(clouds)
    times["georeference"] = time.perf_counter() - t0

    truth = read(out / "twin" / "truth.las")
    labels = label_boxes(orchard, truth)
    write_boxes_csv(labels, out / "labelled_boxes.csv")
    spacing = cfg.scene.tree_spacing_m
    trees_cloud = orchard[tree_region_mask(local_frame(orchard.xyz, meta), meta["tree_x_local_m"], spacing)]
    write(trees_cloud, out / "trees.laz")

    t0 = time.perf_counter()
    cli("detect", str(out / "trees.laz"), "-o", str(out / "detect"))
    times["detect (S+M2+FPr)"] = time.perf_counter() - t0
    cli("evaluate", str(out / "detect" / "trees.labels.las"), "--truth", str(out / "labelled_boxes.csv"),
        "-o", str(out / "scores.json"))
    scores = json.loads((out / "scores.json").read_text())

    t0 = time.perf_counter()
    rows = step_table(trees_cloud, labels)
    times["per-step table"] = time.perf_counter() - t0
    (out / "steps.json").write_text(json.dumps(rows, indent=2) + "\n")

    table1 = reflectance_table(truth, meta, spacing)
    per_tree_pts = points_per_tree(orchard, meta, spacing)
    dets = np.genfromtxt(out / "detect" / "trees.detections.csv", delimiter=",", names=True)
    det_tree = tree_of_points(np.column_stack([dets["x_m"], dets["y_m"], dets["z_m"]]).reshape(-1, 3), cfg,
                              np.array(meta["tree_x_local_m"]))
    truth_apples = np.genfromtxt(out / "twin" / "truth_apples.csv", delimiter=",", names=True)
    label_tree = truth_apples["tree"][np.searchsorted(truth_apples["id"], labels.ids)]

    real_lines: list[str] = []
    grap = args.realdata / "grap_mtls"
    if (grap / "velodyne_data_20frames_sample.pcap").is_file():
        t0 = time.perf_counter()
        cli("georef", "--lidar", str(grap / "velodyne_data_20frames_sample.pcap"), "--gnss",
            str(grap / "GNSS_Track_data_sample.txt"), "--rig", str(Path(__file__).with_name("rig_grap.toml")),
            "-o", str(out / "grap_sample.las"))
        times["georeference the real GRAP recording"] = time.perf_counter() - t0
        from mtls.georef.run import qc_summary

        qc = json.loads((out / "grap_sample.qc.json").read_text())["qc"]
        real_lines = ["## The real GRAP recording (`mtls georef`)", "", "```", qc_summary(qc), "```", ""]

    lines = [
        "# mtls demo report", "",
        f"mtls {__version__}, Python {sys.version.split()[0]}; digital twin `{cfg.name}`, seed {args.seed}; "
        f"total {time.perf_counter() - t_start:.1f} s.", "",
        "## The twin", "",
        f"{meta['counts']['apples']} apples on {cfg.scene.n_trees} trees "
        f"({meta['counts']['apples_in_groups']} in touching groups), both row sides scanned at "
        f"{cfg.motion.speed_mps} m/s from {cfg.motion.row_distance_m} m; "
        f"{labels.ids.size} apples visible enough to label (>= 5 returns).", "",
        "| class | returns | reflectance % (twin) | Table 1 (paper) |", "|---|---:|---|---|",
    ]
    for k, v in table1.items():
        lines.append(f"| {k} | {v['n']:,} | {v['mean']:.1f} ± {v['std']:.1f} | {v['paper_mean']:.1f} ± "
                     f"{v['paper_std']:.1f} |")
    lines += ["", "## Georeferencing (`mtls georef`)", "",
              "| side | points written | time source | LiDAR-GNSS offset (s) | heading |", "|---|---:|---|---:|---|"]
    for k, q in enumerate(qcs, start=1):
        lines.append(f"| {k} | {q['counts']['output_points']:,} | {q['time']['source']} | {q['time_offset_s']:+.6f} | "
                     f"{q['heading_source']} |")
    lines += ["", f"Points per tree (<= 4 m): {', '.join(f'{n:,}' for n in per_tree_pts)} "
              "(paper, Table 4: 438,260 / 460,847 / 526,136).", "",
              "## Detection (`mtls detect`, S+M2+FPr, Table A1) and scores (`mtls evaluate`)", "",
              "| GT | TP_L | FP_L | Success_L | FDR_L | TP_ID | FP_ID | Success_ID | FDR_ID | F1 |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
              f"| {scores['gt']} | {scores['tp_l']} | {scores['fp_l']} | {100 * scores['success_l']:.1f} % | "
              f"{100 * scores['fdr_l']:.1f} % | {scores['tp_id']} | {scores['fp_id']} | "
              f"{100 * scores['success_id']:.1f} % | {100 * scores['fdr_id']:.1f} % | {scores['f1']:.3f} |", "",
              "Paper, tree 3 (Table 3): Success_L 87.5 %, Success_ID 82.4 %, F1 0.858.", "",
              "## Per step (`mtls steps`, Table 2)", "", format_step_table(rows, markdown=True), "",
              "## Per tree", "", "| tree | labelled apples | detections |", "|---:|---:|---:|"]
    for k in range(cfg.scene.n_trees):
        lines.append(f"| {k + 1} | {int((label_tree == k).sum())} | {int((det_tree == k).sum())} |")
    lines += [""] + real_lines + ["## Time", "", "| step | s |", "|---|---:|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in times.items()]
    lines += ["", "Files: `twin/` (pcap, NMEA, rig, truth), `georef_side_*.las` + `.qc.json`, `labelled_boxes.csv`, "
              "`trees.laz`, `detect/` (CSV, GeoJSON, labelled LAS, run.json), `scores.json`, `steps.json`.", ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    print(f"wrote {report}: F1 {scores['f1']:.3f}, Success_L {100 * scores['success_l']:.1f} %, "
          f"Success_ID {100 * scores['success_id']:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
