"""UDP payloads from packet captures: libpcap (µs and ns, both byte orders), pcapng, raw payload files.

Only what a LiDAR recording needs: Ethernet (with VLAN tags), Linux cooked (SLL),
raw IPv4 and BSD loopback link layers; IPv4 + UDP. Frames that are not UDP over
IPv4 (ARP, IPv6, fragments) are counted and skipped; frames cut by the capture
(captured length below the UDP length) are kept with their true length so that the
decoder can count them as truncated.
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit, prange

from mtls.errors import DataFormatError
from mtls.io._files import check_readable

__all__ = ["UdpPackets", "FilePayloads", "read_udp_packets", "read_raw_payloads", "index_libpcap", "copy_rows",
           "PCAP_MAGICS"]

log = logging.getLogger(__name__)

PCAP_MAGICS = {
    b"\xd4\xc3\xb2\xa1": ("<", 1e-6), b"\xa1\xb2\xc3\xd4": (">", 1e-6),
    b"\x4d\x3c\xb2\xa1": ("<", 1e-9), b"\xa1\xb2\x3c\x4d": (">", 1e-9),
}
_PCAPNG_SHB = b"\x0a\x0d\x0d\x0a"


@dataclass
class UdpPackets:
    """UDP payloads of a capture, in capture order."""

    host_time_s: np.ndarray  #: capture (host clock) time, Unix seconds, float64 (P,)
    dst_port: np.ndarray  #: UDP destination port, int32 (P,)
    payloads: Sequence[bytes]  #: payload bytes as captured (may be shorter than announced)
    udp_length: np.ndarray  #: payload length the UDP header announces, int32 (P,)
    file_offset: np.ndarray  #: byte offset of each frame in the file, int64 (P,)
    n_frames: int = 0  #: frames in the capture
    n_skipped: int = 0  #: frames that are not UDP over IPv4
    skipped_kinds: dict[str, int] = field(default_factory=dict)
    cut_at_end: int = -1  #: byte offset where the file ends inside a record (-1: it does not)

    def captured_lengths(self) -> np.ndarray:
        """Bytes captured of each payload, int64 (P,)."""
        if isinstance(self.payloads, FilePayloads):
            return self.payloads.stop - self.payloads.start
        return np.fromiter((len(p) for p in self.payloads), np.int64, len(self.payloads))

    def rows(self, index: np.ndarray, size: int) -> np.ndarray:
        """The payloads ``index`` (each ``size`` bytes long) as one (len(index), size) uint8 array."""
        if isinstance(self.payloads, FilePayloads):
            return self.payloads.rows(index, size)
        return np.frombuffer(b"".join(self.payloads[i] for i in index), np.uint8).reshape(-1, size)


class FilePayloads(Sequence[bytes]):
    """Payloads as [start, stop) byte ranges of the capture's bytes, made into ``bytes`` only when asked for
    (a recording's quarter of a million data packets are copied once, as rows, by :meth:`UdpPackets.rows`)."""

    def __init__(self, raw: bytes, start: np.ndarray, stop: np.ndarray) -> None:
        self.raw = raw
        self.start = np.asarray(start, np.int64)
        self.stop = np.asarray(stop, np.int64)

    def __len__(self) -> int:
        return int(self.start.size)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        k = int(i)
        return self.raw[int(self.start[k]): int(self.stop[k])]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Sequence) and len(other) == len(self) and all(a == b for a, b in zip(self, other))

    def rows(self, index: np.ndarray, size: int) -> np.ndarray:
        out = np.empty((len(index), size), np.uint8)
        copy_rows(np.frombuffer(self.raw, np.uint8), self.start[np.asarray(index, np.int64)], out)
        return out


@njit(cache=True, parallel=True)
def copy_rows(buf, start, out):  # pragma: no cover - compiled
    """Row ``p`` of ``out`` (uint8, (P, size)) = ``buf[start[p] : start[p] + size]``, the rows in parallel."""
    for p in prange(out.shape[0]):
        a = start[p]
        for j in range(out.shape[1]):
            out[p, j] = buf[a + j]


def _link_payload(link: int, frame: bytes) -> bytes | None:
    """The IPv4 packet inside a frame of the given link type, or None."""
    if link == 1:  # Ethernet
        off, etype = 12, None
        while off + 2 <= len(frame):
            etype = frame[off:off + 2]
            if etype in (b"\x81\x00", b"\x88\xa8"):
                off += 4
                continue
            break
        return frame[off + 2:] if etype == b"\x08\x00" else None
    if link == 113:  # Linux cooked
        return frame[16:] if frame[14:16] == b"\x08\x00" else None
    if link in (101, 12, 228):  # raw IP
        return frame if frame[:1] and frame[0] >> 4 == 4 else None
    if link == 0:  # BSD loopback
        return frame[4:] if len(frame) > 4 and frame[4] >> 4 == 4 else None
    return None


def _udp(ip: bytes) -> tuple[int, int, bytes] | None:
    if len(ip) < 20 or ip[0] >> 4 != 4 or ip[9] != 17:
        return None
    ihl = (ip[0] & 0x0F) * 4
    frag = struct.unpack_from(">H", ip, 6)[0]
    if frag & 0x1FFF or frag & 0x2000:  # a fragment
        return None
    udp = ip[ihl:]
    if len(udp) < 8:
        return None
    _, dport, length = struct.unpack_from(">HHH", udp, 0)
    return dport, max(length - 8, 0), udp[8:length] if length >= 8 else udp[8:]


def read_udp_packets(path: str | os.PathLike[str]) -> UdpPackets:
    """Read every UDP payload of a pcap or pcapng file.

    Raises
    ------
    DataFormatError
        For a file that is neither pcap nor pcapng, or whose framing is cut short
        (naming the byte offset); a frame cut by the capture itself is not an error.
    """
    p = check_readable(path)
    raw = p.read_bytes()
    magic = raw[:4]
    if magic in PCAP_MAGICS:
        return index_libpcap(raw, p)
    if magic != _PCAPNG_SHB:
        raise DataFormatError(f"not a pcap/pcapng file: starts with {magic!r}", path=p, offset=0)
    frames = _pcapng_frames(raw, p)
    times, ports, pls, lens, offs = [], [], [], [], []
    skipped: dict[str, int] = {}
    n = 0
    cut = -1
    for t, link, frame, off in frames:
        if t is None:  # the file ends inside this record
            cut = off
            _warn_cut(p, off)
            if frame is None:
                break
            t = float("nan")
        n += 1
        ip = _link_payload(link, frame)
        u = _udp(ip) if ip is not None else None
        if u is None:
            kind = "non-IPv4" if ip is None else "non-UDP"
            skipped[kind] = skipped.get(kind, 0) + 1
            continue
        times.append(t)
        ports.append(u[0])
        lens.append(u[1])
        pls.append(u[2])
        offs.append(off)
    if skipped:
        log.info("%s: skipped %s", p, skipped)
    return UdpPackets(np.array(times, np.float64), np.array(ports, np.int32), pls, np.array(lens, np.int32),
                      np.array(offs, np.int64), n, sum(skipped.values()), skipped, cut)


def _warn_cut(path: Path, off: int) -> None:
    log.warning("%s: the file ends inside the record at byte %d (a cut capture); its frame is kept as truncated",
                path, off)


def index_libpcap(raw: bytes, path: Path) -> UdpPackets:
    """:func:`read_udp_packets` of a libpcap file, its record and protocol headers parsed in one compiled pass
    (:func:`_pcap_index`, the rules pcapng frames go through in :func:`_link_payload` and :func:`_udp`)."""
    endian, tick = PCAP_MAGICS[raw[:4]]
    if len(raw) < 24:
        raise DataFormatError("truncated pcap global header", path=path, offset=len(raw))
    link = struct.unpack_from(endian + "I", raw, 20)[0] & 0x0FFFFFFF
    buf = np.frombuffer(raw, np.uint8)
    off, t, status, port, length, start, stop, cut, bad = _pcap_index(buf, endian == ">", tick, link)
    if bad >= 0:
        incl = struct.unpack_from(endian + "I", raw, bad + 8)[0]
        raise DataFormatError(f"pcap record of {incl} bytes: corrupt header", path=path, offset=int(bad))
    if cut >= 0:
        _warn_cut(path, int(cut))
    skipped = {k: int(c) for k, c in (("non-IPv4", np.count_nonzero(status == 1)),
                                      ("non-UDP", np.count_nonzero(status == 2))) if c}
    if skipped:
        log.info("%s: skipped %s", path, skipped)
    ok = np.flatnonzero(status == 0)
    payloads = FilePayloads(raw, start[ok], stop[ok])
    return UdpPackets(t[ok], port[ok].astype(np.int32), payloads, length[ok].astype(np.int32), off[ok], int(off.size),
                      int(off.size - ok.size), skipped, int(cut))


@njit(cache=True)
def _u32(buf, i, big):
    if big:
        return ((np.int64(buf[i]) << 24) | (np.int64(buf[i + 1]) << 16) | (np.int64(buf[i + 2]) << 8)
                | np.int64(buf[i + 3]))
    return (np.int64(buf[i + 3]) << 24) | (np.int64(buf[i + 2]) << 16) | (np.int64(buf[i + 1]) << 8) | np.int64(buf[i])


@njit(cache=True)
def _be16(buf, i):
    return (np.int64(buf[i]) << 8) | np.int64(buf[i + 1])


@njit(cache=True)
def _pcap_index(buf, big, tick, link):  # pragma: no cover - compiled
    """Per frame of a libpcap file: offset, time (NaN for a frame the file cuts), status (0 UDP over IPv4,
    1 not IPv4, 2 IPv4 but not a whole-datagram UDP), destination port, announced payload length and the
    captured payload's [start, stop) in the file; then the offset where the file ends inside a record
    (-1: it does not) and that of a record whose length is corrupt (-1: none)."""
    size = buf.size
    n = 0
    o = 24
    while o < size:  # pass 1: the records
        if o + 16 > size:
            break
        incl = _u32(buf, o + 8, big)
        if incl > 262144 * 4:
            break
        n += 1
        o += 16 + incl
    off = np.empty(n, np.int64)
    t = np.empty(n, np.float64)
    status = np.zeros(n, np.int8)
    port = np.zeros(n, np.int64)
    length = np.zeros(n, np.int64)
    start = np.zeros(n, np.int64)
    stop = np.zeros(n, np.int64)
    cut = -1
    bad = -1
    o = 24
    for k in range(n):
        incl = _u32(buf, o + 8, big)
        a = o + 16
        b = a + incl
        off[k] = o
        if b > size:  # cut inside the frame: keep what there is
            cut = o
            b = size
            t[k] = np.nan
        else:
            t[k] = _u32(buf, o, big) + _u32(buf, o + 4, big) * tick
        o = a + incl
        # the IPv4 packet inside the frame: [ip, b)
        ip = -1
        if link == 1:  # Ethernet, VLAN tags skipped
            e = a + 12
            etype = -1
            while e + 2 <= b:
                etype = _be16(buf, e)
                if etype == 0x8100 or etype == 0x88A8:
                    e += 4
                    continue
                break
            if etype == 0x0800:
                ip = e + 2
        elif link == 113:  # Linux cooked
            if a + 16 <= b and _be16(buf, a + 14) == 0x0800:
                ip = a + 16
        elif link == 101 or link == 12 or link == 228:  # raw IP
            if b > a and buf[a] >> 4 == 4:
                ip = a
        elif link == 0:  # BSD loopback
            if b - a > 4 and buf[a + 4] >> 4 == 4:
                ip = a + 4
        if ip < 0:
            status[k] = 1
            continue
        if b - ip < 20 or buf[ip] >> 4 != 4 or buf[ip + 9] != 17:
            status[k] = 2
            continue
        frag = _be16(buf, ip + 6)
        if frag & 0x1FFF or frag & 0x2000:
            status[k] = 2
            continue
        udp = ip + (buf[ip] & 0x0F) * 4
        if b - udp < 8:
            status[k] = 2
            continue
        port[k] = _be16(buf, udp + 2)
        ulen = _be16(buf, udp + 4)
        length[k] = max(ulen - 8, 0)
        start[k] = udp + 8
        stop[k] = min(udp + ulen, b) if ulen >= 8 else b
        if stop[k] < start[k]:
            stop[k] = start[k]
    if o < size:
        if o + 16 > size:
            cut = o  # cut inside a record header
        else:
            bad = o
    return off, t, status, port, length, start, stop, cut, bad


def _pcapng_frames(raw: bytes, path: Path):
    off = 0
    endian = "<"
    links: list[tuple[int, float]] = []
    while off < len(raw):
        if off + 12 > len(raw):
            raise DataFormatError("truncated pcapng block", path=path, offset=off)
        btype = raw[off:off + 4]
        if btype == _PCAPNG_SHB:
            endian = "<" if raw[off + 8:off + 12] == b"\x4d\x3c\x2b\x1a" else ">"
            links = []
        blen = struct.unpack_from(endian + "I", raw, off + 4)[0]
        if blen < 12 or off + blen > len(raw):
            raise DataFormatError(f"pcapng block of {blen} bytes runs past the end of the file", path=path, offset=off)
        kind = struct.unpack_from(endian + "I", raw, off)[0]
        body = raw[off + 8:off + blen - 4]
        if kind == 1:  # interface description
            link = struct.unpack_from(endian + "H", body, 0)[0]
            tsres = 1e-6
            opt = 8
            while opt + 4 <= len(body):
                code, olen = struct.unpack_from(endian + "HH", body, opt)
                if code == 0:
                    break
                if code == 9 and olen >= 1:
                    v = body[opt + 4]
                    tsres = 2.0 ** -(v & 0x7F) if v & 0x80 else 10.0 ** -v
                opt += 4 + (olen + 3) // 4 * 4
            links.append((link, tsres))
        elif kind == 6:  # enhanced packet
            iface, hi, lo, cap, _orig = struct.unpack_from(endian + "IIIII", body, 0)
            link, tsres = links[iface] if iface < len(links) else (1, 1e-6)
            yield ((hi << 32) | lo) * tsres, link, body[20:20 + cap], off
        elif kind == 3:  # simple packet
            link, _ = links[0] if links else (1, 1e-6)
            orig = struct.unpack_from(endian + "I", body, 0)[0]
            yield float("nan"), link, body[4:4 + orig], off
        off += blen


def read_raw_payloads(path: str | os.PathLike[str], *, data_size: int = 1206, position_size: int = 512) -> UdpPackets:
    """Split a file of back-to-back raw VLP-16 payloads (no capture framing) into packets.

    A data packet starts with the block flag ``FF EE``; anything else of
    ``position_size`` bytes is taken as a position packet. Host times are NaN.

    Raises
    ------
    DataFormatError
        When a packet neither starts with ``FF EE`` nor fits a position packet, or the file ends mid-packet.
    """
    p = check_readable(path)
    raw = p.read_bytes()
    pls, ports, offs = [], [], []
    off = 0
    while off < len(raw):
        if raw[off:off + 2] == b"\xff\xee":
            size, port = data_size, 2368
        else:
            size, port = position_size, 8308
        if off + size > len(raw):
            raise DataFormatError(f"file ends inside a {size}-byte packet", path=p, offset=off)
        if port == 8308 and b"$GP" not in raw[off:off + size] and b"\x00" * 8 != raw[off:off + 8]:
            raise DataFormatError("bytes are neither a VLP-16 data packet (FF EE) nor a position packet",
                                  path=p, offset=off)
        pls.append(raw[off:off + size])
        ports.append(port)
        offs.append(off)
        off += size
    n = len(pls)
    return UdpPackets(np.full(n, np.nan), np.array(ports, np.int32), pls, np.array([len(x) for x in pls], np.int32),
                      np.array(offs, np.int64), n, 0, {})
