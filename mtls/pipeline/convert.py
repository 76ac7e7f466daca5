"""``mtls convert``'s files: one cloud file to another format, every column kept."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

__all__ = ["convert_file", "recording_read_options"]

log = logging.getLogger(__name__)


def recording_read_options(path: str | os.PathLike[str], format: str | None,
                           options: dict[str, Any] | None) -> dict[str, Any]:
    """``options`` (``sensor``, ``calibration``) when ``path`` is a recording; an error when they are given for
    a cloud file, whose reader has no such option.

    Raises
    ------
    UsageError
        For recording options given with a cloud file.
    """
    from mtls.errors import UsageError
    from mtls.io import format_for

    if not options:
        return {}
    if format_for(path, format) != "velodyne":
        raise UsageError(f"--sensor, --calibration and --metadata apply to LiDAR recordings, not to {Path(path).name}")
    return dict(options)


def convert_file(src: str | os.PathLike[str], dst: str | os.PathLike[str], *, in_format: str | None = None,
                 out_format: str | None = None, nonfinite: str = "error", read_options: dict[str, Any] | None = None,
                 **options: Any) -> Path:
    """Read a cloud and write it in another format (by the extensions, unless the formats are given).

    Parameters
    ----------
    src, dst
        The cloud to read and the file to write.
    in_format, out_format
        Formats instead of the extensions' (see :func:`mtls.io.format_for`).
    nonfinite
        ``"error"`` or ``"drop"``: points whose coordinates are NaN or infinite.
    read_options
        The reader's options: ``sensor`` and ``calibration`` of a Velodyne recording
        (:func:`mtls.io.velodyne.decode_velodyne`).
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
    cloud = read(s, format=in_format, nonfinite=nonfinite, **recording_read_options(s, in_format, read_options))
    out = write(cloud, d, format=out_format, **options)
    log.info("wrote %d points with columns %s to %s", cloud.n_points, cloud.column_names, out)
    return out
