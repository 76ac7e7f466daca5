"""Inputs and provenance: every results file's inputs with their SHA-256 (detect, georef, sweep, size, count-views,
orchard records; a pipeline stage's inputs that no results file lists, such as evaluate's truth, hashed as they are
now), the pipeline's stage keys, and each file's parameters and software versions."""

from __future__ import annotations

from mtls.report.context import ReportContext

__all__ = ["draw"]


def _stage_inputs(res, listed: set[str]) -> list[list[str]]:
    """Rows for the pipeline stages' input files that no results file lists and no stage wrote (evaluate's truth),
    with their SHA-256 as the files are now."""
    from mtls.provenance import file_sha256
    from mtls.report.collect import resolve

    written = {str(v) for st in res.stages.values() for v in st.get("outputs", {}).values()}
    rows = []
    for name, st in sorted(res.stages.items()):
        for key, value in sorted(st.get("inputs", {}).items()):
            if not isinstance(value, str) or value in listed or value in written:
                continue
            p = resolve(value, res.folder)
            if p is not None and p.is_file():
                rows.append([f"stage {name}", key, value, file_sha256(p)[:16]])
                listed.add(value)
    return rows


def draw(ctx: ReportContext) -> None:
    """The inputs table, the stage records and the parameters of every results file (always drawn, last)."""
    res = ctx.res
    ctx.section("Inputs and provenance", "provenance")
    rows, docs = [], []
    sized = [(p.with_suffix(".json"), doc) for p, doc, _ in res.sizes + res.views]
    orchard = [(p.with_name(p.name[: -len("trees.csv")] + "orchard.json"), doc) for p, doc in
               res.orchard_records.items()]
    listed: set[str] = set()
    for path, doc in res.qc + res.runs + ([res.sweep] if res.sweep else []) + sized + orchard:
        for name, inp in doc.get("inputs", {}).items():
            if isinstance(inp, dict):
                rows.append([path.name, name, inp.get("path", ""), str(inp.get("sha256", ""))[:16]])
                listed.add(str(inp.get("path", "")))
        docs.append((path, doc))
    rows += _stage_inputs(res, listed)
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
