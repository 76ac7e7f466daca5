"""File helpers shared by the readers: input checks (atomic output and strict mode live in
:mod:`mtls.io.atomic` and :mod:`mtls.io.strict`, re-exported here)."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from mtls.errors import DataFormatError, decode_text
from mtls.io.atomic import atomic_path
from mtls.io.strict import report_if_cut, strict_text, strict_text_enabled

__all__ = ["atomic_path", "check_readable", "decode_text", "ensure_finite_xyz", "keep_rows", "strict_text",
           "strict_text_enabled", "report_if_cut"]

log = logging.getLogger(__name__)


def check_readable(path: str | os.PathLike[str]) -> Path:
    """Return ``path`` as a Path after checking that it is a non-empty regular file.

    Raises
    ------
    FileNotFoundError
        If nothing exists at ``path``.
    DataFormatError
        If ``path`` is a folder or an empty file.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file")
    if p.is_dir():
        raise DataFormatError("is a folder, expected a file", path=p)
    if p.stat().st_size == 0:
        raise DataFormatError("file is empty", path=p, offset=0)
    return p


def ensure_finite_xyz(xyz, path: str | os.PathLike[str], *, nonfinite: str = "error", base_line: int | None = None):
    """Check that coordinates are finite; return a keep-mask (None when all are finite).

    Parameters
    ----------
    xyz
        Coordinates, shape (N, 3).
    path
        File they came from, for the error message.
    nonfinite
        ``"error"`` (default) raises; ``"drop"`` returns a mask of the finite points
        (organised PCD files from depth cameras mark invalid pixels with NaN).
    base_line
        For text formats: the file line of point 0, so the error names the line.
    """
    import numpy as np

    if nonfinite not in ("error", "drop"):
        raise ValueError(f"nonfinite must be 'error' or 'drop'; got {nonfinite!r}")
    if np.isfinite(xyz).all():
        return None
    finite = np.isfinite(xyz).all(axis=1)
    if nonfinite == "drop":
        return finite
    first = int(np.flatnonzero(~finite)[0])
    line = None if base_line is None else base_line + first
    raise DataFormatError(
        f"{int((~finite).sum())} point(s) with non-finite coordinates, the first is point {first} "
        f"({xyz[first].tolist()}); expected finite x, y, z (pass nonfinite='drop' to skip them)",
        path=path,
        line=line,
    )


def keep_rows(xyz, columns: dict, keep) -> tuple:
    """Apply a keep-mask from :func:`ensure_finite_xyz` (None keeps everything)."""
    if keep is None:
        return xyz, columns
    return xyz[keep], {k: v[keep] for k, v in columns.items()}
