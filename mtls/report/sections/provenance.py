"""Inputs and provenance: every results file's inputs with their SHA-256, the pipeline's stage keys, and each
file's parameters and software versions."""

from __future__ import annotations

from mtls.report.context import ReportContext

__all__ = ["draw"]


def draw(ctx: ReportContext) -> None:
    """The inputs table, the stage records and the parameters of every results file (always drawn, last)."""
    res = ctx.res
    ctx.section("Inputs and provenance", "provenance")
    rows, docs = [], []
    sized = [(p.with_suffix(".json"), doc) for p, doc, _ in res.sizes + res.views]
    for path, doc in res.qc + res.runs + ([res.sweep] if res.sweep else []) + sized:
        for name, inp in doc["inputs"].items():
            if isinstance(inp, dict):
                rows.append([path.name, name, inp.get("path", ""), str(inp.get("sha256", ""))[:16]])
        docs.append((path, doc))
    if rows:
        ctx.table(["results file", "input", "path", "SHA-256 (first 16)"], rows, left=3)
    for name, st in sorted(res.stages.items()):
        ctx.page.details(f"pipeline stage {name}: key {st.get('key', '')[:16]}", st)
    for path, doc in docs:
        keep = {k: doc[k] for k in ("params", "software", "command", "split", "fp_filter", "execution") if k in doc}
        ctx.page.details(f"{path.name}: parameters and versions", keep)
    kinds = ", ".join(res.kinds)
    ctx.page.text(f"Results found: {kinds}.", css="note")
    ctx.md.append(f"\nResults found: {kinds}.")
