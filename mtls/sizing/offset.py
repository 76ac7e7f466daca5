"""The camera-navigation time offset, found by minimising a mean association error over candidate offsets,
as the mango multi-view seed does (Stein et al. 2016, Section 3.2).

:func:`estimate_time_offset` searches a grid, then runs Brent's method between the grid's neighbours of its
minimum. Two errors are offered: the seed's, the mean distance from each detection to its nearest epipolar
segment (:func:`epipolar_error`), which only sees the offset where the motion between frames changes (starts,
stops, rocking: on a steady drive consecutive poses shift together); and, with LiDAR fruit, the mean distance
from each detection to the nearest projected LiDAR centre (:func:`lidar_error`), which sees an along-track
shift of v·δ in every frame. Both truncate each distance at ``max_distance_px`` so the error is continuous
in the offset.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from mtls.errors import ConfigError
from mtls.sizing.camera import Intrinsics, Pose
from mtls.sizing.multiview import FrameDetections, consecutive_pairs, epipolar_cost, lidar_distances

__all__ = ["epipolar_error", "lidar_error", "estimate_time_offset"]


def epipolar_error(dets: Sequence[FrameDetections], poses: Sequence[Pose], intr: Intrinsics, near_m: float,
                   far_m: float, *, max_distance_px: float = 30.0, samples: int = 8) -> float:
    """The mean, over the detections of every frame that follows another, of the distance to the nearest
    epipolar segment of the previous frame, each truncated at ``max_distance_px``."""
    tot, n = 0.0, 0
    for a, b in consecutive_pairs(dets):
        if not len(dets[b].uv):
            continue
        if len(dets[a].uv):
            c = epipolar_cost(dets[a].uv, poses[a], dets[b].uv, poses[b], intr, near_m, far_m, samples=samples)
            best = np.minimum(c.min(axis=1), max_distance_px)
        else:
            best = np.full(len(dets[b].uv), max_distance_px)
        tot += float(best.sum())
        n += best.size
    return tot / n if n else float("nan")


def lidar_error(dets: Sequence[FrameDetections], poses: Sequence[Pose], intr: Intrinsics, fruit_xyz: npt.ArrayLike,
                *, max_distance_px: float = 30.0, central: float = 1.0) -> float:
    """The mean, over every detection, of the distance to the nearest projected LiDAR fruit centre, each
    truncated at ``max_distance_px``. With ``central`` < 1 only the detections in the middle ``central``
    share of the image's width count: a LiDAR centroid sits on the fruit's near cap, a few centimetres
    toward the scanner, which moves its projection outward from the principal point in proportion to the
    distance from it; frames that see fruit on one side only (the row's ends) would turn that into an
    apparent offset."""
    xyz = np.asarray(fruit_xyz, np.float64).reshape(-1, 3)
    tot, n = 0.0, 0
    half = central * intr.width / 2
    for d, pose in zip(dets, poses):
        if not len(d.uv):
            continue
        if central < 1:
            d = FrameDetections(d.sequence, d.frame, d.time_s, d.uv[np.abs(d.uv[:, 0] - intr.cx) <= half],
                                d.area_px, d.label)
            if not len(d.uv):
                continue
        dist, cand = lidar_distances(d, pose, intr, xyz)
        best = np.minimum(dist.min(axis=1), max_distance_px) if cand.size else np.full(len(d.uv), max_distance_px)
        tot += float(best.sum())
        n += best.size
    return tot / n if n else float("nan")


def estimate_time_offset(error: Callable[[float], float], *, bounds_s: tuple[float, float] = (-0.3, 0.3),
                         step_s: float = 0.01, tol_s: float = 1e-4,
                         progress: Callable[[str], None] | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """The offset that minimises ``error(offset)``: on a grid of ``step_s`` over ``bounds_s``, then Brent's
    method (SciPy's bounded ``minimize_scalar``) between the grid's neighbours of its minimum, to ``tol_s``.
    ``progress`` is told ``"k / n offsets"`` along the grid, then ``"refining"``.
    Returns (offset, the grid's offsets, their errors)."""
    from scipy.optimize import minimize_scalar

    lo, hi = bounds_s
    if not lo < hi or step_s <= 0:
        raise ConfigError(f"need bounds low < high and a positive step; got {bounds_s}, {step_s}", key="time_offset")
    grid = np.arange(lo, hi + step_s / 2, step_s)
    errs = np.empty(grid.size)
    for i, t in enumerate(grid):
        if progress is not None:
            progress(f"{i:,} / {grid.size:,} offsets")
        errs[i] = error(float(t))
    if not np.isfinite(errs).any():
        raise ConfigError("no detections to estimate the time offset from", key="time_offset")
    k = int(np.nanargmin(errs))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    best = float(grid[k])
    if b > a:
        if progress is not None:
            progress("refining")
        r = minimize_scalar(error, bounds=(float(a), float(b)), method="bounded", options={"xatol": tol_s})
        if np.isfinite(r.fun) and r.fun <= errs[k]:
            best = float(r.x)
    return best, grid, errs
