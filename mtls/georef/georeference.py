"""Sensor-frame VLP-16 points + trajectory + rig -> UTM points with absolute time.

For a point p (LiDAR frame) taken at LiDAR time t:

    x_world = a(t - o) + R(t - o) · (B · p + l)

with a the antenna position, R = Rz(yaw)·Ry(pitch)·Rx(roll) the platform attitude,
B the boresight (LiDAR -> platform), l the lever arm (LiDAR origin minus antenna,
platform frame) and o the LiDAR clock's offset: the LiDAR clock minus the GNSS clock
(``time_offset_s``, the convention of every time offset in mtls; ``"auto"`` uses the offset
measured through the logging computer's clock, see :func:`measure_clock_offset`).

Points are first cropped in the LiDAR frame (range, platform box, floor), then those
whose time falls in a GNSS gap longer than ``max_gap_s`` or outside the track are
dropped and counted. The QC report records every count, the time QC of
:mod:`mtls.io.clock`, the heading source and the measured clock offset.

With ``odometry="icp"`` the consecutive rotations are registered (:mod:`mtls.georef.odometry`)
and fused with the GNSS fixes into one pose per rotation (:mod:`mtls.georef.fusion`): roll and
pitch become visible, and motion the 5-20 Hz track misses. Where that cannot be trusted (a
recording too short or too sparse, too many failed registrations, poses farther than
``max_disagreement_m`` from the GNSS) the GNSS trajectory is used alone, with a warning and the
reason in the QC report (``odometry.status = "fallback"``).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from mtls.cloud import PointCloud, TimeReference
from mtls.errors import DataFormatError
from mtls.georef.odometry import OdometryParams
from mtls.georef.rig import Rig
from mtls.georef.trajectory import Trajectory
from mtls.georef.transform import transform_points, valid_times
from mtls.io.clock import packet_times, point_times
from mtls.io.gnss import GnssTrack
from mtls.io.velodyne import Vlp16Recording
from mtls.reflectance import reflectance_statement
from mtls.take import take
from mtls.time import gps_to_utc

__all__ = ["georeference", "measure_clock_offset", "recording_qc", "transform_points", "odometry_trajectory",
           "OUTPUT_COLUMNS", "CHUNK_POINTS", "reprojected"]

log = logging.getLogger(__name__)

OUTPUT_COLUMNS = ("time", "reflectance", "laser_id", "ring", "azimuth_deg", "range_m", "return_type", "frame")
CHUNK_POINTS = 1 << 18  #: rows transformed and moved at a time by ``georeference(reuse_recording=True)``


def reprojected(xyz: np.ndarray, to_crs: Any) -> np.ndarray:
    """``xyz`` in the output CRS (``to_crs``: a pyproj Transformer, or None for the trajectory's own)."""
    if to_crs is None:
        return xyz
    e, n, h = to_crs.transform(xyz[:, 0], xyz[:, 1], xyz[:, 2])
    return np.column_stack([e, n, h])


def _reusable(*arrays: np.ndarray) -> bool:
    """True when every array is writeable and none shares memory with another (each can be moved in place)."""
    if not all(a.flags.writeable and a.flags.c_contiguous for a in arrays):
        return False
    return not any(np.may_share_memory(a, b) for i, a in enumerate(arrays) for b in arrays[i + 1:])


def _compacted(pc: PointCloud, t_gnss: np.ndarray, sel: np.ndarray, motion: Trajectory, rig: Rig,
               to_crs: Any) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The output coordinates and columns in the recording's own arrays: row ``i`` of each becomes its row
    ``sel[i]``, transformed for the coordinates. ``sel`` increases, so ``sel[i] >= i``: a chunk of rows reads
    rows at or past its own start, none that an earlier chunk overwrote."""
    xyz = pc.xyz
    columns = {"time": t_gnss, **{name: pc[name] for name in OUTPUT_COLUMNS[1:]}}
    n = sel.size
    buf = np.empty((min(n, CHUNK_POINTS), 3))
    for a in range(0, n, CHUNK_POINTS):
        b = min(n, a + CHUNK_POINTS)
        idx = sel[a:b]
        world = transform_points(xyz, t_gnss, motion, rig, index=idx, out=buf[: b - a])
        xyz[a:b] = reprojected(world, to_crs)
        for values in columns.values():
            values[a:b] = values[idx]
    return xyz[:n], {name: values[:n] for name, values in columns.items()}


def odometry_trajectory(xyz_lidar: np.ndarray, t_gnss: np.ndarray, frame: np.ndarray, track: GnssTrack,
                        traj: Trajectory, rig: Rig, params: OdometryParams) -> tuple[Trajectory, dict[str, Any]]:
    """The GNSS + LiDAR odometry trajectory of the cropped returns, or ``traj`` itself where it cannot be trusted.

    Returns the trajectory to georeference with and the ``odometry`` QC section (per rotation:
    points, fitness, residual, motion, failures, disagreement with the GNSS; and the summary).
    """
    from mtls.georef.fusion import fuse_odometry, odometry_qc
    from mtls.georef.odometry import register_rotations, split_rotations

    rotations = split_rotations(xyz_lidar, t_gnss, frame)
    if len(rotations) < params.min_rotations + 1:
        return _fallback(traj, odometry_qc(rotations, [], None, "fallback", None),
                         f"too short for odometry: {len(rotations)} rotation(s), at least "
                         f"{params.min_rotations + 1} needed")
    regs = register_rotations(rotations, params)
    n_ok = sum(r.ok for r in regs)
    failed_share = 1.0 - n_ok / len(regs)
    if n_ok < params.min_rotations or failed_share > params.max_failed_share:
        why = (f"too sparse for odometry: {len(regs) - n_ok} of {len(regs)} registrations failed "
               f"(at most {params.max_failed_share:.0%} allowed, {params.min_rotations} must succeed)")
        return _fallback(traj, odometry_qc(rotations, regs, None, "fallback", None), why)
    from mtls.georef.fusion import FusedPoses

    fused: FusedPoses = fuse_odometry(np.array([r.mid_time_s for r in rotations]), regs, track, traj, rig, params)
    worst = float(fused.gnss_disagreement_m.max())
    if worst > params.max_disagreement_m:
        k = int(fused.gnss_disagreement_m.argmax())
        return _fallback(traj, odometry_qc(rotations, regs, fused, "fallback", None),
                         f"odometry diverges from the GNSS: {worst:.3f} m at rotation {rotations[k].frame} "
                         f"(limit {params.max_disagreement_m} m)")
    qc = odometry_qc(rotations, regs, fused, "fused", None)
    if qc["failed"]:
        log.warning("odometry: %d of %d registrations failed (%s); GNSS alone holds those rotations",
                    qc["failed"], len(regs), ", ".join(f"{k} {v}" for k, v in qc["failures"].items()))
    return fused.trajectory(traj, rotations, rig), qc


def _fallback(traj: Trajectory, qc: dict[str, Any], why: str) -> tuple[Trajectory, dict[str, Any]]:
    log.warning("%s: georeferencing with the GNSS alone", why)
    qc["status"], qc["fallback_reason"] = "fallback", why
    return traj, qc


def measure_clock_offset(rec: Vlp16Recording, lidar_unix: np.ndarray, track: GnssTrack) -> dict[str, Any] | None:
    """The LiDAR clock's offset o (s), the LiDAR clock minus the GNSS clock, through the logging computer's
    clock, when both logs carry it.

    o = median(host - GNSS time) - median(host - LiDAR time): the time to subtract from LiDAR
    times to put them on the GNSS clock, assuming both logs were stamped by one computer.
    A data packet's LiDAR time is taken at its end (it is sent after its last block); the
    two logs' delivery latencies are not separated from the offset, so o is exact to
    their difference.
    """
    if track.host_time_s is None or not np.isfinite(rec.packet_host_time_s).any():
        return None
    gnss_unix = gps_to_utc(track.time_s)
    hg = track.host_time_s - gnss_unix
    hg = hg[np.isfinite(hg)]
    # a data packet leaves the sensor after its last block: one packet period after its stamp
    hl = rec.packet_host_time_s - (lidar_unix + rec.packet_period_s)
    hl = hl[np.isfinite(hl)]
    if not hg.size or not hl.size:
        return None
    offset = float(np.median(hg) - np.median(hl))
    return {"offset_s": offset, "host_minus_lidar_s": float(np.median(hl)), "host_minus_gnss_s": float(np.median(hg)),
            "method": "common logging clock (pcap host time and the GNSS log's PC clock)",
            "spread_s": float(np.percentile(hl, 95) - np.percentile(hl, 5) + np.percentile(hg, 95)
                              - np.percentile(hg, 5))}


def georeference(
    rec: Vlp16Recording,
    track: GnssTrack,
    traj: Trajectory,
    rig: Rig,
    *,
    time_offset_s: float | str = 0.0,
    crs: Any = None,
    odometry: str | None = None,
    odometry_params: OdometryParams | None = None,
    reuse_recording: bool = False,
) -> tuple[PointCloud, dict[str, Any]]:
    """Georeference a decoded recording.

    Parameters
    ----------
    rec
        Decoded VLP-16 recording (sensor frame).
    track
        The GNSS track the trajectory was built from (its PC clock, if any, measures o).
    traj
        Trajectory from :func:`~mtls.georef.trajectory.build_trajectory`.
    rig
        Rig geometry and crop.
    time_offset_s
        o, the LiDAR clock minus the GNSS clock, in seconds, or ``"auto"`` for the measured offset (0 when it
        cannot be measured).
    crs
        Output CRS; default the trajectory's.
    odometry
        ``None`` (GNSS, and the IMU when the trajectory has one) or ``"icp"``: LiDAR odometry fused with
        the GNSS (:func:`odometry_trajectory`).
    odometry_params
        Registration and fusion settings (default :class:`~mtls.georef.odometry.OdometryParams`).
    reuse_recording
        Build the output in the recording's own arrays (``rec`` is spent): each column's kept rows are
        moved to its front and the coordinates transformed into it, :data:`CHUNK_POINTS` rows at a time
        through one reused buffer, so the row never sits in fresh memory twice. The same values.

    Returns
    -------
    cloud : PointCloud
        UTM (``frame="utm"``), ``time`` in GPS seconds, reflectance and the decoder's columns.
    qc : dict
        The QC report.

    Raises
    ------
    DataFormatError
        When no point remains (all outside the track, say).
    """
    pc = rec.cloud
    pkt = packet_times(rec, gnss=track)
    t_gps, qc_time = point_times(rec, packet_unix=pkt)
    pkt_unix = pkt[0]
    clock = measure_clock_offset(rec, pkt_unix, track)
    if time_offset_s == "auto":
        offset = clock["offset_s"] if clock is not None else 0.0
        if clock is None:
            log.warning("time_offset_s='auto' but neither log carries a common clock: using 0")
    else:
        offset = float(time_offset_s)
    t_gnss = t_gps - offset  # the LiDAR clock runs `offset` ahead of the GNSS clock
    del t_gps
    crop = rig.crop.mask(pc.xyz, pc["range_m"])
    keep = np.ones(pc.n_points, bool)
    counts: dict[str, int] = {"decoded_points": pc.n_points}
    for name, m in crop.items():
        counts[f"dropped_{name}"] = int((keep & ~m).sum())
        keep &= m
    inside = (t_gnss >= traj.time_s[0]) & (t_gnss <= traj.time_s[-1])
    counts["dropped_outside_track"] = int((keep & ~inside).sum())
    keep &= inside
    valid = valid_times(traj, t_gnss)
    counts["dropped_gnss_gap"] = int((keep & ~valid).sum())
    keep &= valid
    counts["output_points"] = int(keep.sum())
    if counts["output_points"] == 0:
        raise DataFormatError(f"no point left to georeference ({counts}); LiDAR time "
                              f"{qc_time['start_gps_s']:.3f}..{qc_time['end_gps_s']:.3f} GPS s, track "
                              f"{traj.time_s[0]:.3f}..{traj.time_s[-1]:.3f}")
    sel = np.flatnonzero(keep)
    odometry_report = None
    motion = traj
    if odometry is not None:
        if odometry != "icp":
            from mtls.errors import ConfigError

            raise ConfigError(f"odometry must be None or 'icp'; got {odometry!r}", key="odometry")
        motion, odometry_report = odometry_trajectory(pc.xyz[sel], t_gnss[sel], pc["frame"][sel], track, traj, rig,
                                                      odometry_params or OdometryParams())
    out_crs = traj.crs
    to_crs = None
    if crs is not None:
        import pyproj

        target = pyproj.CRS.from_user_input(crs)
        if not target.equals(traj.crs):
            to_crs = pyproj.Transformer.from_crs(traj.crs, target, always_xy=True)
        out_crs = target
    if reuse_recording and _reusable(pc.xyz, t_gnss, *(pc[name] for name in OUTPUT_COLUMNS[1:])):
        xyz, cols = _compacted(pc, t_gnss, sel, motion, rig, to_crs)
    else:
        xyz = reprojected(transform_points(pc.xyz, t_gnss, motion, rig, index=sel), to_crs)
        cols = {"time": take(t_gnss, sel)}  # on the GNSS clock: the best estimate of the true time
        for name in OUTPUT_COLUMNS[1:]:
            cols[name] = take(pc[name], sel)
    statement = reflectance_statement(rec.reflectance_scale, sensor=rec.model, meaning=rec.reflectance_meaning)
    cloud = PointCloud(xyz, cols, crs=out_crs, frame="utm", time_reference=TimeReference.GPS,
                       metadata={"reflectance": statement})
    qc = recording_qc(rec, track, traj, motion, qc_time=qc_time, offset=offset, clock=clock, counts=counts,
                      out_crs=out_crs, odometry_report=odometry_report)
    return cloud, qc


def recording_qc(rec: Vlp16Recording, track: GnssTrack, traj: Trajectory, motion: Trajectory, *,
                 qc_time: dict[str, Any], offset: float, clock: dict[str, Any] | None, counts: dict[str, int],
                 out_crs: Any, odometry_report: dict[str, Any] | None = None) -> dict[str, Any]:
    """The QC report of a georeferenced recording (:func:`georeference`'s, and the chunked georeferencer's:
    :class:`mtls.georef.chunked.ChunkGeoreference`)."""
    qc = {
        "time": qc_time,
        "time_offset_s": offset,
        "clock_offset": clock,
        "counts": counts,
        "decoder": dict(rec.counts, return_mode=rec.return_mode, model_byte=hex(rec.model_byte), model=rec.model,
                        reflectance=rec.reflectance_meaning,
                        frames=rec.n_frames, gaps=rec.gaps[:50]),
        "trajectory": traj.report,
        "heading_source": motion.heading_source,
        "crs": out_crs.to_string(),
        "gnss_track": {"fixes": len(track), "source": track.source,
                       "start_gps_s": float(track.time_s[0]), "end_gps_s": float(track.time_s[-1])},
    }
    if odometry_report is not None:
        qc["odometry"] = odometry_report
    if track.stats is not None:
        s = track.stats
        qc["gnss_track"]["nmea"] = {"sentences": s.sentences, "bad_checksum": s.bad_checksum,
                                    "bad_fields": s.bad_fields, "first_bad": s.first_bad}
    return qc
