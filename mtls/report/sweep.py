"""A sweep folder's report.md and report.html (:func:`mtls.report.build.build_report` on the folder)."""

from __future__ import annotations

import os
from pathlib import Path

from mtls.report.build import write_report

__all__ = ["write_sweep_reports"]


def write_sweep_reports(folder: str | os.PathLike[str], *, name: str | None = None) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` into a sweep's folder (or the staging folder of its output set,
    ``name`` then the sweep folder's name, for the title); returns their paths."""
    out = Path(folder)
    html = write_report(out, out / "report.html", markdown=out / "report.md",
                        title=f"mtls sweep: {name or out.name}")
    return out / "report.md", html
