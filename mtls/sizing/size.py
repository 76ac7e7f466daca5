"""Fruit diameters from camera masks, with the depth and the identity of every fruit from the LiDAR.

For each frame (its pose from the georeferenced trajectory and the camera mount):

1. every LiDAR fruit centre in front of the camera is projected into the image;
2. each mask (the whole, amodal, silhouette of one fruit) is matched to a LiDAR fruit by Hungarian
   assignment (SciPy's ``linear_sum_assignment``) on the distance between the mask's centroid and the
   projected centres, matches farther than ``max_match_px`` refused;
3. visibility = modal area / amodal area (the visible pixels of the fruit inside its silhouette);
   fruit under ``min_visibility`` (0.6, the amodal-sizing seed's), and silhouettes that touch the
   frame's edge, are not sized in that frame;
4. the diameter: ``model="sphere"`` inverts the silhouette's area for the sphere centred on the
   LiDAR centre (:func:`~mtls.sizing.silhouette.diameter_from_silhouette`, exact for a sphere, on or
   off the axis); ``model="pinhole"`` is the seed's D = z·d/f with z the distance to the LiDAR centre
   minus the radius; ``depth="image"`` takes z as the 2σ-trimmed mean depth over the modal mask (the
   seed's RGB-D way, :func:`~mtls.sizing.amodal.diameter_from_masks`) where a depth image exists.

Per fruit the frames are aggregated (median by default, as the laser-line webcam seed), then
multiplied by a per-cultivar ``correction`` factor (:func:`fit_correction` from a few measured fruit).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mtls.errors import ConfigError
from mtls.params import check_range
from mtls.sizing.camera import Intrinsics, Pose
from mtls.sizing.masks import CropMask

__all__ = ["SizingParams", "FrameMasks", "FruitSizes", "size_from_masks", "fit_correction", "chromaticity_masks",
           "label_masks"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SizingParams:
    min_visibility: float = 0.6  #: the seed's threshold: fruit less visible are not sized
    max_match_px: float = 20.0  #: farthest mask centroid from a projected LiDAR centre to match
    model: str = "sphere"  #: "sphere" (exact silhouette) or "pinhole" (D = z·d/f)
    depth: str = "lidar"  #: "lidar" (the detection's centre) or "image" (trimmed mean over the modal mask)
    aggregate: str = "median"  #: over the frames: "median" or "mean"
    correction: float = 1.0  #: per-cultivar factor on the aggregated diameter

    def __post_init__(self) -> None:
        check_range(self, "min_visibility", low=0.0, high=1.0)
        check_range(self, "max_match_px", low=0.0, low_open=True)
        check_range(self, "correction", low=0.0, low_open=True)
        for name, allowed in (("model", ("sphere", "pinhole")), ("depth", ("lidar", "image")),
                              ("aggregate", ("median", "mean"))):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"The '{name}' parameter must be one of {list(allowed)}; got "
                                  f"{getattr(self, name)!r}", key=name)


@dataclass
class FrameMasks:
    """One frame: its time, the fruit masks and, when known, the modal ids per pixel and the depth."""

    index: int
    time_gps_s: float
    amodal: list[CropMask]
    modal: np.ndarray | None = None  #: (H, W) int, fruit id per visible pixel, -1 (or 0) none
    depth_m: np.ndarray | None = None  #: (H, W) float, z along the optical axis, NaN none
    source: str = ""


@dataclass
class FruitSizes:
    """Per LiDAR fruit (in the order given): aggregated diameter, frames used, visibility, depth."""

    diameter_m: np.ndarray
    n_frames: np.ndarray
    visibility: np.ndarray
    depth_m: np.ndarray
    per_frame: list[dict[str, Any]] = field(default_factory=list)  #: every sized (fruit, frame)


def chromaticity_masks(rgb: np.ndarray, index: int, time_gps_s: float, thresholds: tuple[float, float], *,
                       filter_px: int = 5, min_area_px: int = 30, source: str = "") -> FrameMasks:
    """One frame's masks by :func:`mtls.sizing.chromaticity.segment`: the single, unoccluded fruit only (shape
    area factor > 0.75); the whole fruit is the disc of the segment's major axis (the circle the shape area
    factor compares the segment with: up to a quarter hidden by a leaf or lost to a highlight), the segment its
    visible part. ``rgb`` is the frame (H, W, 3) uint8; :func:`mtls.pipeline.frames.chromaticity_frames` reads a
    folder's."""
    from mtls.sizing.chromaticity import segment

    modal = np.full(rgb.shape[:2], -1, np.int64)
    whole = []
    for r in segment(rgb, *thresholds, filter_px=filter_px, min_area_px=min_area_px):
        if not r.single:
            continue
        m = r.mask
        r0, c0, r1, c1 = m.box
        modal[r0:r1, c0:c1][m.mask] = m.fruit_id
        whole.append(_disc(m.fruit_id, r.centroid_px, r.major_px / 2, rgb.shape[:2]))
    return FrameMasks(index, float(time_gps_s), whole, modal, None, source)


def _disc(fid: int, centre_px: tuple[float, float], radius_px: float, shape: tuple[int, int]) -> CropMask:
    """The pixels whose centres lie within ``radius_px`` of ``centre_px`` (column, row), inside the image."""
    u, v = centre_px
    r0, r1 = max(0, int(np.floor(v - radius_px))), min(shape[0], int(np.ceil(v + radius_px)) + 1)
    c0, c1 = max(0, int(np.floor(u - radius_px))), min(shape[1], int(np.ceil(u + radius_px)) + 1)
    yy, xx = np.mgrid[r0:r1, c0:c1]
    return CropMask(fid, r0, c0, (xx + 0.5 - u) ** 2 + (yy + 0.5 - v) ** 2 <= radius_px ** 2)


def label_masks(labels: np.ndarray) -> list[CropMask]:
    """Each id > 0 of a label image (or >= 0 with -1 as none) as a crop mask of its visible pixels."""
    lab = np.asarray(labels)
    none = -1 if (lab < 0).any() else 0
    out = []
    ids = np.unique(lab[lab != none])
    for fid in ids:
        rr, cc = np.nonzero(lab == fid)
        r0, r1, c0, c1 = rr.min(), rr.max() + 1, cc.min(), cc.max() + 1
        out.append(CropMask(int(fid), int(r0), int(c0), lab[r0:r1, c0:c1] == fid))
    return out


def _touches_edge(m: CropMask, height: int, width: int) -> bool:
    """True when the mask's pixels (not its box, which may be looser) reach the frame's border."""
    rows, cols = np.flatnonzero(m.mask.any(axis=1)), np.flatnonzero(m.mask.any(axis=0))
    if not rows.size:
        return True
    return bool(m.row0 + rows[0] <= 0 or m.col0 + cols[0] <= 0 or m.row0 + rows[-1] >= height - 1
                or m.col0 + cols[-1] >= width - 1)


def _centroid(m: CropMask) -> tuple[float, float]:
    rr, cc = np.nonzero(m.mask)
    return float(cc.mean() + m.col0 + 0.5), float(rr.mean() + m.row0 + 0.5)


def size_from_masks(fruit_xyz: np.ndarray, frames: list[FrameMasks], poses: list[Pose], intr: Intrinsics,
                    params: SizingParams = SizingParams(),
                    progress: Callable[[str], None] | None = None) -> FruitSizes:
    """Diameters of the LiDAR fruit ``fruit_xyz`` (N, 3, world) from the frames' masks (see the module doc);
    ``progress`` is told ``"k / n frames"`` as the frames are matched."""
    from scipy.optimize import linear_sum_assignment

    from mtls.sizing.amodal import diameter_from_masks
    from mtls.sizing.silhouette import diameter_from_silhouette, diameter_pinhole

    p = params
    xyz = np.asarray(fruit_xyz, np.float64).reshape(-1, 3)
    rows: list[dict[str, Any]] = []
    for k, (frame, pose) in enumerate(zip(frames, poses)):
        if progress is not None:
            progress(f"{k:,} / {len(frames):,} frames")
        if not frame.amodal or not xyz.size:
            continue
        c = pose.to_camera(xyz)
        front = np.flatnonzero(c[:, 2] > 0.05)
        if not front.size:
            continue
        u, v = intr.project_camera(c[front])
        cand = front[intr.inside(u, v)]
        u, v = u[intr.inside(u, v)], v[intr.inside(u, v)]
        if not cand.size:
            continue
        cen = np.array([_centroid(m) for m in frame.amodal])
        cost = np.hypot(cen[:, 0, None] - u[None, :], cen[:, 1, None] - v[None, :])
        big = 1e6
        mi, fi = linear_sum_assignment(np.where(cost <= p.max_match_px, cost, big))
        for a, b in zip(mi, fi):
            if cost[a, b] > p.max_match_px:
                continue
            m, fruit = frame.amodal[a], int(cand[b])
            if _touches_edge(m, intr.height, intr.width):
                continue  # cut by the frame's edge: not the whole silhouette
            area = m.area_px
            if frame.modal is not None:
                vis = float((m.window(frame.modal) == m.fruit_id)[m.mask].sum() / max(area, 1))
            else:
                vis = 1.0
            if vis < p.min_visibility:
                continue
            cc = c[fruit]
            dist = float(np.linalg.norm(cc))
            if p.depth == "image" and frame.depth_m is not None and frame.modal is not None:
                d, z, _ = diameter_from_masks(m.window(frame.depth_m), m.window(frame.modal) == m.fruit_id, m.mask,
                                              float(np.sqrt(intr.fx * intr.fy)))
            elif p.model == "pinhole":
                d, z = float(diameter_pinhole(area, dist, float(np.sqrt(intr.fx * intr.fy)))), dist
            else:
                d, z = float(diameter_from_silhouette(area, cc, intr.fx, intr.fy)), dist
            if np.isfinite(d):
                rows.append({"fruit": fruit, "frame": frame.index, "diameter_m": d, "visibility": vis,
                             "depth_m": float(z), "area_px": area, "match_px": float(cost[a, b])})
    n = xyz.shape[0]
    diam, nfr, vis_m, dep = np.full(n, np.nan), np.zeros(n, np.int64), np.full(n, np.nan), np.full(n, np.nan)
    agg = np.median if p.aggregate == "median" else np.mean
    by: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault(r["fruit"], []).append(r)
    for fruit, rs in by.items():
        diam[fruit] = float(agg([r["diameter_m"] for r in rs])) * p.correction
        nfr[fruit] = len(rs)
        vis_m[fruit] = float(np.median([r["visibility"] for r in rs]))
        dep[fruit] = float(np.median([r["depth_m"] for r in rs]))
    return FruitSizes(diam, nfr, vis_m, dep, rows)


def fit_correction(estimated_m: np.ndarray, measured_m: np.ndarray) -> float:
    """The per-cultivar factor that makes the estimates match a few measured fruit: the median of
    measured / estimated over the pairs where both are known (robust to one bad fruit)."""
    e, m = np.asarray(estimated_m, np.float64), np.asarray(measured_m, np.float64)
    ok = np.isfinite(e) & np.isfinite(m) & (e > 0)
    if not ok.any():
        raise ConfigError("no fruit with both an estimate and a measurement to fit the correction factor",
                          key="correction")
    return float(np.median(m[ok] / e[ok]))
