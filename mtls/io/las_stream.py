"""Points of a LAS file being written, as :func:`mtls.io.las.read_las` will return them from it.

A stream that writes a cloud and hands some of its points on (``mtls run``: the georeferenced row
to its file, the points past the reflectance threshold to the detector) must hand on what a later
reader of the file would get, or the two routes disagree: LAS stores X, Y, Z as scaled 32-bit
integers (0.1 mm) and GPS time shifted to adjusted standard time, so a point read back is not the
float64 point that was written. :class:`StoredView` packs the chosen points with the writer's own
packer (:func:`mtls.io.las.record_packer`) and unpacks them with the reader's
(:func:`mtls.io._las_columns.unpack_records`, :func:`mtls.io.las.columns_cloud`): the same bytes
in, the same values out, without the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import PointCloud
from mtls.io.las import LasPlan, columnar, columns_cloud, record_packer

__all__ = ["StoredView"]


class StoredView:
    """``view(points)``: ``points`` as the file that ``plan`` writes to ``path`` will read back.

    Parameters
    ----------
    plan
        The writer's plan (:func:`mtls.io.las.plan_las`): uncompressed, no column in a bit field
        (what the columnar reader reads; LAZ and bit fields go through laspy's reader instead).
    path
        The file's final name (named in errors only).

    Raises
    ------
    ValueError
        For a plan the columnar reader would not read.
    """

    def __init__(self, plan: LasPlan, path: str | Path) -> None:
        if not plan.compiled:
            raise ValueError(f"{path}: a compressed file or a column in a bit field is read through laspy: "
                             "no stored view")
        read_plan = columnar(Path(path), plan.header)
        if read_plan is None:
            raise ValueError(f"{path}: the planned header is not one the columnar reader reads")
        self._plan = plan
        self._read_plan = read_plan
        self._dims = [dim for _, dim, _ in read_plan[2]]

    def __call__(self, points: PointCloud) -> PointCloud:
        from mtls.io._las_columns import unpack_records

        records = np.zeros(points.n_points, self._plan.header.point_format.dtype())
        if points.n_points:
            record_packer(self._plan, points)(records, 0)
        xyz, raw = unpack_records(records, self._plan.header, self._dims)
        return columns_cloud(self._plan.header, self._read_plan, xyz, raw)

    @property
    def crs(self) -> Any:
        """The CRS the reader parses from the header."""
        return self._read_plan[3]
