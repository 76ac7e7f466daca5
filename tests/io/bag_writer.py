"""ROS 2 bags of the twin's recording, as a rig's driver would log it (the writer is mtls.io.bag_write)."""

from __future__ import annotations

import numpy as np

from mtls.io.bag_write import FIELD_TYPES, Ros1Bag, Ros2Bag

__all__ = ["FIELD_TYPES", "Ros1Bag", "Ros2Bag", "twin_bag", "twin_pointcloud_bag"]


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
