"""``mtls report DIR``: one self-contained HTML page (and its Markdown twin) from any mtls output folder.

Sections (:mod:`mtls.report.sections`), each present when the folder holds what it needs
(:func:`mtls.report.collect.collect`):

- counts per input (detect's run.json) and per tree (orchard's trees.csv), the block's yield map per UTM
  cell (orchard's yield.csv): the report runs no stage, it draws the tables the commands wrote and says
  which are missing;
- the localisation and identification table (evaluate) and the per-step table, Table 2 (steps);
- the sweep: metrics against each swept key (best pooled F1 over the other keys at each value),
  the precision-recall front, the pooled table with failed combinations marked;
- fruit sizes (size) and counts across camera views (count-views);
- reflectance per class like Fig. 7b (a cloud with ``classification``, or detections against the rest);
- the cluster features of Fig. A1/A2 (V, P, R̄, Ψ) coloured by the number of true fruit in the cluster;
- georeferencing QC: the antenna track over a top view of the cloud, time offset, PPS, dropped counts;
  with LiDAR odometry, its summary and per rotation the motion, the disagreement with the GNSS and
  the fused roll and pitch;
- a 3D view of the detections over a subsampled cloud;
- inputs and provenance (every results file's inputs with their SHA-256, parameters, versions).

Every random choice is a fixed stride (subsampling takes every k-th point), so the same folder gives
the same page byte for byte.

One truth: every section draws each number once, into the page and the Markdown together
(:class:`~mtls.report.context.ReportContext`), from the tables the commands wrote, so the HTML and its
Markdown twin (:func:`build_markdown`, and the pipeline's ``report.md``: :func:`mtls.report.markdown.pipeline_report`)
cannot disagree. Tree ids are those of mtls orchard's trees.csv, counted from 0 along the row axis.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from mtls.io.atomic import atomic_path
from mtls.report.collect import collect
from mtls.report.context import MAX_VIEW_POINTS, ReportContext
from mtls.report.sections import SECTIONS

__all__ = ["build_report", "build_markdown", "write_report", "MAX_VIEW_POINTS"]

log = logging.getLogger(__name__)


def build_report(folder: str | os.PathLike[str], *, title: str | None = None,
                 clouds: dict[Path, Any] | None = None) -> tuple[str, str]:
    """The HTML page and the Markdown text of an output folder (see the module docstring); ``clouds``: the
    clouds read, by path, shared with another report of the same folder (each file read once for both).

    Raises
    ------
    ConfigError
        For a folder without results, or a results file of another format (naming the file and key).
    """
    ctx = _draw(folder, title, figures=True, clouds=clouds)
    return ctx.page.render(), "\n".join(ctx.md) + "\n"


def build_markdown(folder: str | os.PathLike[str], *, title: str | None = None,
                   clouds: dict[Path, Any] | None = None) -> str:
    """The Markdown of :func:`build_report` alone (the same sections and tables; no figure is drawn)."""
    return "\n".join(_draw(folder, title, figures=False, clouds=clouds).md) + "\n"


def _draw(folder: str | os.PathLike[str], title: str | None, *, figures: bool,
          clouds: dict[Path, Any] | None = None) -> ReportContext:
    res = collect(folder)
    name = title or f"mtls report: {Path(folder).resolve().name}"
    ctx = ReportContext(res, name, [f"# {name}"], clouds)
    ctx.page.png_fallback = figures
    ctx.page.text(f"Results found: {', '.join(res.kinds)}; the inputs and their provenance are at the end.",
                  css="note")
    for section in SECTIONS:
        section(ctx)
    return ctx


def write_report(folder: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *,
                 markdown: str | os.PathLike[str] | None = None, title: str | None = None,
                 clouds: dict[Path, Any] | None = None) -> Path:
    """Write ``report.html`` (default ``<folder>/report.html``) and, when asked, the Markdown; returns the HTML path
    (``clouds``: as :func:`build_report`)."""
    page, md = build_report(folder, title=title, clouds=clouds)
    dst = Path(out) if out else Path(folder) / "report.html"
    with atomic_path(dst) as tmp:
        tmp.write_text(page, encoding="utf-8")
    if markdown:
        with atomic_path(markdown) as tmp:
            tmp.write_text(md, encoding="utf-8")
    log.info("report: %s (%.1f MB)", dst, dst.stat().st_size / 1e6)
    return dst
