"""IMU attitude logs: roll, pitch and yaw against GPS time, from a CSV file."""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass

import numpy as np

from mtls.errors import DataFormatError
from mtls.io._files import check_readable

__all__ = ["Attitude", "read_imu_csv"]


@dataclass
class Attitude:
    """Roll, pitch, yaw (radians) against time (GPS s), from an IMU."""

    time_s: np.ndarray
    rpy_rad: np.ndarray  #: (K, 3)


def read_imu_csv(path: str | os.PathLike[str], *, time_column: str = "time", roll_column: str = "roll_deg",
                 pitch_column: str = "pitch_deg", yaw_column: str = "yaw_deg") -> Attitude:
    """Read an IMU attitude CSV (GPS seconds; degrees; yaw counter-clockwise from east), sorted by time.

    Raises
    ------
    DataFormatError
        Naming the file and line of a row without a column or with a value that is no number.
    """
    p = check_readable(path)
    rows = []
    with p.open(newline="") as fh:
        reader = csv.DictReader(fh)
        for line_no, row in enumerate(reader, start=2):
            try:
                rows.append([float(row[c]) for c in (time_column, roll_column, pitch_column, yaw_column)])
            except (KeyError, ValueError, TypeError) as exc:
                raise DataFormatError(f"bad IMU row ({exc!r})", path=p, line=line_no) from None
    a = np.array(rows).reshape(-1, 4)
    order = np.argsort(a[:, 0])
    return Attitude(a[order, 0], np.deg2rad(a[order, 1:]))
