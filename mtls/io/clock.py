"""Absolute time of every LiDAR point, and the time QC report.

The VLP-16 counts microseconds past the top of the hour; the hour comes, in order of
preference, from

1. its own position packets' ``$GPRMC`` (date and time of day), each paired with the
   counter value of the same packet;
2. an external NMEA log (a :class:`~mtls.io.gnss.GnssTrack` covering the recording);
3. the capture's host clock (with a warning: the PC clock may be minutes off).

Each data packet takes the reference of the nearest position packet in capture
order (hour rollovers between them are resolved by :func:`~mtls.time.resolve_hours`).
Times are returned as GPS seconds (UTC + leap seconds).
"""

from __future__ import annotations

import datetime as dt
import logging
from typing import Any

import numpy as np
from numba import njit, prange

from mtls.errors import DataFormatError
from mtls.io.gnss import GnssTrack, parse_nmea_sentence
from mtls.io.velodyne import Vlp16Recording
from mtls.time import resolve_hours, unix_from_datetime, utc_to_gps

__all__ = ["packet_times", "point_times", "recording_date", "gps_of_points"]

log = logging.getLogger(__name__)

PPS_NAMES = {0: "absent", 1: "synchronizing", 2: "locked", 3: "error"}


def _position_references(rec: Vlp16Recording) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """(sequence index, UTC Unix s of the counter's hour reference) per usable position packet, and stats."""
    seq, ref, counters = [], [], []
    bad = 0
    pps: dict[str, int] = {}
    seen: dict[str, float | None] = {}  # a position packet repeats the last sentence: each is parsed once
    for pos in rec.positions:
        name = PPS_NAMES.get(pos.pps_status, "unknown") if pos.pps_status is not None else "missing"
        pps[name] = pps.get(name, 0) + 1
        if pos.timestamp_us is None or not pos.nmea.startswith("$") or "RMC" not in pos.nmea[:6]:
            continue
        t_nmea = seen.get(pos.nmea, -1.0)
        if t_nmea == -1.0:
            t_nmea = seen[pos.nmea] = _rmc_unix(pos.nmea)
        if t_nmea is None:
            bad += 1
            continue
        seq.append(pos.sequence)
        ref.append(t_nmea)
        counters.append(pos.timestamp_us)
    stats = {"position_packets": len(rec.positions), "rmc_used": len(ref), "rmc_bad": bad, "pps_status": pps}
    if ref:
        hour_unix, _ = resolve_hours(np.array(counters, np.float64), np.array(ref, np.float64))
        lags = hour_unix - np.array(ref, np.float64)
        stats["nmea_lag_s"] = {"median": float(np.median(lags)), "min": float(np.min(lags)),
                               "max": float(np.max(lags))}
    return np.array(seq, np.int64), np.array(ref, np.float64), stats


def _rmc_unix(sentence: str) -> float | None:
    """UTC (Unix s) of a valid, dated ``$GPRMC``; None for one that cannot give it."""
    try:
        rmc = parse_nmea_sentence(sentence)
    except (ValueError, KeyError, IndexError):
        return None
    if rmc["date"] is None or not rmc["valid"]:
        return None
    day = unix_from_datetime(dt.datetime(rmc["date"].year, rmc["date"].month, rmc["date"].day))
    return day + rmc["sod"]


def recording_date(rec: Vlp16Recording) -> dt.date | None:
    """UTC date of the recording from its first valid ``$GPRMC`` (or the sensor's absolute clock), or None."""
    if rec.packet_unix_s is not None and rec.packet_unix_s.size:
        return dt.datetime.fromtimestamp(float(rec.packet_unix_s[0]), dt.timezone.utc).date()
    for pos in rec.positions:
        if pos.nmea.startswith("$") and "RMC" in pos.nmea[:6]:
            try:
                rmc = parse_nmea_sentence(pos.nmea)
            except (ValueError, KeyError, IndexError):
                continue
            if rmc["date"] is not None and rmc["valid"]:
                return rmc["date"]
    return None


def packet_times(rec: Vlp16Recording, *, gnss: GnssTrack | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """UTC (Unix s) of the top of the hour + counter for every data packet, and the time QC.

    Raises
    ------
    DataFormatError
        When no source gives the hour (no position packet, no NMEA log, no host time).
    """
    counter = rec.packet_timestamp_us.astype(np.float64)
    seq_idx, refs, qc = _position_references(rec)
    if rec.packet_unix_s is not None:  # the sensor's clock is absolute (an Ouster on PTP or a sync pulse)
        source = "sensor_clock"
        ref = rec.packet_unix_s
    elif rec.time_base == "ros":  # a driver's points, stamped on the ROS clock: absolute already
        source = "ros_stamps"
        ref = rec.packet_host_time_s
    elif refs.size:
        source = "position_packets"
        nearest = np.clip(np.searchsorted(seq_idx, rec.packet_sequence), 0, refs.size - 1)
        prev = np.clip(nearest - 1, 0, refs.size - 1)
        use = np.where(np.abs(seq_idx[prev] - rec.packet_sequence) < np.abs(seq_idx[nearest] - rec.packet_sequence),
                       prev, nearest)
        ref = refs[use]
    elif gnss is not None and len(gnss):
        source = "nmea_log"
        from mtls.time import gps_to_utc

        span = gps_to_utc(gnss.time_s)
        ref = np.full(counter.shape, float(np.median(span)))
        if span.max() - span.min() > 3600:
            if np.isfinite(rec.packet_host_time_s).all():
                ref = rec.packet_host_time_s
            else:
                raise DataFormatError("the NMEA log spans more than an hour and the recording has no host times: "
                                      "the hour of the LiDAR clock is ambiguous")
    elif np.isfinite(rec.packet_host_time_s).all():
        source = "host_time"
        ref = rec.packet_host_time_s
        log.warning("no $GPRMC in the position packets and no NMEA log: the hour comes from the capture's host "
                    "clock, which may be off")
    else:
        raise DataFormatError("no source for the hour of the LiDAR clock: no $GPRMC position packets, no NMEA log, "
                              "no capture host times")
    unix, rollovers = resolve_hours(counter, ref)
    qc.update({"source": source, "hour_rollovers": rollovers})
    if np.isfinite(rec.packet_host_time_s).any():
        d = rec.packet_host_time_s - unix
        d = d[np.isfinite(d)]
        qc["host_minus_lidar_s"] = {"median": float(np.median(d)), "p05": float(np.percentile(d, 5)),
                                    "p95": float(np.percentile(d, 95))}
    locked = qc["pps_status"].get("locked", 0)
    if rec.positions and locked < len(rec.positions):
        log.warning("PPS not locked in %d of %d position packets: the LiDAR clock may drift",
                    len(rec.positions) - locked, len(rec.positions))
    return unix, qc


def point_times(rec: Vlp16Recording, *, gnss: GnssTrack | None = None,
                packet_unix: tuple[np.ndarray, dict[str, Any]] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """GPS seconds of every point of ``rec.cloud``, and the time QC (``packet_unix``: a result of
    :func:`packet_times` already computed)."""
    unix_pkt, qc = packet_unix if packet_unix is not None else packet_times(rec, gnss=gnss)
    qc = dict(qc)
    pc = rec.cloud
    hour_start = unix_pkt - rec.packet_timestamp_us * 1e-6  # per packet
    pk = pc["packet"]
    gps = gps_of_points(hour_start, pk, pc["time_past_hour_s"])
    qc["start_gps_s"] = float(gps.min()) if gps.size else None
    qc["end_gps_s"] = float(gps.max()) if gps.size else None
    return gps, qc


def gps_of_points(hour_start: np.ndarray, packet: np.ndarray, past_hour_s: np.ndarray) -> np.ndarray:
    """``utc_to_gps(hour_start[packet] + past_hour_s)``: in one compiled pass when one leap second count
    holds over the whole recording (the same operations, so the same values), else through NumPy."""
    from mtls.time import GPS_EPOCH_UNIX_S, leap_seconds

    if packet.size == 0:
        return utc_to_gps(hour_start[packet] + past_hour_s)
    lo = float(hour_start.min()) + float(past_hour_s.min()) - 1.0  # every point's UTC lies inside [lo, hi]
    hi = float(hour_start.max()) + float(past_hour_s.max()) + 1.0
    leap = leap_seconds(np.array([lo, hi]))
    if not (np.isfinite(lo) and np.isfinite(hi)) or leap[0] != leap[1]:
        return utc_to_gps(hour_start[packet] + past_hour_s)
    out = np.empty(packet.size)
    _gps_kernel(np.ascontiguousarray(hour_start, np.float64), np.ascontiguousarray(packet),
                np.ascontiguousarray(past_hour_s, np.float64), float(GPS_EPOCH_UNIX_S), float(leap[0]), out)
    return out


@njit(cache=True, parallel=True)
def _gps_kernel(hour_start, packet, past_hour_s, epoch, leap, out):  # pragma: no cover - compiled
    for i in prange(out.size):
        out[i] = ((hour_start[packet[i]] + past_hour_s[i]) - epoch) + leap
