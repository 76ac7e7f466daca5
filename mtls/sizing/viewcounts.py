"""Counting fruit across camera views and the LiDAR: merging tracks into fruit, the LiDAR fruit the camera sees as
one, the fused count, and each track's tree through the cloud's tree masks (``mtls count-views``'s algorithms;
:mod:`mtls.pipeline.count_views` runs them on files)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from mtls.sizing.camera import label_image, labels_at
from mtls.sizing.multiview import FrameDetections, Tracks

__all__ = ["merge_across", "track_lidar_ids", "lidar_groups", "fuse_counts", "track_trees_from_masks"]


def merge_across(xyz: np.ndarray, sequence: np.ndarray, radius_m: float,
                 frames: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """A group id for each position: positions within ``radius_m`` join, closest pairs first. Without
    ``frames`` a group holds at most one position per sequence (a fruit tracked once per side); with
    ``frames`` (each track's first and last frame) tracks of one sequence may join too when their frames do
    not overlap (a fruit lost behind a leaf and tracked again: the seed's re-identification in 3D)."""
    from scipy.spatial import cKDTree

    n = xyz.shape[0]
    group = np.arange(n)
    if frames is None:
        members: dict[int, set] = {k: {int(sequence[k])} for k in range(n)}
    else:  # a member is (sequence, frame): a group holds each frame of each sequence once
        first, last = frames
        members = {k: {(int(sequence[k]), f) for f in range(int(first[k]), int(last[k]) + 1)} for k in range(n)}
    ok = np.isfinite(xyz).all(axis=1)
    idx = np.flatnonzero(ok)
    if idx.size < 2 or radius_m <= 0:
        return group
    pairs = cKDTree(xyz[idx]).query_pairs(radius_m, output_type="ndarray")
    if not len(pairs):
        return group
    a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
    d = np.linalg.norm(xyz[a] - xyz[b], axis=1)
    for k in np.lexsort((b, a, d)):
        ga, gb = group[a[k]], group[b[k]]
        if ga == gb or members[ga] & members[gb]:
            continue
        keep, drop = min(ga, gb), max(ga, gb)
        group[group == drop] = keep
        members[keep] |= members.pop(drop)
    _, dense = np.unique(group, return_inverse=True)
    return dense


def track_lidar_ids(tracks: Tracks, matches: list[np.ndarray]) -> np.ndarray:
    """The LiDAR fruit of each track: the one most of its matched views are, when they are at least two (or
    every matched view of a track with fewer), -1 otherwise."""
    tr = np.concatenate(tracks.det_track) if tracks.det_track else np.zeros(0, np.int64)
    li = np.concatenate(matches) if matches else np.zeros(0, np.int64)
    out = np.full(tracks.n_tracks, -1, np.int64)
    sel = (tr >= 0) & (li >= 0)
    for t in np.unique(tr[sel]):
        ids, n = np.unique(li[sel & (tr == t)], return_counts=True)
        k = int(np.argmax(n))  # ties: the lowest id
        if n[k] >= 2 or n.sum() == n[k]:
            out[t] = ids[k]
    return out


def lidar_groups(frames: list, poses: list, intr: Any, lidar_xyz: np.ndarray, *, diameter_m: float,
                 min_area_px: int, min_frames: int = 2) -> np.ndarray:
    """One group id per LiDAR fruit: fruit closer than one ``diameter_m`` whose centres project into the same
    visible mask (of ``min_area_px`` or more) in ``min_frames`` or more frames are one fruit the LiDAR's
    clustering split; fruit one behind the other (a mask in front, a fruit hidden behind it) are farther
    apart than a diameter and stay apart. Frames without a modal image (boxes) add nothing."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = lidar_xyz.shape[0]
    if n < 2:
        return np.arange(n)
    counts: dict[tuple[int, int], int] = {}
    for fm, pose in zip(frames, poses):
        if fm.modal is None:
            continue
        modal = np.asarray(fm.modal)
        u, v = intr.project_camera(pose.to_camera(lidar_xyz))
        ok = np.isfinite(u) & np.isfinite(v)
        ok[ok] = intr.inside(u[ok], v[ok])
        idx = np.flatnonzero(ok)
        if idx.size < 2:
            continue
        lab = modal[np.floor(v[idx]).astype(np.int64), np.floor(u[idx]).astype(np.int64)].astype(np.int64)
        none = -1 if (modal < 0).any() else 0
        sel = lab != none
        idx, lab = idx[sel], lab[sel]
        if idx.size < 2:
            continue
        ids, inv, n_lab = np.unique(lab, return_inverse=True, return_counts=True)
        area = np.bincount((modal[modal != none] - none).ravel())  # label + 1 (or label) -> visible pixels
        for g in np.flatnonzero(n_lab >= 2):
            members = idx[inv == g]
            if area[ids[g] - none] < min_area_px:
                continue
            for a_i, a in enumerate(members):
                for b in members[a_i + 1:]:
                    if np.linalg.norm(lidar_xyz[a] - lidar_xyz[b]) < diameter_m:
                        key = (int(min(a, b)), int(max(a, b)))
                        counts[key] = counts.get(key, 0) + 1
    pairs = np.array([k for k, c in counts.items() if c >= min_frames], np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def fuse_counts(tracks: Tracks, track_lidar: np.ndarray, lidar_xyz: np.ndarray, merge_m: float,
                groups: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(camera group per track, fused fruit per track, fused fruit positions, the fused fruit of each LiDAR
    fruit).

    The fused fruit are the LiDAR fruit, one per group of ``groups`` (:func:`lidar_groups`; default each
    fruit its own) at the group's mean centre, then the tracks that are no LiDAR fruit, merged across
    sequences (:func:`merge_across`), at their triangulated positions."""
    n_lidar = lidar_xyz.shape[0]
    groups = np.arange(n_lidar) if groups is None else np.asarray(groups, np.int64)
    n_groups = int(groups.max()) + 1 if n_lidar else 0
    camera = merge_across(tracks.xyz, tracks.track_sequence, merge_m, (tracks.first_frame, tracks.last_frame))
    fused = np.where(track_lidar >= 0, groups[np.maximum(track_lidar, 0)], -1) if n_lidar else \
        np.full(tracks.n_tracks, -1, np.int64)
    alone = np.flatnonzero(track_lidar < 0)
    g = merge_across(tracks.xyz[alone], tracks.track_sequence[alone], merge_m,
                     (tracks.first_frame[alone], tracks.last_frame[alone])) if alone.size else np.zeros(0, np.int64)
    fused[alone] = n_groups + g
    n_alone = int(g.max()) + 1 if g.size else 0
    group_xyz = np.array([lidar_xyz[groups == k].mean(axis=0) for k in range(n_groups)]).reshape(-1, 3)
    pos = np.full((n_alone, 3), np.nan)
    for k in range(n_alone):
        member = tracks.xyz[alone[g == k]]
        good = np.isfinite(member).all(axis=1)
        if good.any():
            pos[k] = member[good].mean(axis=0)
    return camera, fused, np.concatenate([group_xyz, pos]), groups


def track_trees_from_masks(tracks: Tracks, dets: list[FrameDetections], poses: list, intr: Any, pts: np.ndarray,
                           tree_of: Callable[[np.ndarray], np.ndarray], *, max_points: int = 500_000,
                           block_px: int = 4) -> np.ndarray:
    """Each track's tree through the cloud's tree masks projected into its frames (the mango seed's way): the
    tree of the front surface at each of its detections (:func:`mtls.sizing.camera.label_image`), the most
    frequent over its views; -1 where no view lands on a tree."""
    step = max(1, -(-pts.shape[0] // max_points))
    sub = pts[::step]
    tree = tree_of(sub)
    votes: dict[int, list[int]] = {}
    for d, pose, tr in zip(dets, poses, tracks.det_track):
        if not tr.size or not (tr >= 0).any():
            continue
        got = labels_at(label_image(pose, intr, sub, tree, block_px=block_px), d.uv, block_px=block_px)
        for t, g in zip(tr, got):
            if t >= 0 and g >= 0:
                votes.setdefault(int(t), []).append(int(g))
    out = np.full(tracks.n_tracks, -1, np.int64)
    for t, v in votes.items():
        ids, n = np.unique(v, return_counts=True)
        out[t] = ids[int(np.argmax(n))]
    return out
