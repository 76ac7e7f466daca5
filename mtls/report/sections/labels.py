"""The review of ``mtls label``: how many detections were accepted, rejected, split or merged and how many fruit
were labelled, and every detection with its status, each row a link target (``#det-<id>``: the detection's id
in the detections CSV and in the labelled cloud)."""

from __future__ import annotations

from mtls.report.context import ReportContext

__all__ = ["draw", "STATUSES"]

#: the statuses mtls label writes in reviewed.csv, in the order the summary names them
STATUSES = ("accepted", "rejected", "split", "merged", "pending")


def draw(ctx: ReportContext) -> None:
    """Per labels folder: the summary line and the table of every reviewed detection."""
    if not ctx.res.labels:
        return
    ctx.section("Reviewed detections (mtls label)", "labels")
    for path, doc, rows in ctx.res.labels:
        ctx.subheading(path.parent.name)
        counts = doc.get("status", {})
        ctx.note(f"{doc['fruit']} fruit labelled; of {doc['candidates']} detections {doc['reviewed']} reviewed: "
                 + ", ".join(f"{counts.get(s, 0)} {s}" for s in STATUSES)
                 + f" (journal revision {doc['revision']}). Each detection's row is #det-ID on this page.")
        if not rows:
            continue
        table = [[r["id"], r["x_m"], r["y_m"], r["z_m"], r["n_points"], r["status"], r["fruit"] or "-",
                  r.get("probability") or "-"] for r in rows]
        ctx.table(["detection", "x_m", "y_m", "z_m", "points", "status", "fruit", "probability"], table,
                  ident="labels-table", row_classes=[r["status"] for r in rows],
                  row_ids=[f"det-{r['id']}" for r in rows])
