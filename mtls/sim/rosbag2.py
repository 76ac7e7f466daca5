"""The twin's pass as a ROS 2 bag: what a rig whose drivers decode on board records (PointCloud2 + NavSatFix + Imu).

One ``sensor_msgs/PointCloud2`` per rotation on ``/points`` in the velodyne ROS 2 driver's layout (x, y, z,
intensity float32, ring uint16, ``time`` float32 s after the stamp, the rotation's first point), the points and
times of mtls's own decode of the twin's pcap; the NMEA log's fixes as ``sensor_msgs/NavSatFix`` on ``/fix``
(stamped with the fix time; GGA quality 4 as status 2, GBAS); the IMU log, when the twin writes one, as
``sensor_msgs/Imu`` on ``/imu`` (orientation quaternions of its roll, pitch and yaw, ENU). Every reader of
:mod:`mtls.io.bags` then runs on a bag of a pass whose truth is known.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["write_pass_bag"]

_POINT_DTYPE = np.dtype({"names": ["x", "y", "z", "intensity", "ring", "time"],
                         "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"], "offsets": [0, 4, 8, 16, 20, 24],
                         "itemsize": 32})


def write_pass_bag(twin_dir: str | os.PathLike[str], side: int = 1, *, storage: str = "mcap",
                   out: str | os.PathLike[str] | None = None, crs=None) -> Path:
    """Write side ``side`` of a twin output folder as a ROS 2 bag (default ``<twin_dir>/side_<k>_ros2``).

    Returns
    -------
    Path
        The rosbag2 folder.
    """
    import pyproj
    from scipy.spatial.transform import Rotation

    from mtls.io.bag_write import Ros2Bag
    from mtls.io.clock import point_times
    from mtls.io.gnss import read_nmea
    from mtls.io.imu import read_imu_csv
    from mtls.io.velodyne import read_velodyne
    from mtls.rotation import rpy_matrices
    from mtls.time import gps_to_utc

    d = Path(twin_dir)
    dest = Path(out) if out is not None else d / f"side_{side}_ros2"
    rec = read_velodyne(d / f"side_{side}.pcap")
    unix = gps_to_utc(point_times(rec)[0])
    track = read_nmea(d / f"side_{side}.nmea", crs=crs)
    lon, lat = pyproj.Transformer.from_crs(track.crs, "EPSG:4326", always_xy=True).transform(
        track.xyz[:, 0], track.xyz[:, 1])
    fix_unix = gps_to_utc(track.time_s)
    events: list[tuple[float, str, object]] = []
    frames = rec.cloud["frame"]
    order = np.argsort(frames, kind="stable")
    bounds = np.flatnonzero(np.diff(frames[order])) + 1
    for idx in np.split(order, bounds):
        if idx.size:
            events.append((float(unix[idx].min()), "points", idx))
    events += [(float(t), "fix", k) for k, t in enumerate(fix_unix)]
    imu_csv = d / f"side_{side}.imu.csv"
    quats = None
    if imu_csv.exists():
        att = read_imu_csv(imu_csv)
        quats = Rotation.from_matrix(rpy_matrices(att.rpy_rad)).as_quat()
        events += [(float(t), "imu", k) for k, t in enumerate(gps_to_utc(att.time_s))]
    status = {4: 2, 5: 2, 2: 1, 1: 0}
    with Ros2Bag(dest, storage) as bag:
        for t, kind, what in sorted(events, key=lambda e: (e[0], e[1])):
            if kind == "points":
                idx = np.asarray(what)
                pts = np.zeros(idx.size, _POINT_DTYPE)
                for k, axis in enumerate("xyz"):
                    pts[axis] = rec.cloud.xyz[idx, k]
                pts["intensity"] = rec.cloud["reflectance"][idx]
                pts["ring"] = rec.cloud["ring"][idx]
                pts["time"] = unix[idx] - t
                bag.pointcloud2("/points", t, pts)
            elif kind == "fix":
                k = int(what)  # type: ignore[call-overload]
                bag.navsatfix("/fix", t, float(lat[k]), float(lon[k]), float(track.xyz[k, 2]),
                              status=status.get(int(track.fix_quality[k]), 0))
            else:
                assert quats is not None
                bag.imu("/imu", t, tuple(float(v) for v in quats[int(what)]))  # type: ignore[call-overload]
    return dest
