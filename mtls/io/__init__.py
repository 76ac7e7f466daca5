"""Readers and writers, one module per format, chosen by file extension or an explicit ``format``.

==========  ==========================  ======================================
format      extensions                  module
==========  ==========================  ======================================
``las``     ``.las``, ``.laz``          :mod:`mtls.io.las` (laspy + lazrs)
``pcd``     ``.pcd``                    :mod:`mtls.io.pcd`
``ply``     ``.ply``                    :mod:`mtls.io.ply`
``text``    ``.txt``, ``.xyz``, ``.csv``  :mod:`mtls.io.text`
``npz``     ``.npz``                    :mod:`mtls.io.npz`
velodyne    ``.pcap``, ``.pcapng``,     :mod:`mtls.io.velodyne` (read only: Velodyne recordings;
            ``.bag``, ``.db3``,         ROS 1/2 bags of packets or PointCloud2, :mod:`mtls.io.bags`;
            ``.mcap``                   an Ouster pcap with its metadata JSON, :mod:`mtls.io.ouster`)
==========  ==========================  ======================================
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

from mtls.cloud import PointCloud
from mtls.errors import DataFormatError, UnsupportedFormatError

__all__ = ["read", "write", "format_for", "FORMATS", "EXTENSIONS"]

#: format name -> (module, reader, writer)
FORMATS: dict[str, tuple[str, str, str]] = {
    "las": ("mtls.io.las", "read_las", "write_las"),
    "pcd": ("mtls.io.pcd", "read_pcd", "write_pcd"),
    "ply": ("mtls.io.ply", "read_ply", "write_ply"),
    "text": ("mtls.io.text", "read_text", "write_text"),
    "npz": ("mtls.io.npz", "read_npz", "write_npz"),
    "velodyne": ("mtls.io.velodyne", "read_velodyne_cloud", ""),
}
#: extension -> format name
EXTENSIONS: dict[str, str] = {
    ".las": "las", ".laz": "las", ".pcd": "pcd", ".ply": "ply",
    ".txt": "text", ".xyz": "text", ".csv": "text", ".asc": "text", ".npz": "npz",
    ".pcap": "velodyne", ".pcapng": "velodyne", ".bag": "velodyne", ".db3": "velodyne", ".mcap": "velodyne",
}


def format_for(path: str | os.PathLike[str], format: str | None = None) -> str:
    """The format name for ``path``: ``format`` when given, else from the extension.

    Raises
    ------
    UnsupportedFormatError
        For an unknown format name or extension, listing the known ones.
    """
    if format is not None:
        fmt = format.lower().lstrip(".")
        fmt = EXTENSIONS.get("." + fmt, fmt)
        if fmt not in FORMATS:
            raise UnsupportedFormatError(
                f"unknown format {format!r}; expected one of {', '.join(sorted(FORMATS))}", path=path
            )
        return fmt
    ext = Path(path).suffix.lower()
    try:
        return EXTENSIONS[ext]
    except KeyError:
        raise UnsupportedFormatError(
            f"unknown extension {ext or '(none)'!r}; expected one of {', '.join(sorted(EXTENSIONS))} "
            "or an explicit format", path=path,
        ) from None


def _function(fmt: str, which: int) -> Any:
    module, reader, writer = FORMATS[fmt]
    return getattr(importlib.import_module(module), reader if which == 0 else writer)


def read(path: str | os.PathLike[str], *, format: str | None = None, **options: Any) -> PointCloud:
    """Read a point cloud, choosing the reader by extension unless ``format`` is given.

    Parameters
    ----------
    path
        Input file.
    format
        ``las``, ``pcd``, ``ply``, ``text`` or ``npz`` (or an extension such as ``laz``).
    **options
        Passed to the reader (e.g. ``nonfinite="drop"``, ``columns=[...]`` for text).

    Raises
    ------
    DataFormatError
        If the file does not match its format.
    FileNotFoundError
        If it does not exist.
    """
    reader = _function(format_for(path, format), 0)
    try:
        return reader(path, **options)
    except DataFormatError as exc:
        if exc.path is None:  # e.g. PointCloud validation: name the file
            raise DataFormatError(exc.reason, path=path, line=exc.line, offset=exc.offset) from None
        raise


def write(cloud: PointCloud, path: str | os.PathLike[str], *, format: str | None = None, **options: Any) -> Path:
    """Write a point cloud atomically, choosing the writer by extension unless ``format`` is given.

    Returns
    -------
    Path
        The written file.
    """
    fmt = format_for(path, format)
    if not FORMATS[fmt][2]:
        raise UnsupportedFormatError(f"format {fmt!r} can be read but not written", path=path)
    if fmt == "las" and format is not None and "compress" not in options:
        options["compress"] = format.lower().lstrip(".") == "laz" or Path(path).suffix.lower() == ".laz"
    return _function(fmt, 1)(cloud, path, **options)
