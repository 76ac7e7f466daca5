"""Counting fruit across many views: epipolar association, Hungarian assignment, tracks, triangulation and
the camera-navigation time offset, as the mango multi-view seed (Stein et al. 2016, Sections 2.4, 2.5, 3.2).

For each pair of consecutive frames of one camera sequence (one side of the row):

1. every detection of the first frame casts a ray from the camera centre through its centroid, clipped
   at a ``near`` and a ``far`` distance along the ray (the seed's 2.5 m and 8 m; here by default the
   range of the LiDAR fruit in view, 0.3 m wider on each side); the clipped ray projected into the second
   frame is a finite epipolar segment (sampled at ``segment_samples`` points, so that lens distortion
   bends it as it should);
2. the cost between a detection of the second frame and a segment is the perpendicular distance from its
   centroid to the segment, "infinite" (a number larger than the image's diagonal) beyond the segment's
   ends or farther than ``max_distance_px`` (the seed's only tunable threshold; 30 px by default);
3. Hungarian assignment (SciPy's ``linear_sum_assignment``) on those costs links the detections; the
   links chained through the sequence give each detection a track, and a track needs ``min_views``
   (2) views, which rejects single false positives;
4. a track is located by triangulation: for every pair of its rays the shortest segment between them,
   and the mean of those segments' midpoints (pairs closer to parallel than 0.5° are skipped).

The camera-navigation time offset is estimated in :mod:`mtls.sizing.offset`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mtls.errors import ConfigError
from mtls.params import check_range
from mtls.sizing.camera import Intrinsics, Pose

__all__ = ["TrackingParams", "FrameDetections", "Tracks", "detections_from_masks", "epipolar_cost", "associate",
           "triangulate", "track", "lidar_matches", "lidar_distances", "range_from_lidar", "ray_clip",
           "consecutive_pairs"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class TrackingParams:
    max_distance_px: float = 30.0  #: the cut-off on the perpendicular distance to an epipolar segment
    near_m: float | None = None  #: the ray's near clip (m along the ray); None: from the LiDAR fruit, or 1.0
    far_m: float | None = None  #: the ray's far clip; None: from the LiDAR fruit, or 4.0
    min_views: int = 2  #: views a track needs to count
    min_area_px: int = 40  #: smallest visible area of a mask that is a detection
    segment_samples: int = 8  #: points along each clipped ray
    lidar_match_px: float = 20.0  #: farthest detection from a projected LiDAR centre to be that fruit
    merge_m: float = 0.06  #: camera-only tracks of two sequences closer than this are one fruit
    range_margin_m: float = 0.5  #: a ray's clip around a detection's known range (0: the seed's fixed clip)
    fruit_diameter_m: float = 0.077  #: LiDAR fruit closer than this in one visible mask are one (the paper's Fuji)

    def __post_init__(self) -> None:
        check_range(self, "max_distance_px", low=0.0, low_open=True)
        check_range(self, "lidar_match_px", low=0.0, low_open=True)
        check_range(self, "merge_m", low=0.0)
        check_range(self, "range_margin_m", low=0.0)
        check_range(self, "fruit_diameter_m", low=0.0)
        for name in ("min_views", "min_area_px", "segment_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (2 if name != "min_area_px" else 1):
                raise ConfigError(f"The '{name}' parameter must be an integer >= {2 if name != 'min_area_px' else 1};"
                                  f" got {v!r}", key=name)
        if self.near_m is not None and self.far_m is not None and not 0 < self.near_m < self.far_m:
            raise ConfigError(f"need 0 < near_m < far_m; got {self.near_m!r}, {self.far_m!r}", key="near_m")


@dataclass
class FrameDetections:
    """The fruit detected in one frame: centroids (pixels), visible areas and the source's label of each."""

    sequence: int  #: the camera sequence (a side of the row)
    frame: int  #: the frame's index in its sequence
    time_s: float  #: the frame's time on the camera clock
    uv: np.ndarray  #: (M, 2) centroid (column, row) in continuous pixels
    area_px: np.ndarray  #: (M,)
    label: np.ndarray  #: (M,) the mask's id in the source (-1 none)


@dataclass
class Tracks:
    """Every detection's track and every track's location."""

    det_track: list[np.ndarray]  #: per frame (in the order given), the track of each detection (-1: too short)
    track_sequence: np.ndarray  #: (T,)
    n_views: np.ndarray  #: (T,)
    xyz: np.ndarray  #: (T, 3) triangulated, world; NaN where every pair of rays is near parallel
    first_frame: np.ndarray  #: (T,)
    last_frame: np.ndarray  #: (T,)
    mean_cost_px: np.ndarray  #: (T,) mean association cost of the track's links
    link_costs_px: np.ndarray  #: every accepted link's cost
    near_m: float = float("nan")  #: the rays' clip used
    far_m: float = float("nan")

    @property
    def n_tracks(self) -> int:
        return int(self.n_views.size)


def detections_from_masks(frames: Sequence, sequence: int = 0, *, min_area_px: int = 40) -> list[FrameDetections]:
    """Detections from :class:`~mtls.sizing.size.FrameMasks`: each fruit's visible (modal) pixels, when
    there are at least ``min_area_px``, their centroid (a detector's box centre sees the visible fruit too);
    frames without a modal image use the whole masks."""
    out = []
    for f in frames:
        if f.modal is not None:
            lab = np.asarray(f.modal).astype(np.int64)
            none = -1 if (lab < 0).any() else 0
            ok = lab != none
            if ok.any():
                rr, cc = np.nonzero(ok)
                ids, inv = np.unique(lab[rr, cc], return_inverse=True)
                area = np.bincount(inv).astype(np.float64)
                u = np.bincount(inv, weights=cc + 0.5) / area
                v = np.bincount(inv, weights=rr + 0.5) / area
                keep = area >= min_area_px
                uv, area, ids = np.column_stack([u, v])[keep], area[keep], ids[keep]
            else:
                uv, area, ids = np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64)
        else:
            rows = []
            for m in f.amodal:
                rr, cc = np.nonzero(m.mask)
                if rr.size >= min_area_px:
                    rows.append((cc.mean() + m.col0 + 0.5, rr.mean() + m.row0 + 0.5, rr.size, m.fruit_id))
            a = np.array(rows, np.float64).reshape(-1, 4)
            uv, area, ids = a[:, :2], a[:, 2], a[:, 3].astype(np.int64)
        out.append(FrameDetections(sequence, int(f.index), float(f.time_gps_s), uv, area, ids))
    return out


def _world_rays(pose: Pose, intr: Intrinsics, uv: np.ndarray) -> np.ndarray:
    if not len(uv):
        return np.zeros((0, 3))
    return intr.rays(uv[:, 0], uv[:, 1]) @ np.asarray(pose.rotation, np.float64).T


def epipolar_cost(uv_a: npt.ArrayLike, pose_a: Pose, uv_b: npt.ArrayLike, pose_b: Pose, intr: Intrinsics,
                  near_m: npt.ArrayLike, far_m: npt.ArrayLike, *, samples: int = 8) -> np.ndarray:
    """(M_b, M_a): the perpendicular distance (px) from each detection of frame b to the epipolar segment of
    each detection of frame a (its ray clipped to [near_m, far_m], one pair for all or one per detection of
    a, and projected into b); +inf beyond the segment's ends or where the segment leaves the front of
    camera b."""
    ua = np.asarray(uv_a, np.float64).reshape(-1, 2)
    ub = np.asarray(uv_b, np.float64).reshape(-1, 2)
    out = np.full((ub.shape[0], ua.shape[0]), np.inf)
    if not ua.size or not ub.size:
        return out
    d = _world_rays(pose_a, intr, ua)
    near = np.broadcast_to(np.asarray(near_m, np.float64), (ua.shape[0],))
    far = np.broadcast_to(np.asarray(far_m, np.float64), (ua.shape[0],))
    r = near[:, None] + (far - near)[:, None] * np.linspace(0.0, 1.0, samples)[None, :]  # (Ma, S)
    pts = np.asarray(pose_a.centre, np.float64) + d[:, None, :] * r[:, :, None]  # (Ma, S, 3)
    u, v = intr.project_camera(pose_b.to_camera(pts.reshape(-1, 3)))
    poly = np.stack([u, v], axis=-1).reshape(ua.shape[0], samples, 2)  # (Ma, S, 2)
    a, b = poly[:, :-1], poly[:, 1:]  # (Ma, S-1, 2)
    ab = b - a
    L2 = np.einsum("msk,msk->ms", ab, ab)
    p = ub[:, None, None, :]  # (Mb, 1, 1, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.einsum("nmsk,msk->nms", p - a[None], ab) / L2[None]
        foot = a[None] + t[..., None] * ab[None]
        dist = np.linalg.norm(p - foot, axis=-1)  # (Mb, Ma, S-1)
    inside = (t >= 0) & (t <= 1)
    # interior joints: a point past one piece's end and before the next's start is nearest the joint
    dseg = np.where(inside, dist, np.inf)
    if samples > 2:
        joints = np.linalg.norm(p[:, :, 0, :][:, :, None, :] - poly[None, :, 1:-1, :], axis=-1)  # (Mb, Ma, S-2)
        near_joint = (t[..., :-1] > 1) & (t[..., 1:] < 0)
        dseg = np.minimum(dseg, np.concatenate([np.where(near_joint, joints, np.inf),
                                                np.full(dseg.shape[:2] + (1,), np.inf)], axis=-1))
    out = np.where(np.isfinite(dseg), dseg, np.inf).min(axis=-1)  # NaN (a point behind camera b) as inf
    bad = ~np.isfinite(poly).all(axis=(1, 2))  # the segment reaches behind camera b
    out[:, bad] = np.inf
    return out


def consecutive_pairs(dets: Sequence[FrameDetections]) -> list[tuple[int, int]]:
    """Indices (k, k') of consecutive frames of one sequence, in frame order."""
    by: dict[int, list[int]] = {}
    for k, d in enumerate(dets):
        by.setdefault(d.sequence, []).append(k)
    out = []
    for ks in by.values():
        ks = sorted(ks, key=lambda k: dets[k].frame)
        out += list(zip(ks[:-1], ks[1:]))
    return out


def range_from_lidar(poses: Sequence[Pose], intr: Intrinsics, fruit_xyz: npt.ArrayLike,
                     margin_m: float = 0.3) -> tuple[float, float] | None:
    """(near, far): the 2nd and 98th percentiles of the distances from the cameras to the LiDAR fruit they
    see, ``margin_m`` wider each side; None without fruit in view."""
    xyz = np.asarray(fruit_xyz, np.float64).reshape(-1, 3)
    dist = []
    for pose in poses:
        c = pose.to_camera(xyz)
        u, v = intr.project_camera(c)
        ok = np.isfinite(u) & np.isfinite(v)
        ok[ok] = intr.inside(u[ok], v[ok])
        dist.append(np.linalg.norm(c[ok], axis=1))
    d = np.concatenate(dist) if dist else np.zeros(0)
    if d.size < 2:
        return None
    return max(0.05, float(np.percentile(d, 2)) - margin_m), float(np.percentile(d, 98)) + margin_m


def ray_clip(params: TrackingParams, poses: Sequence[Pose], intr: Intrinsics,
          fruit_xyz: npt.ArrayLike | None) -> tuple[float, float]:
    near, far = params.near_m, params.far_m
    if near is None or far is None:
        got = range_from_lidar(poses, intr, fruit_xyz) if fruit_xyz is not None else None
        near = near if near is not None else (got[0] if got else 1.0)
        far = far if far is not None else (got[1] if got else 4.0)
    return float(near), float(far)


def _ray_range(o1: np.ndarray, d1: np.ndarray, o2: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Distance along rays 2 (origins o2, unit directions d2, (K, 3)) to their closest points to rays 1; NaN
    for rays closer to parallel than 0.5°."""
    w = o1 - o2
    b = np.einsum("nk,nk->n", d1, d2)
    dd, e = np.einsum("nk,nk->n", d1, w), np.einsum("nk,nk->n", d2, w)
    den = 1.0 - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (e - b * dd) / den
    return np.where(den > np.sin(np.deg2rad(0.5)) ** 2, t, np.nan)


def associate(dets: Sequence[FrameDetections], poses: Sequence[Pose], intr: Intrinsics, near_m: float, far_m: float,
              params: TrackingParams = TrackingParams(), *,
              ranges: Sequence[np.ndarray] | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Link the detections of consecutive frames (see the module docstring). Returns, per frame, each
    detection's raw chain id (every detection starts one unless linked to the previous frame) and the cost
    of its link to the previous frame (NaN: none).

    A detection whose range is known (``ranges``, per frame, NaN unknown: from the LiDAR fruit it is; or,
    once linked, from the two rays of its link) has its ray clipped to that range ± ``range_margin_m``
    (within [near_m, far_m]) instead of the whole [near_m, far_m]: the seed's proposal (its Section 4.3)
    of refining the epipolar segments with each fruit's own range, which shortens the segments and so
    the ambiguity among bunched fruit."""
    from scipy.optimize import linear_sum_assignment

    chain = [np.full(len(d.uv), -1, np.int64) for d in dets]
    link = [np.full(len(d.uv), np.nan) for d in dets]
    rng = [np.full(len(d.uv), np.nan) if ranges is None else np.asarray(r, np.float64).copy()
           for d, r in zip(dets, ranges if ranges is not None else [None] * len(dets))]
    margin = params.range_margin_m
    nxt = 0
    pairs = consecutive_pairs(dets)
    starts = set(range(len(dets))) - {b for _, b in pairs}
    for k in sorted(starts):
        chain[k] = np.arange(nxt, nxt + len(dets[k].uv))
        nxt += len(dets[k].uv)
    big = float(np.hypot(intr.width, intr.height)) * 10.0
    for a, b in pairs:
        cb = chain[b]
        if len(dets[a].uv) and len(dets[b].uv):
            known = np.isfinite(rng[a]) & (margin > 0)
            lo = np.where(known, np.clip(rng[a] - margin, near_m, far_m), near_m)
            hi = np.where(known, np.clip(rng[a] + margin, near_m, far_m), far_m)
            hi = np.maximum(hi, lo + 1e-3)
            c = epipolar_cost(dets[a].uv, poses[a], dets[b].uv, poses[b], intr, lo, hi,
                              samples=params.segment_samples)
            ok = c <= params.max_distance_px
            rows, cols = linear_sum_assignment(np.where(ok, c, big))
            sel = ok[rows, cols]
            rows, cols = rows[sel], cols[sel]
            cb[rows] = chain[a][cols]
            link[b][rows] = c[rows, cols]
            if rows.size and margin > 0:  # the link's own range, for detections the LiDAR did not range
                ra, rb = _world_rays(poses[a], intr, dets[a].uv[cols]), _world_rays(poses[b], intr, dets[b].uv[rows])
                oa = np.broadcast_to(np.asarray(poses[a].centre, np.float64), ra.shape)
                ob = np.broadcast_to(np.asarray(poses[b].centre, np.float64), rb.shape)
                t = _ray_range(oa, ra, ob, rb)
                fill = ~np.isfinite(rng[b][rows]) & np.isfinite(t) & (t > 0)
                rng[b][rows[fill]] = t[fill]
        new = cb < 0
        cb[new] = np.arange(nxt, nxt + int(new.sum()))
        nxt += int(new.sum())
    return chain, link


def triangulate(origins: npt.ArrayLike, directions: npt.ArrayLike, *, min_angle_deg: float = 0.5) -> np.ndarray:
    """The mean of the midpoints of the shortest segments between every pair of rays (origins and unit
    directions, (V, 3)); NaN when every pair is closer to parallel than ``min_angle_deg``."""
    o = np.asarray(origins, np.float64).reshape(-1, 3)
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    i, j = np.triu_indices(o.shape[0], 1)
    if not i.size:
        return np.full(3, np.nan)
    d1, d2, w = d[i], d[j], o[i] - o[j]
    b = np.einsum("nk,nk->n", d1, d2)
    dd, e = np.einsum("nk,nk->n", d1, w), np.einsum("nk,nk->n", d2, w)
    den = 1.0 - b * b  # unit directions: a = c = 1
    ok = den > np.sin(np.deg2rad(min_angle_deg)) ** 2
    if not ok.any():
        return np.full(3, np.nan)
    s = (b * e - dd)[ok] / den[ok]
    t = (e - b * dd)[ok] / den[ok]
    mid = 0.5 * ((o[i][ok] + s[:, None] * d1[ok]) + (o[j][ok] + t[:, None] * d2[ok]))
    return mid.mean(axis=0)


def track(dets: Sequence[FrameDetections], poses: Sequence[Pose], intr: Intrinsics,
          params: TrackingParams = TrackingParams(), *, fruit_xyz: npt.ArrayLike | None = None,
          matches: Sequence[np.ndarray] | None = None) -> Tracks:
    """Tracks of the detections (association, chains of ``min_views`` or more, triangulation). With LiDAR
    fruit, ``matches`` (:func:`lidar_matches` of the same detections and poses; computed when not given)
    range the detections they match."""
    near, far = ray_clip(params, poses, intr, fruit_xyz)
    ranges = None
    if fruit_xyz is not None and params.range_margin_m > 0:
        xyz = np.asarray(fruit_xyz, np.float64).reshape(-1, 3)
        m = matches if matches is not None else lidar_matches(dets, poses, intr, xyz, max_px=params.lidar_match_px)
        ranges = [np.where(mk >= 0, np.linalg.norm(xyz[np.maximum(mk, 0)] - np.asarray(pose.centre), axis=1), np.nan)
                  if mk.size else np.zeros(0) for mk, pose in zip(m, poses)]
    chain, link = associate(dets, poses, intr, near, far, params, ranges=ranges)
    allc = np.concatenate(chain) if chain else np.zeros(0, np.int64)
    counts = np.bincount(allc, minlength=int(allc.max(initial=-1)) + 1)
    keep = np.flatnonzero(counts >= params.min_views)
    remap = np.full(counts.size, -1, np.int64)
    remap[keep] = np.arange(keep.size)
    det_track = [remap[c] if c.size else c for c in chain]
    n = keep.size
    origins: list[list[np.ndarray]] = [[] for _ in range(n)]
    dirs: list[list[np.ndarray]] = [[] for _ in range(n)]
    seq = np.full(n, -1, np.int64)
    first = np.full(n, np.iinfo(np.int64).max, np.int64)
    last = np.full(n, -1, np.int64)
    for k, (d, tr) in enumerate(zip(dets, det_track)):
        if not tr.size:
            continue
        rays = _world_rays(poses[k], intr, d.uv)
        for j in np.flatnonzero(tr >= 0):
            t = tr[j]
            origins[t].append(np.asarray(poses[k].centre, np.float64))
            dirs[t].append(rays[j])
            seq[t] = d.sequence
            first[t] = min(first[t], d.frame)
            last[t] = max(last[t], d.frame)
    xyz = np.array([triangulate(np.array(o), np.array(r)) for o, r in zip(origins, dirs)]).reshape(-1, 3)
    tr_all = np.concatenate(det_track) if det_track else np.zeros(0, np.int64)
    lk_all = np.concatenate(link) if link else np.zeros(0)
    linked = (tr_all >= 0) & np.isfinite(lk_all)
    sums = np.bincount(tr_all[linked], weights=lk_all[linked], minlength=n)
    nums = np.bincount(tr_all[linked], minlength=n)
    with np.errstate(invalid="ignore"):
        mean_cost = sums / nums
    return Tracks(det_track, seq, counts[keep].astype(np.int64), xyz, first, last, mean_cost,
                  lk_all[np.isfinite(lk_all)], near, far)


def lidar_distances(d: FrameDetections, pose: Pose, intr: Intrinsics, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, F) pixel distances from the detections to the projected LiDAR centres in view, and those fruit."""
    c = pose.to_camera(xyz)
    front = np.flatnonzero(c[:, 2] > 0.05)
    u, v = intr.project_camera(c[front])
    ins = intr.inside(u, v)
    cand = front[ins]
    return np.hypot(d.uv[:, 0, None] - u[ins][None, :], d.uv[:, 1, None] - v[ins][None, :]), cand


def lidar_matches(dets: Sequence[FrameDetections], poses: Sequence[Pose], intr: Intrinsics, fruit_xyz: npt.ArrayLike,
                  *, max_px: float = 20.0) -> list[np.ndarray]:
    """Per frame, the LiDAR fruit (index into ``fruit_xyz``) each detection is, by Hungarian assignment on the
    distance to the projected centres, matches farther than ``max_px`` refused (-1)."""
    from scipy.optimize import linear_sum_assignment

    xyz = np.asarray(fruit_xyz, np.float64).reshape(-1, 3)
    out = []
    for d, pose in zip(dets, poses):
        m = np.full(len(d.uv), -1, np.int64)
        if len(d.uv) and xyz.size:
            dist, cand = lidar_distances(d, pose, intr, xyz)
            if cand.size:
                ok = dist <= max_px
                rows, cols = linear_sum_assignment(np.where(ok, dist, 1e9))
                for i, j in zip(rows, cols):
                    if ok[i, j]:
                        m[i] = cand[j]
        out.append(m)
    return out
