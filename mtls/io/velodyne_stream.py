"""A VLP-16 libpcap recording decoded chunk by chunk: the packets indexed once, their bytes read a chunk at a time.

:func:`read_velodyne` reads the whole capture into memory, copies its data packets into one (P, 1206) array
and decodes them all at once: three copies of the recording (its bytes, its rows, its points) side by side.
:func:`open_vlp16_stream` indexes the capture through a read-only memory map (released once indexed), keeps
what the decoder needs of every packet (block azimuths and flags, µs past the hour, host time: about 60 bytes a
packet) and :meth:`Vlp16Stream.chunks` decodes :data:`CHUNK_PACKETS` packets at a time, their bytes read from the
file into one reused buffer: the points of the whole decode, in the same order, with the same values
(:class:`mtls.io.velodyne.Vlp16Plan` is the decoder of both), never all in memory at once.

Only what the VLP-16 decoder of :func:`mtls.io.velodyne.decode_velodyne` decodes streams: a libpcap file (not
pcapng, bag, raw payloads or an Ouster capture) whose packets are a VLP-16's, without a calibration file;
:func:`open_vlp16_stream` returns None for anything else (the caller reads it whole).
"""

from __future__ import annotations

import logging
import mmap
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mtls.cloud import PointCloud, TimeReference
from mtls.errors import DataFormatError
from mtls.io.velodyne import DATA_PACKET_SIZE, Vlp16Plan, Vlp16Recording

__all__ = ["Vlp16Stream", "open_vlp16_stream", "CHUNK_PACKETS"]

log = logging.getLogger(__name__)

#: data packets decoded at a time (a VLP-16 sends ~754 a second: ~2.7 s of recording, at most 786,432 returns)
CHUNK_PACKETS = 2048


class Vlp16Stream:
    """An indexed VLP-16 capture: :attr:`recording` (every packet-level field of :func:`read_velodyne`'s, its
    ``cloud`` empty) and :meth:`chunks` (its points, chunk by chunk).

    ``recording.counts["dual_duplicates_removed"]`` (dual return) is complete once :meth:`chunks` has run through.
    """

    def __init__(self, path: Path, recording: Vlp16Recording, plan: Vlp16Plan, start: np.ndarray) -> None:
        self.path = path
        self.recording = recording
        self._plan = plan
        self._start = start  #: file offset of each data packet's payload

    @property
    def n_packets(self) -> int:
        """Data packets decoded."""
        return int(self._start.size)

    def chunks(self, packets: int | None = None) -> Iterator[PointCloud]:
        """The recording's sensor-frame points (the columns of :func:`~mtls.io.velodyne.decode_velodyne`, its
        ``packet`` counting data packets from the recording's first), ``packets`` data packets at a time (default
        :data:`CHUNK_PACKETS`)."""
        from mtls.io.pcap import copy_rows

        packets = packets or CHUNK_PACKETS
        plan = self._plan
        start, ts, n = self._start, self.recording.packet_timestamp_us, self.n_packets
        cuts = list(range(0, n, packets)) + [n]
        span = max(int(start[b - 1] + DATA_PACKET_SIZE - start[a]) for a, b in zip(cuts, cuts[1:], strict=False))
        raw = bytearray(span)  # the chunk's bytes in the file, and its rows: both reused
        rows = np.empty((min(n, packets), DATA_PACKET_SIZE), np.uint8)
        dups = 0
        with self.path.open("rb", buffering=0) as fh:
            for a, b in zip(cuts, cuts[1:], strict=False):
                first = int(start[a])
                size = int(start[b - 1]) + DATA_PACKET_SIZE - first
                fh.seek(first)
                if fh.readinto(memoryview(raw)[:size]) != size:
                    raise DataFormatError("the capture changed while it was read", path=self.path, offset=first)
                chunk = rows[: b - a]
                view = np.frombuffer(raw, np.uint8, size)
                view.flags.writeable = False  # read-only as the whole capture's bytes are: copy_rows' one signature
                copy_rows(view, start[a:b] - first, chunk)
                out = plan.gather(chunk, ts, a)
                dups += int(out[11])
                yield _cloud(out)
        if plan.dual:
            self.recording.counts["dual_duplicates_removed"] = dups


def _cloud(out: tuple) -> PointCloud:
    xyz, range_m, chan_pt, ring, azimuth_deg, t_s, t_round, refl, return_type, frame, pkt_index, _ = out
    cols = {"timestamp_us": t_round, "time_past_hour_s": t_s, "laser_id": chan_pt, "ring": ring,
            "azimuth_deg": azimuth_deg, "range_m": range_m, "reflectance": refl, "return_type": return_type,
            "frame": frame, "packet": pkt_index}
    return PointCloud(xyz, cols, frame="sensor", time_reference=TimeReference.RELATIVE, validate=False)


def open_vlp16_stream(path: str | os.PathLike[str], *, sensor: str = "auto",
                      calibration: str | os.PathLike[str] | None = None, vertical_offsets: bool = False,
                      metadata: object = None, lidar_topic: str | None = None, data_port: int = 2368,
                      position_port: int = 8308) -> Vlp16Stream | None:
    """The capture at ``path`` indexed for :meth:`Vlp16Stream.chunks`, or None when it is not one that streams
    (the module docstring): then :func:`~mtls.io.velodyne.read_velodyne` reads it, with the same options.

    The index walks every record of the capture through a read-only memory map: while it does, the capture's
    pages are resident (its size, once), and released when it returns. Of each data packet it keeps the 12 block
    flags and azimuths, the µs past the hour, the return mode and product bytes, the host time and the payload's
    offset.

    Raises
    ------
    DataFormatError
        As :func:`~mtls.io.velodyne.decode_velodyne` for a VLP-16 capture: bad block flags, no data packets, a
        corrupt record.
    """
    from mtls.io.ouster import ouster_metadata_path
    from mtls.io.pcap import PCAP_MAGICS, check_readable, index_libpcap
    from mtls.io.velodyne import BLOCK_US, RETURN_MODES, select_packets
    from mtls.io.velodyne_models import identify_model, model_by_name

    p = Path(path)
    if calibration is not None or metadata is not None or lidar_topic is not None or sensor not in ("auto", "vlp16"):
        return None
    if p.suffix.lower() in (".pcap", ".pcapng") and ouster_metadata_path(p) is not None:
        return None
    check_readable(p)
    with p.open("rb") as fh:
        if fh.read(4) not in PCAP_MAGICS or os.fstat(fh.fileno()).st_size < 24:
            return None
        if sensor != "auto":
            model_by_name(sensor)
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            packets = index_libpcap(mm, p)  # type: ignore[arg-type]
            data_idx, positions, counts = select_packets(packets, p, data_port, position_port)
            start = np.ascontiguousarray(packets.payloads.start[data_idx])  # type: ignore[attr-defined]
            buf = np.frombuffer(mm, np.uint8)
            head = np.empty((start.size, 12, 4), np.uint8)  # one byte column at a time: no (P, 48) index array
            for b in range(12):
                for j in range(4):
                    head[:, b, j] = buf[start + (b * 100 + j)]
            tail = np.stack([buf[start + j] for j in range(1200, 1206)], axis=1)
            del buf  # the map closes with no array on it
            host = packets.host_time_s[data_idx]
            offsets = packets.file_offset[data_idx]
            packets.payloads = []
    flags = head[:, :, 0].astype(np.uint16) | (head[:, :, 1].astype(np.uint16) << 8)
    ts = np.ascontiguousarray(tail[:, :4]).view("<u4")[:, 0].copy()
    product, mode_bytes = tail[:, 5], tail[:, 4]
    model = identify_model(product, flags, ts, int(mode_bytes[0]), sensor=sensor, source=p)
    if model.key != "vlp16":
        return None
    bad = np.argwhere(flags != 0xEEFF)
    if bad.size:
        k, b = bad[0]
        raise DataFormatError(f"data packet {k} block {b}: flag {flags[k, b]:#06x}, expected 0xEEFF",
                              path=p, offset=int(offsets[k]))
    models = np.unique(product)
    if 0x21 in models:
        log.info("%s: model byte 0x21 (early VLP-16 firmware writes the HDL-32E code); decoding as VLP-16", p)
    modes = np.unique(mode_bytes)
    mode = RETURN_MODES.get(int(modes[0]), f"unknown 0x{int(modes[0]):02x}")
    if modes.size > 1:
        log.warning("%s: return mode changes within the recording (%s); using %s", p, modes.tolist(), mode)
    az = head[:, :, 2].astype(np.int64) | (head[:, :, 3].astype(np.int64) << 8)
    plan = Vlp16Plan.of(az, mode, vertical_offsets=vertical_offsets, keep_partial=False)
    if plan.dual:
        counts["dual_duplicates_removed"] = 0  # counted as the chunks are decoded (the key in its place)
    period = 12 * BLOCK_US / plan.step
    dt = np.diff(ts.astype(np.int64)) % 3_600_000_000
    gaps = [{"after_packet": int(i), "timestamp_us": int(ts[i]), "gap_us": int(dt[i]),
             "missing_packets": int(round(dt[i] / period)) - 1} for i in np.flatnonzero(dt > 1.5 * period)]
    counts["dropped_packets"] = int(sum(g["missing_packets"] for g in gaps))
    counts["data_packets"] = int(ts.size)
    counts["position_packets"] = len(positions)
    n_frames = int(plan.frame_of_block.max()) + 1 if plan.frame_of_block.size else 0
    empty = _cloud(plan.gather(np.zeros((0, DATA_PACKET_SIZE), np.uint8), ts, 0))
    rec = Vlp16Recording(empty, ts, host, np.asarray(data_idx, np.int64), mode, int(models[0]), positions, n_frames,
                         counts, gaps, packet_period_s=period * 1e-6)
    return Vlp16Stream(p, rec, plan, start)
