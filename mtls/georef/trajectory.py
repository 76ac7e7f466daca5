"""The platform trajectory: antenna position and attitude at any time.

Positions are interpolated linearly between GNSS fixes (optionally after the GRAP
rig's centred moving average, ``smooth_window`` fixes). A query time farther than
``max_gap_s`` from the fixes around it (a GNSS gap) or outside the track is
*invalid*: its points are dropped and counted, never interpolated across.

Heading (yaw, radians, counter-clockwise from east: the platform's x axis is its
driving direction) comes from the course over ground where the platform moves
(a line fitted to ``heading_window_s`` seconds of fixes, speed above ``min_speed_mps``); across
standstills it is carried from the nearest moving fix; a track that never moves
takes a straight-row fit of all its fixes when they spread over more than
``min_row_length_m``, else the ``heading_deg`` the user gives. Without an IMU, roll
and pitch are 0 (the paper's straight, short path); an IMU's attitude (:mod:`mtls.io.imu`) gives all three.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mtls.errors import ConfigError, DataFormatError
from mtls.io.gnss import GnssTrack
from mtls.io.imu import Attitude

__all__ = ["Trajectory", "build_trajectory", "moving_average", "Attitude"]

log = logging.getLogger(__name__)


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples, shrinking at the ends (no edge bias toward 0)."""
    if window <= 1 or values.shape[0] < 2:
        return values.copy()
    k = np.ones(int(window))
    num = np.apply_along_axis(lambda c: np.convolve(c, k, mode="same"), 0, values)
    den = np.convolve(np.ones(values.shape[0]), k, mode="same")
    return num / (den[:, None] if values.ndim == 2 else den)


@dataclass
class Trajectory:
    """Antenna positions and headings against time."""

    time_s: np.ndarray  #: GPS s, (M,)
    xyz: np.ndarray  #: antenna position (E, N, h), (M, 3)
    yaw_rad: np.ndarray  #: heading of the platform's x axis, CCW from east, (M,)
    crs: Any
    max_gap_s: float
    attitude: Attitude | None = None
    heading_source: str = "course"
    report: dict | None = None

    def valid(self, t: np.ndarray) -> np.ndarray:
        """True where ``t`` lies inside the track and between fixes at most ``max_gap_s`` apart."""
        t = np.asarray(t, np.float64)
        inside = (t >= self.time_s[0]) & (t <= self.time_s[-1])
        i = np.clip(np.searchsorted(self.time_s, t, side="right"), 1, self.time_s.size - 1)
        span = self.time_s[i] - self.time_s[i - 1]
        return inside & (span <= self.max_gap_s)

    def position(self, t: npt.ArrayLike) -> np.ndarray:
        """Antenna position at times ``t`` (linear interpolation), (N, 3)."""
        t = np.asarray(t, np.float64)
        return np.column_stack([np.interp(t, self.time_s, self.xyz[:, k]) for k in range(3)])

    def rpy(self, t: npt.ArrayLike) -> np.ndarray:
        """Roll, pitch, yaw (rad) at times ``t``, (N, 3); yaw unwrapped before interpolating."""
        t = np.asarray(t, np.float64)
        if self.attitude is not None:
            a = self.attitude
            ang = np.unwrap(a.rpy_rad, axis=0)
            return np.column_stack([np.interp(t, a.time_s, ang[:, k]) for k in range(3)])
        yaw = np.interp(t, self.time_s, np.unwrap(self.yaw_rad))
        return np.column_stack([np.zeros_like(t), np.zeros_like(t), yaw])


def _headings(time_s: np.ndarray, xy: np.ndarray, *, min_speed_mps: float, window_s: float) -> np.ndarray:
    """Course over ground per fix (rad CCW from east) from a moving least-squares line fit over
    ``window_s`` seconds centred on the fix; NaN where the fitted speed is below ``min_speed_mps``.

    A line fit over seconds, not a difference of two fixes: at 0.125 m/s the platform moves
    25 cm in 2 s, and 2 cm of RTK noise on two fixes would turn the heading by ~6°.
    """
    t = time_s - time_s[0]
    lo = np.searchsorted(t, t - window_s / 2, side="left")
    hi = np.searchsorted(t, t + window_s / 2, side="right")
    def window_sum(v: np.ndarray) -> np.ndarray:  # sum of v over each fix's window, by prefix sums
        c = np.concatenate([[0.0], np.cumsum(v)])
        return c[hi] - c[lo]

    n = (hi - lo).astype(np.float64)
    st, stt = window_sum(t), window_sum(t * t)
    sx, sy = window_sum(xy[:, 0]), window_sum(xy[:, 1])
    stx, sty = window_sum(t * xy[:, 0]), window_sum(t * xy[:, 1])
    var_t = stt - st ** 2 / n
    ok = (n >= 3) & (var_t > 1e-12)
    vx = np.where(ok, (stx - st * sx / n) / np.where(ok, var_t, 1.0), 0.0)
    vy = np.where(ok, (sty - st * sy / n) / np.where(ok, var_t, 1.0), 0.0)
    speed = np.hypot(vx, vy)
    return np.where(ok & (speed >= min_speed_mps), np.arctan2(vy, vx), np.nan)


def _circular_mean(a: np.ndarray) -> float:
    return float(np.arctan2(np.sin(a).mean(), np.cos(a).mean()))


def _carry_headings(t: np.ndarray, yaw: np.ndarray, moving: np.ndarray, *, settle_s: float,
                    window_s: float) -> np.ndarray:
    """Give every standstill, and the first/last ``settle_s`` of each moving segment next to one (where
    the course still mixes standing fixes), the robust heading of the nearest moving segment."""
    out = yaw.copy()
    edges = np.flatnonzero(np.diff(moving.astype(np.int8))) + 1
    bounds = np.concatenate([[0], edges, [t.size]])
    segments = [(a, b, bool(moving[a])) for a, b in zip(bounds[:-1], bounds[1:])]
    for k, (a, b, mov) in enumerate(segments):
        if mov:
            # the transition at either end of a moving segment: the segment's own settled heading
            inner = np.arange(a, b)
            settled = inner[(t[inner] >= t[a] + settle_s) & (t[inner] <= t[b - 1] - settle_s)]
            if settled.size:
                head = (t[inner] < t[a] + settle_s) & (k > 0)
                tail = (t[inner] > t[b - 1] - settle_s) & (k + 1 < len(segments))
                first = settled[t[settled] <= t[settled[0]] + window_s]
                last = settled[t[settled] >= t[settled[-1]] - window_s]
                out[inner[head]] = _circular_mean(yaw[first])
                out[inner[tail]] = _circular_mean(yaw[last])
            continue
        candidates = []
        if k + 1 < len(segments):  # the segment after: its first seconds
            na, nb, _ = segments[k + 1]
            sel = np.arange(na, nb)
            sel = sel[(t[sel] >= t[na] + settle_s) & (t[sel] <= t[na] + settle_s + window_s)]
            if sel.size == 0:
                sel = np.arange(na, nb)
            candidates.append((t[na] - t[b - 1], sel))
        if k > 0:  # the segment before: its last seconds
            pa, pb, _ = segments[k - 1]
            sel = np.arange(pa, pb)
            sel = sel[(t[sel] <= t[pb - 1] - settle_s) & (t[sel] >= t[pb - 1] - settle_s - window_s)]
            if sel.size == 0:
                sel = np.arange(pa, pb)
            candidates.append((t[a] - t[pb - 1], sel))
        _, sel = min(candidates, key=lambda c: c[0])
        out[a:b] = _circular_mean(yaw[sel])
    return out


def build_trajectory(
    track: GnssTrack,
    *,
    smooth_window: int = 1,
    smooth_window_z: int | None = None,
    max_gap_s: float = 1.0,
    min_speed_mps: float = 0.05,
    heading_window_s: float = 10.0,
    min_row_length_m: float = 2.0,
    carry_window_s: float = 5.0,
    heading_deg: float | None = None,
    attitude: Attitude | None = None,
) -> Trajectory:
    """Build a :class:`Trajectory` from a GNSS track.

    Parameters
    ----------
    track
        Antenna fixes (sorted by time).
    smooth_window, smooth_window_z
        Centred moving average over that many fixes for E/N and for h (the GRAP xlsx uses 15).
    max_gap_s
        Longest time between fixes to interpolate across.
    min_speed_mps, heading_window_s
        The heading is the direction of a line fitted to the fixes of ``heading_window_s``
        seconds around each fix; the platform moves where that line's speed reaches
        ``min_speed_mps``.
    min_row_length_m
        Spread of a never-moving track above which a straight-row fit gives the heading.
    carry_window_s
        A standstill takes the circular mean heading of the nearest moving segment's first
        (or last) ``carry_window_s`` seconds, skipping its first half window (the course there
        still mixes standing fixes).
    heading_deg
        A fixed heading (degrees CCW from east) overriding the course over ground.
    attitude
        IMU attitude, overriding heading and tilt.

    Raises
    ------
    DataFormatError
        For a track with fewer than 2 fixes.
    ConfigError
        When no heading can be found (a track that never moves and no ``heading_deg``).
    """
    if len(track) < 2:
        raise DataFormatError(f"the GNSS track has {len(track)} fix(es); at least 2 are needed", path=track.source)
    t = track.time_s
    keep = np.concatenate([[True], np.diff(t) > 0])  # drop duplicate epochs
    t = t[keep]
    xyz = track.xyz[keep].copy()
    xyz[:, :2] = moving_average(xyz[:, :2], smooth_window)
    xyz[:, 2] = moving_average(xyz[:, 2], smooth_window_z or smooth_window)
    report: dict[str, Any] = {"fixes": int(t.size), "gaps_over_max": int((np.diff(t) > max_gap_s).sum())}
    if heading_deg is not None:
        yaw = np.full(t.size, np.deg2rad(heading_deg))
        source = "given"
    else:
        yaw = _headings(t, xyz[:, :2], min_speed_mps=min_speed_mps, window_s=heading_window_s)
        moving = np.isfinite(yaw)
        report["moving_fixes"] = int(moving.sum())
        if moving.any():
            yaw = _carry_headings(t, yaw, moving, settle_s=heading_window_s / 2, window_s=carry_window_s)
            source = "course" if moving.all() else "course, carried across standstills"
        else:
            xy = xyz[:, :2] - xyz[:, :2].mean(axis=0)
            _, s, vt = np.linalg.svd(xy, full_matrices=False)
            spread = float(np.ptp(xy @ vt[0]))
            if spread < min_row_length_m:
                raise ConfigError(f"the platform never moves in the GNSS track (spread {spread:.2f} m): give the "
                                  "heading (heading_deg / --heading-deg)", key="heading_deg")
            direction = vt[0] if (xy[-1] - xy[0]) @ vt[0] >= 0 else -vt[0]
            yaw = np.full(t.size, np.arctan2(direction[1], direction[0]))
            source = "straight-row fit"
    report["heading_source"] = source
    if attitude is not None:
        source = "imu"
    return Trajectory(t, xyz, np.asarray(yaw, np.float64), track.crs, float(max_gap_s), attitude, source, report)
