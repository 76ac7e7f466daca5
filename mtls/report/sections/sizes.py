"""The fruit sizes of ``mtls size``: per method the fruit it sized and their diameters, each method against the
masks', and, beside the twin's truth, against the true diameters."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mtls.report.collect import read_csv_rows
from mtls.report.context import ReportContext, to_float
from mtls.report.figure import Figure, Trace

__all__ = ["draw", "true_diameters", "METHODS"]

METHODS = ("mask", "chromaticity", "scanline", "sphere")  #: the diameter columns of sizes.csv, in order


def true_diameters(csv_path: Path, rows: list[dict[str, str]]) -> np.ndarray | None:
    """The twin's true diameter of each sized fruit (``truth_apples.csv`` beside the sizes or one folder up:
    the nearest true centre within 5 cm, NaN beyond), or None without that file."""
    from scipy.spatial import cKDTree

    for folder in (csv_path.parent, csv_path.parent.parent):
        path = folder / "truth_apples.csv"
        if path.is_file():
            truth = read_csv_rows(path)
            if not truth or not {"x_m", "y_m", "z_m", "diameter_m"} <= set(truth[0]):
                return None
            c = np.array([[to_float(t["x_m"]), to_float(t["y_m"]), to_float(t["z_m"])] for t in truth])
            xyz = np.array([[to_float(r.get("x_m")), to_float(r.get("y_m")), to_float(r.get("z_m"))] for r in rows])
            if not len(xyz):
                return None
            dist, idx = cKDTree(c).query(xyz)
            diam = np.array([to_float(t["diameter_m"]) for t in truth])
            return np.where(dist < 0.05, diam[idx], np.nan)
    return None


def draw(ctx: ReportContext) -> None:
    """mtls size: per method the fruit it sized and their diameters, and each method against the masks'."""
    if not ctx.res.sizes:
        return
    ctx.section("Fruit sizes", "sizes")
    methods = METHODS
    for csv_path, doc, rows in ctx.res.sizes:
        d = {m: np.array([to_float(r.get(f"diameter_{m}_m")) for r in rows]) * 1e3 for m in methods}
        table = []
        for m in methods:
            v = d[m][np.isfinite(d[m])]
            both = np.isfinite(d[m]) & np.isfinite(d["mask"])
            diff = (d[m] - d["mask"])[both] if m != "mask" else np.zeros(0)
            table.append([m, int(v.size), round(float(v.mean()), 1) if v.size else "",
                          round(float(v.std()), 1) if v.size > 1 else "",
                          round(float(np.abs(diff).mean()), 2) if diff.size else "",
                          round(float(diff.mean()), 2) if diff.size else ""])
        ctx.subheading(csv_path.name)
        s = doc.get("summary", {})
        ctx.note(f"{s.get('sized', 0)} of {s.get('fruit', 0)} LiDAR fruit sized from masks, from "
                 f"{s.get('sized_views', 0)} views in {s.get('frames', 0)} frames.")
        ctx.table(["method", "fruit", "mean diameter mm", "sd mm", "mean absolute difference from mask mm",
                   "difference from mask mm"], table, ident="sizes-table")
        true = true_diameters(csv_path, rows)
        if true is not None:
            from mtls.sizing.metrics import diameter_metrics

            mt = []
            for m in methods:
                g = diameter_metrics(d[m] / 1e3, true)
                if g["n"]:
                    mt.append([m, g["n"], round(g["mae_mm"], 2), round(g["mbe_mm"], 2), round(g["mape_pct"], 1),
                               round(g["rmse_mm"], 2), round(g["r2"], 2)])
            ctx.note("Against the true diameters of truth_apples.csv (each fruit's nearest true centre within 5 cm):")
            ctx.table(["method", "fruit", "MAE mm", "MBE mm", "MAPE %", "RMSE mm", "R²"], mt,
                      ident="sizes-truth-table")
        traces = [Trace("scatter", d["mask"][ok].round(2).tolist(), d[m][ok].round(2).tolist(), name=m, size=5)
                  for m in methods[1:] if (ok := np.isfinite(d["mask"]) & np.isfinite(d[m])).any()]
        if traces:
            lo = float(np.nanmin(d["mask"])) if np.isfinite(d["mask"]).any() else 0.0
            hi = float(np.nanmax(d["mask"])) if np.isfinite(d["mask"]).any() else 1.0
            traces.append(Trace("line", [lo, hi], [lo, hi], name="equal", colour="#999", size=1))
            ctx.page.figure(Figure(f"Diameters by method against the masks': {csv_path.name}",
                                   "mask diameter [mm]", "diameter [mm]", traces=traces))
