"""The per-step table (Table 2 of Gené-Mola et al. 2019): S, S+M1, S+M2, S+M3, each with and without FPr.

Segmentation runs once; each splitter and the false-positive filter run on its
result, and every row carries the localisation/identification scores and its time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from mtls.cloud import Boxes, PointCloud
from mtls.cluster.detect import detect
from mtls.evaluate.metrics import evaluate_points
from mtls.params import DetectionParams

__all__ = ["step_table", "format_step_table", "STEPS"]

#: (row name, split method, false-positive filter)
STEPS = (("S", "none", False), ("S+M1", "m1", False), ("S+M2", "m2", False), ("S+M3", "m3", False),
         ("S+FPr", "none", True), ("S+M1+FPr", "m1", True), ("S+M2+FPr", "m2", True), ("S+M3+FPr", "m3", True))


def step_table(cloud: PointCloud, truth: Boxes, params: DetectionParams | None = None, *,
               progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """One row per step: name, scores (as in :class:`~mtls.evaluate.metrics.Scores`), seconds, detections;
    ``progress`` is called with each step and each of its detector stages."""
    params = params or DetectionParams()
    rows = []
    for name, split, fp in STEPS:
        t0 = time.perf_counter()
        say = None if progress is None else (lambda stage, name=name: progress(f"{name}: {stage}"))
        res = detect(cloud, params, split=split, fp_filter=fp, progress=say)
        dt = time.perf_counter() - t0
        s = evaluate_points(cloud.xyz, res.labels, truth).as_dict()
        rows.append(dict(s, step=name, seconds=dt, timings_s=res.timings_s))
    return rows


def format_step_table(rows: list[dict[str, Any]], *, markdown: bool = False) -> str:
    """The table as text (or Markdown); the seconds column only when every row has one."""
    timed = all("seconds" in r for r in rows)
    head = ["step", "Success_L %", "FDR_L %", "Success_ID %", "FDR_ID %", "F1", "detections"] + (["s"] if timed else [])
    body = [[r["step"], f"{100 * r['success_l']:.1f}", f"{100 * r['fdr_l']:.1f}", f"{100 * r['success_id']:.1f}",
             f"{100 * r['fdr_id']:.1f}", f"{r['f1']:.3f}", str(r["n_detections"])]
            + ([f"{r['seconds']:.2f}"] if timed else []) for r in rows]
    if markdown:
        out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        out += ["| " + " | ".join(b) + " |" for b in body]
        return "\n".join(out)
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:>{w}}}" for w in widths)
    return "\n".join([fmt.format(*head)] + [fmt.format(*b) for b in body])



