"""The pipeline's Markdown report: its stages, inputs and detector, then the sections of the HTML report.

Everything after the detector's line is :func:`mtls.report.build.build_markdown` of the output folder: the same
sections and tables, drawn from the same files, as the ``report.html`` beside it (georeferencing QC with the
offset applied and the one measured, the counts per input and per tree, the scores and Table 2, provenance), so
``report.md`` and ``report.html`` show one set of numbers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mtls import __version__

__all__ = ["pipeline_report"]


def _rel(path: Path, out: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(out.resolve()))
    except ValueError:
        return str(path)


def pipeline_report(pipe: Any, clouds: list[Path], res: Any, *, read: dict[Path, Any] | None = None) -> str:
    """The report's text (deterministic: no clock times, paths relative to the output folder); ``read``: the
    clouds read, by path, shared with the HTML report (:func:`mtls.report.build.build_report`)."""
    from mtls.provenance import file_sha256
    from mtls.report.build import build_markdown

    out = Path(pipe.out)
    lines = ["# mtls pipeline report", "", f"mtls {__version__}. Stages: "
             + ", ".join(f"{k} ({v})" for k, v in res.stages.items()) + ".", ""]
    lines += ["## Inputs", "", "| input | SHA-256 |", "|---|---|"]
    named = [*pipe.lidar, *pipe.gnss] + ([Path(pipe.rig)] if pipe.rig else []) + list(pipe.cloud)
    if pipe.truth is not None and Path(pipe.truth).is_file():
        named.append(Path(pipe.truth))
    for p in named:
        lines.append(f"| `{Path(p).name}` | `{file_sha256(p)[:16]}…` |")
    lines.append("")
    if "georef" in res.outputs:
        lines += [f"Georeferenced cloud: `{_rel(res.outputs['georef']['cloud'], out)}`.", ""]
    lines += ["## Detection", ""]
    d = pipe.detect
    what = (f"the calibrated detector `{Path(d['model']).name}`" if d.get("model")
            else f"the paper's detector (split {d.get('split', 'm2')}, FP filter "
                 f"{'on' if d.get('fp_filter', True) else 'off'}, R_th {pipe.params.reflectance_min_pct:g} %)")
    lines += [f"{res.detections} detections by {what}.", ""]
    for c in clouds:
        lines.append(f"- `{c.name}`: `{_rel(out / 'detect' / (c.stem + '.detections.csv'), out)}`")
    lines.append("")
    body = build_markdown(out, clouds=read).splitlines()
    return "\n".join(lines + body[1:]) + "\n"  # the sections, without the HTML report's title
