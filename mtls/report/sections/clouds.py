"""The sections drawn from the labelled clouds of ``mtls detect``: reflectance per class (Fig. 7b), the cluster
features of Fig. A1/A2 (V, P, R̄, Ψ) coloured by the true fruit in each cluster, and a 3D view of the detections
over every k-th point of the cloud."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mtls.report.context import MAX_VIEW_POINTS, ReportContext, every_kth, output_of
from mtls.report.figure import Figure, Trace

__all__ = ["reflectance", "features", "view3d", "fruit_per_detection"]


def reflectance(ctx: ReportContext) -> None:
    """Reflectance histograms per class: the cloud's ``classification``, or its detections against the rest."""
    clouds = ctx.labels_clouds()
    if not clouds:
        return
    from mtls.evaluate.reflectance import DEFAULT_CLASS_NAMES

    ctx.section("Reflectance per class (Fig. 7b)", "reflectance")
    for path in clouds:
        pc = ctx.cloud(path)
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
        ctx.table(["class", "points", "mean R %", "std R %"], rows)
        ctx.page.figure(Figure(f"Reflectance per class: {path.name}", "apparent reflectance R [%]", "density",
                               traces=traces))


def features(ctx: ReportContext) -> None:
    """V against P and Ψ against R̄ of every detection, coloured by its true fruit when the results name a truth."""
    if not ctx.res.runs:
        return
    from mtls.io.detections import read_detections_csv

    truth_path = ctx.res.truth_path()
    ctx.section("Cluster features (Fig. A1/A2)", "features")
    for run_path, doc in ctx.res.runs:
        csv_path = output_of(run_path, doc, "csv")
        if csv_path is None:
            continue
        det = read_detections_csv(csv_path)
        if not det["id"].size:  # a dict of columns: its len() is the number of columns, not of detections
            continue
        n_fruit, label = None, "fruit in the cluster"
        labels_path = output_of(run_path, doc, "labels")
        if truth_path is not None and labels_path is not None:
            n_fruit = fruit_per_detection(ctx.cloud(labels_path), truth_path, det["id"])
        if n_fruit is None:
            ctx.page.text("No truth boxes named by these results: the features are shown without the number "
                          "of fruit per cluster.", css="note")
            colour: Any = None
        else:
            colour = n_fruit.tolist()
        v = det["volume_m3"]
        ctx.page.figure(Figure(f"V against P: {csv_path.name}", "P (points)", "V [m³]", traces=[
            Trace("scatter", det["n_points"].tolist(), v.tolist(), colour=colour, colour_label=label, size=5)]))
        ctx.page.figure(Figure(f"Ψ against R̄: {csv_path.name}", "R̄ (mean reflectance) [%]", "Ψ", traces=[
            Trace("scatter", det["mean_reflectance_pct"].tolist(), det["psi"].tolist(), colour=colour,
                  colour_label=label, size=5)]))


def fruit_per_detection(cloud, truth_path: Path, ids: np.ndarray) -> np.ndarray | None:
    """Per detection, the true fruit it holds (boxes with >= 10 of its points, as the metrics' hits)."""
    from mtls.evaluate.iod import overlap
    from mtls.io.boxes import read_truth

    if "detection_id" not in cloud:
        return None
    ov = overlap(cloud.xyz, cloud["detection_id"], read_truth(truth_path))
    hits = np.asarray((ov.counts >= 10).sum(axis=1)).ravel()
    pos = {int(d): k for k, d in enumerate(ov.detection_ids)}
    return np.array([hits[pos[int(i)]] if int(i) in pos else 0 for i in ids], np.int64)


def view3d(ctx: ReportContext) -> None:
    """The first run's detections over every k-th point of its labelled cloud, in 3D."""
    clouds = ctx.labels_clouds()
    if not clouds:
        return
    from mtls.io.detections import read_detections_csv

    ctx.section("3D view", "view3d")
    run_path, doc = ctx.res.runs[0]
    pc = ctx.cloud(clouds[0])
    idx = every_kth(pc.n_points, MAX_VIEW_POINTS)
    xyz = pc.xyz[idx]
    origin = np.floor(xyz.min(axis=0)) if idx.size else np.zeros(3)
    x, y, z = (xyz - origin).T.round(3).tolist()
    traces = [Trace("scatter3d", x, y, z, name="cloud (every "
                    f"{max(1, -(-pc.n_points // MAX_VIEW_POINTS))}th point)", size=1.5,
                    colour=np.asarray(pc["reflectance"])[idx].round(1).tolist() if "reflectance" in pc else "#999",
                    colour_label="R %", opacity=0.6)]
    csv_path = output_of(run_path, doc, "csv")
    if csv_path is not None:
        det = read_detections_csv(csv_path)
        c = np.column_stack([det["x_m"], det["y_m"], det["z_m"]]) - origin
        cx, cy, cz = c.T.round(3).tolist()
        traces.append(Trace("scatter3d", cx, cy, cz, name=f"detections ({det['id'].size})", colour="#d62728",
                            size=4))
    ctx.page.text(f"Coordinates relative to E {origin[0]:.0f} m, N {origin[1]:.0f} m, h {origin[2]:.0f} m.",
                  css="note")
    ctx.page.figure(Figure(f"Detections over the cloud: {clouds[0].name}", "E [m]", "N [m]", z_label="h [m]",
                           traces=traces, height_px=640), ident="view3d")
