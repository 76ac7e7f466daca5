"""What every report section shares: the results found, the HTML page and the Markdown lines being written, the
clouds read once, and the small formatting helpers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mtls.report.collect import Results, resolve
from mtls.report.html import HtmlPage, format_cell

__all__ = ["ReportContext", "MAX_VIEW_POINTS", "every_kth", "output_of", "cloud_beside", "to_float", "pct",
           "fixed3", "number_or_text"]

MAX_VIEW_POINTS = 30_000  #: points of the cloud in the 3D view and the top view


class ReportContext:
    """The page and its Markdown twin being written from ``res``; each section draws into both."""

    def __init__(self, res: Results, title: str, md: list[str], clouds: dict[Path, Any] | None = None) -> None:
        self.res, self.page, self.md = res, HtmlPage(title), md
        #: the clouds read, by path (``clouds``: a dict shared with other reports of the same files)
        self._clouds: dict[Path, Any] = clouds if clouds is not None else {}

    def cloud(self, path: Path):
        """The cloud at ``path``, read once per report (a labels file of either form as the whole labelled cloud:
        the sections draw the other returns too, :mod:`mtls.io.labels`)."""
        from mtls.io.labels import labelled_cloud

        if path not in self._clouds:
            self._clouds[path] = labelled_cloud(path, whole=True)
        return self._clouds[path]

    def section(self, title: str, anchor: str) -> None:
        """A section's heading on the page and in the Markdown."""
        self.page.heading(title, anchor=anchor)
        self.md.append(f"\n## {title}\n")

    def subheading(self, title: str, md_title: str | None = None) -> None:
        """A level-3 heading on the page and in the Markdown (``md_title`` there when given)."""
        self.page.heading(title, level=3)
        self.md.append(f"\n### {md_title or title}\n")

    def note(self, line: str) -> None:
        """A note on the page and its line in the Markdown."""
        self.page.text(line, css="note")
        self._block([line])

    def table(self, cols: list[str], rows: list[list[Any]], **kw: Any) -> None:
        """A table on the page and in the Markdown."""
        self.page.table(cols, rows, **kw)
        self._block(["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
                    + ["| " + " | ".join(format_cell(v) for v in r) + " |" for r in rows])

    def _block(self, lines: list[str]) -> None:
        """Markdown lines as a block of their own: a blank line before and after (a line right after a table would
        be read as one of its rows)."""
        if self.md and self.md[-1].strip() and not self.md[-1].endswith("\n"):
            self.md.append("")
        self.md += [*lines, ""]

    def labels_clouds(self) -> list[Path]:
        """The labelled clouds the detect runs name, where they exist."""
        return [p for run_path, doc in self.res.runs if (p := output_of(run_path, doc, "labels")) and p.is_file()]


def every_kth(n: int, k: int) -> np.ndarray:
    """Indices of every m-th of ``n`` items, m chosen so that at most ``k`` remain (a fixed stride, no randomness)."""
    return np.arange(0, n, max(1, -(-n // k))) if n else np.zeros(0, np.int64)


def output_of(results_file: Path, doc: dict[str, Any], key: str) -> Path | None:
    """An output a results file names (``doc["outputs"][key]``), found as written or beside the file."""
    name = doc.get("outputs", {}).get(key)
    return resolve(name, results_file.parent) if name else None


def cloud_beside(qc_path: Path) -> Path | None:
    """The cloud written beside a georef QC file (``<stem>.qc.json`` -> ``<stem>.las`` ...), if any."""
    stem = qc_path.name[: -len(".qc.json")]
    for ext in (".las", ".laz", ".pcd", ".ply"):
        p = qc_path.with_name(stem + ext)
        if p.is_file():
            return p
    return None


def to_float(v: Any) -> float:
    """``float(v)``, NaN for a value that is no number."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def pct(v: Any) -> str:
    """A fraction as a percentage with one decimal; empty for a missing value."""
    return "" if v in (None, "") else f"{100 * float(v):.1f}"


def fixed3(v: Any) -> str:
    """A number with three decimals; empty for a missing value."""
    return "" if v in (None, "") else f"{float(v):.3f}"


def number_or_text(v: str) -> Any:
    """A CSV cell as a float where it is a number, else the text."""
    try:
        return float(v)
    except ValueError:
        return v
