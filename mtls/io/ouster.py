"""Ouster recordings: a pcap and the sensor's metadata JSON, read through ouster-sdk.

The metadata is the JSON the sensor gives (``ouster-cli source SENSOR save``, ``get_metadata``, the
``.json`` written beside a pcap by ``ouster-cli ... save X.pcap``): given as ``metadata=``, or found beside the
capture (``X.json`` for ``X.pcap``). ouster-sdk (:class:`ouster.sdk.pcap.PcapFrameSetSource`) batches the
packets into rotations; each rotation's points are computed by ouster-sdk's own lookup table
(:class:`ouster.sdk.core.XYZLut`, the sensor frame of the Ouster manual) and destaggered
(:func:`ouster.sdk.core.destagger`), the layout an ouster-sdk user knows: the points of a rotation beam by beam
(``ring``), each in order of azimuth. A point takes the time of its column (all the beams of a column fire
together), on the sensor's clock:

- ``TIME_FROM_PTP_1588``: nanoseconds of the PTP timescale, TAI (UTC + 37 s since 2017), by the standard;
- ``TIME_FROM_SYNC_PULSE_IN``: UTC from the NMEA sentence and the pulse, plus the ``nmea_leap_seconds`` the
  sensor was told to add;
- ``TIME_FROM_INTERNAL_OSC`` (or a clock that reads before 2000: never synchronised): time since power-on,
  put onto the capture's host clock with a warning (the PC clock may be off; see ``--time-offset``).

Columns of the recording's cloud (:class:`~mtls.io.velodyne.VelodyneRecording`'s, so that the georeferencing
takes it as it takes a Velodyne's): ``timestamp_us`` and ``time_past_hour_s``, ``laser_id`` and ``ring`` (the
beam, 0 the highest), ``azimuth_deg`` (clockwise from the sensor's +y, as for the Velodynes), ``range_m`` (the
sensor's range), ``reflectance`` (the ``REFLECTIVITY`` channel), ``signal`` (``SIGNAL``, photons, where the
profile has it), ``return_type`` 1 (the first return: a dual-return profile's second is not read),
``frame`` (the rotation) and ``packet`` (the UDP packet of 16 columns).

Reflectance: the sensor's *calibrated reflectivity* (firmware 2.1+; Ouster's Firmware User Manual):
0-100 the target's diffuse (Lambertian) reflectance in %, 101-255 retro-reflectors: the scale of the paper's
threshold, as the Velodynes'. Where the metadata says the unit's reflectivity calibration is not valid, or
the profile is LEGACY from a firmware before 2.1 (no calibration), the values are the sensor's raw scale
and are stated so (:data:`RAW_SCALE`).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mtls.errors import DataFormatError

if TYPE_CHECKING:
    from mtls.io.velodyne import VelodyneRecording

__all__ = ["read_ouster", "ouster_metadata_path", "is_ouster_metadata", "OUSTER_REFLECTIVITY"]

log = logging.getLogger(__name__)

#: the ``reflectance`` of an Ouster with a valid reflectivity calibration
OUSTER_REFLECTIVITY = ("Ouster calibrated reflectivity (REFLECTIVITY channel): 0-100 the diffuse reflectance in %, "
                       "101-255 retro-reflectors (Ouster Firmware User Manual)")
#: TAI - GPS (s), fixed: PTP's TAI is GPS time + 19 s
_TAI_MINUS_GPS_S = 19.0
#: a clock before 2000-01-01 was never set from PTP or GNSS
_SYNCED_AFTER_NS = 946_684_800 * 10**9


def is_ouster_metadata(path: str | os.PathLike[str]) -> bool:
    """True for a JSON file that looks like an Ouster sensor's metadata (its beam intrinsics or data format)."""
    p = Path(path)
    if not p.is_file() or p.stat().st_size > 10_000_000:
        return False
    try:
        doc = json.loads(p.read_text(encoding="utf-8", errors="replace"))
    except ValueError:
        return False
    return isinstance(doc, dict) and any(k in doc for k in ("beam_intrinsics", "lidar_data_format",
                                                            "beam_altitude_angles"))


def ouster_metadata_path(capture: str | os.PathLike[str]) -> Path | None:
    """The metadata JSON beside an Ouster capture (``X.json`` for ``X.pcap``), None when there is none."""
    p = Path(capture)
    for cand in (p.with_suffix(".json"), p.with_name(p.name + ".json")):
        if is_ouster_metadata(cand):
            return cand
    return None


def _sensor_info(meta: Path) -> Any:
    from ouster.sdk import core

    try:
        text = meta.read_text(encoding="utf-8")
        info = core.SensorInfo(text)
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFormatError(f"cannot read the Ouster metadata: {exc}", path=meta) from None
    except (RuntimeError, ValueError) as exc:  # ouster-sdk's validator: the critical issues, one a line
        raise DataFormatError(f"not valid Ouster metadata: {' '.join(str(exc).split())}", path=meta) from None
    fmt = info.format
    if (str(fmt.udp_profile_lidar) in ("OFF", "UNKNOWN") or not 1 <= fmt.pixels_per_column <= 256
            or fmt.columns_per_frame not in (512, 1024, 2048, 4096) or not 1 <= fmt.columns_per_packet <= 64
            or fmt.columns_per_frame % fmt.columns_per_packet or not fmt.fps > 0):
        raise DataFormatError(f"the Ouster metadata gives no usable lidar data format (udp_profile_lidar "
                              f"{fmt.udp_profile_lidar}, {fmt.pixels_per_column} beams, {fmt.columns_per_frame} "
                              f"columns in packets of {fmt.columns_per_packet}; expected up to 256 beams, 512-4096 "
                              f"columns, {fmt.fps} rotations a second)", path=meta)
    alt, az = np.asarray(info.beam_altitude_angles, float), np.asarray(info.beam_azimuth_angles, float)
    if (alt.size != fmt.pixels_per_column or az.size != alt.size or not np.isfinite(np.r_[alt, az]).all()
            or np.abs(alt).max() > 90 or np.abs(az).max() > 180
            or not np.isfinite(np.asarray(info.beam_to_lidar_transform, float)).all()
            or not np.isfinite(np.asarray(info.lidar_to_sensor_transform, float)).all()):
        raise DataFormatError(f"the Ouster metadata's beam intrinsics are not {fmt.pixels_per_column} finite "
                              "altitudes (|°| <= 90) and azimuths (|°| <= 180) with finite transforms", path=meta)
    return info, json.loads(text)


def _table(doc: Any, name: str) -> dict[str, Any]:
    """A table of the metadata JSON, {} where it is missing or not a table."""
    value = doc.get(name) if isinstance(doc, dict) else None
    return value if isinstance(value, dict) else {}


def _clock(info: Any, doc: dict[str, Any]) -> str:
    """The sensor's timestamp mode, from the metadata."""
    mode = _table(doc, "config_params").get("timestamp_mode") or str(info.config.timestamp_mode or "")
    return str(mode).split(".")[-1] or "TIME_FROM_INTERNAL_OSC"


def _utc_shift_s(mode: str, doc: dict[str, Any], first_ns: int) -> float:
    """Seconds to subtract from an absolute sensor clock for UTC: TAI - UTC for PTP, the NMEA leap seconds the
    sensor adds for a sync pulse."""
    from mtls.time import leap_seconds

    if mode == "TIME_FROM_PTP_1588":
        approx_utc = first_ns * 1e-9 - 37.0
        return float(leap_seconds(np.array([approx_utc]))[0]) + _TAI_MINUS_GPS_S
    leap = _table(doc, "config_params").get("nmea_leap_seconds", 0)
    return float(leap) if isinstance(leap, (int, float)) else 0.0


def _reflectance(info: Any, doc: dict[str, Any]) -> tuple[str, str]:
    """(scale, meaning) of the REFLECTIVITY channel by the metadata."""
    cal = _table(_table(doc, "calibration_status"), "reflectivity")
    profile = str(info.format.udp_profile_lidar)
    if cal.get("valid") is False:
        return "raw", ("Ouster REFLECTIVITY without a valid reflectivity calibration (calibration_status): the "
                       "sensor's own scale, not % of diffuse reflectance")
    if profile.endswith("LEGACY") and not _table(doc, "calibration_status"):
        return "raw", ("Ouster REFLECTIVITY of a firmware before 2.1 (LEGACY profile, no calibration status): "
                       "the sensor's own scale, not % of diffuse reflectance")
    return "calibrated_reflectivity", OUSTER_REFLECTIVITY


def read_ouster(path: str | os.PathLike[str], *, metadata: str | os.PathLike[str] | None = None) -> VelodyneRecording:
    """Read an Ouster pcap with its metadata JSON as a recording (see the module docstring).

    Parameters
    ----------
    path
        The capture (``.pcap``).
    metadata
        The sensor's metadata JSON; default the one beside the capture (:func:`ouster_metadata_path`).

    Returns
    -------
    VelodyneRecording
        Sensor-frame cloud, packet times (``packet_unix_s`` when the sensor's clock is absolute) and counts.

    Raises
    ------
    DataFormatError
        For a missing or invalid metadata JSON, or a capture with no lidar packet of the metadata's format.
    """
    from ouster.sdk import core
    from ouster.sdk import pcap as opcap

    from mtls.cloud import PointCloud, TimeReference
    from mtls.io.velodyne import VelodyneRecording

    p = Path(path)
    meta = Path(metadata) if metadata is not None else ouster_metadata_path(p)
    if meta is None:
        raise DataFormatError(f"an Ouster capture needs the sensor's metadata JSON: none found beside it "
                              f"({p.with_suffix('.json').name}); give it with --metadata", path=p)
    if not meta.is_file():
        raise DataFormatError("the Ouster metadata JSON does not exist", path=meta)
    if not p.is_file():
        raise DataFormatError("the capture does not exist", path=p)
    info, doc = _sensor_info(meta)
    mode = _clock(info, doc)
    h, w = int(info.format.pixels_per_column), int(info.format.columns_per_frame)
    cpp = int(info.format.columns_per_packet)
    try:
        lut = core.XYZLut(info)
        src = opcap.PcapFrameSetSource(str(p), meta=[str(meta)])
    except (RuntimeError, ValueError, MemoryError) as exc:
        raise DataFormatError(f"ouster-sdk cannot read the capture with {meta.name}: {exc}", path=p) from None
    fields = set()
    parts: list[dict[str, np.ndarray]] = []
    pk_sensor_ns: list[np.ndarray] = []
    pk_host_ns: list[np.ndarray] = []
    n_pk = 0
    window_got: list[np.ndarray] = []  # per rotation: for each packet of the column window, did it arrive
    col = np.broadcast_to(np.arange(w)[None, :], (h, w))
    k = -1
    try:
        for k, frames in enumerate(src):
            fr = frames[0]
            if fr is None:
                continue
            fields = set(fr.fields)
            valid_col = (np.asarray(fr.status) & 1).astype(bool)
            ts = np.asarray(fr.timestamp, np.int64)
            host = np.asarray(fr.packet_timestamp, np.int64)
            # the packets of this rotation that arrived: those with a valid column
            got = np.array([valid_col[j * cpp:(j + 1) * cpp].any() for j in range(w // cpp)])
            lo, hi = info.format.column_window
            in_window = np.zeros(w // cpp, bool)
            in_window[int(lo) // cpp:int(hi) // cpp + 1] = True
            window_got.append(got[in_window])
            first = np.where(got, np.array([ts[j * cpp:(j + 1) * cpp][valid_col[j * cpp:(j + 1) * cpp]].min()
                                            if got[j] else 0 for j in range(w // cpp)]), 0)
            index = np.full(w // cpp, -1, np.int64)
            index[got] = n_pk + np.arange(int(got.sum()))
            n_pk += int(got.sum())
            pk_sensor_ns.append(first[got])
            pk_host_ns.append(host[got])
            rng_mm = np.asarray(fr.field(core.ChanField.RANGE))
            xyz = lut(fr)
            keep = core.destagger(info, ((rng_mm > 0) & valid_col[None, :]).astype(np.uint8)).astype(bool)
            d_col = core.destagger(info, np.ascontiguousarray(col, np.int64))[keep]
            part = {"xyz": core.destagger(info, xyz)[keep], "col": d_col,
                    "ring": np.broadcast_to(np.arange(h)[:, None], (h, w))[keep].astype(np.uint8),
                    "range_m": core.destagger(info, rng_mm)[keep] * 1e-3, "frame": np.full(d_col.size, k, np.int32)}
            part["t_ns"] = ts[d_col]
            part["packet"] = index[d_col // cpp].astype(np.int32)  # as the Velodyne readers give it
            for name, out in (("REFLECTIVITY", "reflectance"), ("SIGNAL", "signal")):
                if name in fields:
                    part[out] = core.destagger(info, np.asarray(fr.field(name)))[keep].astype(np.float32)
            parts.append(part)
    except (RuntimeError, ValueError, IndexError) as exc:  # ouster-sdk on packets its metadata does not describe
        raise DataFormatError(f"ouster-sdk cannot decode rotation {k + 1} with {meta.name}: {exc}", path=p) from None
    finally:
        src.close()
    if n_pk == 0:
        raise DataFormatError(f"no Ouster lidar packet of the metadata's format ({info.format.udp_profile_lidar}, "
                              f"{core.PacketFormat(info).lidar_packet_size} bytes, UDP port "
                              f"{info.config.udp_port_lidar or 'any'}) in the capture (metadata {meta.name})", path=p)
    seq = np.concatenate(window_got)  # missing packets between the first and the last that arrived: drops
    first_got, last_got = int(np.argmax(seq)), seq.size - 1 - int(np.argmax(seq[::-1]))
    dropped = int((~seq[first_got:last_got + 1]).sum())
    sensor_ns = np.concatenate(pk_sensor_ns)
    host_s = np.concatenate(pk_host_ns) * 1e-9
    cat: dict[str, np.ndarray] = {key: np.concatenate([pt[key] for pt in parts]) for key in parts[0]}
    synced = mode != "TIME_FROM_INTERNAL_OSC" and sensor_ns.min() > _SYNCED_AFTER_NS
    if synced:
        time_source = f"sensor clock ({mode})"
        shift_ns = int(round(_utc_shift_s(mode, doc, int(sensor_ns.min())) * 1e9))
    else:
        shift_ns = int(np.median(sensor_ns - np.round(host_s * 1e9).astype(np.int64)))  # sensor minus host
        time_source = "host_time"
        log.warning("%s: the Ouster's clock is not absolute (%s%s): its times are put onto the capture's host clock, "
                    "which may be off", p, mode, "" if mode == "TIME_FROM_INTERNAL_OSC" else ", never synchronised")
    pk_utc_ns = sensor_ns - shift_ns
    hour_ns = (pk_utc_ns // (3600 * 10**9)) * (3600 * 10**9)
    pt_utc_ns = cat["t_ns"] - shift_ns
    past_hour_s = (pt_utc_ns - hour_ns[cat["packet"]]) * 1e-9
    xyz_all = cat["xyz"]
    scale, meaning = _reflectance(info, doc)
    if "reflectance" not in cat:
        scale, meaning = "none", f"none: the {info.format.udp_profile_lidar} profile has no REFLECTIVITY channel (0)"
    n = xyz_all.shape[0]
    cols: dict[str, np.ndarray] = {
        "timestamp_us": np.floor(past_hour_s * 1e6 + 0.5).astype(np.int64), "time_past_hour_s": past_hour_s,
        "laser_id": cat["ring"], "ring": cat["ring"],
        "azimuth_deg": np.degrees(np.arctan2(xyz_all[:, 0], xyz_all[:, 1])) % 360.0, "range_m": cat["range_m"],
        "reflectance": cat["reflectance"] if "reflectance" in cat else np.zeros(n, np.float32),
    }
    if "signal" in cat:
        cols["signal"] = cat["signal"]
    cols.update({"return_type": np.ones(n, np.uint8), "frame": cat["frame"], "packet": cat["packet"]})
    bad = ~np.isfinite(xyz_all).all(axis=1)
    if bad.any():
        raise DataFormatError(f"{int(bad.sum())} point(s) with non-finite coordinates from the beam intrinsics of "
                              f"{meta.name}", path=p)
    cloud = PointCloud(xyz_all, cols, frame="sensor", time_reference=TimeReference.RELATIVE)
    counts = {"data_packets": n_pk, "dropped_packets": dropped, "position_packets": 0,
              "position_packets_truncated": 0, "rotations": len(parts),
              "id_errors": int(src.id_error_count), "size_errors": int(src.size_error_count)}
    rec = VelodyneRecording(
        cloud, ((pk_utc_ns - hour_ns) // 1000).astype(np.float64), host_s, np.arange(n_pk), "strongest", 0, [],
        len(parts), counts, [], model=str(info.prod_line), packet_period_s=cpp / (w * float(info.format.fps)),
        calibration=meta.name, time_base="absolute", reflectance_meaning=meaning, reflectance_scale=scale,
        packet_unix_s=pk_utc_ns * 1e-9)
    rec.counts["time_source"] = time_source  # type: ignore[assignment]
    rec.counts["udp_profile_lidar"] = str(info.format.udp_profile_lidar)  # type: ignore[assignment]
    return rec
