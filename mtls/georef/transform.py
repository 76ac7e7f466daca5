"""LiDAR-frame points to world coordinates along a trajectory, in one compiled pass.

For a point p (LiDAR frame) taken at time t (GNSS time scale):

    x_world = a(t) + Rz(yaw) · Ry(pitch) · Rx(roll) · (B · p + l)

with a(t) the antenna position and the angles interpolated linearly between the fixes exactly as
``np.interp`` does (the same search, slope and NaN rules), B the boresight and l the lever arm.
The kernel does per point what :func:`transform_points_numpy` does with whole-array NumPy
operations (kept as the reference the tests compare with): one time search per grid instead of
one per column and no temporaries, on every core (``numba.prange``).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from mtls.georef.rig import Rig
from mtls.georef.trajectory import Trajectory

__all__ = ["transform_points", "transform_points_numpy", "valid_times"]


@njit(cache=True, inline="always")
def _search(xp: np.ndarray, x: float) -> int:
    """j with xp[j] <= x < xp[j + 1] (numpy.interp's bracket), for xp[0] <= x < xp[-1]."""
    lo, hi = 0, xp.size - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True, inline="always")
def _interp(xp: np.ndarray, fp: np.ndarray, k: int, x: float, j: int) -> float:
    """np.interp(x, xp, fp[:, k]) given the bracket j of x (-1 below the grid, xp.size - 1 at or above its end)."""
    n = xp.size
    if j < 0:
        return fp[0, k]
    if j >= n - 1:
        return fp[n - 1, k]
    slope = (fp[j + 1, k] - fp[j, k]) / (xp[j + 1] - xp[j])
    r = slope * (x - xp[j]) + fp[j, k]
    if np.isnan(r):
        r = slope * (x - xp[j + 1]) + fp[j + 1, k]
        if np.isnan(r) and fp[j, k] == fp[j + 1, k]:
            r = fp[j, k]
    return r


@njit(cache=True, inline="always")
def _walk(xp: np.ndarray, x: float, j: int) -> int:
    """The bracket of x for :func:`_interp` (-1 below the grid, xp.size - 1 at or above its end), stepping on
    from the previous point's bracket j when x is a little later (the returns of a recording come in time
    order) and searching otherwise."""
    n = xp.size
    if x < xp[0]:
        return -1
    if x >= xp[n - 1]:
        return n - 1
    if 0 <= j < n - 1 and xp[j] <= x:
        for _ in range(8):
            if x < xp[j + 1]:
                return j
            j += 1
    return _search(xp, x)


@njit(cache=True, inline="always")
def _cos_sin(a: float) -> tuple[float, float]:
    """(cos a, sin a); exactly (1, 0) at 0 without calling them (roll and pitch without an IMU)."""
    if a == 0.0:
        return 1.0, 0.0
    return np.cos(a), np.sin(a)


@njit(cache=True, parallel=True)
def _transform(xyz, t, index, boresight, lever, pos_t, pos, ang_t, ang, same_grid, n_blocks, out):  # pragma: no cover
    n_out = out.shape[0]
    for blk in prange(n_blocks):
        ja = -2
        jp = -2
        for i in range(blk * n_out // n_blocks, (blk + 1) * n_out // n_blocks):
            r = index[i] if index.size else np.int64(i)
            x0, y0, z0 = xyz[r, 0], xyz[r, 1], xyz[r, 2]
            x = boresight[0, 0] * x0 + boresight[0, 1] * y0 + boresight[0, 2] * z0 + lever[0]
            y = boresight[1, 0] * x0 + boresight[1, 1] * y0 + boresight[1, 2] * z0 + lever[1]
            z = boresight[2, 0] * x0 + boresight[2, 1] * y0 + boresight[2, 2] * z0 + lever[2]
            ti = t[r]
            jp = _walk(pos_t, ti, jp)
            ja = jp if same_grid else _walk(ang_t, ti, ja)
            cr, sr = _cos_sin(_interp(ang_t, ang, 0, ti, ja))
            y, z = cr * y - sr * z, sr * y + cr * z
            cp, sp = _cos_sin(_interp(ang_t, ang, 1, ti, ja))
            x, z = cp * x + sp * z, -sp * x + cp * z
            cy, sy = _cos_sin(_interp(ang_t, ang, 2, ti, ja))
            x, y = cy * x - sy * y, sy * x + cy * y
            out[i, 0] = _interp(pos_t, pos, 0, ti, jp) + x
            out[i, 1] = _interp(pos_t, pos, 1, ti, jp) + y
            out[i, 2] = _interp(pos_t, pos, 2, ti, jp) + z


@njit(cache=True, parallel=True)
def _valid(t, xp, max_gap, out):  # pragma: no cover - compiled
    n = xp.size
    for i in prange(t.size):
        ti = t[i]
        if not (ti >= xp[0] and ti <= xp[n - 1]):
            out[i] = False
            continue
        # np.searchsorted(xp, ti, side="right") clipped to [1, n - 1]
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) >> 1
            if xp[mid] <= ti:
                lo = mid + 1
            else:
                hi = mid
        j = min(max(lo, 1), n - 1)
        out[i] = xp[j] - xp[j - 1] <= max_gap


def _angle_grid(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """(times, roll/pitch/yaw (K, 3)) the attitude is interpolated on, yaw unwrapped as Trajectory.rpy does."""
    if traj.attitude is not None:
        a = traj.attitude
        return np.ascontiguousarray(a.time_s, np.float64), np.ascontiguousarray(np.unwrap(a.rpy_rad, axis=0),
                                                                                 np.float64)
    ang = np.zeros((traj.time_s.size, 3))
    ang[:, 2] = np.unwrap(traj.yaw_rad)
    return np.ascontiguousarray(traj.time_s, np.float64), ang


def transform_points(xyz_lidar: np.ndarray, t: np.ndarray, traj: Trajectory, rig: Rig,
                     index: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """World coordinates (N, 3) of LiDAR-frame points taken at times ``t`` (GNSS time scale); with
    ``index``, of the points ``xyz_lidar[index]`` at ``t[index]`` (read in place, not gathered first).
    ``out``: a float64 (N, 3) C-contiguous array to fill (a reused buffer) instead of a new one.

    The values of :func:`transform_points_numpy` (the tests check them to 1e-9 m); a ``traj``
    that is not a :class:`Trajectory` but has its ``position(t)`` and ``rpy(t)`` goes through that one.
    """
    if not isinstance(traj, Trajectory):  # anything with position(t) and rpy(t)
        if index is not None:
            xyz_lidar, t = xyz_lidar[index], np.asarray(t)[index]
        return transform_points_numpy(xyz_lidar, t, traj, rig)
    xyz = np.ascontiguousarray(xyz_lidar, np.float64)
    t = np.ascontiguousarray(t, np.float64)
    if index is None:
        sel = np.zeros(0, np.int64)
        n = xyz.shape[0]
    else:
        sel = np.ascontiguousarray(index, np.int64)
        n = sel.size
        if n and (sel.min() < 0 or sel.max() >= min(xyz.shape[0], t.size)):
            raise IndexError(f"index outside the {xyz.shape[0]} points")
    if out is None:
        out = np.empty((n, 3))
    elif out.shape != (n, 3) or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float64 array of shape {(n, 3)}; got {out.dtype} {out.shape}")
    if not n:
        return out
    if index is None and t.size != n:
        raise ValueError(f"{t.size} times for {n} points")
    ang_t, ang = _angle_grid(traj)
    pos_t = np.ascontiguousarray(traj.time_s, np.float64)
    _transform(xyz, t, sel, np.ascontiguousarray(rig.lidar_to_platform, np.float64),
               np.asarray(rig.lever_arm_m, np.float64), pos_t, np.ascontiguousarray(traj.xyz, np.float64), ang_t, ang,
               traj.attitude is None, max(1, min(n // 4096, 8 * numba.get_num_threads())), out)
    return out


def valid_times(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """:meth:`Trajectory.valid` in one compiled pass: inside the track and between fixes at most
    ``max_gap_s`` apart."""
    t = np.ascontiguousarray(t, np.float64)
    out = np.empty(t.size, bool)
    if t.size:
        _valid(t, np.ascontiguousarray(traj.time_s, np.float64), float(traj.max_gap_s), out)
    return out


def transform_points_numpy(xyz_lidar: np.ndarray, t: np.ndarray, traj: Trajectory, rig: Rig) -> np.ndarray:
    """The same transform with whole-array NumPy operations (the reference of :func:`transform_points`)."""
    p = xyz_lidar @ rig.lidar_to_platform.T + rig.lever_arm_m
    rpy = traj.rpy(t)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    y, z = cr * y - sr * z, sr * y + cr * z
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    x, z = cp * x + sp * z, -sp * x + cp * z
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    x, y = cy * x - sy * y, sy * x + cy * y
    return traj.position(t) + np.column_stack([x, y, z])
