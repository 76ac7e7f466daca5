"""The pipeline's Markdown report: inputs and provenance, georeferencing QC, detections, scores, per-step table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mtls import __version__

__all__ = ["pipeline_report"]


def _rel(path: Path, out: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(out.resolve()))
    except ValueError:
        return str(path)


def _qc_lines(qc: dict[str, Any]) -> list[str]:
    recs = qc.get("recordings", [qc])
    lines = ["| recording | points written | time source | LiDAR-GNSS offset (s) | heading |",
             "|---:|---:|---|---:|---|"]
    for k, q in enumerate(recs, start=1):
        lines.append(f"| {k} | {q['counts']['output_points']:,} | {q['time']['source']} | "
                     f"{q['time_offset_s']:+.6f} | {q['heading_source']} |")
    return lines


def pipeline_report(pipe: Any, clouds: list[Path], res: Any) -> str:
    """The report's text (deterministic: no clock times, paths relative to the output folder)."""
    from mtls.evaluate.steps import format_step_table

    out = Path(pipe.out)
    lines = ["# mtls pipeline report", "", f"mtls {__version__}. Stages: "
             + ", ".join(f"{k} ({v})" for k, v in res.stages.items()) + ".", ""]
    lines += ["## Inputs", "", "| input | SHA-256 |", "|---|---|"]
    from mtls.provenance import file_sha256

    named = [*pipe.lidar, *pipe.gnss] + ([Path(pipe.rig)] if pipe.rig else []) + list(pipe.cloud)
    if pipe.truth is not None and Path(pipe.truth).is_file():
        named.append(Path(pipe.truth))
    for p in named:
        lines.append(f"| `{Path(p).name}` | `{file_sha256(p)[:16]}…` |")
    lines.append("")
    if "georef" in res.outputs:
        qc = json.loads(Path(res.outputs["georef"]["qc"]).read_text(encoding="utf-8"))["qc"]
        lines += ["## Georeferencing", "", *(_qc_lines(qc)), "",
                  f"Cloud: `{_rel(res.outputs['georef']['cloud'], out)}`.", ""]
    lines += ["## Detection", ""]
    d = pipe.detect
    what = (f"the calibrated detector `{Path(d['model']).name}`" if d.get("model")
            else f"the paper's detector (split {d.get('split', 'm2')}, FP filter "
                 f"{'on' if d.get('fp_filter', True) else 'off'}, R_th {pipe.params.reflectance_min_pct:g} %)")
    lines += [f"{res.detections} detections by {what}.", ""]
    for c in clouds:
        lines.append(f"- `{c.name}`: `{_rel(out / 'detect' / (c.stem + '.detections.csv'), out)}`")
    lines.append("")
    if res.scores is not None:
        s = res.scores
        lines += ["## Scores (Section 2.4)", "",
                  "| GT | TP_L | FP_L | Success_L | FDR_L | TP_ID | FP_ID | Success_ID | FDR_ID | F1 |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
                  (f"| {s['gt']} | {s['tp_l']} | {s['fp_l']} | {100 * s['success_l']:.1f} % | "
                   f"{100 * s['fdr_l']:.1f} % | {s['tp_id']} | {s['fp_id']} | {100 * s['success_id']:.1f} % | "
                   f"{100 * s['fdr_id']:.1f} % | {s['f1']:.3f} |"), ""]
    if "steps" in res.outputs:
        rows = json.loads(Path(res.outputs["steps"]["steps"]).read_text(encoding="utf-8"))
        lines += ["## Per step (Table 2)", "", format_step_table(rows, markdown=True), ""]
    return "\n".join(lines)
