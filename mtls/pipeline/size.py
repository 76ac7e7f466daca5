"""``size_files``: LiDAR detections + camera folders -> ``sizes.csv`` (one row per LiDAR fruit), as ``mtls size``
runs it; a provenance record beside it (``sizes.json``)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mtls.errors import DataFormatError, InputError
from mtls.io._files import atomic_path
from mtls.provenance import provenance
from mtls.sizing.size import SizingParams, size_from_masks

__all__ = ["size_files", "SIZE_COLUMNS", "detection_files"]

#: sizes.csv's columns: one diameter column per method, NaN where a method gave none
SIZE_COLUMNS = ("id", "x_m", "y_m", "z_m", "diameter_mask_m", "diameter_chromaticity_m", "diameter_scanline_m",
                "diameter_sphere_m", "n_frames", "visibility", "depth_m")


def detection_files(paths: list[str | os.PathLike[str]]) -> list[Path]:
    """Detection CSVs: files as given, folders for their ``*.detections.csv``."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.detections.csv"))
            if not found:
                raise InputError(f"{p}: no *.detections.csv in the folder")
            out += found
        else:
            out.append(p)
    return out


def size_files(detections: list[str | os.PathLike[str]], frames: list[str | os.PathLike[str]],
               gnss: list[str | os.PathLike[str]], out: str | os.PathLike[str], *,
               cameras: list[str | os.PathLike[str]] | None = None, masks: list[str | os.PathLike[str]] | None = None,
               params: SizingParams = SizingParams(), gnss_crs: Any = None,
               clouds: list[str | os.PathLike[str]] | None = None,
               scanline_correction: float = 1.0, segment: str | None = None,
               calibration_frame: int | None = None) -> tuple[Path, dict[str, Any]]:
    """Size every LiDAR fruit from the masks of one or more camera folders (a side each, with its GNSS log).

    ``cameras`` default to ``<frames>/camera.toml``, ``masks`` to the frames' folders. ``clouds``: the
    labelled clouds of the detections (``mtls detect``'s ``*.labels.las``, one per detections file, in
    order) for the scan-line diameter (:mod:`mtls.sizing.scanline`, times ``scanline_correction``).
    ``segment="chromaticity"`` adds the diameters from :mod:`mtls.sizing.chromaticity`'s masks, its
    thresholds calibrated on frame ``calibration_frame`` (default the middle one) of the first folder
    against that frame's masks.
    Returns the CSV's path and a summary (fruit, sized fruit, frames, matches).
    """
    from mtls.georef.trajectory import build_trajectory
    from mtls.io.detections import read_detections_csv
    from mtls.io.gnss import read_gnss
    from mtls.params import load_toml
    from mtls.sizing.camera import load_camera_toml, poses_at
    from mtls.sizing.size import load_frames

    if len(gnss) not in (1, len(frames)):
        raise InputError(f"{len(frames)} camera folder(s) but {len(gnss)} GNSS log(s): give one per folder or one")
    gnss = list(gnss) * len(frames) if len(gnss) == 1 else list(gnss)
    cameras = list(cameras) if cameras else [Path(f) / "camera.toml" for f in frames]
    if len(cameras) != len(frames):
        raise InputError(f"{len(frames)} camera folder(s) but {len(cameras)} camera file(s)")
    masks = list(masks) if masks else [None] * len(frames)
    det_paths = detection_files(detections)
    tables = [read_detections_csv(p) for p in det_paths]
    cols = {k: np.concatenate([t[k] for t in tables]) for k in tables[0]} if tables else {}
    xyz = np.column_stack([cols["x_m"], cols["y_m"], cols["z_m"]]) if cols else np.zeros((0, 3))
    sphere_d = cols.get("sphere_diameter_m", np.full(xyz.shape[0], np.nan))
    centre = xyz  # the cluster's centroid: on the near cap, 1-2 cm short of the centre (0.5 mm of diameter at 2.4 m)
    all_frames, all_poses, intr0, folders = [], [], None, []
    for fdir, cam, track_path, mdir in zip(frames, cameras, gnss, masks):
        intr, mount = load_camera_toml(cam)
        times = load_toml(cam).get("frames", {}).get("time_gps_s")
        if not isinstance(times, list) or not times:
            raise DataFormatError("no frame times: a camera file for sizing needs [frames] time_gps_s = [...] (GPS s)",
                                  path=cam)
        if intr0 is not None and (intr.width, intr.height, intr.fx, intr.fy) != (intr0.width, intr0.height,
                                                                                   intr0.fx, intr0.fy):
            raise InputError(f"{cam}: the camera folders must share one camera (intrinsics differ)")
        intr0 = intr
        traj = build_trajectory(read_gnss(track_path, crs=gnss_crs))
        fr = load_frames(fdir, times, intr, masks_dir=mdir)
        all_frames += fr
        poses = poses_at(traj, mount, [f.time_gps_s for f in fr])
        all_poses += poses
        folders.append((fdir, times, intr, fr, poses))
    res = size_from_masks(centre, all_frames, all_poses, intr0, params)
    chroma = np.full(xyz.shape[0], np.nan)
    calibration = None
    if segment == "chromaticity":
        chroma, calibration = _chromaticity_column(centre, folders, params, calibration_frame)
    elif segment is not None:
        raise InputError(f"segment must be 'chromaticity' or none; got {segment!r}")
    scan = np.full(xyz.shape[0], np.nan)
    if clouds:
        scan = _scanline_column(det_paths, tables, clouds) * scanline_correction
    out_path = Path(out)
    ids = cols.get("id", np.arange(xyz.shape[0]))
    with atomic_path(out_path) as tmp:
        lines = [",".join(SIZE_COLUMNS)]
        for k in range(xyz.shape[0]):
            vals = [int(ids[k]), *xyz[k].tolist(), res.diameter_m[k], float(chroma[k]), float(scan[k]), float(sphere_d[k]),
                    int(res.n_frames[k]), res.visibility[k], res.depth_m[k]]
            lines.append(",".join(str(v) if isinstance(v, int) else repr(float(v)) for v in vals))
        tmp.write_text("\n".join(lines) + "\n")
    inputs = {f"detections_{k}": p for k, p in enumerate(det_paths, 1)}
    inputs.update({f"camera_{k}": p for k, p in enumerate(cameras, 1)})
    inputs.update({f"gnss_{k}": p for k, p in enumerate(gnss, 1)})
    inputs.update({f"cloud_{k}": p for k, p in enumerate(clouds or [], 1)})
    import dataclasses

    summary = {"fruit": int(xyz.shape[0]), "sized": int(np.isfinite(res.diameter_m).sum()),
               "sized_scanline": int(np.isfinite(scan).sum()), "sized_chromaticity": int(np.isfinite(chroma).sum()),
               "chromaticity_calibration": calibration,
               "frames": len(all_frames), "sized_views": len(res.per_frame),
               "median_views_per_sized_fruit": float(np.median(res.n_frames[res.n_frames > 0]))
               if (res.n_frames > 0).any() else 0.0}
    record = provenance(inputs=inputs, params=dict(dataclasses.asdict(params), scanline_correction=scanline_correction),
                        command="size", summary=summary,
                        outputs={"csv": out_path.name})
    with atomic_path(out_path.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps(record, indent=2, default=str) + "\n")
    return out_path, summary


def _scanline_column(det_paths: list[Path], tables: list[dict[str, np.ndarray]],
                     clouds: list[str | os.PathLike[str]]) -> np.ndarray:
    """The scan-line diameter of every detection row, from each detections file's labelled cloud."""
    from mtls.io import read
    from mtls.sizing.scanline import scanline_diameters

    if len(clouds) != len(det_paths):
        raise InputError(f"{len(det_paths)} detections file(s) but {len(clouds)} labelled cloud(s): give the "
                         "*.labels.las of each, in order")
    out = []
    for path, table, cloud_path in zip(det_paths, tables, clouds):
        pc = read(cloud_path)
        missing = [c for c in ("detection_id", "laser_id", "frame", "azimuth_deg", "range_m") if c not in pc]
        if missing:
            raise DataFormatError(f"the labelled cloud has no {missing} (mtls detect's *.labels.las of a cloud from "
                                  "mtls georef keeps them)", path=cloud_path)
        side = pc["point_source_id"] if "point_source_id" in pc else None
        got = scanline_diameters(pc.xyz, pc["detection_id"], pc["laser_id"], pc["frame"], pc["azimuth_deg"],
                                 pc["range_m"], side=side)
        out.append(np.array([got.get(int(i), (np.nan, 0))[0] for i in table["id"]]))
    return np.concatenate(out) if out else np.zeros(0)


def _chromaticity_column(centre: np.ndarray, folders: list, params: SizingParams,
                         calibration_frame: int | None) -> tuple[np.ndarray, dict[str, Any]]:
    """Diameters from chromaticity masks, and the calibration (frame, thresholds, pixel F1)."""
    from mtls.sizing.chromaticity import calibrate_thresholds
    from mtls.sizing.size import chromaticity_frames, read_rgb

    fdir, _, _, frames, _ = folders[0]
    k = len(frames) // 2 if calibration_frame is None else int(calibration_frame)
    if not 0 <= k < len(frames) or frames[k].modal is None:
        raise InputError(f"calibration frame {k}: the first camera folder has {len(frames)} frames with masks")
    png = sorted(Path(fdir).glob("frame_*.png"))[k]
    lab = frames[k].modal
    fruit = lab > (0 if (lab >= 0).all() else -1)
    t1, t2, f1 = calibrate_thresholds(read_rgb(png), fruit)
    seg_frames, seg_poses = [], []
    for fdir, times, intr, _, poses in folders:
        seg_frames += chromaticity_frames(fdir, times, intr, (t1, t2))
        seg_poses += poses
    res = size_from_masks(centre, seg_frames, seg_poses, folders[0][2], params)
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
