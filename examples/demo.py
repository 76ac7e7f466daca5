"""The `make demo` job: the mtls pipeline (:class:`mtls.Pipeline`) on the built-in digital twin, with a report.

1. simulate the paper's experiment (three Fuji trees, both row sides; reused when the
   output folder already holds the same configuration and seed);
2. the pipeline: georeference both sides' VLP-16 pcaps with their RTK-GNSS logs and the rig into
   one cloud, detect the apples with the paper's detector (S+M2+FPr, Table A1);
3. label the apples as a person would on that cloud (boxes around each apple's returns);
4. find the trees in the cloud and count per tree the detections and the labelled fruit (what ``mtls orchard``
   runs, given the labels: one table, ``orchard/row.trees.csv``, tree ids from 0 along the row);
5. if the real GRAP recording is at hand, georeference it too;
6. the pipeline again with the labels: georef and detect are not redone (cached), then evaluate, the
   per-step table (Table 2) and the report, drawn from every table the folder holds;
7. add the twin's own numbers (reflectance per class against Table 1, points per tree)

and write ``<out>/report.md`` and ``<out>/report.html`` (self-contained, interactive plots): the
Markdown's sections are the HTML's, drawn from the same tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from mtls import Pipeline, __version__
from mtls.cli.main import main as mtls_cli
from mtls.cli.status import StageStatus
from mtls.io import read
from mtls.io.boxes import write_boxes_csv
from mtls.pipeline.files import stage_reporter
from mtls.pipeline.orchard import orchard_file
from mtls.pipeline.twincheck import points_per_tree, reflectance_table
from mtls.sim.compare import label_boxes
from mtls.sim.config import preset
from mtls.sim.twin import simulate


def cli(*args: str) -> None:
    rc = mtls_cli(["-q", *args])
    if rc:
        raise SystemExit(f"mtls {' '.join(args)} failed with exit code {rc}")


class _Times(dict):
    """The seconds of each step, each printed as it is recorded (a line per step with its time)."""

    def __setitem__(self, step: str, seconds: float) -> None:
        super().__setitem__(step, seconds)
        print(f"  {step}: {seconds:.1f} s", flush=True)


def twin(out: Path, seed: int):
    cfg = preset("paper")
    meta_path = out / "twin.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        if meta.get("seed") == seed and meta.get("config") == json.loads(json.dumps(cfg.as_dict())):
            return cfg, meta, False
    with StageStatus("demo: simulate") as status:  # rays, packets and frames on a terminal's status line
        simulate(cfg, seed, out, progress=status)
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
    times = _Times()

    def say(msg: str) -> None:
        print(f"  {msg}", flush=True)

    print("simulating the digital twin (reused when already there) ...", flush=True)
    t0 = time.perf_counter()
    cfg, meta, fresh = twin(out / "twin", args.seed)
    times["simulate" if fresh else "simulate (reused)"] = time.perf_counter() - t0

    sides = range(1, cfg.motion.sides + 1)
    pipe = Pipeline(out=out, lidar=[out / "twin" / f"side_{k}.pcap" for k in sides],
                    gnss=[out / "twin" / f"side_{k}.nmea" for k in sides], rig=out / "twin" / "rig.toml",
                    georef={"time_offset_s": "auto", "gnss_crs": f"EPSG:{cfg.site.epsg}"},
                    detect={"join": "none"}, steps=True)  # the paper's exact steps (a pipeline joins by default)
    print("mtls pipeline: georef (both sides, one cloud) and detect (S+M2+FPr, Table A1) ...", flush=True)
    t0 = time.perf_counter()
    with StageStatus("demo: pipeline") as status, stage_reporter(status):
        first = pipe.run(progress=say, status=status)
    times["georef + detect"] = time.perf_counter() - t0
    cloud_path = first.outputs["georef"]["cloud"]
    orchard = read(cloud_path)

    # the twin's stand-in for hand labels: a box around each apple's returns in the georeferenced cloud
    truth = read(out / "twin" / "truth.las")
    labels = label_boxes(orchard, truth)
    write_boxes_csv(labels, out / "labelled_boxes.csv")

    # the trees and their counts (detections and labelled fruit per tree, one table: orchard/row.trees.csv)
    print("mtls orchard: trees found in the cloud, detections and labelled fruit per tree ...", flush=True)
    t0 = time.perf_counter()
    orchard_file(cloud_path, out / "detect" / "row.detections.csv", out / "orchard", truth=out / "labelled_boxes.csv")
    times["orchard (trees, per-tree counts)"] = time.perf_counter() - t0

    real_lines: list[str] = []
    grap = args.realdata / "grap_mtls"
    if (grap / "velodyne_data_20frames_sample.pcap").is_file():
        t0 = time.perf_counter()
        cli("georef", "--lidar", str(grap / "velodyne_data_20frames_sample.pcap"), "--gnss",
            str(grap / "GNSS_Track_data_sample.txt"), "--rig", str(Path(__file__).with_name("rig_grap.toml")),
            "-o", str(out / "grap_sample.las"))
        times["georeference the real GRAP recording"] = time.perf_counter() - t0
        from mtls.pipeline.georef import qc_summary

        qc = json.loads((out / "grap_sample.qc.json").read_text())["qc"]
        real_lines = ["## The real GRAP recording (`mtls georef`)", "",
                      "Its QC table is under Georeferencing QC (grap_sample.qc.json) above; mtls georef's summary:",
                      "", "```", qc_summary(qc), "```", ""]

    # the report (report.md and report.html) is drawn last, from every table the folder now holds
    pipe.truth = out / "labelled_boxes.csv"
    print("mtls pipeline with the labelled boxes: evaluate, per-step table (Table 2), report ...", flush=True)
    t0 = time.perf_counter()
    with StageStatus("demo: pipeline") as status, stage_reporter(status):
        res = pipe.run(progress=say, status=status)
    times["evaluate + per-step table + report"] = time.perf_counter() - t0
    scores = res.scores

    spacing = cfg.scene.tree_spacing_m
    table1 = reflectance_table(truth, meta, spacing)
    per_tree_pts = points_per_tree(orchard, meta, spacing)

    lines = [
        res.report.read_text(encoding="utf-8").rstrip(), "",
        "## The twin", "",
        (f"mtls {__version__}, Python {sys.version.split()[0]}; digital twin `{cfg.name}`, seed {args.seed}: "
         f"{meta['counts']['apples']} apples on {cfg.scene.n_trees} trees "
         f"({meta['counts']['apples_in_groups']} in touching groups), both row sides scanned at "
         f"{cfg.motion.speed_mps} m/s from {cfg.motion.row_distance_m} m; "
         f"{labels.ids.size} apples visible enough to label (>= 5 returns): `labelled_boxes.csv`."), "",
        "| class | returns | reflectance % (twin) | Table 1 (paper) |", "|---|---:|---|---|",
    ]
    for k, v in table1.items():
        lines.append(f"| {k} | {v['n']:,} | {v['mean']:.1f} ± {v['std']:.1f} | {v['paper_mean']:.1f} ± "
                     f"{v['paper_std']:.1f} |")
    lines += ["", (f"Points per tree (<= 4 m), trees 0, 1, 2: {', '.join(f'{n:,}' for n in per_tree_pts)} "
                   "(paper, Table 4: 438,260 / 460,847 / 526,136). The paper's third tree (tree 2 here, Table 3): "
                   "Success_L 87.5 %, Success_ID 82.4 %, F1 0.858. The detections and labelled fruit per tree "
                   "are in the table Per tree (row.trees.csv) above."), ""]
    lines += real_lines + ["## Time", "", "| step | s |", "|---|---:|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in times.items()]
    lines += [f"| total | {time.perf_counter() - t_start:.1f} |", ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    from mtls.report.build import write_report

    html = write_report(out, out / "report.html", title="mtls demo: the digital twin of the paper's experiment")
    print(f"wrote {report}: F1 {scores['f1']:.3f}, Success_L {100 * scores['success_l']:.1f} %, "
          f"Success_ID {100 * scores['success_id']:.1f} %")
    print(f"report: {html} ({html.stat().st_size / 1e6:.1f} MB, self-contained: open it in a browser)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
