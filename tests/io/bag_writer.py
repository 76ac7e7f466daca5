"""ROS 2 bags written with rosbags (no ROS installation): the twin's recording as a rig's driver would log it."""

from __future__ import annotations

import numpy as np

FIELD_TYPES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


def _time(ts, t: float):
    sec = int(np.floor(t))
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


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
        self.writer = Writer(path, version=8, storage_plugin=plugin)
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
        fields = [T["sensor_msgs/msg/PointField"](name=name, offset=points.dtype.fields[name][1],
                                                  datatype=FIELD_TYPES[points.dtype.fields[name][0].str[1:]], count=1)
                  for name in points.dtype.names]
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


def twin_bag(path, twin_dir, *, storage: str = "mcap", per_scan: int = 76) -> None:
    """The twin's side 1 as a ROS 2 bag: its pcap's data packets as VelodyneScan messages on /velodyne_packets
    (the capture times as stamps) and its NMEA log as nmea_msgs/Sentence on /nmea_sentence (the log's PC clock as
    stamps); what a driver and nmea_navsat_driver record from the same sensors."""
    from mtls.io.pcap import read_udp_packets

    u = read_udp_packets(twin_dir / "side_1.pcap")
    data = [(float(t), bytes(pl)) for t, port, pl in zip(u.host_time_s, u.dst_port, u.payloads) if port == 2368]
    lines = [ln for ln in (twin_dir / "side_1.nmea").read_text().splitlines() if "$" in ln]
    with Ros2Bag(path, storage) as bag:
        events = [(data[s][0], "lidar", s) for s in range(0, len(data), per_scan)]
        events += [(float(ln.split()[0]), "nmea", k) for k, ln in enumerate(lines)]
        for t, kind, k in sorted(events):
            if kind == "lidar":
                bag.velodyne_scan("/velodyne_packets", data[k:k + per_scan])
            else:
                bag.sentence("/nmea_sentence", t, lines[k].split(None, 1)[1])


def twin_pointcloud_bag(path, twin_dir, *, storage: str = "mcap", imu: list[tuple[float, tuple]] | None = None):
    """The twin's side 1 as a driver that decodes on board would log it: one PointCloud2 per rotation on /points
    (x, y, z float32 in the sensor frame, intensity float32, ring uint16 and ``time`` float32 s after the stamp,
    the rotation's first point; the velodyne ROS 2 driver's layout), the points and their absolute times those
    of mtls's own decode of the pcap; its NMEA log on /nmea_sentence; and ``imu`` (UTC s, quaternion) on /imu."""
    from mtls.io.clock import point_times
    from mtls.io.velodyne import read_velodyne
    from mtls.time import gps_to_utc

    rec = read_velodyne(twin_dir / "side_1.pcap")
    unix = gps_to_utc(point_times(rec)[0])
    lines = [ln for ln in (twin_dir / "side_1.nmea").read_text().splitlines() if "$" in ln]
    frames = rec.cloud["frame"]
    dtype = np.dtype({"names": ["x", "y", "z", "intensity", "ring", "time"],
                      "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"], "offsets": [0, 4, 8, 16, 20, 24],
                      "itemsize": 32})
    with Ros2Bag(path, storage) as bag:
        events = []
        for f in np.unique(frames):
            idx = np.flatnonzero(frames == f)
            events.append((float(unix[idx].min()), "points", idx))
        events += [(float(ln.split()[0]), "nmea", k) for k, ln in enumerate(lines)]
        events += [(t, "imu", q) for t, q in (imu or [])]
        for t, kind, what in sorted(events, key=lambda e: e[0]):
            if kind == "points":
                pts = np.zeros(what.size, dtype)
                for k, axis in enumerate("xyz"):
                    pts[axis] = rec.cloud.xyz[what, k]
                pts["intensity"] = rec.cloud["reflectance"][what]
                pts["ring"] = rec.cloud["ring"][what]
                pts["time"] = unix[what] - t
                bag.pointcloud2("/points", t, pts)
            elif kind == "nmea":
                bag.sentence("/nmea_sentence", t, lines[what].split(None, 1)[1])
            else:
                bag.imu("/imu", t, what)
