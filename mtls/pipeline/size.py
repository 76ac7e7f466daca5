"""``size_files``: LiDAR detections + camera folders -> ``sizes.csv`` (one row per LiDAR fruit), as ``mtls size``
runs it; a provenance record beside it (``sizes.json``). The two are one set (:func:`mtls.io.atomic.output_set`):
they appear together, the record last, or an interrupted run leaves the earlier pair."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mtls.errors import DataFormatError, InputError
from mtls.io.atomic import output_set
from mtls.pipeline.camera_inputs import detection_files
from mtls.provenance import provenance
from mtls.sizing.size import SizingParams, size_from_masks

__all__ = ["size_files", "SIZE_COLUMNS", "detection_files"]

#: sizes.csv's columns: one diameter column per method, NaN where a method gave none
SIZE_COLUMNS = ("id", "x_m", "y_m", "z_m", "diameter_mask_m", "diameter_chromaticity_m", "diameter_scanline_m",
                "diameter_sphere_m", "n_frames", "visibility", "depth_m")


def size_files(detections: list[str | os.PathLike[str]], frames: list[str | os.PathLike[str]],
               gnss: list[str | os.PathLike[str]], out: str | os.PathLike[str], *,
               cameras: list[str | os.PathLike[str]] | None = None, masks: list[str | os.PathLike[str]] | None = None,
               params: SizingParams = SizingParams(), gnss_crs: Any = None,
               clouds: list[str | os.PathLike[str]] | None = None,
               scanline_correction: float = 1.0, segment: str | None = None,
               calibration_frame: int | None = None,
               time_offset_s: float | None = None,
               progress: Callable[[str], None] | None = None) -> tuple[Path, dict[str, Any]]:
    """Size every LiDAR fruit from the masks of one or more camera folders (a side each, with its GNSS log).

    ``cameras`` default to ``<frames>/camera.toml``, ``masks`` to the frames' folders. ``clouds``: the
    labelled clouds of the detections (``mtls detect``'s ``*.labels.las``, one per detections file, in
    order) for the scan-line diameter (:mod:`mtls.sizing.scanline`, times ``scanline_correction``).
    ``segment="chromaticity"`` adds the diameters from :mod:`mtls.sizing.chromaticity`'s masks, its
    thresholds calibrated on frame ``calibration_frame`` (default the middle one) of the first folder
    against that frame's masks.
    ``time_offset_s`` replaces the camera files' ``[mount] time_offset_s`` (as ``mtls count-views`` estimates it).
    ``progress`` is called with each stage (the folders read, the fruit sized in how many frames, the
    chromaticity and scan-line diameters, the CSV written).
    Returns the CSV's path and a summary (fruit, sized fruit, frames, matches).
    """
    from mtls.pipeline.camera_inputs import lidar_fruit, load_camera_folders

    say = progress or (lambda stage: None)
    say(f"reading {len(frames)} camera folder(s)")
    folders_ = load_camera_folders(frames, gnss, cameras=cameras, masks=masks, gnss_crs=gnss_crs,
                                   progress=lambda stage: say(f"reading {stage}"))
    cameras = [f.camera_file for f in folders_]
    det_paths, tables, cols = lidar_fruit(detections)
    xyz = np.column_stack([cols["x_m"], cols["y_m"], cols["z_m"]]) if cols else np.zeros((0, 3))
    sphere_d = cols.get("sphere_diameter_m", np.full(xyz.shape[0], np.nan))
    centre = xyz  # the cluster's centroid: on the near cap, 1-2 cm short of the centre (0.5 mm of diameter at 2.4 m)
    all_frames, all_poses, folders = [], [], []
    for f in folders_:
        poses = f.poses(time_offset_s)
        all_frames += f.frames
        all_poses += poses
        folders.append((f.frames_dir, f.times, f.intr, f.frames, poses))
    intr0 = folders_[0].intr
    res = size_from_masks(centre, all_frames, all_poses, intr0, params,
                          progress=lambda stage: say(f"sizing {xyz.shape[0]:,} fruit: {stage}"))
    chroma = np.full(xyz.shape[0], np.nan)
    calibration = None
    if segment == "chromaticity":
        say("chromaticity masks")
        chroma, calibration = _chromaticity_column(centre, folders, params, calibration_frame, say)
    elif segment is not None:
        raise InputError(f"segment must be 'chromaticity' or none; got {segment!r}")
    scan = np.full(xyz.shape[0], np.nan)
    if clouds:
        say(f"scan-line diameters from {len(clouds)} cloud(s)")
        scan = _scanline_column(det_paths, tables, clouds) * scanline_correction
    out_path = Path(out)
    say(f"writing {out_path.name}")
    ids = cols.get("id", np.arange(xyz.shape[0]))
    lines = [",".join(SIZE_COLUMNS)]
    for k in range(xyz.shape[0]):
        vals = [int(ids[k]), *xyz[k].tolist(), res.diameter_m[k], float(chroma[k]), float(scan[k]),
                float(sphere_d[k]), int(res.n_frames[k]), res.visibility[k], res.depth_m[k]]
        lines.append(",".join(str(v) if isinstance(v, int) else repr(float(v)) for v in vals))
    inputs: dict[str, str | os.PathLike[str]] = {f"detections_{k}": p for k, p in enumerate(det_paths, 1)}
    inputs.update({f"camera_{k}": p for k, p in enumerate(cameras, 1)})
    inputs.update({f"gnss_{k}": f.gnss_file for k, f in enumerate(folders_, 1)})
    inputs.update({f"cloud_{k}": p for k, p in enumerate(clouds or [], 1)})
    import dataclasses

    summary = {"fruit": int(xyz.shape[0]), "sized": int(np.isfinite(res.diameter_m).sum()),
               "sized_scanline": int(np.isfinite(scan).sum()), "sized_chromaticity": int(np.isfinite(chroma).sum()),
               "chromaticity_calibration": calibration,
               "frames": len(all_frames), "sized_views": len(res.per_frame),
               "median_views_per_sized_fruit": float(np.median(res.n_frames[res.n_frames > 0]))
               if (res.n_frames > 0).any() else 0.0}
    record = provenance(inputs=inputs, params=dict(dataclasses.asdict(params), scanline_correction=scanline_correction,
                                                   time_offset_s=time_offset_s),
                        command="size", summary=summary,
                        masks={f"masks_{k}": f.masks_digest() for k, f in enumerate(folders_, 1)},
                        outputs={"csv": out_path.name})
    record_name = out_path.with_suffix(".json").name
    with output_set(out_path.parent, record_name, members=[out_path.name]) as staged:  # together, the record last
        staged.path(out_path.name).write_text("\n".join(lines) + "\n")
        staged.path(record_name).write_text(json.dumps(record, indent=2, default=str) + "\n")
    return out_path, summary


def _scanline_column(det_paths: list[Path], tables: list[dict[str, np.ndarray]],
                     clouds: list[str | os.PathLike[str]]) -> np.ndarray:
    """The scan-line diameter of every detection row, from each detections file's labelled cloud."""
    from mtls.io.labels import labelled_cloud
    from mtls.sizing.scanline import scanline_diameters

    if len(clouds) != len(det_paths):
        raise InputError(f"{len(det_paths)} detections file(s) but {len(clouds)} labelled cloud(s): give the "
                         "*.labels.las of each, in order")
    out = []
    for _det_path, table, cloud_path in zip(det_paths, tables, clouds):
        # a fruit's scan lines run on through the returns beside it (the azimuth step, where a surface ends): every
        # point of the cloud, a candidates labels file's source too
        pc = labelled_cloud(cloud_path, whole=True)
        missing = [c for c in ("detection_id", "laser_id", "frame", "azimuth_deg", "range_m") if c not in pc]
        if missing:
            raise DataFormatError(f"the labelled cloud has no {missing} (mtls detect's *.labels.las of a cloud from "
                                  "mtls georef keeps them)", path=cloud_path)
        side = pc["point_source_id"] if "point_source_id" in pc else None
        got = scanline_diameters(pc.xyz, pc["detection_id"], pc["laser_id"], pc["frame"], pc["azimuth_deg"],
                                 pc["range_m"], side=side)
        out.append(np.array([got.get(int(i), (np.nan, 0))[0] for i in table["id"]]))
    return np.concatenate(out) if out else np.zeros(0)


def _chromaticity_column(centre: np.ndarray, folders: list, params: SizingParams, calibration_frame: int | None,
                         say: Callable[[str], None]) -> tuple[np.ndarray, dict[str, Any]]:
    """Diameters from chromaticity masks, and the calibration (frame, thresholds, pixel F1)."""
    from mtls.io.image import read_image
    from mtls.pipeline.frames import chromaticity_frames, frame_images
    from mtls.sizing.chromaticity import calibrate_thresholds

    fdir, _, _, frames, _ = folders[0]
    k = len(frames) // 2 if calibration_frame is None else int(calibration_frame)
    if not 0 <= k < len(frames) or frames[k].modal is None:
        raise InputError(f"calibration frame {k}: the first camera folder has {len(frames)} frames with masks")
    png = frame_images(fdir, len(frames))[k]
    lab = frames[k].modal
    fruit = lab > (0 if (lab >= 0).all() else -1)
    t1, t2, f1 = calibrate_thresholds(read_image(png, rgb=True), fruit)
    seg_frames, seg_poses = [], []
    for n, (fdir, times, intr, _, poses) in enumerate(folders, 1):
        def told(stage: str, n: int = n) -> None:
            say(f"folder {n} / {len(folders)}: {stage}")

        seg_frames += chromaticity_frames(fdir, times, intr, (t1, t2), progress=told)
        seg_poses += poses
    res = size_from_masks(centre, seg_frames, seg_poses, folders[0][2], params,
                          progress=lambda stage: say(f"sizing from chromaticity masks: {stage}"))
    d = res.diameter_m.copy()
    # segmentation failures (a round piece of a hidden fruit, two fruit taken as one) give sizes far from the
    # row's: beyond 3 scaled MADs of the median they are dropped (NaN) and counted
    ok = np.isfinite(d)
    dropped = 0
    if ok.sum() >= 5:
        med = float(np.median(d[ok]))
        mad = 1.4826 * float(np.median(np.abs(d[ok] - med)))
        far = ok & (np.abs(d - med) > 3 * max(mad, 1e-4))
        dropped = int(far.sum())
        d[far] = np.nan
    return d, {"frame": png.name, "t1": t1, "t2": t2, "pixel_f1": round(f1, 4), "outliers_dropped": dropped}
