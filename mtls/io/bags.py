"""ROS 1 and ROS 2 bags (``.bag``, ``.db3``, ``.mcap``, a rosbag2 folder) through the pure-Python ``rosbags``.

No ROS installation is needed. What mtls reads from a bag, by message type:

========================================  ===================================================================
``velodyne_msgs/msg/VelodyneScan``        the raw 1206-byte packets, decoded as a pcap's
                                          (:func:`mtls.io.velodyne.decode_velodyne`, any model)
``sensor_msgs/msg/PointCloud2``           any driver's points: x, y, z, ``intensity`` or ``reflectivity``,
                                          ``ring``, and the per-point time (:data:`TIME_FIELDS`)
``sensor_msgs/msg/NavSatFix``             GNSS fixes (header stamp, latitude, longitude, altitude, status)
``nmea_msgs/msg/Sentence``                NMEA sentences, read as an NMEA log (the stamp as the logging clock)
``sensor_msgs/msg/Imu``                   attitude from the orientation quaternion
========================================  ===================================================================

Times in a bag are the ROS clock's (UTC Unix seconds); mtls turns them into GPS seconds.

The per-point time field of a PointCloud2 is the first of ``t``, ``time``, ``timestamp``, ``time_stamp``,
``offset_time`` that the message has, and is read by its type and size:

- an integer field counts nanoseconds: relative to the message stamp (Ouster ``t``, Livox ``offset_time``),
  or absolute (since 1970) when its values exceed 10^12 ns (1,000 s);
- a float field is seconds relative to the stamp (the velodyne driver's ``time``), or absolute seconds
  when its values exceed 10^6 (Hesai ``timestamp``), or absolute nanoseconds beyond 10^12.

A PointCloud2 without a time field is read with every point at its message's stamp, and a warning
giving how far that can be off (the interval between messages).
"""

from __future__ import annotations

import functools
import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mtls.errors import DataFormatError

__all__ = ["TopicInfo", "is_bag", "bag_topics", "bag_velodyne_packets", "bag_pointcloud_recording", "bag_gnss",
           "bag_lidar_recording",
           "bag_imu", "TIME_FIELDS", "LIDAR_TYPES", "GNSS_TYPES", "IMU_TYPES", "bag_typestore"]

log = logging.getLogger(__name__)

PACKET_TYPE = "velodyne_msgs/msg/VelodyneScan"
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
LIDAR_TYPES = (PACKET_TYPE, CLOUD_TYPE)
GNSS_TYPES = ("sensor_msgs/msg/NavSatFix", "nmea_msgs/msg/Sentence")
IMU_TYPES = ("sensor_msgs/msg/Imu",)
#: names of the per-point time field, in the order they are looked for
TIME_FIELDS = ("t", "time", "timestamp", "time_stamp", "offset_time")
#: ROS 2 definitions of the driver messages rosbags' typestores lack
EXTRA_MSGS_ROS2 = {
    "velodyne_msgs/msg/VelodynePacket": "builtin_interfaces/Time stamp\nuint8[1206] data\n",
    "velodyne_msgs/msg/VelodyneScan": "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
    "nmea_msgs/msg/Sentence": "std_msgs/Header header\nstring sentence\n",
}
#: PointField datatypes -> NumPy type codes
_POINT_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    topic: str
    msgtype: str
    count: int
    start_s: float | None  #: first message, ROS time (Unix s)
    end_s: float | None  #: last message


def is_bag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a bag: ``.bag``, ``.db3``, ``.mcap``, or a folder with ``metadata.yaml``."""
    p = Path(path)
    return p.suffix.lower() in (".bag", ".db3", ".mcap") or (p.is_dir() and (p / "metadata.yaml").exists())


@functools.cache
def bag_typestore(ros1: bool = False):
    """A typestore that knows the common messages and the driver messages above.

    Built once per process (a memo of a pure function: building one registers some 300 message types, about half
    a second), and never changed after: ``AnyReader`` copies its definitions, the bag writers only serialize.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if ros1:
        from mtls.io.rosbag import velodyne_typestore

        ts = velodyne_typestore()
        ts.register(get_types_from_msg(EXTRA_MSGS_ROS2["nmea_msgs/msg/Sentence"], "nmea_msgs/msg/Sentence"))
        return ts
    ts = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in EXTRA_MSGS_ROS2.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_mcap_records(path: Path) -> None:
    """Walk an MCAP file's records (opcode u8, length u64) against the file size, and the offsets its footer and
    chunk indexes point at against the record starts.

    rosbags reads a record's announced length in one call, which allocates it whole before it finds the
    file too short: the walk refuses such a file first, naming the byte.
    """
    import struct

    size = path.stat().st_size
    with path.open("rb") as fh:
        if fh.read(8) != _MCAP_MAGIC:
            raise DataFormatError("not an MCAP file (expected its magic)", path=path, offset=0)
        pos, starts, pointers = 8, set(), []
        while pos < size - 8:
            head = fh.read(9)
            if len(head) < 9:
                raise DataFormatError("an MCAP record is cut", path=path, offset=pos)
            op, length = head[0], struct.unpack_from("<Q", head, 1)[0]
            if length > size - pos - 9:
                raise DataFormatError(f"an MCAP record of {length} bytes overruns the file", path=path, offset=pos)
            starts.add(pos)
            if op == 0x02 and length >= 16:  # footer: summary start, summary offset start
                pointers += [(v, pos) for v in struct.unpack("<QQ", fh.read(16)) if v]
            elif op == 0x06 and length >= 24:  # chunk: its uncompressed size against what it stores
                (usize,) = struct.unpack_from("<Q", fh.read(24), 16)
                if usize > 1100 * length + 4096:
                    raise DataFormatError(f"an MCAP chunk announces {usize} bytes from {length}", path=path,
                                          offset=pos)
            elif op == 0x08 and length >= 32:  # chunk index: where its chunk starts
                (start,) = struct.unpack_from("<Q", fh.read(32), 16)
                pointers.append((start, pos))
            pos += 9 + length
            fh.seek(pos)
    for target, at in pointers:
        if target not in starts:
            raise DataFormatError(f"an MCAP offset {target} is not the start of a record", path=path, offset=at)


@contextmanager
def _open(path: str | os.PathLike[str]) -> Iterator[Any]:
    """An open ``rosbags`` AnyReader; the errors of a damaged bag as DataFormatError naming it."""
    try:
        from rosbags.highlevel import AnyReader
    except ImportError as exc:  # pragma: no cover - rosbags is in the install
        raise DataFormatError(f"reading bags needs the 'rosbags' package ({exc})", path=path) from None
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(p)
    ros1 = p.suffix.lower() == ".bag"
    if ros1:
        from mtls.io.rosbag import check_bag_records

        check_bag_records(p)
    for f in [p] if p.is_file() else sorted(p.glob("*.mcap")):
        if f.suffix.lower() == ".mcap":
            check_mcap_records(f)
    reader = AnyReader([p], default_typestore=bag_typestore(ros1))
    try:
        reader.open()
    except DataFormatError:
        raise
    except Exception as exc:  # rosbags raises its own types (and others) on damaged bags
        raise DataFormatError(f"not a readable bag ({type(exc).__name__}: {exc})", path=p) from None
    try:
        yield reader
    except (DataFormatError, FileNotFoundError):
        raise
    except Exception as exc:
        raise DataFormatError(f"a message cannot be read ({type(exc).__name__}: {exc})", path=p) from None
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001 - closing a damaged bag: the first error is the one to report
            pass


def bag_topics(path: str | os.PathLike[str]) -> list[TopicInfo]:
    """Every topic of a bag: its message type, message count and first/last stamp (ROS time, s)."""
    out = []
    with _open(path) as reader:
        for topic, info in sorted(reader.topics.items()):
            stamps = [t for _, t, _ in reader.messages(connections=info.connections)] if info.msgcount else []
            out.append(TopicInfo(topic, info.msgtype or "", int(info.msgcount),
                                 min(stamps) * 1e-9 if stamps else None, max(stamps) * 1e-9 if stamps else None))
    return out


def _connections(reader, kinds: tuple[str, ...], topic: str | None, what: str, path) -> list:
    conns = [c for c in reader.connections if c.msgtype in kinds]
    if topic is not None:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise DataFormatError(f"no topic {topic!r} (topics: {sorted({c.topic for c in reader.connections})})",
                                  path=path)
        if conns[0].msgtype not in kinds:
            raise DataFormatError(f"topic {topic!r} holds {conns[0].msgtype}, not a {what} message "
                                  f"({', '.join(kinds)})", path=path)
        return conns
    topics = sorted({c.topic for c in conns})
    if not topics:
        listing = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "none"
        raise DataFormatError(f"no {what} topic ({', '.join(kinds)}); the topics are: {listing}", path=path)
    if len(topics) > 1:
        raise DataFormatError(f"several {what} topics ({', '.join(topics)}): choose one with --{what.lower()}-topic",
                              path=path)
    return conns


def _stamp(header) -> float:
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


def bag_velodyne_packets(path: str | os.PathLike[str], *, topic: str | None = None):
    """The Velodyne data packets of a bag's ``velodyne_msgs/VelodyneScan`` topic, as
    :class:`~mtls.io.pcap.UdpPackets` (port 2368, each packet's stamp as its host time)."""
    from mtls.io.pcap import UdpPackets

    times, payloads = [], []
    with _open(path) as reader:
        conns = _connections(reader, (PACKET_TYPE,), topic, "Velodyne packet", path)
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            for pk in msg.packets:
                times.append(pk.stamp.sec + pk.stamp.nanosec * 1e-9)
                payloads.append(bytes(np.asarray(pk.data, np.uint8)))
    n = len(payloads)
    return UdpPackets(np.array(times, np.float64), np.full(n, 2368, np.int32), payloads,
                      np.array([len(x) for x in payloads], np.int32), np.zeros(n, np.int64), n)


def _cloud_dtype(msg, path, k: int) -> np.dtype:
    names, formats, offsets = [], [], []
    order = ">" if msg.is_bigendian else "<"
    for f in msg.fields:
        code = _POINT_TYPES.get(int(f.datatype))
        if code is None:
            raise DataFormatError(f"PointCloud2 message {k}: field {f.name!r} has datatype {f.datatype} (1..8 "
                                  "expected)", path=path)
        if f.name in names or int(f.offset) + np.dtype(code).itemsize * max(int(f.count), 1) > int(msg.point_step):
            raise DataFormatError(f"PointCloud2 message {k}: field {f.name!r} (offset {f.offset}) does not fit a "
                                  f"{msg.point_step}-byte point, or repeats", path=path)
        names.append(f.name)
        formats.append(order + code if int(f.count) <= 1 else (order + code, (int(f.count),)))
        offsets.append(int(f.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(msg.point_step)})


def _point_times(values: np.ndarray, stamp: float, name: str) -> tuple[np.ndarray, str]:
    """Absolute ROS time (s) of each point from its time field (the rules of the module docstring)."""
    v = values.astype(np.float64)
    big = float(np.nanmax(np.abs(v))) if v.size else 0.0
    if values.dtype.kind in "iu":
        if big > 1e12:
            return v * 1e-9, f"{name}: absolute ns"
        return stamp + v * 1e-9, f"{name}: ns after the stamp"
    if big > 1e12:
        return v * 1e-9, f"{name}: absolute ns"
    if big > 1e6:
        return v, f"{name}: absolute s"
    return stamp + v, f"{name}: s after the stamp"


def bag_pointcloud_recording(path: str | os.PathLike[str], *, topic: str | None = None):
    """A bag's ``sensor_msgs/PointCloud2`` topic as a recording (:class:`~mtls.io.velodyne.Vlp16Recording`'s
    fields, one "packet" per message), so that the georeferencing takes it as it takes a pcap.

    The cloud holds the points with a finite position and range > 0, in the sensor frame of the
    messages, with ``time_past_hour_s`` (past the ROS clock's hour of their message), ``range_m``,
    ``azimuth_deg``, ``ring`` / ``laser_id`` (the ``ring`` field, else 0), ``intensity`` (the
    driver's ``intensity`` or ``reflectivity`` field, as it is), ``reflectance`` (the same values:
    see the recording's ``reflectance_note``), ``return_type`` 1 and ``frame`` (the message index).

    Raises
    ------
    DataFormatError
        For a bag without a PointCloud2 topic (or several, without ``topic``), a message whose
        fields or data do not fit its layout, or messages out of time order.
    """
    from mtls.cloud import PointCloud, TimeReference
    from mtls.io.velodyne import Vlp16Recording

    parts: list[dict[str, np.ndarray]] = []
    stamps: list[float] = []
    how: set[str] = set()
    intensity_name = None
    with _open(path) as reader:
        conns = _connections(reader, (CLOUD_TYPE,), topic, "LiDAR", path)
        for k, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
            msg = reader.deserialize(raw, conn.msgtype)
            n = int(msg.width) * int(msg.height)
            dtype = _cloud_dtype(msg, path, k)
            data = np.asarray(msg.data, np.uint8)
            if n and (int(msg.point_step) <= 0 or data.size < (n - 1) * int(msg.point_step) + dtype.itemsize
                      or int(msg.row_step) * (int(msg.height) - 1) + int(msg.width) * int(msg.point_step) > data.size):
                raise DataFormatError(f"PointCloud2 message {k} of {conn.topic}: {data.size} data bytes for {n} "
                                      f"points of {msg.point_step} bytes", path=path)
            for need in ("x", "y", "z"):
                if need not in (dtype.names or ()):
                    raise DataFormatError(f"PointCloud2 message {k} of {conn.topic} has no {need!r} field (fields: "
                                          f"{list(dtype.names or ())})", path=path)
            pts = np.ndarray((n,), dtype, buffer=data.tobytes(), strides=(int(msg.point_step),)) if n else \
                np.zeros(0, dtype)
            stamp = _stamp(msg.header)
            if stamps and stamp < stamps[-1]:
                raise DataFormatError(f"PointCloud2 message {k} of {conn.topic} is stamped {stamp:.6f} s, before "
                                      f"the message before it ({stamps[-1]:.6f} s): messages out of time order",
                                      path=path)
            stamps.append(stamp)
            xyz = np.column_stack([pts["x"], pts["y"], pts["z"]]).astype(np.float64)
            tf = next((f for f in TIME_FIELDS if f in (dtype.names or ())), None)
            if tf is not None:
                t, rule = _point_times(pts[tf], stamp, tf)
                how.add(rule)
            else:
                t = np.full(n, stamp)
            name = next((f for f in ("intensity", "reflectivity") if f in (dtype.names or ())), None)
            intensity_name = intensity_name or name
            part = {"xyz": xyz, "t": t,
                    "intensity": (pts[name].astype(np.float32) if name else np.zeros(n, np.float32)),
                    "ring": (pts["ring"].astype(np.uint8) if "ring" in (dtype.names or ()) else np.zeros(n, np.uint8)),
                    "frame": np.full(n, k, np.int32)}
            parts.append(part)
    if not parts:
        raise DataFormatError("the PointCloud2 topic holds no message", path=path)
    stamp_arr = np.array(stamps)
    if not how:
        dt = float(np.median(np.diff(stamp_arr))) if stamp_arr.size > 1 else float("nan")
        log.warning("%s: the PointCloud2 points have no time field (%s): each is taken at its message's stamp, up to "
                    "%.3f s (the interval between messages) from when it was measured: at 1 m/s, %.2f m of motion "
                    "blur", path, "/".join(TIME_FIELDS), dt, dt)
    xyz = np.concatenate([p["xyz"] for p in parts])
    t = np.concatenate([p["t"] for p in parts])
    frame = np.concatenate([p["frame"] for p in parts])
    rng = np.linalg.norm(xyz, axis=1)
    ok = np.isfinite(xyz).all(axis=1) & np.isfinite(t) & (rng > 0)
    hour = np.floor(stamp_arr / 3600.0) * 3600.0
    past = t - hour[frame]
    intensity = np.concatenate([p["intensity"] for p in parts])
    ring = np.concatenate([p["ring"] for p in parts])
    cols = {"timestamp_us": np.floor(past * 1e6 + 0.5).astype(np.int64)[ok], "time_past_hour_s": past[ok],
            "laser_id": ring[ok], "ring": ring[ok],
            "azimuth_deg": np.degrees(np.arctan2(xyz[ok, 0], xyz[ok, 1])) % 360.0, "range_m": rng[ok],
            "reflectance": intensity[ok], "intensity": intensity[ok],
            "return_type": np.ones(int(ok.sum()), np.uint8), "frame": frame[ok], "packet": frame[ok]}
    cloud = PointCloud(xyz[ok], cols, frame="sensor", time_reference=TimeReference.RELATIVE)
    counts = {"messages": len(stamps), "points_dropped_nonfinite": int((~ok).sum()), "data_packets": len(stamps),
              "dropped_packets": 0, "position_packets": 0, "position_packets_truncated": 0}
    period = float(np.median(np.diff(stamp_arr))) if stamp_arr.size > 1 else 0.0
    rec = Vlp16Recording(cloud, (stamp_arr - hour) * 1e6, stamp_arr, np.arange(len(stamps)), "strongest", 0, [],
                         len(stamps), counts, [], model=f"PointCloud2 {conns[0].topic}", packet_period_s=period,
                         calibration="driver", time_base="ros",
                         reflectance_scale="raw" if intensity_name else "none",
                         reflectance_meaning=(f"the driver's {intensity_name!r} field as it is (its scale is the "
                                              "driver's)" if intensity_name else "none: the messages have no "
                                              "intensity or reflectivity field (0)"))
    rec.counts["time_field"] = sorted(how)[0] if len(how) == 1 else (sorted(how) or "none")  # type: ignore[assignment]
    rec.counts["intensity_field"] = intensity_name or "none"  # type: ignore[assignment]
    return rec


def bag_lidar_recording(path: str | os.PathLike[str], *, topic: str | None = None, **options: Any):
    """A bag's LiDAR topic (Velodyne packets, or a PointCloud2) as a recording; ``options`` are those of
    :func:`mtls.io.velodyne.decode_velodyne` (for packets).

    Raises
    ------
    DataFormatError
        For a bag without a LiDAR topic, or with several and no ``topic``.
    UsageError
        For decoder options given with a PointCloud2 topic (the driver has decoded it).
    """
    from mtls.errors import UsageError
    from mtls.io.velodyne import decode_velodyne

    with _open(path) as reader:
        kind = _connections(reader, LIDAR_TYPES, topic, "LiDAR", path)[0].msgtype
    if kind == PACKET_TYPE:
        return decode_velodyne(bag_velodyne_packets(path, topic=topic), source=path, **options)
    used = sorted(k for k, v in options.items() if k in ("sensor", "calibration", "vertical_offsets") and v not in
                  (None, False, "auto"))
    if used:
        raise UsageError(f"{', '.join(used)}: the bag's PointCloud2 points were decoded by the driver already")
    return bag_pointcloud_recording(path, topic=topic)


def bag_gnss(path: str | os.PathLike[str], *, topic: str | None = None, crs=None):
    """A bag's GNSS topic (``NavSatFix`` or NMEA ``Sentence``) as a :class:`~mtls.io.gnss.GnssTrack`.

    NavSatFix: the header stamp (UTC) is the fix time; status -1 is dropped, 0 is a GPS fix, 1 SBAS
    (DGPS), 2 GBAS (taken as RTK fixed); the position is projected to ``crs`` (default its UTM zone).
    """
    from mtls.io.gnss import GnssTrack, nmea_track, project_lonlat
    from mtls.time import utc_to_gps

    with _open(path) as reader:
        conns = _connections(reader, GNSS_TYPES, topic, "GNSS", path)
        kind = conns[0].msgtype
        rows = []
        lines = []
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if kind.endswith("Sentence"):
                lines.append(f"{_stamp(msg.header):.6f} {msg.sentence.strip()}")
            else:
                rows.append((_stamp(msg.header), msg.latitude, msg.longitude, msg.altitude, int(msg.status.status)))
    if kind.endswith("Sentence"):
        return nmea_track("\n".join(lines) + "\n", source=f"{path}:{conns[0].topic}", crs=crs)
    a = np.array(rows, np.float64).reshape(-1, 5)
    a = a[(a[:, 4] >= 0) & np.isfinite(a[:, 1:3]).all(axis=1)]
    if not a.size:
        raise DataFormatError(f"no NavSatFix with a fix on {conns[0].topic}", path=path)
    a = a[np.argsort(a[:, 0], kind="stable")]
    e, n, crs_out = project_lonlat(a[:, 2], a[:, 1], crs)
    quality = np.select([a[:, 4] == 0, a[:, 4] == 1, a[:, 4] == 2], [1, 2, 4], -1).astype(np.int8)
    return GnssTrack(utc_to_gps(a[:, 0]), np.column_stack([e, n, a[:, 3]]), crs_out, quality, a[:, 0].copy(),
                     source=f"{path}:{conns[0].topic}")


def bag_imu(path: str | os.PathLike[str], *, topic: str | None = None):
    """A bag's ``sensor_msgs/Imu`` orientations as an :class:`~mtls.io.imu.Attitude` (GPS s; roll, pitch, yaw
    in radians, ZYX Euler angles of the quaternion, as the IMU CSV holds them)."""
    from scipy.spatial.transform import Rotation

    from mtls.io.imu import Attitude
    from mtls.time import utc_to_gps

    with _open(path) as reader:
        conns = _connections(reader, IMU_TYPES, topic, "IMU", path)
        rows = []
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            q = msg.orientation
            rows.append((_stamp(msg.header), q.x, q.y, q.z, q.w))
    a = np.array(rows, np.float64).reshape(-1, 5)
    norm = np.linalg.norm(a[:, 1:], axis=1)
    a = a[np.isfinite(norm) & (norm > 0.5)]
    if not a.size:
        raise DataFormatError(f"no Imu message with an orientation on {conns[0].topic}", path=path)
    a = a[np.argsort(a[:, 0], kind="stable")]
    yaw, pitch, roll = Rotation.from_quat(a[:, 1:]).as_euler("ZYX").T
    return Attitude(utc_to_gps(a[:, 0]), np.column_stack([roll, pitch, yaw]))
