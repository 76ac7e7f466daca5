"""VLP-16 packets from ROS 1 bags (``velodyne_msgs/VelodyneScan``), read with the pure-Python ``rosbags``.

The PyPI ``velodyne-decoder`` reads bags only through a ROS installation (``rosbag``,
``rospy``); ``rosbags`` needs none. Each scan message holds the raw 1206-byte packets
with their ROS time stamps: they become :class:`~mtls.io.pcap.UdpPackets` (port 2368, the
stamp as the host time) and go through the same decoder as pcap files. Bags hold no
position packets, so the hour of the LiDAR clock comes from an NMEA log or, with a
warning, from the ROS stamps.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from mtls.errors import DataFormatError
from mtls.io._files import check_readable
from mtls.io.pcap import UdpPackets

__all__ = ["read_bag_packets", "VELODYNE_MSGS", "velodyne_typestore"]

#: message definitions of velodyne_msgs (ROS 1)
VELODYNE_MSGS = {
    "velodyne_msgs/msg/VelodynePacket": "time stamp\nuint8[1206] data\n",
    "velodyne_msgs/msg/VelodyneScan": "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
}


def velodyne_typestore():
    """A ROS 1 (Noetic) typestore that knows velodyne_msgs."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    types = {}
    for name, text in VELODYNE_MSGS.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


#: a chunk may expand at most this much when decompressed (real bags: 2-10)
BAG_MAX_EXPANSION = 1100


def _header_fields(raw: bytes, path: Path, at: int) -> dict[str, bytes]:
    fields, pos = {}, 0
    while pos < len(raw):
        if pos + 4 > len(raw):
            raise DataFormatError("a record header field is cut", path=path, offset=at + pos)
        (n,) = struct.unpack_from("<I", raw, pos)
        if n > len(raw) - pos - 4:
            raise DataFormatError(f"a record header field of {n} bytes overruns its header", path=path, offset=at + pos)
        name, _, value = raw[pos + 4:pos + 4 + n].partition(b"=")
        fields[name.decode("latin-1")] = value
        pos += 4 + n
    return fields


def check_bag_records(path: Path) -> None:
    """Walk a ROS 1 bag's records (header and data lengths, chunk sizes) against the file size.

    rosbags trusts the lengths it reads, and a damaged length makes it allocate that many bytes
    before it finds the file too short: the walk refuses such a bag first, naming the byte.
    """
    size = path.stat().st_size
    with path.open("rb") as fh:
        if fh.read(13) != b"#ROSBAG V2.0\n":
            raise DataFormatError("not a ROS 1 bag (expected '#ROSBAG V2.0')", path=path, offset=0)
        pos = 13
        starts: set[int] = set()
        pointers: list[tuple[str, int, int]] = []
        while pos < size:
            head = fh.read(4)
            if len(head) < 4:
                raise DataFormatError("a record is cut", path=path, offset=pos)
            (hlen,) = struct.unpack("<I", head)
            if hlen > size - pos - 8:
                raise DataFormatError(f"a record header of {hlen} bytes overruns the file", path=path, offset=pos)
            fields = _header_fields(fh.read(hlen), path, pos + 4)
            (dlen,) = struct.unpack("<I", fh.read(4))
            if dlen > size - pos - 8 - hlen:
                raise DataFormatError(f"a record's {dlen} data bytes overrun the file", path=path,
                                      offset=pos + 4 + hlen)
            op = fields.get("op", b"")
            if op == b"\x05" and len(fields.get("size", b"")) == 4:  # chunk: its uncompressed size
                (usize,) = struct.unpack("<I", fields["size"])
                plain = fields.get("compression", b"none") == b"none"
                if (plain and usize != dlen) or usize > BAG_MAX_EXPANSION * dlen + 4096:
                    raise DataFormatError(f"a chunk announces {usize} bytes from {dlen} stored", path=path, offset=pos)
            if op == b"\x03" and len(fields.get("index_pos", b"")) == 8:
                (index_pos,) = struct.unpack("<Q", fields["index_pos"])
                pointers.append(("the index position", index_pos, pos))
            if op == b"\x06" and len(fields.get("chunk_pos", b"")) == 8:  # chunk info: where its chunk starts
                (chunk_pos,) = struct.unpack("<Q", fields["chunk_pos"])
                pointers.append(("a chunk position", chunk_pos, pos))
            starts.add(pos)
            pos += 8 + hlen + dlen
            fh.seek(pos)
    for what, target, at in pointers:  # rosbags seeks to these and trusts what it finds there
        if target not in starts:
            raise DataFormatError(f"{what} {target} is not the start of a record", path=path, offset=at)


def read_bag_packets(path: str | os.PathLike[str], *, topics: list[str] | None = None) -> UdpPackets:
    """The VLP-16 data packets of every ``velodyne_msgs/VelodyneScan`` message of a ROS 1 bag.

    Raises
    ------
    DataFormatError
        When the file is not a readable bag or holds no VelodyneScan topic.
    """
    try:
        from rosbags.rosbag1 import Reader
    except ImportError as exc:  # pragma: no cover - rosbags is in the full install
        raise DataFormatError(f"reading ROS bags needs the 'rosbags' package ({exc})", path=path) from None
    p = check_readable(path)
    check_bag_records(p)
    ts = velodyne_typestore()
    times, payloads = [], []
    try:
        with Reader(p) as reader:
            conns = [c for c in reader.connections if c.msgtype.endswith("VelodyneScan")
                     and (topics is None or c.topic in topics)]
            if not conns:
                raise DataFormatError(f"no velodyne_msgs/VelodyneScan topic (topics: "
                                      f"{sorted({c.topic for c in reader.connections})})", path=p)
            for conn, _, raw in reader.messages(connections=conns):
                msg = ts.deserialize_ros1(raw, conn.msgtype)
                for pk in msg.packets:
                    times.append(pk.stamp.sec + pk.stamp.nanosec * 1e-9)
                    payloads.append(bytes(np.asarray(pk.data, np.uint8)))
    except DataFormatError:
        raise
    except Exception as exc:  # rosbags raises its own types on corrupt bags
        raise DataFormatError(f"not a readable ROS 1 bag ({type(exc).__name__}: {exc})", path=p) from None
    n = len(payloads)
    return UdpPackets(np.array(times, np.float64), np.full(n, 2368, np.int32), payloads,
                      np.array([len(x) for x in payloads], np.int32), np.zeros(n, np.int64), n)
