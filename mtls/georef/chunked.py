"""Georeferencing a recording chunk by chunk: :func:`mtls.georef.georeference.georeference`, one chunk at a time.

Every step of :func:`~mtls.georef.georeference.georeference` that looks at a point looks at it alone: its GPS
time (from its packet's hour and its µs past it), the crop, the track's span and gaps, the transform. What spans
the recording is packet-level and computed once, from the packets (:func:`mtls.io.clock.packet_times`, the clock
offset): so a chunk of decoded points (:meth:`mtls.io.velodyne_stream.Vlp16Stream.chunks`) georeferences to the
rows of the whole recording's output that came from it, with the same values, and the QC report is the whole
recording's once every chunk has gone by (its counts and time span are sums and extremes).

LiDAR odometry (``odometry="icp"``) registers whole rotations against each other and needs the whole recording:
it is not done here (the caller reads the recording whole).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from mtls.cloud import PointCloud, TimeReference
from mtls.errors import DataFormatError
from mtls.georef.georeference import OUTPUT_COLUMNS, measure_clock_offset, recording_qc, reprojected
from mtls.georef.rig import Rig
from mtls.georef.trajectory import Trajectory
from mtls.georef.transform import transform_points, valid_times
from mtls.io.clock import gps_of_points, packet_times
from mtls.io.gnss import GnssTrack
from mtls.io.velodyne import Vlp16Recording
from mtls.reflectance import reflectance_statement
from mtls.take import take

__all__ = ["ChunkGeoreference"]

log = logging.getLogger(__name__)


class ChunkGeoreference:
    """``geo(chunk)``: the georeferenced rows of one chunk of a decoded recording; :meth:`qc`: the whole report.

    Parameters
    ----------
    rec
        The recording's packet-level fields (:attr:`mtls.io.velodyne_stream.Vlp16Stream.recording`).
    track, traj, rig, time_offset_s, crs
        As :func:`~mtls.georef.georeference.georeference` (no odometry).
    """

    def __init__(self, rec: Vlp16Recording, track: GnssTrack, traj: Trajectory, rig: Rig, *,
                 time_offset_s: float | str = 0.0, crs: Any = None) -> None:
        pkt = packet_times(rec, gnss=track)
        self._rec, self._track, self._traj, self._rig = rec, track, traj, rig
        self._qc_time = dict(pkt[1])
        self._hour_start = pkt[0] - rec.packet_timestamp_us * 1e-6  # per packet, as point_times
        self._clock = measure_clock_offset(rec, pkt[0], track)
        if time_offset_s == "auto":
            self._offset = self._clock["offset_s"] if self._clock is not None else 0.0
            if self._clock is None:
                log.warning("time_offset_s='auto' but neither log carries a common clock: using 0")
        else:
            self._offset = float(time_offset_s)
        self._out_crs = traj.crs
        self._to_crs = None
        if crs is not None:
            import pyproj

            target = pyproj.CRS.from_user_input(crs)
            if not target.equals(traj.crs):
                self._to_crs = pyproj.Transformer.from_crs(traj.crs, target, always_xy=True)
            self._out_crs = target
        self._statement = reflectance_statement(rec.reflectance_scale, sensor=rec.model,
                                                meaning=rec.reflectance_meaning)
        self._lo, self._hi = np.inf, -np.inf
        crop = rig.crop.mask(np.zeros((0, 3)), np.zeros(0))
        self._counts: dict[str, int] = {"decoded_points": 0, **{f"dropped_{name}": 0 for name in crop},
                                        "dropped_outside_track": 0, "dropped_gnss_gap": 0, "output_points": 0}

    def __call__(self, pc: PointCloud) -> PointCloud:
        """The rows of the whole recording's output that come from ``pc`` (the next chunk, in order)."""
        traj, counts = self._traj, self._counts
        t_gps = gps_of_points(self._hour_start, pc["packet"], pc["time_past_hour_s"])
        if t_gps.size:
            self._lo, self._hi = min(self._lo, float(t_gps.min())), max(self._hi, float(t_gps.max()))
        t_gnss = t_gps - self._offset  # the LiDAR clock runs `offset` ahead of the GNSS clock
        del t_gps
        keep = np.ones(pc.n_points, bool)
        counts["decoded_points"] += pc.n_points
        for name, m in self._rig.crop.mask(pc.xyz, pc["range_m"]).items():
            counts[f"dropped_{name}"] += int((keep & ~m).sum())
            keep &= m
        inside = (t_gnss >= traj.time_s[0]) & (t_gnss <= traj.time_s[-1])
        counts["dropped_outside_track"] += int((keep & ~inside).sum())
        keep &= inside
        valid = valid_times(traj, t_gnss)
        counts["dropped_gnss_gap"] += int((keep & ~valid).sum())
        keep &= valid
        sel = np.flatnonzero(keep)
        counts["output_points"] += int(sel.size)
        xyz = reprojected(transform_points(pc.xyz, t_gnss, traj, self._rig, index=sel), self._to_crs)
        cols = {"time": take(t_gnss, sel)}
        for name in OUTPUT_COLUMNS[1:]:
            cols[name] = take(pc[name], sel)
        return PointCloud(xyz, cols, crs=self._out_crs, frame="utm", time_reference=TimeReference.GPS,
                          metadata={"reflectance": self._statement})

    def qc(self) -> dict[str, Any]:
        """The QC report of :func:`~mtls.georef.georeference.georeference`, once every chunk has gone by.

        Raises
        ------
        DataFormatError
            When no point remains (all outside the track, say).
        """
        qc_time = dict(self._qc_time)
        seen = self._counts["decoded_points"] > 0
        qc_time["start_gps_s"] = self._lo if seen else None
        qc_time["end_gps_s"] = self._hi if seen else None
        counts = dict(self._counts)
        if counts["output_points"] == 0:
            raise DataFormatError(f"no point left to georeference ({counts}); LiDAR time "
                                  f"{qc_time['start_gps_s']:.3f}..{qc_time['end_gps_s']:.3f} GPS s, track "
                                  f"{self._traj.time_s[0]:.3f}..{self._traj.time_s[-1]:.3f}")
        return recording_qc(self._rec, self._track, self._traj, self._traj, qc_time=qc_time, offset=self._offset,
                            clock=self._clock, counts=counts, out_crs=self._out_crs)
