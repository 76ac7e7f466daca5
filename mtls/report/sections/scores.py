"""Localisation and identification (Section 2.4): the scores of ``mtls evaluate`` and the per-step table, Table 2,
of ``mtls steps``."""

from __future__ import annotations

from mtls.report.context import ReportContext, pct
from mtls.report.figure import Figure, Trace

__all__ = ["draw"]


def draw(ctx: ReportContext) -> None:
    """The scores table and, per steps file, Table 2 with its F1 per step."""
    res = ctx.res
    if not res.scores and not res.steps:
        return
    ctx.section("Scores (Section 2.4): localisation and identification", "scores")
    if res.scores:
        rows = [[p.parent.name + "/" + p.name if p.name == "scores.json" else str(p), s["gt"],
                 s.get("n_detections", ""), s["tp_l"], s["fp_l"], pct(s["success_l"]), pct(s["fdr_l"]), s["tp_id"],
                 s["fp_id"], pct(s["success_id"]), pct(s["fdr_id"]), f"{float(s['f1']):.3f}"] for p, s in res.scores]
        ctx.table(["scores", "GT", "detections", "TP_L", "FP_L", "Success_L %", "FDR_L %", "TP_ID", "FP_ID",
                   "Success_ID %", "FDR_ID %", "F1"], rows, ident="scores-table")
    for _path, steps in res.steps:
        ctx.subheading("Per step (Table 2)")
        ctx.table(["step", "Success_L %", "FDR_L %", "Success_ID %", "FDR_ID %", "F1", "detections"],
                  [[r["step"], pct(r["success_l"]), pct(r["fdr_l"]), pct(r["success_id"]), pct(r["fdr_id"]),
                    f"{float(r['f1']):.3f}", r["n_detections"]] for r in steps], ident="steps-table")
        ctx.page.figure(Figure("F1 per step", "step", "F1", traces=[
            Trace("bar", [r["step"] for r in steps], [float(r["f1"]) for r in steps])]))
