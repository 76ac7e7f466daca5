"""The camera folders of ``mtls size`` and ``mtls count-views``: each folder with its camera file, GNSS log and
masks, loaded into frames, the trajectory and the mount."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mtls.errors import DataFormatError, InputError
from mtls.sizing.camera import Intrinsics, Mount, Pose

__all__ = ["CameraFolder", "load_camera_folders", "lidar_fruit", "detection_files"]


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


@dataclass
class CameraFolder:
    """One camera sequence (a side): its frames with masks, the camera and the platform's trajectory."""

    frames_dir: Path
    camera_file: Path
    gnss_file: Path
    times: list[float]  #: the frames' times, camera clock
    intr: Intrinsics
    mount: Mount
    trajectory: Any
    frames: list  #: :class:`mtls.sizing.size.FrameMasks`

    def masks_digest(self) -> dict[str, Any]:
        """The mask files the frames were read from: their folder (or file), count, and one SHA-256 over each
        file's name and SHA-256 in order, for the provenance record."""
        import hashlib

        from mtls.provenance import file_sha256

        sources = sorted({f.source for f in self.frames if f.source})
        h = hashlib.sha256()
        for src in sources:
            h.update(f"{Path(src).name}\0{file_sha256(src)}\n".encode())
        where = sorted({str(Path(src).parent) if Path(src).suffix != ".json" else src for src in sources})
        return {"path": where[0] if len(where) == 1 else where, "files": len(sources), "sha256": h.hexdigest()}

    def poses(self, time_offset_s: float | None = None) -> list[Pose]:
        """The frames' poses, with the camera file's time offset or ``time_offset_s`` instead."""
        from mtls.sizing.camera import poses_at

        mount = self.mount if time_offset_s is None else dataclasses.replace(self.mount, time_offset_s=time_offset_s)
        return poses_at(self.trajectory, mount, [f.time_gps_s for f in self.frames])


def load_camera_folders(frames: list[str | os.PathLike[str]], gnss: list[str | os.PathLike[str]], *,
                        cameras: list[str | os.PathLike[str]] | None = None,
                        masks: Sequence[str | os.PathLike[str] | None] | None = None, gnss_crs: Any = None,
                        need_masks: bool = True,
                        progress: Callable[[str], None] | None = None) -> list[CameraFolder]:
    """The folders, one GNSS log each (or one for all), ``cameras`` defaulting to ``<frames>/camera.toml`` and
    ``masks`` to the frames' folders (mask folders, or COCO JSON files). All must share one camera.
    ``progress`` is told each folder's frames as their masks are read (``"folder 1 / 2: masks: k / n frames"``).

    Raises
    ------
    InputError
        When the numbers of folders, logs, camera files and masks do not agree, or the intrinsics differ.
    DataFormatError
        Naming the camera file when it has no ``[frames] time_gps_s``; the masks' errors of
        :func:`mtls.pipeline.frames.load_frames`.
    """
    from mtls.georef.trajectory import build_trajectory
    from mtls.io.gnss import read_gnss
    from mtls.params import load_toml
    from mtls.pipeline.frames import load_frames
    from mtls.pipeline.rigfiles import load_camera_toml
    from mtls.sizing.size import FrameMasks

    if not frames:
        raise InputError("no camera folder given")
    if len(gnss) not in (1, len(frames)):
        raise InputError(f"{len(frames)} camera folder(s) but {len(gnss)} GNSS log(s): give one per folder or one")
    gnss = list(gnss) * len(frames) if len(gnss) == 1 else list(gnss)
    cams = [Path(c) for c in cameras] if cameras else [Path(f) / "camera.toml" for f in frames]
    if len(cams) != len(frames):
        raise InputError(f"{len(frames)} camera folder(s) but {len(cams)} camera file(s)")
    mlist = list(masks) if masks else [None] * len(frames)
    if len(mlist) != len(frames):
        raise InputError(f"{len(frames)} camera folder(s) but {len(mlist)} mask source(s)")
    out: list[CameraFolder] = []
    for n_folder, (fdir, cam, track_path, mdir) in enumerate(zip(frames, cams, gnss, mlist), 1):
        intr, mount = load_camera_toml(cam)
        times = load_toml(cam).get("frames", {}).get("time_gps_s")
        if not isinstance(times, list) or not times or not all(isinstance(t, (int, float)) for t in times):
            raise DataFormatError("no frame times: the camera file needs [frames] time_gps_s = [...] (GPS s, one per "
                                  "frame)", path=cam)
        if out and (intr.width, intr.height, intr.fx, intr.fy) != (out[0].intr.width, out[0].intr.height,
                                                                    out[0].intr.fx, out[0].intr.fy):
            raise InputError(f"{cam}: the camera folders must share one camera (intrinsics differ)")
        traj = build_trajectory(read_gnss(track_path, crs=gnss_crs))
        if need_masks:
            def told(stage: str, n_folder: int = n_folder) -> None:
                if progress is not None:
                    progress(f"folder {n_folder} / {len(frames)}: {stage}")

            fr = load_frames(fdir, times, intr, masks_dir=mdir, progress=told)
        else:
            fr = [FrameMasks(k, float(t), []) for k, t in enumerate(times)]
        out.append(CameraFolder(Path(fdir), cam, Path(track_path), [float(t) for t in times], intr, mount, traj, fr))
    return out


def lidar_fruit(detections: list[str | os.PathLike[str]] | None) -> tuple[list[Path], list[dict[str, np.ndarray]],
                                                                         dict[str, np.ndarray]]:
    """The detections files (folders give their ``*.detections.csv``), their tables and the columns joined."""
    from mtls.io.detections import read_detections_csv

    if not detections:
        return [], [], {}
    paths = detection_files(detections)
    tables = [read_detections_csv(p) for p in paths]
    cols = {k: np.concatenate([t[k] for t in tables]) for k in tables[0]} if tables else {}
    return paths, tables, cols
