"""Writing ROS 2 (and ROS 1) bags with rosbags, no ROS installation: what a rig's drivers would log.

The digital twin writes its pass as a bag through this (:mod:`mtls.sim.rosbag2`); the tests write their
bags of known content with it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["Ros2Bag", "Ros1Bag", "FIELD_TYPES"]

FIELD_TYPES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


def _time(ts, t: float):
    sec = int(np.floor(t))
    nsec = int(round((t - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def _header(ts, t: float, frame: str = "sensor"):
    header = ts.types["std_msgs/msg/Header"]
    if "seq" in header.__dataclass_fields__:  # ROS 1
        return header(seq=0, stamp=_time(ts, t), frame_id=frame)
    return header(stamp=_time(ts, t), frame_id=frame)


class Ros2Bag:
    """A rosbag2 writer of the message kinds mtls reads; ``storage`` "mcap" or "sqlite3"."""

    def __init__(self, path, storage: str = "mcap"):
        from rosbags.rosbag2 import StoragePlugin, Writer

        from mtls.io.bags import bag_typestore

        self.ts = bag_typestore()
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.writer: Any = Writer(path, version=8, storage_plugin=plugin)
        self.conns: dict[str, object] = {}

    def __enter__(self):
        self.writer.open()
        return self

    def __exit__(self, *exc):
        self.writer.close()

    def _conn(self, topic: str, msgtype: str):
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        return self.conns[topic]

    def write(self, topic: str, msgtype: str, t: float, msg) -> None:
        conn = self._conn(topic, msgtype)
        self.writer.write(conn, int(round(t * 1e9)), self.ts.serialize_cdr(msg, msgtype))

    def velodyne_scan(self, topic: str, packets: list[tuple[float, bytes]]) -> None:
        """One VelodyneScan of (stamp, 1206-byte payload) packets, stamped with its first packet."""
        pk_t = self.ts.types["velodyne_msgs/msg/VelodynePacket"]
        scan_t = self.ts.types["velodyne_msgs/msg/VelodyneScan"]
        pks = [pk_t(stamp=_time(self.ts, t), data=np.frombuffer(pl, np.uint8).copy()) for t, pl in packets]
        self.write(topic, "velodyne_msgs/msg/VelodyneScan", packets[0][0],
                   scan_t(header=_header(self.ts, packets[0][0]), packets=pks))

    def sentence(self, topic: str, t: float, text: str) -> None:
        msg = self.ts.types["nmea_msgs/msg/Sentence"](header=_header(self.ts, t, "gps"), sentence=text)
        self.write(topic, "nmea_msgs/msg/Sentence", t, msg)

    def navsatfix(self, topic: str, t: float, lat: float, lon: float, alt: float, status: int = 2) -> None:
        T = self.ts.types
        st = T["sensor_msgs/msg/NavSatStatus"](status=status, service=1)
        msg = T["sensor_msgs/msg/NavSatFix"](header=_header(self.ts, t, "gps"), status=st, latitude=lat,
                                             longitude=lon, altitude=alt,
                                             position_covariance=np.zeros(9), position_covariance_type=0)
        self.write(topic, "sensor_msgs/msg/NavSatFix", t, msg)

    def imu(self, topic: str, t: float, quat_xyzw) -> None:
        T = self.ts.types
        v3 = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        q = T["geometry_msgs/msg/Quaternion"](x=quat_xyzw[0], y=quat_xyzw[1], z=quat_xyzw[2], w=quat_xyzw[3])
        msg = T["sensor_msgs/msg/Imu"](header=_header(self.ts, t, "imu"), orientation=q,
                                       orientation_covariance=np.zeros(9), angular_velocity=v3,
                                       angular_velocity_covariance=np.zeros(9), linear_acceleration=v3,
                                       linear_acceleration_covariance=np.zeros(9))
        self.write(topic, "sensor_msgs/msg/Imu", t, msg)

    def pointcloud2(self, topic: str, t: float, points: np.ndarray, log_t: float | None = None) -> None:
        """A PointCloud2 of a structured array (its fields as they are, little-endian), stamped ``t`` and logged
        at ``log_t`` (default ``t``)."""
        T = self.ts.types
        layout: Any = points.dtype.fields or {}
        fields = [T["sensor_msgs/msg/PointField"](name=name, offset=layout[name][1],
                                                  datatype=FIELD_TYPES[layout[name][0].str[1:]], count=1)
                  for name in layout]
        data = np.frombuffer(points.tobytes(), np.uint8).copy()
        msg = T["sensor_msgs/msg/PointCloud2"](header=_header(self.ts, t), height=1, width=len(points),
                                               fields=fields, is_bigendian=False, point_step=points.dtype.itemsize,
                                               row_step=points.dtype.itemsize * len(points), data=data,
                                               is_dense=True)
        self.write(topic, "sensor_msgs/msg/PointCloud2", t if log_t is None else log_t, msg)


class Ros1Bag(Ros2Bag):
    """The same messages in a ROS 1 bag (rosbags.rosbag1)."""

    def __init__(self, path):
        from rosbags.rosbag1 import Writer

        from mtls.io.bags import bag_typestore

        self.ts = bag_typestore(ros1=True)
        self.writer = Writer(path)
        self.conns = {}

    def write(self, topic: str, msgtype: str, t: float, msg) -> None:
        conn = self._conn(topic, msgtype)
        self.writer.write(conn, int(round(t * 1e9)), self.ts.serialize_ros1(msg, msgtype))
