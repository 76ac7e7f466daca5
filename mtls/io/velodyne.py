"""Velodyne recordings (pcap, pcapng, raw payload files, bags) to sensor-frame point clouds.

:func:`read_velodyne` finds the model from the packets (:mod:`mtls.io.velodyne_models`: the product
byte checked against the packet cadence; ``sensor=`` where the packets do not say) and refuses one
it does not decode, by name. The VLP-16 is decoded by :func:`decode_vlp16` below; the other models,
and any sensor with a VeloView calibration file, by :mod:`mtls.io.velodyne_blocks`.

The VLP-16 decoder:

Decoded here, vectorised with NumPy, to reproduce VeloView's export exactly (the
tests compare it with a VeloView 3.5 CSV of the same packets) and to handle what
the PyPI ``velodyne-decoder`` does not: early-firmware model byte 0x21, truncated
position packets and non-UDP frames, raw payload files without capture framing,
and reporting of dropped packets. ``velodyne-decoder`` is used in the tests as an
independent check of the geometry.

Packet layout (VLP-16 manual; FACTS.md): 12 blocks of (``FF EE``, azimuth u16 LE in
0.01°, 32 × (distance u16 LE in 2 mm, reflectivity u8)), then the µs past the top
of the hour (u32 LE) at byte 1200, the return mode at 1204 (0x37 strongest, 0x38
last, 0x39 dual) and the model at 1205 (0x22; 0x21 on early firmware).

Conventions (VeloView's):

- per-point time = packet time + 110.592 µs × block (block pair in dual mode) +
  55.296 µs × firing sequence + 2.304 µs × channel; ``timestamp_us`` is that time
  rounded to the microsecond, the ``time`` column keeps the fraction;
- azimuth of a firing = block azimuth + round(gap × (2.304 µs × channel + 55.296 µs ×
  sequence) / 110.592 µs), in 0.01°, mod 36000, where gap is one value per packet: the
  upper median of its 11 block-to-block azimuth differences (VeloView's
  ``nth_element``), and the ratio is evaluated in VeloView's floating-point order
  (ties at .5 then round as VeloView's do; the tests check every point);
- X = d cos ω sin α, Y = d cos ω cos α, Z = d sin ω with the ideal elevations ω
  (-15°, 1°, -13°, 3°, ... for channels 0, 1, 2, 3, ...); ``vertical_offsets=True``
  adds the VLP-16's per-laser vertical offsets (the manual's table, mm) to Z;
- a frame starts at each block whose azimuth is below the previous block's (the
  rotation wraps); returns before the first wrap form frame -1 and are dropped unless
  ``keep_partial_first_frame``; distance 0 means no return and is dropped;
- dual return: each block pair holds the last (first block) and strongest (second
  block) returns; a channel whose two returns are identical is kept once, as
  ``return_type`` 3 (1 = strongest, 2 = last, 3 = both).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit, prange

from mtls.cloud import PointCloud, TimeReference
from mtls.errors import DataFormatError
from mtls.io.pcap import UdpPackets, read_raw_payloads, read_udp_packets

__all__ = ["Vlp16Recording", "VelodyneRecording", "PositionPacket", "decode_vlp16", "decode_velodyne",
           "read_velodyne", "ELEVATION_DEG", "VERTICAL_OFFSET_MM",
           "DATA_PACKET_SIZE", "POSITION_PACKET_SIZE", "RETURN_STRONGEST", "RETURN_LAST", "RETURN_BOTH",
           "RETURN_MODES", "Vlp16Plan", "select_packets"]

log = logging.getLogger(__name__)

DATA_PACKET_SIZE = 1206
#: an Ouster's default lidar UDP port (its captures are refused by name here: :mod:`mtls.io.ouster` reads them)
OUSTER_LIDAR_PORT = 7502
POSITION_PACKET_SIZE = 512
#: elevation of each firing channel, degrees
ELEVATION_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=np.float64)
#: VLP-16 manual, per-laser vertical offset (mm) of each firing channel
VERTICAL_OFFSET_MM = np.array([11.2, -0.7, 9.7, -2.2, 8.1, -3.7, 6.6, -5.1, 5.1, -6.6, 3.7, -8.1, 2.2, -9.7, 0.7,
                               -11.2])
BLOCK_US = 110.592
SEQUENCE_US = 55.296
CHANNEL_US = 2.304
RETURN_STRONGEST, RETURN_LAST, RETURN_BOTH = 1, 2, 3
RETURN_MODES = {0x37: "strongest", 0x38: "last", 0x39: "dual"}


#: the ``reflectance`` of every Velodyne model mtls decodes (their manuals' calibrated reflectivity)
VELODYNE_REFLECTIVITY = ("calibrated reflectivity: 0-100 the diffuse reflectance in %, 101-255 retro-reflectors "
                         "(Velodyne manuals)")


@dataclass(frozen=True)
class PositionPacket:
    """One VLP-16 position (telemetry) packet."""

    timestamp_us: int | None  #: µs past the top of the hour (None if the packet is cut before it)
    pps_status: int | None  #: 0 absent, 1 synchronising, 2 locked, 3 error
    nmea: str  #: the NMEA sentence ('' if none)
    host_time_s: float
    truncated: bool
    sequence: int = -1  #: index of the packet in the capture's UDP packets


@dataclass
class Vlp16Recording:
    """A decoded recording: the sensor-frame cloud and what the packets said about themselves."""

    cloud: PointCloud  #: sensor frame; ``timestamp_us`` (int64), ``time_past_hour_s`` (float64) and others
    packet_timestamp_us: np.ndarray  #: per data packet, uint32
    packet_host_time_s: np.ndarray  #: per data packet, capture time (NaN for raw payload files)
    packet_sequence: np.ndarray  #: per data packet, index in the capture's UDP packets
    return_mode: str
    model_byte: int
    positions: list[PositionPacket]
    n_frames: int
    counts: dict[str, int] = field(default_factory=dict)  #: skipped frames, truncated packets, drops, ...
    gaps: list[dict] = field(default_factory=list)  #: data-packet time gaps longer than 1.5 packet periods
    model: str = "VLP-16"  #: the model decoded (:data:`mtls.io.velodyne_models.MODELS` names)
    packet_period_s: float = 12 * 110.592e-6  #: time from a data packet's stamp to its end (its period)
    calibration: str = "manual"  #: where the laser table came from: "manual" or the calibration file
    #: "sensor" (µs past the hour, the hour to resolve), "ros" (ROS stamps, absolute) or "absolute" (the sensor's
    #: clock gives the UTC: ``packet_unix_s``)
    time_base: str = "sensor"
    #: what the ``reflectance`` column means, as the reader knows it (kept in the QC report and provenance)
    reflectance_meaning: str = VELODYNE_REFLECTIVITY
    #: its scale (:data:`mtls.reflectance.SCALES`): the statement the cloud carries to the detector
    reflectance_scale: str = "calibrated_reflectivity"
    #: per data packet, the UTC (Unix s) of its stamp when the sensor's own clock is absolute (an Ouster on PTP
    #: or a sync pulse; ``time_base`` "absolute"), else None
    packet_unix_s: np.ndarray | None = None


#: a decoded recording of any model (the VLP-16's class serves them all)
VelodyneRecording = Vlp16Recording


def _parse_position(payload: bytes, announced: int, host: float, sequence: int) -> PositionPacket:
    truncated = len(payload) < min(announced, POSITION_PACKET_SIZE) or len(payload) < POSITION_PACKET_SIZE
    ts = int.from_bytes(payload[198:202], "little") if len(payload) >= 202 else None
    pps = payload[202] if len(payload) >= 203 else None
    text = ""
    if len(payload) > 206:
        blob = payload[206:].split(b"\x00", 1)[0]
        text = blob.decode("ascii", errors="replace").strip()
    return PositionPacket(ts, pps, text, host, truncated, sequence)


@njit(cache=True, inline="always")
def _u16(arr, p, i):
    """The little-endian uint16 at byte i of packet p, as int64."""
    return np.int64(arr[p, i]) | (np.int64(arr[p, i + 1]) << 8)


@njit(cache=True, inline="always")
def _keep_count(arr, p, frame_of_block, mode_code, keep_partial):
    """(returns kept, dual duplicates) of packet p: pass 1 of :func:`_gather_returns`."""
    n = 0
    n_dup = 0
    for b in range(12):
        skip = frame_of_block[p * 12 + b] < 0 and not keep_partial
        base = b * 100 + 4
        for s in range(32):
            d = _u16(arr, p, base + 3 * s)
            if mode_code == 1 and b % 2 == 1:
                e = base - 100
                if d == _u16(arr, p, e + 3 * s) and arr[p, base + 3 * s + 2] == arr[p, e + 3 * s + 2]:
                    n_dup += d > 0  # counted in every frame, the partial one too
                    continue
            if d == 0 or skip:
                continue
            n += 1
    return n, n_dup


@njit(cache=True, parallel=True)
def _gather_returns(arr, az, gap, ratio, offs_us, ts, frame_of_block, mode_code, keep_partial, cos_elev, sin_elev,
                    z_offset_m, ring_of_chan):  # pragma: no cover - compiled
    """Every kept return of the data packets, in (packet, block, slot) order, in one compiled pass per packet.

    ``mode_code``: 0 strongest, 1 dual, 2 last. A return is kept when its distance is > 0, it lies
    in a frame (unless ``keep_partial``) and, in dual mode, it is not the strongest return of a pair
    equal to the last one (that one becomes ``RETURN_BOTH``). The azimuth of slot s of block b is
    ``(az + floor(gap * ratio[b, s] + 0.5)) % 36000`` and its time ``ts + offs_us[b, s]`` (VeloView's
    interpolation and rounding). The position is VeloView's: d = 0.002 m x count, X = d cos ω sin α,
    Y = d cos ω cos α, Z = d sin ω (+ the channel's vertical offset), α the azimuth in radians.
    Packets are counted (pass 1), then filled at their prefix-sum offsets (pass 2), both in parallel.
    Returns xyz, range (m), channel, ring, azimuth (deg), time past the hour (s) and its rounding (µs),
    reflectivity, return type, frame and packet of the kept returns, and the dual duplicates removed.
    """
    n_pkt = arr.shape[0]
    per = np.zeros(n_pkt + 1, np.int64)
    dups = np.zeros(n_pkt, np.int64)
    for p in prange(n_pkt):
        per[p + 1], dups[p] = _keep_count(arr, p, frame_of_block, mode_code, keep_partial)
    start = np.cumsum(per)
    n = start[n_pkt]
    xyz = np.empty((n, 3), np.float64)
    rng = np.empty(n, np.float64)
    chan = np.empty(n, np.uint8)
    ring = np.empty(n, np.uint8)
    azimuth = np.empty(n, np.float64)
    t_s = np.empty(n, np.float64)
    t_round = np.empty(n, np.int64)
    refl = np.empty(n, np.float32)
    rtype = np.empty(n, np.uint8)
    frame = np.empty(n, np.int32)
    packet = np.empty(n, np.int32)
    deg = np.pi / 180.0
    for p in prange(n_pkt):
        k = start[p]
        tp = np.float64(ts[p])
        g = np.float64(gap[p])
        for b in range(12):
            fb = frame_of_block[p * 12 + b]
            if fb < 0 and not keep_partial:
                continue
            base = b * 100 + 4
            a0 = az[p, b]
            for s in range(32):
                d = _u16(arr, p, base + 3 * s)
                if d == 0:
                    continue
                r = arr[p, base + 3 * s + 2]
                rt = 1
                if mode_code == 2:
                    rt = 2
                elif mode_code == 1:
                    if b % 2 == 0:
                        rt = 2
                        o = base + 100
                        if d == _u16(arr, p, o + 3 * s) and r == arr[p, o + 3 * s + 2]:
                            rt = 3
                    else:
                        e = base - 100
                        if d == _u16(arr, p, e + 3 * s) and r == arr[p, e + 3 * s + 2]:
                            continue
                t = tp + offs_us[b, s]
                c = s % 16
                a100 = (a0 + np.int64(np.floor(g * ratio[b, s] + 0.5))) % 36000
                d_m = d * 0.002
                alpha = (a100 / 100.0) * deg
                xy = d_m * cos_elev[c]
                xyz[k, 0] = xy * np.sin(alpha)
                xyz[k, 1] = xy * np.cos(alpha)
                xyz[k, 2] = d_m * sin_elev[c] + z_offset_m[c]
                rng[k] = d_m
                chan[k] = c
                ring[k] = ring_of_chan[c]
                azimuth[k] = a100 / 100.0
                t_s[k] = t * 1e-6
                t_round[k] = np.int64(np.floor(t + 0.5))
                refl[k] = r
                rtype[k] = rt
                frame[k] = fb
                packet[k] = p
                k += 1
    return xyz, rng, chan, ring, azimuth, t_s, t_round, refl, rtype, frame, packet, dups.sum()


@dataclass(frozen=True)
class Vlp16Plan:
    """What the VLP-16 kernel takes besides the packets' bytes, computed once from every packet's block azimuths:
    VeloView's azimuth gap per packet, the interpolation tables and the frame of every block (the module docstring).
    :meth:`gather` decodes any run of consecutive packets with it: the returns of the whole recording's decode."""

    dual: bool
    step: int
    mode_code: int
    keep_partial: bool
    az: np.ndarray  #: (P, 12) int64 block azimuths, 0.01 deg
    gap: np.ndarray  #: (P,) int64
    ratio: np.ndarray  #: (12, 32)
    offs_us: np.ndarray  #: (12, 32)
    frame_of_block: np.ndarray  #: (P * 12,) int64
    cos_elev: np.ndarray
    sin_elev: np.ndarray
    z_offset_m: np.ndarray
    ring_of_chan: np.ndarray

    @classmethod
    def of(cls, az: np.ndarray, mode: str, *, vertical_offsets: bool, keep_partial: bool) -> Vlp16Plan:
        """The plan of packets with block azimuths ``az`` ((P, 12), 0.01 deg) in return ``mode``."""
        dual = mode == "dual"
        # VeloView: one azimuth gap per packet, the upper median of its block-to-block gaps
        # (pair-to-pair in dual mode), and the interpolation ratio computed exactly as it does
        step = 2 if dual else 1
        diffs = (az[:, step::step] - az[:, :-step:step]) % 36000
        gap = np.sort(diffs, axis=1)[:, (diffs.shape[1] + 1) // 2]  # index 6 of 11: nth_element(begin + 12 / 2)
        seq = np.repeat([0, 1], 16)  # firing sequence of each of the 32 slots
        chan = np.tile(np.arange(16), 2)
        frac_us = CHANNEL_US * chan + SEQUENCE_US * seq  # (32,)
        blk = (np.arange(12) // step).astype(np.float64)[:, None]
        t_adj = blk * BLOCK_US + chan[None, :] * CHANNEL_US + seq[None, :] * SEQUENCE_US
        ratio = (t_adj - blk * BLOCK_US) / ((blk + 1) * BLOCK_US - blk * BLOCK_US)  # (12, 32), VeloView's rounding
        block_time = (np.arange(12) // step) * BLOCK_US
        offs_us = np.ascontiguousarray(block_time[:, None] + frac_us[None, :])  # (12, 32)

        # frames: a new frame at each block whose azimuth is below the previous block's
        blk_az = az.reshape(-1)
        wrap = np.zeros(blk_az.size, bool)
        wrap[1:] = blk_az[1:] < blk_az[:-1]
        if dual:
            wrap[1::2] = False  # the two blocks of a pair share an azimuth
        frame_of_block = np.cumsum(wrap) - 1

        mode_code = 1 if dual else 2 if mode == "last" else 0
        omega = np.deg2rad(ELEVATION_DEG)
        order_elev = np.argsort(ELEVATION_DEG)
        ring_of_chan = np.empty(16, np.uint8)
        ring_of_chan[order_elev] = np.arange(16)
        z_offset_m = VERTICAL_OFFSET_MM / 1000.0 if vertical_offsets else np.zeros(16)
        return cls(dual, step, mode_code, keep_partial, az, gap.astype(np.int64), np.ascontiguousarray(ratio),
                   offs_us, frame_of_block.astype(np.int64), np.cos(omega), np.sin(omega), z_offset_m, ring_of_chan)

    def gather(self, rows: np.ndarray, ts: np.ndarray, first: int) -> tuple[Any, ...]:
        """:func:`_gather_returns` of the packets ``first .. first + len(rows)`` (``rows``: their bytes, C-ordered;
        ``ts``: every packet's µs past the hour); the ``packet`` it returns counts from ``first``."""
        p = slice(first, first + rows.shape[0])
        b = slice(first * 12, (first + rows.shape[0]) * 12)
        out = _gather_returns(rows, self.az[p], self.gap[p], self.ratio, self.offs_us, ts[p],
                              self.frame_of_block[b], self.mode_code, self.keep_partial, self.cos_elev,
                              self.sin_elev, self.z_offset_m, self.ring_of_chan)
        if first:
            out[10][:] += np.int32(first)
        return out


def _data_packets(packets: UdpPackets, source: str | os.PathLike[str], data_port: int, position_port: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[PositionPacket], dict[str, int]]:
    """The whole data packets as (P, 1206) rows, their host times and capture indices, the position packets,
    and the counts of what was set aside; the block flags are left to the decoder of the model."""
    data_idx, positions, counts = select_packets(packets, source, data_port, position_port)
    arr = packets.rows(data_idx, DATA_PACKET_SIZE)
    host = packets.host_time_s[data_idx]
    return arr, host, data_idx, positions, counts


def select_packets(packets: UdpPackets, source: str | os.PathLike[str], data_port: int, position_port: int
                    ) -> tuple[np.ndarray, list[PositionPacket], dict[str, int]]:
    """:func:`_data_packets` without the rows: the whole data packets' capture indices, the position packets and
    the counts."""
    counts: dict[str, int] = {"frames_skipped_non_udp": packets.n_skipped, "other_ports": 0,
                              "data_packets_truncated": 0, "position_packets_truncated": 0,
                              "capture_cut_at_byte": packets.cut_at_end}
    ports = np.asarray(packets.dst_port)
    is_data = ports == data_port
    whole = is_data & (packets.captured_lengths() == DATA_PACKET_SIZE)
    counts["data_packets_truncated"] = int(np.count_nonzero(is_data & ~whole))
    is_position = ~is_data & (ports == position_port)
    counts["other_ports"] = int(np.count_nonzero(~is_data & ~is_position))
    positions = []
    for i in np.flatnonzero(is_position).tolist():
        pos = _parse_position(packets.payloads[i], int(packets.udp_length[i]), float(packets.host_time_s[i]), i)
        counts["position_packets_truncated"] += int(pos.truncated)
        positions.append(pos)
    data_idx = np.flatnonzero(whole)
    if not data_idx.size:
        if np.count_nonzero(ports == OUSTER_LIDAR_PORT) and not np.count_nonzero(is_data):
            raise DataFormatError(f"no Velodyne data packets (UDP port {data_port}), but "
                                  f"{int(np.count_nonzero(ports == OUSTER_LIDAR_PORT))} on port {OUSTER_LIDAR_PORT}, "
                                  "an Ouster's lidar port: an Ouster capture is read with the sensor's metadata JSON "
                                  "(--metadata, or X.json beside X.pcap)", path=source)
        raise DataFormatError(f"no {DATA_PACKET_SIZE}-byte data packets on UDP port {data_port}", path=source)
    return data_idx, positions, counts


def _block_flags(arr: np.ndarray) -> np.ndarray:
    blocks = arr[:, :1200].reshape(-1, 12, 100)
    return blocks[:, :, 0].astype(np.uint16) | (blocks[:, :, 1].astype(np.uint16) << 8)


def decode_vlp16(
    packets: UdpPackets,
    *,
    source: str | os.PathLike[str] = "",
    data_port: int = 2368,
    position_port: int = 8308,
    vertical_offsets: bool = False,
    keep_partial_first_frame: bool = False,
    model: str = "auto",
) -> Vlp16Recording:
    """Decode VLP-16 data and position packets.

    Parameters
    ----------
    packets
        UDP payloads (from :func:`~mtls.io.pcap.read_udp_packets` or
        :func:`~mtls.io.pcap.read_raw_payloads`).
    source
        File name for messages.
    data_port, position_port
        UDP destination ports.
    vertical_offsets
        Add the per-laser vertical offsets of the VLP-16 manual to Z (VeloView's ideal
        angles leave them out).
    keep_partial_first_frame
        Keep the returns before the first rotation wrap (frame -1).
    model
        ``"auto"`` decodes the packets only when they are a VLP-16's (product byte 0x22, or 0x21 of early
        firmware at the VLP-16's cadence: :func:`~mtls.io.velodyne_models.identify_model`);
        ``"vlp16"`` decodes whatever the byte says.

    Raises
    ------
    DataFormatError
        When no data packet is found, a data packet lacks the block flags, or the model
        byte and cadence are not a VLP-16's (with ``model="auto"``).
    """
    arr, host, data_idx, positions, counts = _data_packets(packets, source, data_port, position_port)
    flags = _block_flags(arr)
    bad = np.argwhere(flags != 0xEEFF)
    if bad.size:
        k, b = bad[0]
        raise DataFormatError(f"data packet {k} block {b}: flag {flags[k, b]:#06x}, expected 0xEEFF",
                              path=source, offset=int(packets.file_offset[data_idx[k]]))
    models = np.unique(arr[:, 1205])
    if model == "auto":
        from mtls.io.velodyne_models import identify_model

        ts0 = arr[:, 1200:1204].copy().view("<u4")[:, 0]
        found = identify_model(arr[:, 1205], flags, ts0, int(arr[0, 1204]), source=source)
        if found.key != "vlp16":
            raise DataFormatError(f"the packets are a {found.name}'s, not a VLP-16's; decode them with "
                                  "decode_velodyne (or read_velodyne)", path=source)
    return _decode_vlp16_rows(arr, host, data_idx, positions, counts, models, vertical_offsets=vertical_offsets,
                              keep_partial_first_frame=keep_partial_first_frame, source=source)


def _decode_vlp16_rows(arr, host, data_idx, positions, counts, models, *, vertical_offsets, keep_partial_first_frame,
                       source) -> Vlp16Recording:
    """:func:`decode_vlp16` of the selected data packets (VeloView's conventions, the module docstring)."""
    blocks = arr[:, :1200].reshape(-1, 12, 100)
    if 0x21 in models:
        log.info("%s: model byte 0x21 (early VLP-16 firmware writes the HDL-32E code); decoding as VLP-16", source)
    modes = np.unique(arr[:, 1204])
    mode = RETURN_MODES.get(int(modes[0]), f"unknown 0x{int(modes[0]):02x}")
    if modes.size > 1:
        log.warning("%s: return mode changes within the recording (%s); using %s", source, modes.tolist(), mode)
    ts = arr[:, 1200:1204].copy().view("<u4")[:, 0]
    az = (blocks[:, :, 2].astype(np.int64) | (blocks[:, :, 3].astype(np.int64) << 8))  # (P, 12)
    n_pkt = arr.shape[0]
    plan = Vlp16Plan.of(az, mode, vertical_offsets=vertical_offsets, keep_partial=bool(keep_partial_first_frame))
    dual, step, frame_of_block = plan.dual, plan.step, plan.frame_of_block
    xyz, range_m, chan_pt, ring, azimuth_deg, t_s, t_round, refl, return_type, frame, pkt_index, n_dup = \
        plan.gather(np.ascontiguousarray(arr), ts, 0)
    if dual:
        counts["dual_duplicates_removed"] = int(n_dup)
    cols = {
        "timestamp_us": t_round,
        "time_past_hour_s": t_s,
        "laser_id": chan_pt,
        "ring": ring,
        "azimuth_deg": azimuth_deg,
        "range_m": range_m,
        "reflectance": refl,
        "return_type": return_type,
        "frame": frame,
        "packet": pkt_index,
    }
    cloud = PointCloud(xyz, cols, frame="sensor", time_reference=TimeReference.RELATIVE)
    period = 12 * BLOCK_US / step
    dt = np.diff(ts.astype(np.int64)) % 3_600_000_000
    gaps = [{"after_packet": int(i), "timestamp_us": int(ts[i]), "gap_us": int(dt[i]),
             "missing_packets": int(round(dt[i] / period)) - 1} for i in np.flatnonzero(dt > 1.5 * period)]
    counts["dropped_packets"] = int(sum(g["missing_packets"] for g in gaps))
    counts["data_packets"] = n_pkt
    counts["position_packets"] = len(positions)
    n_frames = int(frame_of_block.max()) + 1 if frame_of_block.size else 0
    return Vlp16Recording(cloud, ts, host, np.asarray(data_idx, np.int64), mode, int(models[0]), positions, n_frames,
                          counts, gaps, packet_period_s=period * 1e-6)


def decode_velodyne(
    packets: UdpPackets,
    *,
    source: str | os.PathLike[str] = "",
    sensor: str = "auto",
    calibration: str | os.PathLike[str] | None = None,
    data_port: int = 2368,
    position_port: int = 8308,
    vertical_offsets: bool = False,
    keep_partial_first_frame: bool = False,
) -> Vlp16Recording:
    """Decode the data and position packets of any model mtls knows (:mod:`mtls.io.velodyne_models`).

    Parameters
    ----------
    packets, source, data_port, position_port, vertical_offsets, keep_partial_first_frame
        As :func:`decode_vlp16` (``vertical_offsets``: the model's table, where its manual gives one).
    sensor
        ``"auto"``: the model from the packets (product byte and cadence); else a model name
        (``vlp16``, ``puck-lite``, ``puck-hi-res``, ``hdl32e``, ``vlp32c``, ``vls128``) to decode as,
        whatever the packets say.
    calibration
        A VeloView calibration XML of the sensor: its laser table replaces the manual's.

    Raises
    ------
    DataFormatError
        For a model mtls does not decode (named), packets that contradict their model byte or do not
        say it (without ``sensor``), bad block flags, or no data packets.
    ConfigError
        For an unknown ``sensor``.
    """
    from mtls.io.velodyne_blocks import decode_blocks
    from mtls.io.velodyne_calibration import default_table, read_calibration_xml
    from mtls.io.velodyne_models import channel_us, identify_model, model_by_name, packet_period_us

    if sensor != "auto":
        model_by_name(sensor)  # an unknown name fails before the file is read
    arr, host, data_idx, positions, counts = _data_packets(packets, source, data_port, position_port)
    flags = _block_flags(arr)
    ts = arr[:, 1200:1204].copy().view("<u4")[:, 0]
    model = identify_model(arr[:, 1205], flags, ts, int(arr[0, 1204]), sensor=sensor, source=source)
    products = np.unique(arr[:, 1205])
    if model.key == "vlp16" and calibration is None:
        bad = np.argwhere(flags != 0xEEFF)
        if bad.size:
            k, b = bad[0]
            raise DataFormatError(f"data packet {k} block {b}: flag {flags[k, b]:#06x}, expected 0xEEFF",
                                  path=source, offset=int(packets.file_offset[data_idx[k]]))
        return _decode_vlp16_rows(arr, host, data_idx, positions, counts, products, vertical_offsets=vertical_offsets,
                                  keep_partial_first_frame=keep_partial_first_frame, source=source)
    modes = np.unique(arr[:, 1204])
    if not set(modes.tolist()) <= set(RETURN_MODES):
        odd = [f"0x{m:02x}" for m in modes.tolist() if m not in RETURN_MODES]
        raise DataFormatError(f"return mode byte(s) {odd}: mtls decodes 0x37 (strongest), 0x38 (last) and 0x39 "
                              f"(dual) for the {model.name}", path=source)
    mode = RETURN_MODES[int(modes[0])]
    if modes.size > 1:
        log.warning("%s: return mode changes within the recording (%s); using %s", source, modes.tolist(), mode)
    table = (read_calibration_xml(calibration, model) if calibration is not None
             else default_table(model, vertical_offsets=vertical_offsets))
    cols, n_frames, n_dup = decode_blocks(arr, ts, model, table, mode, keep_partial=bool(keep_partial_first_frame),
                                          source=source)
    if not cols:
        raise DataFormatError(f"no return in the {arr.shape[0]} data packets", path=source)
    xyz = cols.pop("xyz")
    cloud = PointCloud(xyz, cols, frame="sensor", time_reference=TimeReference.RELATIVE)
    dual = mode == "dual"
    if dual:
        counts["dual_duplicates_removed"] = n_dup
    period = packet_period_us(model, dual, channel_us(model, ts, dual))
    dt = np.diff(ts.astype(np.int64)) % 3_600_000_000
    gaps = [{"after_packet": int(i), "timestamp_us": int(ts[i]), "gap_us": int(dt[i]),
             "missing_packets": int(round(dt[i] / period)) - 1} for i in np.flatnonzero(dt > 1.5 * period)]
    counts["dropped_packets"] = int(sum(g["missing_packets"] for g in gaps))
    counts["data_packets"] = int(arr.shape[0])
    counts["position_packets"] = len(positions)
    return Vlp16Recording(cloud, ts, host, np.asarray(data_idx, np.int64), mode, int(products[0]), positions,
                          n_frames, counts, gaps, model=model.name, packet_period_s=period * 1e-6,
                          calibration=table.source)


def read_velodyne(path: str | os.PathLike[str], **options) -> Vlp16Recording:
    """Read a Velodyne recording: pcap/pcapng, a ROS 1 bag (``velodyne_msgs/VelodyneScan``), or a raw payload
    file (``.bin``, ``.raw``, or no capture magic).

    Options are those of :func:`decode_velodyne` (``model`` is accepted as a synonym of ``sensor``), and
    ``lidar_topic`` for a bag: ROS 1 or ROS 2 (``.db3``, ``.mcap``), Velodyne packets or any driver's
    PointCloud2 (:mod:`mtls.io.bags`). A pcap with ``metadata`` (an Ouster's metadata JSON), or with such a
    JSON beside it (``X.json`` for ``X.pcap``), is an Ouster recording (:func:`mtls.io.ouster.read_ouster`).
    """
    if "model" in options:
        options["sensor"] = options.pop("model")
    topic = options.pop("lidar_topic", None)
    metadata = options.pop("metadata", None)
    p = Path(path)
    from mtls.io.ouster import ouster_metadata_path

    if metadata is not None or (p.suffix.lower() in (".pcap", ".pcapng") and ouster_metadata_path(p) is not None):
        return _read_ouster(p, metadata, topic, options)
    from mtls.io.bags import bag_lidar_recording, is_bag

    if is_bag(p):
        return bag_lidar_recording(p, topic=topic, **options)
    if topic is not None:
        raise DataFormatError("a LiDAR topic was given, but the recording is no bag", path=p)
    with p.open("rb") as fh:
        magic = fh.read(13)
    if magic.startswith(b"#ROSBAG V2.0"):
        return bag_lidar_recording(p, **options)
    if magic[:2] == b"\xff\xee" or p.suffix.lower() in (".bin", ".raw"):
        packets = read_raw_payloads(p)
    else:
        packets = read_udp_packets(p)
    return decode_velodyne(packets, source=p, **options)


def _read_ouster(p: Path, metadata: Any, topic: str | None, options: dict[str, Any]) -> Vlp16Recording:
    """An Ouster capture (:func:`mtls.io.ouster.read_ouster`); the Velodyne decoder's options do not apply."""
    from mtls.errors import UsageError
    from mtls.io.ouster import read_ouster

    given = sorted(k for k, v in options.items() if v not in (None, "auto", False))
    if topic is not None or given:
        raise UsageError(f"{p.name} is an Ouster capture (metadata {'given' if metadata else 'beside it'}): "
                         f"{', '.join(['lidar_topic'] * (topic is not None) + given)} apply to Velodyne recordings "
                         "and bags only")
    return read_ouster(p, metadata=metadata)


def read_velodyne_cloud(path: str | os.PathLike[str], *, nonfinite: str = "error", **options) -> PointCloud:
    """A recording as one sensor-frame cloud with absolute GPS ``time`` (what ``mtls convert REC.pcap`` writes).

    The hour comes from the position packets' ``$GPRMC`` (the host clock as a fallback,
    with a warning; see :mod:`mtls.io.clock`). Columns: ``time`` (GPS s),
    ``timestamp_us``, ``laser_id``, ``ring``, ``azimuth_deg``, ``range_m``,
    ``reflectance``, ``return_type``, ``frame``.
    """
    from mtls.io.clock import point_times

    rec = read_velodyne(path, **options)
    try:
        t, _ = point_times(rec)
        ref = TimeReference.GPS
    except DataFormatError as exc:
        log.warning("%s: %s; 'time' is seconds past the hour", path, exc.reason)
        t, ref = rec.cloud["time_past_hour_s"], TimeReference.RELATIVE
    pc = rec.cloud.without_columns("time_past_hour_s", "packet")
    cols = {"time": t}
    cols.update(pc.columns)
    from mtls.reflectance import reflectance_statement

    statement = reflectance_statement(rec.reflectance_scale, sensor=rec.model, meaning=rec.reflectance_meaning)
    return PointCloud(pc.xyz, cols, frame="sensor", time_reference=ref, metadata={"reflectance": statement},
                      validate=False)
