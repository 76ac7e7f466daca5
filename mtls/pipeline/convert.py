"""``mtls convert``'s files: one cloud file to another format, every column kept."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

__all__ = ["convert_file"]

log = logging.getLogger(__name__)


def convert_file(src: str | os.PathLike[str], dst: str | os.PathLike[str], *, in_format: str | None = None,
                 out_format: str | None = None, nonfinite: str = "error", **options: Any) -> Path:
    """Read a cloud and write it in another format (by the extensions, unless the formats are given).

    Parameters
    ----------
    src, dst
        The cloud to read and the file to write.
    in_format, out_format
        Formats instead of the extensions' (see :func:`mtls.io.format_for`).
    nonfinite
        ``"error"`` or ``"drop"``: points whose coordinates are NaN or infinite.
    **options
        The writer's options (e.g. ``data`` of PCD).

    Raises
    ------
    UsageError
        When ``dst`` is ``src``.
    """
    from mtls.errors import UsageError
    from mtls.io import read, write

    s, d = Path(src), Path(dst)
    if d.exists() and d.resolve() == s.resolve():
        raise UsageError(f"OUT is IN ({s}): write to another file")
    cloud = read(s, format=in_format, nonfinite=nonfinite)
    out = write(cloud, d, format=out_format, **options)
    log.info("wrote %d points with columns %s to %s", cloud.n_points, cloud.column_names, out)
    return out
