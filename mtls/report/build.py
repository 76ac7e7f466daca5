"""``mtls report DIR``: one self-contained HTML page (and its Markdown twin) from any mtls output folder.

Sections, each present when the folder holds what it needs (:func:`mtls.report.collect.collect`):

- counts per input (detect's run.json) and per tree (orchard's trees.csv);
- the localisation and identification table (evaluate) and the per-step table, Table 2 (steps);
- the sweep: metrics against each swept key (best pooled F1 over the other keys at each value),
  the precision-recall front, the pooled table with failed combinations marked;
- reflectance per class like Fig. 7b (a cloud with ``classification``, or detections against the rest);
- the cluster features of Fig. A1/A2 (V, P, R̄, Ψ) coloured by the number of true fruit in the cluster;
- georeferencing QC: the antenna track over a top view of the cloud, time offset, PPS, dropped counts;
  with LiDAR odometry, its summary and per rotation the motion, the disagreement with the GNSS and
  the fused roll and pitch;
- a 3D view of the detections over a subsampled cloud;
- inputs and provenance (every results file's inputs with their SHA-256, parameters, versions).

Every random choice is a fixed stride (subsampling takes every k-th point), so the same folder gives
the same page byte for byte.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from mtls.evaluate.sweep import format_value
from mtls.report.collect import Results, _read_csv, collect, resolve
from mtls.report.figure import Figure, Trace
from mtls.report.html import HtmlPage, format_cell

__all__ = ["build_report", "write_report", "MAX_VIEW_POINTS"]

log = logging.getLogger(__name__)
MAX_VIEW_POINTS = 30_000  #: points of the cloud in the 3D view and the top view
BLOCK_CELL_M = 1.0  #: the block yield map's cell
_METRICS = (("f1", "F1", "solid"), ("precision", "precision", "dash"), ("recall", "recall", "dot"))


def _pct(v: Any) -> str:
    return "" if v in (None, "") else f"{100 * float(v):.1f}"


def _every(n: int, k: int) -> np.ndarray:
    return np.arange(0, n, max(1, -(-n // k))) if n else np.zeros(0, np.int64)


def _true_diameters(csv_path: Path, rows: list[dict[str, str]]) -> np.ndarray | None:
    """The twin's true diameter of each sized fruit (``truth_apples.csv`` beside the sizes or one folder up:
    the nearest true centre within 5 cm, NaN beyond), or None without that file."""
    from scipy.spatial import cKDTree

    for folder in (csv_path.parent, csv_path.parent.parent):
        path = folder / "truth_apples.csv"
        if path.is_file():
            truth = _read_csv(path)
            if not truth or not {"x_m", "y_m", "z_m", "diameter_m"} <= set(truth[0]):
                return None
            c = np.array([[_float(t["x_m"]), _float(t["y_m"]), _float(t["z_m"])] for t in truth])
            xyz = np.array([[_float(r.get("x_m")), _float(r.get("y_m")), _float(r.get("z_m"))] for r in rows])
            if not len(xyz):
                return None
            dist, idx = cKDTree(c).query(xyz)
            diam = np.array([_float(t["diameter_m"]) for t in truth])
            return np.where(dist < 0.05, diam[idx], np.nan)
    return None


class _Report:
    def __init__(self, res: Results, title: str, md: list[str]) -> None:
        self.res, self.page, self.md = res, HtmlPage(title), md
        self._clouds: dict[Path, Any] = {}

    # -- helpers --------------------------------------------------------------------------------------------
    def cloud(self, path: Path):
        from mtls.io import read

        if path not in self._clouds:
            self._clouds[path] = read(path)
        return self._clouds[path]

    def section(self, title: str, anchor: str) -> None:
        self.page.heading(title, anchor=anchor)
        self.md.append(f"\n## {title}\n")

    def table(self, cols: list[str], rows: list[list[Any]], **kw: Any) -> None:
        self.page.table(cols, rows, **kw)
        self.md.append("| " + " | ".join(cols) + " |")
        self.md.append("|" + "---|" * len(cols))
        self.md += ["| " + " | ".join(format_cell(v) for v in r) + " |" for r in rows]

    def labels_clouds(self) -> list[Path]:
        return [p for run_path, doc in self.res.runs if (p := _output(run_path, doc, "labels")) and p.is_file()]

    # -- sections -------------------------------------------------------------------------------------------
    def sizes(self) -> None:
        """mtls size: per method the fruit it sized and their diameters, and each method against the masks'."""
        if not self.res.sizes:
            return
        self.section("Fruit sizes", "sizes")
        methods = ("mask", "chromaticity", "scanline", "sphere")
        for csv_path, doc, rows in self.res.sizes:
            d = {m: np.array([_float(r.get(f"diameter_{m}_m")) for r in rows]) * 1e3 for m in methods}
            table = []
            for m in methods:
                v = d[m][np.isfinite(d[m])]
                both = np.isfinite(d[m]) & np.isfinite(d["mask"])
                diff = (d[m] - d["mask"])[both] if m != "mask" else np.zeros(0)
                table.append([m, int(v.size), round(float(v.mean()), 1) if v.size else "",
                              round(float(v.std()), 1) if v.size > 1 else "",
                              round(float(np.abs(diff).mean()), 2) if diff.size else "",
                              round(float(diff.mean()), 2) if diff.size else ""])
            self.page.heading(csv_path.name, level=3)
            self.md.append(f"\n### {csv_path.name}\n")
            s = doc.get("summary", {})
            line = (f"{s.get('sized', 0)} of {s.get('fruit', 0)} LiDAR fruit sized from masks, from "
                    f"{s.get('sized_views', 0)} views in {s.get('frames', 0)} frames.")
            self.page.text(line, css="note")
            self.md.append(line)
            self.table(["method", "fruit", "mean diameter mm", "sd mm", "mean absolute difference from mask mm",
                        "difference from mask mm"], table, ident="sizes-table")
            true = _true_diameters(csv_path, rows)
            if true is not None:
                from mtls.sizing.metrics import diameter_metrics

                mt = []
                for m in methods:
                    g = diameter_metrics(d[m] / 1e3, true)
                    if g["n"]:
                        mt.append([m, g["n"], round(g["mae_mm"], 2), round(g["mbe_mm"], 2), round(g["mape_pct"], 1),
                                   round(g["rmse_mm"], 2), round(g["r2"], 2)])
                line = ("Against the true diameters of truth_apples.csv (each fruit's nearest true centre within "
                        "5 cm):")
                self.page.text(line, css="note")
                self.md.append(line)
                self.table(["method", "fruit", "MAE mm", "MBE mm", "MAPE %", "RMSE mm", "R²"], mt,
                           ident="sizes-truth-table")
            traces = [Trace("scatter", d["mask"][ok].round(2).tolist(), d[m][ok].round(2).tolist(), name=m, size=5)
                      for m in methods[1:] if (ok := np.isfinite(d["mask"]) & np.isfinite(d[m])).any()]
            if traces:
                lo = float(np.nanmin(d["mask"])) if np.isfinite(d["mask"]).any() else 0.0
                hi = float(np.nanmax(d["mask"])) if np.isfinite(d["mask"]).any() else 1.0
                traces.append(Trace("line", [lo, hi], [lo, hi], name="equal", colour="#999", size=1))
                self.page.figure(Figure(f"Diameters by method against the masks': {csv_path.name}",
                                        "mask diameter [mm]", "diameter [mm]", traces=traces))

    def views(self) -> None:
        """mtls count-views: the camera clock's offset, the tracks, and the fruit per tree of the LiDAR, the
        camera and the two fused."""
        if not self.res.views:
            return
        self.section("Counts across camera views", "views")
        for csv_path, doc, trees in self.res.views:
            s = doc.get("summary", {})
            self.page.heading(csv_path.name, level=3)
            self.md.append(f"\n### {csv_path.name}\n")
            off = s.get("time_offset_s")
            off_txt = f"{off:.4f} s" if isinstance(off, (int, float)) else str(off)
            line = (f"{s.get('tracks', 0)} tracks from {s.get('detections', 0)} detections in {s.get('frames', 0)} "
                    f"frames; camera clock offset {off_txt} ({s.get('time_offset_source', '')}); fruit: LiDAR "
                    f"{s.get('lidar', 0)}, camera {s.get('camera', 0)}, fused {s.get('fused', 0)}.")
            curve = s.get("time_offset_curve")
            if curve:
                line += (f" Mean {curve.get('error')} association error {curve.get('at_estimate_px', 0):.2f} px at "
                         f"the estimate, {curve.get('at_zero_px', 0):.2f} px at 0.")
            self.page.text(line, css="note")
            self.md.append(line)
            if curve:
                self.page.figure(Figure(f"Mean association error against the time offset: {csv_path.name}",
                                        "time offset [s]", "mean error [px]",
                                        traces=[Trace("line", curve["offset_s"], curve["mean_error_px"],
                                                      name=str(curve.get("error")))]))
            if trees:
                rows = [[r["tree_id"], r["lidar"], r["camera"], r["fused"]] for r in trees]
                self.table(["tree", "LiDAR", "camera", "fused"], rows, ident="views-table")

    def provenance(self) -> None:
        self.section("Inputs and provenance", "provenance")
        rows, docs = [], []
        sized = [(p.with_suffix(".json"), doc) for p, doc, _ in self.res.sizes + self.res.views]
        for path, doc in self.res.qc + self.res.runs + ([self.res.sweep] if self.res.sweep else []) + sized:
            for name, inp in doc["inputs"].items():
                if isinstance(inp, dict):
                    rows.append([path.name, name, inp.get("path", ""), str(inp.get("sha256", ""))[:16]])
            docs.append((path, doc))
        if rows:
            self.table(["results file", "input", "path", "SHA-256 (first 16)"], rows, left=3)
        for name, st in sorted(self.res.stages.items()):
            self.page.details(f"pipeline stage {name}: key {st.get('key', '')[:16]}", st)
        for path, doc in docs:
            keep = {k: doc[k] for k in ("params", "software", "command", "split", "fp_filter", "execution") if k in doc}
            self.page.details(f"{path.name}: parameters and versions", keep)
        kinds = ", ".join(self.res.kinds)
        self.page.text(f"Results found: {kinds}.", css="note")
        self.md.append(f"\nResults found: {kinds}.")

    def trees_in_cloud(self) -> None:
        """Per-tree counts of a detect folder without orchard tables: the trees found in its labelled cloud."""
        from mtls.errors import InputError
        from mtls.io.detections import read_detections_csv
        from mtls.orchard.trees import find_trees

        for run_path, doc in self.res.runs:
            csv_path, labels_path = _output(run_path, doc, "csv"), _output(run_path, doc, "labels")
            if csv_path is None or labels_path is None:
                continue
            name = labels_path.name
            try:
                rows = find_trees(self.cloud(labels_path).xyz)
            except InputError as exc:
                self.page.text(f"{name}: no trees found in the cloud ({exc}); no per-tree counts.", css="note")
                continue
            det = read_detections_csv(csv_path)
            tree = rows.tree_of(np.column_stack([det["x_m"], det["y_m"], det["z_m"]]).reshape(-1, 3))
            counts = np.bincount(tree[tree >= 0], minlength=rows.n_trees)
            self.page.heading(f"Per tree, found in the cloud ({name})", level=3)
            self.md.append(f"\n### Per tree, found in the cloud ({name})\n")
            self.page.text(f"{rows.n_trees} trees found by mtls.orchard.find_trees (run mtls orchard for the full "
                           f"tables); {int((tree < 0).sum())} detection(s) outside every tree.", css="note")
            self.table(["tree", "fruit", "trunk E m", "trunk N m"],
                       [[k, int(c), float(x), float(y)] for k, (c, (x, y)) in enumerate(zip(counts, rows.trunk_xy))])
            self.page.figure(Figure(f"Fruit per tree (trees found in the cloud): {name}", "tree", "fruit",
                                    traces=[Trace("bar", [f"tree {k}" for k in range(rows.n_trees)], counts.tolist())]))

    def counts(self) -> None:
        if not self.res.runs and not self.res.trees:
            return
        self.section("Counts", "counts")
        if self.res.runs:
            names = [p.name[: -len(".run.json")] for p, _ in self.res.runs]
            dets = [int(d["counts"].get("detections", 0)) for _, d in self.res.runs]
            cols = ["input", "points", "above R_th", "inliers", "clusters", "after split", "detections"]
            keys = ("input_points", "above_threshold", "inliers", "segmentation_clusters", "split_clusters",
                    "detections")
            self.table(cols, [[n] + [d["counts"].get(k, "") for k in keys] for n, (_, d) in zip(names, self.res.runs)])
            self.page.figure(Figure("Detections per input", "input", "detections", traces=[Trace("bar", names, dets)]))
            if not self.res.trees:
                self.trees_in_cloud()
        for path, rows in self.res.trees:
            ids = [r["tree_id"] for r in rows]
            fruit = [int(float(r["fruit"])) for r in rows]
            self.page.heading(f"Per tree ({path.parent.name}/{path.name})", level=3)
            self.md.append(f"\n### Per tree ({path.name})\n")
            extra = [c for c in ("x_m", "y_m", "canopy_height_m", "volume_voxel_m3") if c in rows[0]]
            self.table(["tree", "fruit"] + extra, [[r["tree_id"], r["fruit"]] + [_num(r[c]) for c in extra]
                                                   for r in rows])
            self.page.figure(Figure("Fruit per tree", "tree", "fruit",
                                    traces=[Trace("bar", [f"tree {i}" for i in ids], fruit)]))
            if "x_m" in rows[0] and "y_m" in rows[0]:
                x = [float(r["x_m"]) for r in rows]
                y = [float(r["y_m"]) for r in rows]
                traces = []
                rec = self.res.orchard_records.get(path)
                cloud_path = resolve(rec["inputs"]["cloud"]["path"], path.parent) if rec else None
                if cloud_path is not None:  # the orthographic top view under the trees
                    pc = self.cloud(cloud_path)
                    idx = _every(pc.n_points, MAX_VIEW_POINTS)
                    traces.append(Trace("scatter", pc.xyz[idx, 0].tolist(), pc.xyz[idx, 1].tolist(),
                                        name="cloud (top view)", colour="#9a9", size=2, opacity=0.4))
                traces.append(Trace("scatter", x, y, colour=fruit, colour_label="fruit", size=14,
                                    text=[f"tree {i}: {f}" for i, f in zip(ids, fruit)], name="trees"))
                self.page.figure(Figure("Yield map: fruit per tree at its trunk, over the cloud (UTM)", "E [m]",
                                        "N [m]", traces=traces, equal_axes=True, height_px=480))
            for col, label in (("diameter_m", "fruit diameter [mm]"), ("height_m", "fruit height above the ground [m]")):
                vals = [float(r[col]) for r in self.res.fruit.get(path, []) if r.get(col) not in (None, "", "nan")]
                vals = [v for v in vals if np.isfinite(v)]
                if vals:
                    scale = 1000.0 if col == "diameter_m" else 1.0
                    h, e = np.histogram(np.asarray(vals) * scale, bins=30)
                    self.page.figure(Figure(f"Fruit {label.split(' [')[0].replace('fruit ', '')} ({len(vals)} fruit)",
                                            label, "fruit", traces=[Trace("bar", ((e[:-1] + e[1:]) / 2).round(3).tolist(),
                                                                          h.tolist())]))

    def block_map(self) -> None:
        """Fruit per cell in UTM over every row's fruit table (a block when several rows are in the folder)."""
        from mtls.orchard.yieldmap import yield_grid

        pts = [[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for rows in self.res.fruit.values() for r in rows
               if r.get("x_m") not in (None, "")]
        if not pts:
            return
        x0, y0, n = yield_grid(np.asarray(pts), cell_m=BLOCK_CELL_M)
        half = BLOCK_CELL_M / 2
        self.page.figure(Figure(f"Yield map: fruit per {BLOCK_CELL_M:g} m cell (UTM), {len(self.res.fruit)} row(s)",
                                "E [m]", "N [m]", traces=[Trace("scatter", (x0 + half).tolist(), (y0 + half).tolist(),
                                                                colour=n.tolist(), colour_label="fruit per cell",
                                                                size=12, symbol="square")], equal_axes=True))

    def scores(self) -> None:
        if not self.res.scores and not self.res.steps:
            return
        self.section("Localisation and identification (Section 2.4)", "scores")
        if self.res.scores:
            rows = [[p.parent.name + "/" + p.name if p.name == "scores.json" else str(p), s["gt"], s.get("n_detections", ""),
                     s["tp_l"], s["fp_l"], _pct(s["success_l"]), _pct(s["fdr_l"]), s["tp_id"], s["fp_id"],
                     _pct(s["success_id"]), _pct(s["fdr_id"]), f"{float(s['f1']):.3f}"] for p, s in self.res.scores]
            self.table(["scores", "GT", "detections", "TP_L", "FP_L", "Success_L %", "FDR_L %", "TP_ID", "FP_ID",
                        "Success_ID %", "FDR_ID %", "F1"], rows, ident="scores-table")
        for path, steps in self.res.steps:
            self.page.heading("Per step (Table 2)", level=3)
            self.md.append("\n### Per step (Table 2)\n")
            self.table(["step", "Success_L %", "FDR_L %", "Success_ID %", "FDR_ID %", "F1", "detections"],
                       [[r["step"], _pct(r["success_l"]), _pct(r["fdr_l"]), _pct(r["success_id"]), _pct(r["fdr_id"]),
                         f"{float(r['f1']):.3f}", r["n_detections"]] for r in steps], ident="steps-table")
            self.page.figure(Figure("F1 per step", "step", "F1", traces=[
                Trace("bar", [r["step"] for r in steps], [float(r["f1"]) for r in steps])]))

    def sweep(self) -> None:
        if not self.res.sweep:
            return
        path, doc = self.res.sweep
        self.section("Parameter sweep", "sweep")
        combos = {c["index"]: c for c in doc["combinations"]}
        pooled = [r for r in self.res.sweep_rows if r["input"] == "pooled"]
        failed = {int(r["combination"]) for r in self.res.sweep_rows if r["status"] != "ok"}
        n_inputs = len({r["input"] for r in self.res.sweep_rows} - {"pooled"})
        self.page.badges([(f"{len(combos)} combinations", False), (f"{n_inputs} input(s)", False),
                          (f"{len(failed)} failed", bool(failed)), (f"ran on: {doc.get('where', '')}", False)])
        self.md.append(f"\n{len(combos)} combinations on {n_inputs} input(s); {len(failed)} failed.\n")
        ok = [r for r in pooled if r["status"] == "ok"]
        ranked = sorted(ok, key=lambda r: (-float(r["f1"]), int(r["combination"])))
        keys = list(dict.fromkeys(k for c in combos.values() for k in c["values"]))  # the grid's order
        rows, classes = [], []
        best = doc.get("best")
        shown = ranked[:25] + [r for r in pooled if r["status"] != "ok"]
        for r in shown:
            c = combos[int(r["combination"])]
            rows.append([r["combination"], *[format_value(c["values"].get(k)) for k in keys], r["status"],
                         _f(r.get("f1")), _f(r.get("precision")), _f(r.get("recall")), r.get("n_detections", ""),
                         r.get("error", "")])
            classes.append("failed" if r["status"] != "ok" else ("best" if int(r["combination"]) == best else ""))
        self.page.text(f"Pooled over the inputs; the best {min(25, len(ranked))} by F1, then any failed combination.",
                       css="note")
        self.table(["#", *keys, "status", "F1", "precision", "recall", "detections", "error"], rows,
                   row_classes=classes, left=1 + len(keys), ident="sweep-table")
        for key in keys:
            self._metric_against(key, combos, ok)
        if ok:
            p = [float(r["precision"]) for r in ok]
            q = [float(r["recall"]) for r in ok]
            front = _pareto(q, p)
            self.page.figure(Figure("Precision-recall front (pooled, each combination)", "recall", "precision", traces=[
                Trace("scatter", q, p, name="combinations", colour=[float(r["f1"]) for r in ok], colour_label="F1",
                      text=[combos[int(r["combination"])]["label"] for r in ok]),
                Trace("line", [q[i] for i in front], [p[i] for i in front], name="front", colour="#d62728")]))

    def _metric_against(self, key: str, combos: dict[int, Any], ok: list[dict[str, str]]) -> None:
        by_value: dict[Any, dict[str, str]] = {}
        for r in ok:
            v = combos[int(r["combination"])]["values"].get(key)
            if v is None:
                continue
            if v not in by_value or float(r["f1"]) > float(by_value[v]["f1"]):
                by_value[v] = r
        if not by_value:
            return
        values = sorted(by_value, key=lambda v: (isinstance(v, str), v))
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        xs = values if numeric else [format_value(v) for v in values]
        traces = [Trace("line" if numeric else "bar", xs, [float(by_value[v][m]) for v in values], name=label, dash=dash)
                  for m, label, dash in _METRICS]
        best = max(values, key=lambda v: float(by_value[v]["f1"]))
        vl = [(best, f"best {key.split('.')[-1]} = {format_value(best)}")] if numeric else []
        self.page.figure(Figure(f"Metrics against {key} (best over the other keys)", key, "score", traces=traces,
                                vlines=vl))

    def reflectance(self) -> None:
        clouds = self.labels_clouds()
        if not clouds:
            return
        from mtls.evaluate.reflectance import DEFAULT_CLASS_NAMES

        self.section("Reflectance per class (Fig. 7b)", "reflectance")
        for path in clouds:
            pc = self.cloud(path)
            if "reflectance" not in pc:
                continue
            r = np.asarray(pc["reflectance"], np.float64)
            classes: list[tuple[str, np.ndarray]] = []
            if "classification" in pc and np.unique(pc["classification"]).size > 1:
                cls = np.asarray(pc["classification"])
                classes = [(DEFAULT_CLASS_NAMES.get(int(c), f"class {int(c)}"), cls == c) for c in np.unique(cls)]
            elif "detection_id" in pc:
                det = np.asarray(pc["detection_id"]) >= 0
                classes = [("detected fruit", det), ("other returns", ~det)]
            edges = np.linspace(0, 100, 101)
            traces, rows = [], []
            for name, m in classes:
                if not m.any():
                    continue
                h, _ = np.histogram(r[m], bins=edges, density=True)
                traces.append(Trace("line", (edges[:-1] + 0.5).tolist(), h.tolist(), name=f"{name} (n={int(m.sum()):,})",
                                    size=2))
                rows.append([name, int(m.sum()), float(r[m].mean()), float(r[m].std())])
            self.table(["class", "points", "mean R %", "std R %"], rows)
            self.page.figure(Figure(f"Reflectance per class: {path.name}", "apparent reflectance R [%]", "density",
                                    traces=traces))

    def features(self) -> None:
        if not self.res.runs:
            return
        from mtls.io.detections import read_detections_csv

        truth_path = self.res.truth_path()
        self.section("Cluster features (Fig. A1/A2)", "features")
        for run_path, doc in self.res.runs:
            csv_path = _output(run_path, doc, "csv")
            if csv_path is None:
                continue
            det = read_detections_csv(csv_path)
            if not len(det):
                continue
            n_fruit, label = None, "fruit in the cluster"
            labels_path = _output(run_path, doc, "labels")
            if truth_path is not None and labels_path is not None:
                n_fruit = _fruit_per_detection(self.cloud(labels_path), truth_path, det["id"])
            if n_fruit is None:
                self.page.text("No truth boxes named by these results: the features are shown without the number "
                               "of fruit per cluster.", css="note")
                colour: Any = None
            else:
                colour = n_fruit.tolist()
            v = det["volume_m3"]
            self.page.figure(Figure(f"V against P: {csv_path.name}", "P (points)", "V [m³]", traces=[
                Trace("scatter", det["n_points"].tolist(), v.tolist(), colour=colour, colour_label=label, size=5)]))
            self.page.figure(Figure(f"Ψ against R̄: {csv_path.name}", "R̄ (mean reflectance) [%]", "Ψ", traces=[
                Trace("scatter", det["mean_reflectance_pct"].tolist(), det["psi"].tolist(), colour=colour,
                      colour_label=label, size=5)]))

    def georef(self) -> None:
        if not self.res.qc:
            return
        self.section("Georeferencing QC", "georef")
        for path, doc in self.res.qc:
            recs = doc["qc"].get("recordings") or [doc["qc"]]
            rows = []
            for k, q in enumerate(recs):
                t, c, d = q.get("time", {}), q.get("counts", {}), q.get("decoder", {})
                rows.append([k + 1, f"{q.get('time_offset_s', 0.0):+.4f}", ", ".join(f"{a} {b}" for a, b in
                                                                                    t.get("pps_status", {}).items()),
                             c.get("decoded_points", ""), c.get("output_points", ""), c.get("dropped_range", ""),
                             c.get("dropped_outside_track", ""), c.get("dropped_gnss_gap", ""),
                             d.get("dropped_packets", ""), q.get("heading_source", "")])
            self.page.heading(path.name, level=3)
            self.md.append(f"\n### {path.name}\n")
            self.table(["recording", "time offset s", "PPS", "decoded", "written", "dropped range",
                        "dropped outside track", "dropped GNSS gap", "dropped packets", "heading"], rows,
                       ident="qc-table")
            traces = []
            cloud_path = _output(path, doc, "cloud") or _cloud_beside(path)
            if cloud_path is not None:
                pc = self.cloud(cloud_path)
                idx = _every(pc.n_points, MAX_VIEW_POINTS)
                traces.append(Trace("scatter", pc.xyz[idx, 0].tolist(), pc.xyz[idx, 1].tolist(), name="cloud (top view)",
                                    colour="#9a9", size=2, opacity=0.5))
            for k, q in enumerate(recs):
                tr = q.get("antenna_track")
                if tr:
                    traces.append(Trace("line", tr["x_m"], tr["y_m"], name=f"antenna track {k + 1}", size=2))
            if traces:
                self.page.figure(Figure(f"Trajectory over the cloud: {path.name}", "E [m]", "N [m]", traces=traces,
                                        equal_axes=True, height_px=480))
            for k, q in enumerate(recs):
                if q.get("odometry"):
                    self.odometry(q["odometry"], f"{path.name}, recording {k + 1}" if len(recs) > 1 else path.name)

    def odometry(self, o: dict, name: str) -> None:
        """LiDAR odometry QC: the summary line, and per rotation the motion, the disagreement with the GNSS
        and the fused roll and pitch."""
        from mtls.georef.fusion import odometry_summary

        line = odometry_summary(o)
        self.page.text(line, css="note")
        self.md.append(f"\n{line}\n")
        per = o.get("per_rotation", [])
        reg = [e for e in per if "motion_m" in e]
        if not reg:
            return
        t0 = per[0]["time_gps_s"]
        tt = [round(e["time_gps_s"] - t0, 4) for e in reg]
        traces = [Trace("line", tt, [round(float(np.linalg.norm(e["motion_m"])) * 1e3, 3) for e in reg],
                        name="motion per rotation (registration)", size=2)]
        fused = [e for e in per if "gnss_disagreement_m" in e]
        if fused:
            traces.append(Trace("line", [round(e["time_gps_s"] - t0, 4) for e in fused],
                                [round(e["gnss_disagreement_m"] * 1e3, 3) for e in fused],
                                name="fused antenna - GNSS only", size=2))
        failed = [e for e in reg if not e.get("registered")]
        if failed:
            traces.append(Trace("scatter", [round(e["time_gps_s"] - t0, 4) for e in failed], [0.0] * len(failed),
                                name="registration failed (GNSS alone)", colour="#c33", size=7))
        self.page.figure(Figure(f"Odometry per rotation: {name}", "time from the first rotation [s]", "mm",
                                traces=traces))
        if fused:
            tf = [round(e["time_gps_s"] - t0, 4) for e in fused]
            self.page.figure(Figure(f"Fused roll and pitch: {name}", "time from the first rotation [s]", "degrees",
                                    traces=[Trace("line", tf, [e["rpy_deg"][0] for e in fused], name="roll", size=2),
                                            Trace("line", tf, [e["rpy_deg"][1] for e in fused], name="pitch",
                                                  size=2)]))

    def view3d(self) -> None:
        clouds = self.labels_clouds()
        if not clouds:
            return
        from mtls.io.detections import read_detections_csv

        self.section("3D view", "view3d")
        run_path, doc = self.res.runs[0]
        pc = self.cloud(clouds[0])
        idx = _every(pc.n_points, MAX_VIEW_POINTS)
        xyz = pc.xyz[idx]
        origin = np.floor(xyz.min(axis=0)) if idx.size else np.zeros(3)
        traces = [Trace("scatter3d", *(xyz - origin).T.round(3).tolist(), name="cloud (every "
                        f"{max(1, -(-pc.n_points // MAX_VIEW_POINTS))}th point)", size=1.5,
                        colour=np.asarray(pc["reflectance"])[idx].round(1).tolist() if "reflectance" in pc else "#999",
                        colour_label="R %", opacity=0.6)]
        csv_path = _output(run_path, doc, "csv")
        if csv_path is not None:
            det = read_detections_csv(csv_path)
            c = np.column_stack([det["x_m"], det["y_m"], det["z_m"]]) - origin
            traces.append(Trace("scatter3d", *c.T.round(3).tolist(), name=f"detections ({len(det)})", colour="#d62728",
                                size=4))
        self.page.text(f"Coordinates relative to E {origin[0]:.0f} m, N {origin[1]:.0f} m, h {origin[2]:.0f} m.",
                       css="note")
        self.page.figure(Figure(f"Detections over the cloud: {clouds[0].name}", "E [m]", "N [m]", z_label="h [m]",
                                traces=traces, height_px=640), ident="view3d")


def _output(results_file: Path, doc: dict[str, Any], key: str) -> Path | None:
    """An output a results file names (``doc["outputs"][key]``), found as written or beside the file."""
    name = doc.get("outputs", {}).get(key)
    return resolve(name, results_file.parent) if name else None


def _cloud_beside(qc_path: Path) -> Path | None:
    stem = qc_path.name[: -len(".qc.json")]
    for ext in (".las", ".laz", ".pcd", ".ply"):
        p = qc_path.with_name(stem + ext)
        if p.is_file():
            return p
    return None


def _fruit_per_detection(cloud, truth_path: Path, ids: np.ndarray) -> np.ndarray | None:
    """Per detection, the true fruit it holds (boxes with >= 10 of its points, as the metrics' hits)."""
    from mtls.evaluate.iod import overlap
    from mtls.io.boxes import read_truth

    if "detection_id" not in cloud:
        return None
    ov = overlap(cloud.xyz, cloud["detection_id"], read_truth(truth_path))
    hits = np.asarray((ov.counts >= 10).sum(axis=1)).ravel()
    pos = {int(d): k for k, d in enumerate(ov.detection_ids)}
    return np.array([hits[pos[int(i)]] if int(i) in pos else 0 for i in ids], np.int64)


def _pareto(recall: list[float], precision: list[float]) -> list[int]:
    """Indices of the combinations no other beats in both precision and recall, by recall."""
    order = sorted(range(len(recall)), key=lambda i: (-recall[i], -precision[i]))
    front, best_p = [], -1.0
    for i in order:
        if precision[i] > best_p:
            front.append(i)
            best_p = precision[i]
    return sorted(front, key=lambda i: recall[i])


def _f(v: Any) -> str:
    return "" if v in (None, "") else f"{float(v):.3f}"


def _num(v: str) -> Any:
    try:
        return float(v)
    except ValueError:
        return v


def build_report(folder: str | os.PathLike[str], *, title: str | None = None) -> tuple[str, str]:
    """The HTML page and the Markdown text of an output folder (see the module docstring).

    Raises
    ------
    ConfigError
        For a folder without results, or a results file of another format (naming the file and key).
    """
    res = collect(folder)
    name = title or f"mtls report: {Path(folder).resolve().name}"
    md = [f"# {name}"]
    rep = _Report(res, name, md)
    rep.page.text(f"Results found: {', '.join(res.kinds)}; the inputs and their provenance are at the end.",
                  css="note")
    for section in (rep.sweep, rep.scores, rep.counts, rep.block_map, rep.sizes, rep.views, rep.georef,
                    rep.reflectance, rep.features, rep.view3d, rep.provenance):
        section()
    return rep.page.render(), "\n".join(md) + "\n"


def write_report(folder: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *,
                 markdown: str | os.PathLike[str] | None = None, title: str | None = None) -> Path:
    """Write ``report.html`` (default ``<folder>/report.html``) and, when asked, the Markdown; returns the HTML path."""
    from mtls.io._files import atomic_path

    page, md = build_report(folder, title=title)
    dst = Path(out) if out else Path(folder) / "report.html"
    with atomic_path(dst) as tmp:
        tmp.write_text(page, encoding="utf-8")
    if markdown:
        with atomic_path(markdown) as tmp:
            tmp.write_text(md, encoding="utf-8")
    log.info("report: %s (%.1f MB)", dst, dst.stat().st_size / 1e6)
    return dst


def _float(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")
