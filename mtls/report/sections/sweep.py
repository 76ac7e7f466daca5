"""The parameter sweep: the badges, the pooled table (the best by F1, failed combinations marked), the metrics
against each swept key (the best over the other keys at each value) and the precision-recall front."""

from __future__ import annotations

from typing import Any

from mtls.evaluate.sweep import format_value
from mtls.report.context import ReportContext, fixed3
from mtls.report.figure import Figure, Trace

__all__ = ["draw", "pareto_front", "METRICS"]

METRICS = (("f1", "F1", "solid"), ("precision", "precision", "dash"), ("recall", "recall", "dot"))


def draw(ctx: ReportContext) -> None:
    """The sweep section (see the module docstring)."""
    res = ctx.res
    if not res.sweep:
        return
    path, doc = res.sweep
    ctx.section("Parameter sweep", "sweep")
    combos = {c["index"]: c for c in doc["combinations"]}
    pooled = [r for r in res.sweep_rows if r["input"] == "pooled"]
    failed = {int(r["combination"]) for r in res.sweep_rows if r["status"] != "ok"}
    n_inputs = len({r["input"] for r in res.sweep_rows} - {"pooled"})
    ctx.page.badges([(f"{len(combos)} combinations", False), (f"{n_inputs} input(s)", False),
                     (f"{len(failed)} failed", bool(failed)), (f"ran on: {doc.get('where', '')}", False)])
    ctx.md.append(f"\n{len(combos)} combinations on {n_inputs} input(s); {len(failed)} failed.\n")
    ok = [r for r in pooled if r["status"] == "ok"]
    ranked = sorted(ok, key=lambda r: (-float(r["f1"]), int(r["combination"])))
    keys = list(dict.fromkeys(k for c in combos.values() for k in c["values"]))  # the grid's order
    rows, classes = [], []
    best = doc.get("best")
    shown = ranked[:25] + [r for r in pooled if r["status"] != "ok"]
    for r in shown:
        c = combos[int(r["combination"])]
        rows.append([r["combination"], *[format_value(c["values"].get(k)) for k in keys], r["status"],
                     fixed3(r.get("f1")), fixed3(r.get("precision")), fixed3(r.get("recall")),
                     r.get("n_detections", ""), r.get("error", "")])
        classes.append("failed" if r["status"] != "ok" else ("best" if int(r["combination"]) == best else ""))
    ctx.page.text(f"Pooled over the inputs; the best {min(25, len(ranked))} by F1, then any failed combination.",
                  css="note")
    ctx.table(["#", *keys, "status", "F1", "precision", "recall", "detections", "error"], rows,
              row_classes=classes, left=1 + len(keys), ident="sweep-table")
    for key in keys:
        _metric_against(ctx, key, combos, ok)
    if ok:
        p = [float(r["precision"]) for r in ok]
        q = [float(r["recall"]) for r in ok]
        front = pareto_front(q, p)
        ctx.page.figure(Figure("Precision-recall front (pooled, each combination)", "recall", "precision", traces=[
            Trace("scatter", q, p, name="combinations", colour=[float(r["f1"]) for r in ok], colour_label="F1",
                  text=[combos[int(r["combination"])]["label"] for r in ok]),
            Trace("line", [q[i] for i in front], [p[i] for i in front], name="front", colour="#d62728")]))


def _metric_against(ctx: ReportContext, key: str, combos: dict[int, Any], ok: list[dict[str, str]]) -> None:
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
              for m, label, dash in METRICS]
    best = max(values, key=lambda v: float(by_value[v]["f1"]))
    vl = [(best, f"best {key.split('.')[-1]} = {format_value(best)}")] if numeric else []
    ctx.page.figure(Figure(f"Metrics against {key} (best over the other keys)", key, "score", traces=traces,
                           vlines=vl))


def pareto_front(recall: list[float], precision: list[float]) -> list[int]:
    """Indices of the combinations no other beats in both precision and recall, by recall."""
    order = sorted(range(len(recall)), key=lambda i: (-recall[i], -precision[i]))
    front, best_p = [], -1.0
    for i in order:
        if precision[i] > best_p:
            front.append(i)
            best_p = precision[i]
    return sorted(front, key=lambda i: recall[i])
