"""The twin's Ouster: a 64-beam spinning sensor by its beam table, written as an Ouster pcap and its metadata JSON.

The sensor is the OS1-64's design (ouster-sdk's ``SensorInfo.from_default``, the gen-1 OS-1-64 table): 64 beams
at altitudes evenly spaced from +16.611° to -16.611°, azimuth offsets cycling +3.164°, +1.055°, -1.055°,
-3.164°, the beams' origins 15.806 mm off the spin axis, the sensor frame's origin 36.18 mm below the LiDAR
frame's and its x and y axes turned half a turn (the Ouster Sensor Hardware User Manual's frames). Each of the
``W`` columns of a rotation fires every beam at once, column ``m`` at encoder angle θ_e = 2π(1 - m/W); a beam
points at θ_e - 2π·azimuth/360 and altitude φ; the range it reports is the distance along the beam plus the
beam origin's offset (so that the manual's range-to-XYZ formula, which :class:`ouster.sdk.core.XYZLut`
implements, puts the point where the ray hit).

Only the columns within the scanner's field of view are sent (the sensor's ``azimuth_window``, rounded out to
whole packets of 16 columns), as a rig restricted to the row records. Ranges are quantised to 1 mm, the
reflectivity channel holds the twin's calibrated reflectance (0-100 % for these diffuse targets, as the
sensor's calibrated reflectivity reports it), the timestamps count nanoseconds of the PTP clock (TAI: UTC +
37 s in 2017-2026; the sensor's ``TIME_FROM_PTP_1588`` mode). Packets are encoded and written by ouster-sdk
itself (:func:`ouster.sdk.core.frame_to_packets`, :func:`ouster.sdk.pcap.record`): the reader of
:mod:`mtls.io.ouster` then reads what an Ouster sensor would have sent.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mtls.io.atomic import atomic_path

__all__ = ["OusterModel", "OUSTER_MODELS", "is_ouster_model", "ouster_metadata", "beam_rays", "column_window",
           "write_ouster_pcap", "simulate_ouster_pass"]

COLUMNS_PER_PACKET = 16
#: TAI - GPS, s (fixed since 1980): the PTP clock's TAI is GPS time + 19 s
TAI_MINUS_GPS_S = 19.0


@dataclass(frozen=True)
class OusterModel:
    """An Ouster-like sensor by its beam table (degrees, millimetres)."""

    prod_line: str
    altitude_deg: np.ndarray  #: (H,) beam altitude angles
    azimuth_deg: np.ndarray  #: (H,) beam azimuth offsets
    beam_origin_mm: float  #: lidar_origin_to_beam_origin_mm
    lidar_to_sensor_z_mm: float  #: the LiDAR frame's origin above the sensor frame's

    @property
    def beams(self) -> int:
        return int(self.altitude_deg.size)


OUSTER_MODELS = {
    "os1-64": OusterModel("OS-1-64", np.linspace(16.611, -16.611, 64), np.tile([3.164, 1.055, -1.055, -3.164], 16),
                          15.806, 36.18),
}


def is_ouster_model(name: str) -> bool:
    """True for a twin scanner model simulated as an Ouster (:data:`OUSTER_MODELS`)."""
    return name.lower() in OUSTER_MODELS


def _mode(columns: int, fps: float) -> str:
    if columns not in (512, 1024, 2048) or fps not in (10.0, 20.0) or columns * fps > 20480:
        from mtls.errors import ConfigError

        raise ConfigError(f"an Ouster lidar mode is 512x10, 1024x10, 2048x10, 512x20 or 1024x20; got "
                          f"{columns}x{fps:g}", key="rpm")
    return f"{columns}x{fps:g}"


def column_window(model: OusterModel, columns: int, fov_center_deg: float, fov_width_deg: float) -> tuple[int, int]:
    """(first, last) measurement id of the columns whose beams can point into the field of view (the azimuth
    measured as the Velodyne twin's: clockwise from the sensor's +y), rounded out to whole packets."""
    m = np.arange(columns)
    theta = 2 * np.pi * (1 - m / columns)
    az = np.degrees(np.arctan2(-np.cos(theta), -np.sin(theta)))  # the direction of column m in the sensor frame
    margin = float(np.abs(model.azimuth_deg).max())
    rel = (az - fov_center_deg + 180.0) % 360.0 - 180.0
    inside = np.flatnonzero(np.abs(rel) <= fov_width_deg / 2 + margin)
    if inside.size == 0 or inside[-1] - inside[0] + 1 != inside.size:
        from mtls.errors import ConfigError

        raise ConfigError(f"the Ouster twin's field of view ({fov_center_deg}° ± {fov_width_deg / 2}°) must not "
                          "cross the start of its rotation (measurement id 0)", key="fov_center_deg")
    cpp = COLUMNS_PER_PACKET
    return int(inside[0] // cpp * cpp), int(min(-(-(inside[-1] + 1) // cpp) * cpp, columns) - 1)


def pixel_shift_by_row(model: OusterModel, columns: int) -> list[int]:
    """The destaggering shift of each beam: its azimuth offset in columns, the smallest 0."""
    shift = np.round(model.azimuth_deg * columns / 360.0).astype(int)
    return (shift - shift.min()).tolist()


def ouster_metadata(model: OusterModel, *, columns: int, fps: float, window: tuple[int, int], serial: str,
                    init_id: int) -> dict:
    """The sensor's metadata JSON (firmware 3.x layout, ``RNG19_RFL8_SIG16_NIR16`` packets, PTP time)."""
    w = columns
    azw = [int(round((window[0] / w) * 360000)), int(round(((window[1] + 1) / w) * 360000))]
    n = model.beam_origin_mm
    return {
        "beam_intrinsics": {"beam_altitude_angles": [float(v) for v in model.altitude_deg],
                            "beam_azimuth_angles": [float(v) for v in model.azimuth_deg],
                            "beam_to_lidar_transform": [1, 0, 0, n, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1],
                            "lidar_origin_to_beam_origin_mm": n},
        "calibration_status": {"reflectivity": {"timestamp": "2026-01-15T09:00:00", "valid": True}},
        "config_params": {"azimuth_window": azw, "columns_per_packet": COLUMNS_PER_PACKET,
                          "lidar_mode": _mode(columns, fps), "multipurpose_io_mode": "OFF",
                          "nmea_baud_rate": "BAUD_9600", "nmea_ignore_valid_char": 0, "nmea_in_polarity": "ACTIVE_HIGH",
                          "nmea_leap_seconds": 0, "operating_mode": "NORMAL", "phase_lock_enable": False,
                          "phase_lock_offset": 0, "signal_multiplier": 1, "sync_pulse_in_polarity": "ACTIVE_HIGH",
                          "sync_pulse_out_angle": 360, "sync_pulse_out_frequency": 1,
                          "sync_pulse_out_polarity": "ACTIVE_HIGH", "sync_pulse_out_pulse_width": 10,
                          "timestamp_mode": "TIME_FROM_PTP_1588", "udp_dest": "192.168.1.100",
                          "udp_port_imu": 7503, "udp_port_lidar": 7502, "udp_profile_imu": "LEGACY",
                          "udp_profile_lidar": "RNG19_RFL8_SIG16_NIR16"},
        "imu_intrinsics": {"imu_to_sensor_transform": [1, 0, 0, 6.253, 0, 1, 0, -11.775, 0, 0, 1, 7.645, 0, 0, 0, 1]},
        "lidar_data_format": {"column_window": [int(window[0]), int(window[1])], "columns_per_frame": w,
                              "columns_per_packet": COLUMNS_PER_PACKET,
                              "pixel_shift_by_row": pixel_shift_by_row(model, w), "pixels_per_column": model.beams,
                              "udp_profile_imu": "LEGACY", "udp_profile_lidar": "RNG19_RFL8_SIG16_NIR16"},
        "lidar_intrinsics": {"lidar_to_sensor_transform": [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1,
                                                           model.lidar_to_sensor_z_mm, 0, 0, 0, 1]},
        "sensor_info": {"build_date": "2025-06-01T00:00:00Z", "build_rev": "v3.1.0",
                        "image_rev": "ousteros-image-prod-aries-v3.1.0+20250601000000", "initialization_id": init_id,
                        "prod_line": model.prod_line, "prod_pn": "840-103575-06", "prod_sn": serial,
                        "status": "RUNNING"},
    }


def beam_rays(model: OusterModel, columns: int, measurement_id: np.ndarray,
              beam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(origins m, unit directions) in the sensor frame of beam ``beam`` fired in column ``measurement_id``."""
    theta_e = 2 * np.pi * (1 - measurement_id / columns)
    theta = theta_e - np.deg2rad(model.azimuth_deg[beam])
    phi = np.deg2rad(model.altitude_deg[beam])
    n_m = model.beam_origin_mm * 1e-3
    origin_l = np.column_stack([n_m * np.cos(theta_e), n_m * np.sin(theta_e), np.zeros(theta_e.size)])
    dir_l = np.column_stack([np.cos(theta) * np.cos(phi), np.sin(theta) * np.cos(phi), np.sin(phi)])
    flip = np.array([-1.0, -1.0, 1.0])  # lidar_to_sensor_transform: x and y turned half a turn, z up
    return origin_l * flip + [0.0, 0.0, model.lidar_to_sensor_z_mm * 1e-3], dir_l * flip


def write_ouster_pcap(path: str | os.PathLike[str], metadata: dict, frames: list[dict]) -> tuple[Path, Path]:
    """Write ``frames`` (dicts of ``frame_id``, ``range_mm`` (H, W) uint32, ``reflectivity`` (H, W) uint8,
    ``timestamp_ns`` (W,) uint64, ``valid`` (W,) bool, ``host_ns`` (W / 16,) int: the host time of each
    packet of 16 columns) as an Ouster pcap (ouster-sdk's encoder and recorder) and the metadata JSON beside
    it (``<stem>.json``); returns (pcap, json)."""
    from ouster.sdk import core
    from ouster.sdk import pcap as opcap

    out = Path(path)
    meta_path = out.with_suffix(".json")
    info = core.SensorInfo(json.dumps(metadata))
    fmt = core.PacketFormat(info)
    serial = int(metadata["sensor_info"]["prod_sn"])
    cpp = COLUMNS_PER_PACKET

    def packets():
        for f in frames:
            fr = core.LidarFrame(info)
            fr.frame_id = int(f["frame_id"]) % 65536
            fr.field(core.ChanField.RANGE)[:] = f["range_mm"]
            fr.field(core.ChanField.REFLECTIVITY)[:] = f["reflectivity"]
            fr.timestamp[:] = f["timestamp_ns"]
            fr.measurement_id[:] = np.arange(info.format.columns_per_frame)
            fr.status[:] = f["valid"].astype(np.uint32)
            valid = np.asarray(f["valid"], bool)
            sent = [j for j in range(valid.size // cpp) if valid[j * cpp:(j + 1) * cpp].any()]
            pks = core.frame_to_packets(fr, fmt, info.init_id, serial)  # the packets holding a valid column
            if len(pks) != len(sent):
                raise RuntimeError(f"ouster-sdk encoded {len(pks)} packets for {len(sent)} with valid columns")
            for j, pk in zip(sent, pks):
                pk.host_timestamp = int(f["host_ns"][j])
                yield pk

    with atomic_path(out) as tmp:
        opcap.record(packets(), str(tmp))
    with atomic_path(meta_path) as tmp:
        tmp.write_text(json.dumps(metadata, indent=2) + "\n")
    return out, meta_path


def simulate_ouster_pass(p, cfg, caster, seed: int, utc0: float, out_dir: Path, rng: np.random.Generator,
                         progress=None, *, columns: int = 1024) -> tuple[dict[str, Path], list[tuple]]:
    """One pass of the twin recorded by the Ouster of ``cfg.scanner.model``: ``side_<k>.pcap`` and
    ``side_<k>.json`` in ``out_dir``; returns (files, truth parts as the Velodyne pass gives them)."""
    from mtls.georef.rig import MOUNTS
    from mtls.sim.scanner import cast_returns
    from mtls.sim.scene import CLASS_APPLE
    from mtls.time import leap_seconds

    sc, mo, gn = cfg.scanner, cfg.motion, cfg.gnss
    model = OUSTER_MODELS[sc.model.lower()]
    fps = sc.rpm / 60.0
    w, h = columns, model.beams
    _mode(w, fps)
    m0, m1 = column_window(model, w, sc.fov_center_deg, sc.fov_width_deg)
    n_cols = int(np.ceil(p.duration_s * fps * w))
    k0 = int(rng.integers(0, w))  # the rotation's phase at the start of the recording
    g = k0 + np.arange(n_cols)  # column count since the frame before the recording's first
    mid, frame = g % w, g // w
    t_col = np.arange(n_cols) / (fps * w)  # recording time of each column
    fired = np.flatnonzero((mid >= m0) & (mid <= m1))
    range_mm = np.zeros((fired.size, h), np.uint32)
    refl = np.zeros((fired.size, h), np.uint8)
    mount = MOUNTS["vertical"]
    yaw = p.yaw_local_rad
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
    to_local = rz @ mount
    truth_parts = []
    chunk_cols = max(1, 1_500_000 // h)
    for s in range(0, fired.size, chunk_cols):
        cols = fired[s:s + chunk_cols]
        c_rep = np.repeat(cols, h)
        beam = np.tile(np.arange(h), cols.size)
        t = t_col[c_rep]
        o_s, d_s = beam_rays(model, w, mid[c_rep], beam)
        if p.rocks:
            att = p.attitude(t) @ mount
            d = np.einsum("nij,nj->ni", att, d_s)
            origin = p.position(t) + p.attitude(t)[:, :, 2] * mo.lidar_height_m + np.einsum("nij,nj->ni", att, o_s)
        else:
            d = d_s @ to_local.T
            origin = p.position(t) + [0.0, 0.0, mo.lidar_height_m] + o_s @ to_local.T
        ret = cast_returns(caster, origin, d, sc, rng, seed)
        mm = np.clip(np.floor((ret.measured_range_m + model.beam_origin_mm * 1e-3) * 1000.0 + 0.5), 1, 2**19 - 1)
        flat = np.flatnonzero(ret.ok) + s * h
        range_mm.ravel()[flat] = mm.astype(np.uint32)
        refl.ravel()[flat] = ret.reflectance_pct
        near = ret.true_range_m <= sc.truth_range_m
        truth_parts.append((ret.hit[near], t[ret.ok][near], beam[ret.ok][near].astype(np.uint8), ret.cls[near],
                            np.where(ret.cls == CLASS_APPLE, ret.obj, -1)[near], ret.reflectance_pct[near]))
        if progress:
            progress(f"side {p.side}: {min(s + chunk_cols, fired.size) * h:,} / {fired.size * h:,} rays")
    # the PTP clock: TAI ns, running clock_offset_s ahead of the GNSS clock
    tai_minus_utc = float(leap_seconds(np.array([utc0]))[0]) + TAI_MINUS_GPS_S
    base_ns = int(round(utc0)) * 10**9

    def stamp_ns(k: np.ndarray, extra_s: float) -> np.ndarray:
        return base_ns + np.round((k / (fps * w) + (utc0 - round(utc0)) + extra_s) * 1e9).astype(np.int64)

    frames = []
    cpp = COLUMNS_PER_PACKET
    for f in np.unique(frame[fired]):
        sel = np.flatnonzero(frame[fired] == f)
        cols = fired[sel]
        rng_img = np.zeros((h, w), np.uint32)
        rfl_img = np.zeros((h, w), np.uint8)
        rng_img[:, mid[cols]] = range_mm[sel].T
        rfl_img[:, mid[cols]] = refl[sel].T
        valid = np.zeros(w, bool)
        valid[mid[cols]] = True
        k_frame = f * w - k0 + np.arange(w)  # recording column count of every column of this frame
        ts = np.where(valid, stamp_ns(k_frame, mo.clock_offset_s + tai_minus_utc), 0).astype(np.uint64)
        # a packet leaves when its 16 columns are done: one packet period after its first column's stamp
        done = f * w - k0 + np.arange(w // cpp) * cpp + cpp
        host = stamp_ns(done, gn.pc_clock_offset_s + gn.pcap_latency_s)
        frames.append({"frame_id": int(f), "range_mm": rng_img, "reflectivity": rfl_img, "timestamp_ns": ts,
                       "valid": valid, "host_ns": host})
    meta = ouster_metadata(model, columns=w, fps=fps, window=(m0, m1), serial=f"99220{seed % 10**7:07d}",
                           init_id=int(seed) % 16_777_216)
    if progress:
        progress(f"side {p.side}: writing {len(frames)} rotations to side_{p.side}.pcap (Ouster)")
    pcap, meta_path = write_ouster_pcap(out_dir / f"side_{p.side}.pcap", meta, frames)
    return {f"pcap_{p.side}": pcap, f"ouster_metadata_{p.side}": meta_path}, truth_parts
