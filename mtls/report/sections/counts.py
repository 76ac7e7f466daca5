"""Counts: per input (detect's run.json) and per tree from the tables ``mtls orchard`` wrote (its trees.csv,
fruit.csv and yield.csv); the report finds no trees itself, it says where the tables are missing.

The per-tree table is trees.csv as it is: the tree ids as written (from 0 along the row axis), its ``fruit``
column as "detections" (the fruit found on the tree) and, where mtls orchard was given the truth, its
``truth_fruit`` column as "labelled fruit" (the truth boxes on the same tree): two quantities of one tree, one
table, in the HTML and the Markdown alike."""

from __future__ import annotations

import numpy as np

from mtls.report.collect import resolve
from mtls.report.context import MAX_VIEW_POINTS, ReportContext, every_kth, number_or_text
from mtls.report.figure import Figure, Trace, map_ranges

__all__ = ["draw", "block_map", "NO_TREES", "TREE_NOTE", "tree_rows"]

#: the per-tree table's note: the ids' base and what each count is
TREE_NOTE = ("Tree ids count from 0 along the row axis, as in mtls orchard's trees.csv and fruit.csv. Detections: "
             "the fruit mtls detect found on the tree (trees.csv's fruit column); labelled fruit: the truth boxes "
             "whose centre lies on the same tree (truth_fruit, when mtls orchard was given the truth).")

#: trees.csv's columns shown besides the counts, and their headers
_EXTRA = (("x_m", "E [m]"), ("y_m", "N [m]"), ("canopy_height_m", "canopy height [m]"),
          ("volume_voxels_m3", "canopy volume [m³]"))

#: the note of a detect folder without orchard tables
NO_TREES = ("No per-tree counts: this folder holds no tables of mtls orchard (<stem>.trees.csv). Run "
            "mtls orchard CLOUD --detections DETECT_DIR -o OUT and report OUT, or a folder holding both.")


def draw(ctx: ReportContext) -> None:
    """The detections per input, and per orchard trees.csv its table, bars, the yield map at the trunks over the
    cloud's top view and the fruit size and height histograms."""
    res = ctx.res
    if not res.runs and not res.trees:
        return
    ctx.section("Counts", "counts")
    if res.runs:
        names = [p.name[: -len(".run.json")] for p, _ in res.runs]
        dets = [int(d["counts"].get("detections", 0)) for _, d in res.runs]
        cols = ["input", "points", "above R_th", "inliers", "clusters", "after split", "detections"]
        keys = ("input_points", "above_threshold", "inliers", "segmentation_clusters", "split_clusters",
                "detections")
        ctx.table(cols, [[n] + [d["counts"].get(k, "") for k in keys] for n, (_, d) in zip(names, res.runs)])
        ctx.page.figure(Figure("Detections per input", "input", "detections", traces=[Trace("bar", names, dets)]))
        if not res.trees:
            ctx.note(NO_TREES)
    for path, rows in res.trees:
        _trees(ctx, path, rows)


def tree_rows(rows: list[dict[str, str]]) -> tuple[list[str], list[list]]:
    """The per-tree table of a trees.csv: its columns and rows (tree id, detections, labelled fruit where known,
    then the trunk and canopy columns present)."""
    truth = "truth_fruit" in rows[0]
    extra = [(c, h) for c, h in _EXTRA if c in rows[0]]
    cols = ["tree", "detections"] + (["labelled fruit"] if truth else []) + [h for _, h in extra]
    body = [[int(r["tree_id"]), int(float(r["fruit"]))] + ([int(float(r["truth_fruit"]))] if truth else [])
            + [number_or_text(r[c]) for c, _ in extra] for r in rows]
    return cols, body


def _trees(ctx: ReportContext, path, rows: list[dict[str, str]]) -> None:
    ids = [r["tree_id"] for r in rows]
    fruit = [int(float(r["fruit"])) for r in rows]
    ctx.subheading(f"Per tree ({path.parent.name}/{path.name})", f"Per tree ({path.name})")
    if not rows:
        ctx.note("No trees were found in this row.")
        return
    cols, body = tree_rows(rows)
    ctx.note(TREE_NOTE)
    ctx.table(cols, body, ident=f"trees-{path.name[: -len('.trees.csv')] or 'row'}")
    bars = [Trace("bar", [f"tree {i}" for i in ids], fruit, name="detections")]
    if "truth_fruit" in rows[0]:
        bars.append(Trace("bar", [f"tree {i}" for i in ids], [int(float(r["truth_fruit"])) for r in rows],
                          name="labelled fruit"))
    ctx.page.figure(Figure("Fruit per tree", "tree", "fruit", traces=bars))
    if "x_m" in rows[0] and "y_m" in rows[0]:
        x = [float(r["x_m"]) for r in rows]
        y = [float(r["y_m"]) for r in rows]
        traces = []
        ranges = map_ranges(x, y, margin_m=1.0)
        rec = ctx.res.orchard_records.get(path)
        cloud_path = resolve(rec["inputs"]["cloud"]["path"], path.parent) if rec else None
        if cloud_path is not None:  # the orthographic top view under the trees
            pc = ctx.cloud(cloud_path)
            if pc.n_points:
                lo, hi = pc.bounds
                ranges = map_ranges([lo[0], hi[0], *x], [lo[1], hi[1], *y], margin_m=1.0)
            idx = every_kth(pc.n_points, MAX_VIEW_POINTS)
            traces.append(Trace("scatter", pc.xyz[idx, 0].tolist(), pc.xyz[idx, 1].tolist(),
                                name="cloud (top view)", colour="#9a9", size=2, opacity=0.4))
        traces.append(Trace("scatter", x, y, colour=fruit, colour_label="fruit", size=14,
                            text=[f"tree {i}: {f} detections" for i, f in zip(ids, fruit)], name="trees"))
        ctx.page.figure(Figure("Yield map: fruit per tree at its trunk, over the cloud (UTM)", "E [m]",
                               "N [m]", traces=traces, equal_axes=True, height_px=480, x_range=ranges[0],
                               y_range=ranges[1], metre_ticks=True))
    for col, label in (("diameter_m", "fruit diameter [mm]"), ("height_m", "fruit height above the ground [m]")):
        vals = [float(r[col]) for r in ctx.res.fruit.get(path, []) if r.get(col) not in (None, "", "nan")]
        vals = [v for v in vals if np.isfinite(v)]
        if vals:
            scale = 1000.0 if col == "diameter_m" else 1.0
            h, e = np.histogram(np.asarray(vals) * scale, bins=30)
            ctx.page.figure(Figure(f"Fruit {label.split(' [')[0].replace('fruit ', '')} ({len(vals)} fruit)",
                                   label, "fruit", traces=[Trace("bar", ((e[:-1] + e[1:]) / 2).round(3).tolist(),
                                                                 h.tolist())]))


def block_map(ctx: ReportContext) -> None:
    """Fruit per UTM cell summed over every row's ``<stem>.yield.csv`` (a block when several rows are in the
    folder); a note names the rows whose yield table is missing."""
    res = ctx.res
    missing = [p for p, _ in res.trees if p not in res.yields]
    if missing:
        names = ", ".join(p.name[: -len("trees.csv")] + "yield.csv" for p in missing)
        ctx.note(f"No yield table {names} beside the trees table (mtls orchard writes it): run mtls orchard again "
                 "for the block's map per cell.")
    tables = [res.yields[p] for p, _ in res.trees if p in res.yields]
    filled = [m for m in tables if len(m["fruit"])]
    if not filled:
        return
    cell = float(filled[0]["x_max_m"][0] - filled[0]["x_min_m"][0])
    same = [m for m in filled if np.allclose(m["x_max_m"] - m["x_min_m"], cell)]
    if len(same) < len(filled):
        ctx.note(f"{len(filled) - len(same)} yield table(s) of another cell size than {cell:g} m are not in the map.")
    n_rows = len(tables) - (len(filled) - len(same))
    cells: dict[tuple[float, float], int] = {}
    for m in same:
        for a, b, n in zip(m["x_min_m"].tolist(), m["y_min_m"].tolist(), m["fruit"].tolist()):
            cells[(a, b)] = cells.get((a, b), 0) + int(n)
    keys = sorted(cells)
    x0 = np.array([k[0] for k in keys])
    y0 = np.array([k[1] for k in keys])
    half = cell / 2
    x_range, y_range = map_ranges(np.r_[x0, x0 + cell], np.r_[y0, y0 + cell], margin_m=cell)
    ctx.page.figure(Figure(f"Yield map: fruit per {cell:g} m cell (UTM), {n_rows} row(s)",
                           "E [m]", "N [m]", traces=[Trace("scatter", (x0 + half).tolist(), (y0 + half).tolist(),
                                                           colour=[cells[k] for k in keys],
                                                           colour_label="fruit per cell", size=12, symbol="square")],
                           equal_axes=True, metre_ticks=True, x_range=x_range, y_range=y_range))
