"""``count_views_files``: camera folders (+ LiDAR detections, + trees) -> ``tracks.csv``, per-tree counts and a
provenance record, as ``mtls count-views`` runs it.

1. Each folder's detections come from its masks (:func:`mtls.sizing.multiview.detections_from_masks`) or from
   a boxes CSV (``frame,x_min,y_min,x_max,y_max``: the boxes' centres and areas).
2. The time offset (camera clock minus GNSS clock) is the camera file's, a number given, or ``"estimate"``:
   minimised over ``offset_bounds_s`` with the LiDAR association error when LiDAR detections are given,
   the seed's epipolar error otherwise (``offset_error`` chooses; :mod:`mtls.sizing.multiview`); the LiDAR
   error counts the detections in the middle ``offset_central`` share of the image's width
   (:func:`~mtls.sizing.offset.lidar_error` says why).
3. Tracks per folder (epipolar segments, Hungarian, ``min_views``), triangulated.
4. With LiDAR detections, every detection is matched to a projected LiDAR fruit (Hungarian, ``lidar_match_px``)
   and a track is that fruit when most of its matched views agree (at least two, or all when it has fewer
   matched views than two). Counts: **LiDAR** = the detections; **camera** = the tracks, those of different
   folders merged when their triangulated positions lie within ``merge_m`` (closest pairs first);
   **fused** = the LiDAR fruit, those the camera sees as one fruit merged (closer than one fruit diameter,
   ``fruit_diameter_m``, and projecting into the same visible mask in two or more frames:
   :func:`~mtls.sizing.viewcounts.lidar_groups`, which undoes the LiDAR clustering's over-splitting), plus the
   tracks that are no LiDAR fruit, merged across folders the same way as the camera's (a fruit both see counts
   once).
5. Per tree (``trees``: a CSV of trunks ``x_m, y_m``, or the trees found in ``cloud``): a LiDAR fruit's tree
   is the tree of its centre; with ``cloud``, a camera track's is the tree its detections land on in the
   cloud's tree masks projected into its frames (the mango seed's way,
   :func:`~mtls.sizing.viewcounts.track_trees_from_masks`), otherwise the tree of its triangulated position;
   counted for the three systems.

``tracks.csv``: ``track_id, sequence, n_views, x_m, y_m, z_m, first_frame, last_frame, mean_cost_px, lidar_id,
fruit_id`` (the fused fruit it counts as), ``tree_id``; ``<stem>.tree_counts.csv``: ``tree_id, x_m, y_m,
lidar, camera, fused``; ``<stem>.json``: provenance, the offset with its error curve, the totals.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mtls.errors import DataFormatError, InputError
from mtls.io.atomic import atomic_path
from mtls.provenance import provenance
from mtls.sizing.multiview import FrameDetections, TrackingParams
from mtls.sizing.viewcounts import fuse_counts, lidar_groups, merge_across, track_lidar_ids, track_trees_from_masks

__all__ = ["count_views_files", "TRACK_COLUMNS", "read_image_boxes_csv", "merge_across", "fuse_counts", "lidar_groups"]

log = logging.getLogger(__name__)

TRACK_COLUMNS = ("track_id", "sequence", "n_views", "x_m", "y_m", "z_m", "first_frame", "last_frame", "mean_cost_px",
                 "lidar_id", "fruit_id", "tree_id")


def read_image_boxes_csv(path: str | os.PathLike[str], n_frames: int, sequence: int,
                         times: list[float]) -> list[FrameDetections]:
    """Detections from boxes: a CSV with columns ``frame`` (the frame's index in its folder), ``x_min, y_min,
    x_max, y_max`` (pixels); the centre of each box is the detection, its area the box's.

    Raises
    ------
    DataFormatError
        Naming the file and line: a missing column, a frame out of range, a box with x_max < x_min.
    """
    from mtls.io.detections import read_table_csv

    cols = read_table_csv(path, ("frame", "x_min", "y_min", "x_max", "y_max"))
    fr = cols["frame"]
    bad = np.flatnonzero((fr != np.round(fr)) | (fr < 0) | (fr >= n_frames))
    if bad.size:
        raise DataFormatError(f"frame {fr[bad[0]]!r} is not a frame index 0..{n_frames - 1}", path=path,
                              line=int(bad[0]) + 2)
    inv = np.flatnonzero((cols["x_max"] < cols["x_min"]) | (cols["y_max"] < cols["y_min"]))
    if inv.size:
        raise DataFormatError("a box with x_max < x_min or y_max < y_min", path=path, line=int(inv[0]) + 2)
    out = []
    for k in range(n_frames):
        m = fr == k
        uv = np.column_stack([(cols["x_min"][m] + cols["x_max"][m]) / 2, (cols["y_min"][m] + cols["y_max"][m]) / 2])
        area = (cols["x_max"][m] - cols["x_min"][m]) * (cols["y_max"][m] - cols["y_min"][m])
        out.append(FrameDetections(sequence, k, float(times[k]), uv, area, np.flatnonzero(m)))
    return out


def _tree_assigner(trees_csv: str | os.PathLike[str] | None, cloud: str | os.PathLike[str] | None):
    """A function xyz -> tree id, the trunks (x, y) and the cloud's points (or None), from a trunks CSV (with
    the cloud for the canopy boundaries when given) or the trees found in the cloud; Nones without either."""
    from mtls.orchard.trees import assign_trees, find_trees, row_from_points, trees_from_positions

    if trees_csv is None and cloud is None:
        return None, None, None
    pts = None
    if cloud is not None:
        from mtls.io.labels import labelled_cloud

        pts = labelled_cloud(cloud, whole=True).xyz  # the trees are found in every point of the row
    if trees_csv is not None:
        from mtls.io.detections import read_table_csv

        t = read_table_csv(trees_csv, ("x_m", "y_m"))
        trunk = np.column_stack([t["x_m"], t["y_m"]])
        if pts is not None:
            tr = trees_from_positions(pts, trunk)
            return tr.tree_of, tr.trunk_xy, pts
        t3 = np.column_stack([trunk, np.zeros(len(trunk))])
        row = row_from_points(t3)
        s = row.along(t3)
        order = np.argsort(s)
        row = dataclasses.replace(row, tree_positions_m=tuple(float(v) for v in s[order]))
        return (lambda xyz: assign_trees(row, xyz)), trunk[order], None
    assert pts is not None  # neither trees_csv nor a None cloud reach here
    tr = find_trees(pts)
    return tr.tree_of, tr.trunk_xy, pts


def count_views_files(frames: list[str | os.PathLike[str]], gnss: list[str | os.PathLike[str]],
                      out: str | os.PathLike[str], *, cameras: list[str | os.PathLike[str]] | None = None,
                      masks: list[str | os.PathLike[str]] | None = None,
                      boxes: list[str | os.PathLike[str]] | None = None,
                      detections: list[str | os.PathLike[str]] | None = None,
                      params: TrackingParams = TrackingParams(), gnss_crs: Any = None,
                      time_offset: float | str | None = None, offset_error: str = "auto",
                      offset_bounds_s: tuple[float, float] = (-0.3, 0.3), offset_step_s: float = 0.01,
                      offset_central: float = 0.5,
                      trees: str | os.PathLike[str] | None = None,
                      cloud: str | os.PathLike[str] | None = None,
                      progress: Callable[[str], None] | None = None) -> tuple[Path, dict[str, Any]]:
    """Track, triangulate and count the fruit of one or more camera folders (see the module docstring).

    ``progress`` is called with each stage (the folders' detections, the time offset, tracking, grouping).
    Returns the tracks CSV's path and the summary (the offset, tracks, counts and, with trees, per tree).
    """
    from mtls.pipeline.camera_inputs import lidar_fruit, load_camera_folders
    from mtls.sizing.multiview import detections_from_masks, lidar_matches, ray_clip, track
    from mtls.sizing.offset import epipolar_error, estimate_time_offset, lidar_error

    if boxes and masks:
        raise InputError("give --masks or --boxes, not both")
    if boxes and len(boxes) != len(frames):
        raise InputError(f"{len(frames)} camera folder(s) but {len(boxes)} boxes file(s)")
    say = progress or (lambda stage: None)
    say(f"reading {len(frames)} camera folder(s)")
    folders = load_camera_folders(frames, gnss, cameras=cameras, masks=masks, gnss_crs=gnss_crs,
                                  need_masks=not boxes, progress=lambda stage: say(f"reading {stage}"))
    intr = folders[0].intr
    dets: list[FrameDetections] = []
    seq_of: list[int] = []
    for s, f in enumerate(folders):
        say(f"detections: {s} / {len(folders)} folders ({len(f.times):,} frames in this one)")
        if boxes:
            got = read_image_boxes_csv(boxes[s], len(f.times), s, f.times)
        else:
            got = detections_from_masks(f.frames, s, min_area_px=params.min_area_px)
        dets += got
        seq_of += [s] * len(got)
    det_paths, _, cols = lidar_fruit(detections)
    lidar_xyz = np.column_stack([cols["x_m"], cols["y_m"], cols["z_m"]]) if cols else np.zeros((0, 3))

    def poses_for(offset: float | None) -> list:
        out_p: list = []
        for f in folders:
            out_p += f.poses(offset)
        return out_p

    configured = [f.mount.time_offset_s for f in folders]
    curve = None
    offset: float | None
    if isinstance(time_offset, str):
        if time_offset != "estimate":
            raise InputError(f"time offset must be a number of seconds or 'estimate'; got {time_offset!r}")
        kind = offset_error if offset_error != "auto" else ("lidar" if lidar_xyz.size else "epipolar")
        if kind == "lidar" and not lidar_xyz.size:
            raise InputError("the LiDAR association error needs --detections")
        if kind not in ("lidar", "epipolar"):
            raise InputError(f"offset error must be 'lidar', 'epipolar' or 'auto'; got {offset_error!r}")
        if kind == "lidar":
            def err(t: float) -> float:
                return lidar_error(dets, poses_for(t), intr, lidar_xyz, max_distance_px=params.max_distance_px,
                                   central=offset_central)
        else:
            near, far = ray_clip(params, poses_for(None), intr, lidar_xyz if lidar_xyz.size else None)

            def err(t: float) -> float:
                return epipolar_error(dets, poses_for(t), intr, near, far, max_distance_px=params.max_distance_px,
                                      samples=params.segment_samples)
        offset, grid, errs = estimate_time_offset(
            err, bounds_s=offset_bounds_s, step_s=offset_step_s,
            progress=lambda stage: say(f"time offset: {kind} error over {len(dets):,} frames: {stage}"))
        curve = {"error": kind, "offset_s": grid.round(6).tolist(), "mean_error_px": errs.round(4).tolist(),
                 "at_zero_px": float(err(0.0)), "at_estimate_px": float(err(offset))}
        log.info("time offset %.4f s (mean %s association error %.2f px; %.2f px at 0)", offset, kind,
                 curve["at_estimate_px"], curve["at_zero_px"])
    else:
        offset = None if time_offset is None else float(time_offset)
    poses = poses_for(offset)
    say(f"tracking {sum(len(d.uv) for d in dets):,} detections in {len(dets):,} frames")
    if lidar_xyz.size:
        matches = lidar_matches(dets, poses, intr, lidar_xyz, max_px=params.lidar_match_px)
        tracks = track(dets, poses, intr, params, fruit_xyz=lidar_xyz, matches=matches)
        track_lidar = track_lidar_ids(tracks, matches)
    else:
        tracks = track(dets, poses, intr, params)
        track_lidar = np.full(tracks.n_tracks, -1, np.int64)
    groups = None
    if lidar_xyz.shape[0] > 1 and not boxes:
        all_frames = [fm for f in folders for fm in f.frames]
        say(f"grouping {lidar_xyz.shape[0]:,} LiDAR fruit in {len(all_frames):,} frames")
        groups = lidar_groups(all_frames, poses, intr, lidar_xyz, diameter_m=params.fruit_diameter_m,
                              min_area_px=params.min_area_px)
    camera_group, fused, fused_xyz, groups = fuse_counts(tracks, track_lidar, lidar_xyz, params.merge_m, groups)
    n_lidar = lidar_xyz.shape[0]
    n_groups = int(groups.max()) + 1 if n_lidar else 0
    summary: dict[str, Any] = {
        "frames": len(dets), "detections": int(sum(len(d.uv) for d in dets)), "tracks": tracks.n_tracks,
        "rays_near_m": tracks.near_m, "rays_far_m": tracks.far_m,
        "time_offset_s": offset if offset is not None else (configured[0] if len(set(configured)) == 1 else configured),
        "time_offset_source": "estimate" if curve else ("given" if offset is not None else "camera file"),
        "lidar": int(n_lidar), "camera": int(np.unique(camera_group).size) if tracks.n_tracks else 0,
        "fused": int(n_groups + np.unique(fused[fused >= n_groups]).size),
        "lidar_fruit_merged": int(n_lidar - n_groups),
        "tracks_on_lidar_fruit": int((track_lidar >= 0).sum()),
        "lidar_fruit_seen_by_camera": int(np.unique(track_lidar[track_lidar >= 0]).size),
        "mean_link_cost_px": float(tracks.link_costs_px.mean()) if tracks.link_costs_px.size else float("nan"),
    }
    if curve:
        summary["time_offset_curve"] = curve
    tree_of, trunk_xy, cloud_xyz = _tree_assigner(trees, cloud)
    track_tree = np.full(tracks.n_tracks, -1, np.int64)
    out_path = Path(out)
    trees_path = out_path.with_name(out_path.stem + ".tree_counts.csv")
    if tree_of is not None:
        fruit_tree = tree_of(fused_xyz) if fused_xyz.size else np.zeros(0, np.int64)
        ok = np.isfinite(tracks.xyz).all(axis=1)
        track_tree[ok] = tree_of(tracks.xyz[ok]) if ok.any() else track_tree[ok]
        if cloud_xyz is not None and tracks.n_tracks:  # camera tracks through the tree masks in their images
            masked = track_trees_from_masks(tracks, dets, poses, intr, cloud_xyz, tree_of)
            track_tree = np.where(masked >= 0, masked, track_tree)
            alone = track_lidar < 0
            for f in np.unique(fused[alone]):  # a camera-only fruit: its tracks' most frequent tree
                v = track_tree[alone & (fused == f)]
                v = v[v >= 0]
                if v.size:
                    ids, n = np.unique(v, return_counts=True)
                    fruit_tree[f] = ids[int(np.argmax(n))]
        summary["trees_by"] = "tree masks in the images" if cloud_xyz is not None else "positions"
        n_trees = len(trunk_xy)
        lidar_t = tree_of(lidar_xyz) if n_lidar else np.zeros(0, np.int64)
        lidar_count = np.bincount(lidar_t[lidar_t >= 0], minlength=n_trees)[:n_trees]
        # camera: a group's tree is the tree of its first track's position
        cam_tree = np.full(int(camera_group.max(initial=-1)) + 1, -1, np.int64)
        for t in range(tracks.n_tracks)[::-1]:
            cam_tree[camera_group[t]] = track_tree[t]
        camera_count = np.bincount(cam_tree[cam_tree >= 0], minlength=n_trees)[:n_trees]
        seen = np.unique(fused)
        fused_kept = np.concatenate([np.arange(n_groups), seen[seen >= n_groups]]).astype(np.int64)
        ft = fruit_tree[fused_kept]
        fused_count = np.bincount(ft[ft >= 0], minlength=n_trees)[:n_trees]
        summary["per_tree"] = {"lidar": lidar_count.tolist(), "camera": camera_count.tolist(),
                               "fused": fused_count.tolist()}
        with atomic_path(trees_path) as tmp:
            lines = ["tree_id,x_m,y_m,lidar,camera,fused"]
            lines += [f"{k},{float(trunk_xy[k][0])!r},{float(trunk_xy[k][1])!r},{int(lidar_count[k])},"
                      f"{int(camera_count[k])},{int(fused_count[k])}" for k in range(n_trees)]
            tmp.write_text("\n".join(lines) + "\n")
    with atomic_path(out_path) as tmp:
        lines = [",".join(TRACK_COLUMNS)]
        for t in range(tracks.n_tracks):
            vals = [t, int(tracks.track_sequence[t]), int(tracks.n_views[t]), *map(float, tracks.xyz[t]),
                    int(tracks.first_frame[t]), int(tracks.last_frame[t]), float(tracks.mean_cost_px[t]),
                    int(track_lidar[t]), int(fused[t]), int(track_tree[t])]
            lines.append(",".join(str(v) if isinstance(v, int) else repr(v) for v in vals))
        tmp.write_text("\n".join(lines) + "\n")
    inputs: dict[str, str | os.PathLike[str]] = {f"camera_{k}": f.camera_file for k, f in enumerate(folders, 1)}
    inputs.update({f"gnss_{k}": f.gnss_file for k, f in enumerate(folders, 1)})
    inputs.update({f"detections_{k}": p for k, p in enumerate(det_paths, 1)})
    inputs.update({f"boxes_{k}": p for k, p in enumerate(boxes or [], 1)})
    if trees is not None:
        inputs["trees"] = trees
    if cloud is not None:
        inputs["cloud"] = cloud
    masks_record = {f"masks_{k}": f.masks_digest() for k, f in enumerate(folders, 1)} if not boxes else {}
    record = provenance(inputs=inputs, command="count-views", summary=summary, masks=masks_record,
                        params=dict(dataclasses.asdict(params), time_offset=time_offset, offset_error=offset_error,
                                    offset_bounds_s=list(offset_bounds_s), offset_step_s=offset_step_s,
                                    offset_central=offset_central),
                        outputs={"csv": out_path.name, **({"trees": trees_path.name} if tree_of else {})})
    with atomic_path(out_path.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps(record, indent=2, default=str) + "\n")
    return out_path, summary
