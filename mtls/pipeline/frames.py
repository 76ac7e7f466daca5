"""A camera folder's frames on disk: the ``frame_*.png`` images with their mask files, or the masks that the
chromaticity segmentation makes from the images, as :class:`~mtls.sizing.size.FrameMasks`."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mtls.errors import DataFormatError
from mtls.io.image import read_image
from mtls.io.masks import read_coco_json, read_mask_file
from mtls.sizing.camera import Intrinsics
from mtls.sizing.coco import coco_masks
from mtls.sizing.masks import unpack_masks
from mtls.sizing.size import FrameMasks, chromaticity_masks, label_masks

__all__ = ["frame_images", "load_frames", "chromaticity_frames"]


def frame_images(frames_dir: str | os.PathLike[str], n_times: int) -> list[Path]:
    """The folder's ``frame_*.png`` in order, one per frame time.

    Raises
    ------
    DataFormatError
        When the images and the ``n_times`` frame times differ in number.
    """
    frames = sorted(Path(frames_dir).glob("frame_*.png"))
    if len(frames) != n_times:
        raise DataFormatError(f"{len(frames)} frames (frame_*.png) but {n_times} frame times in the camera "
                              f"file", path=frames_dir)
    return frames


def load_frames(frames_dir: str | os.PathLike[str], times_gps_s: list[float], intr: Intrinsics, *,
                masks_dir: str | os.PathLike[str] | None = None,
                progress: Callable[[str], None] | None = None) -> list[FrameMasks]:
    """The frames of a camera folder with their masks.

    Masks come from ``masks_dir`` (default ``frames_dir``), one file per frame named like the frame
    (``frame_0007.png`` -> ``frame_0007.npz`` / ``.npy`` / ``.png``, :func:`mtls.io.masks.read_mask_file`):

    - ``.npz`` as the twin writes it: ``modal`` (ids per pixel, -1 none), the amodal silhouettes
      (:func:`~mtls.sizing.masks.pack_masks`) and ``depth_m``;
    - ``.npy`` or a 16-bit/8-bit ``.png`` label image: ids > 0 are fruit, 0 none; without amodal
      silhouettes the visible mask is the whole one (visibility 1);

    or, when ``masks_dir`` is a ``.json`` file, from COCO annotations (:mod:`mtls.sizing.coco`: RLE or
    polygons, an optional ``amodal_segmentation``), an image to a frame by its file name's stem.
    ``progress`` is told ``"masks: k / n frames"`` as the frames are read.

    Raises
    ------
    DataFormatError
        When the frames and the times differ in number, or a mask is not the camera's size.
    """
    frames = frame_images(frames_dir, len(times_gps_s))
    mdir = Path(masks_dir) if masks_dir is not None else Path(frames_dir)
    coco = None
    if mdir.suffix.lower() == ".json":
        coco = coco_masks(read_coco_json(mdir), intr.width, intr.height, path=mdir)
    out = []
    for k, (png, t) in enumerate(zip(frames, times_gps_s)):
        if progress is not None:
            progress(f"masks: {k:,} / {len(frames):,} frames")
        stem = png.stem
        modal = depth = None
        if coco is not None:
            modal, amodal = coco.get(stem, (np.full((intr.height, intr.width), -1, np.int64), []))
            src: Path | None = mdir
        else:
            # a label .png beside the frames is the frame itself: only a separate mask folder holds label images
            suffixes = (".npz", ".npy", ".png") if masks_dir is not None else (".npz", ".npy")
            src = next((mdir / f"{stem}{s}" for s in suffixes if (mdir / f"{stem}{s}").is_file()), None)
            if src is None:
                raise DataFormatError(f"no masks for {png.name} (expected {stem}.npz, {stem}.npy or {stem}.png)",
                                      path=mdir)
            arrays = read_mask_file(src)
            modal, depth = arrays["modal"], arrays.get("depth_m")
            amodal = unpack_masks(arrays) if "amodal_ids" in arrays else label_masks(modal)
        if modal.shape != (intr.height, intr.width):
            raise DataFormatError(f"mask image is {modal.shape[1]} x {modal.shape[0]} px; the camera's is "
                                  f"{intr.width} x {intr.height}", path=src)
        out.append(FrameMasks(k, float(t), amodal, modal, depth, str(src)))
    return out


def chromaticity_frames(frames_dir: str | os.PathLike[str], times_gps_s: list[float], intr: Intrinsics,
                        thresholds: tuple[float, float], *, filter_px: int = 5,
                        min_area_px: int = 30, progress: Callable[[str], None] | None = None) -> list[FrameMasks]:
    """Masks of every frame of the folder by :func:`mtls.sizing.size.chromaticity_masks`.

    Raises
    ------
    DataFormatError
        When the frames and the times differ in number, or an image is not the camera's size.
    """
    out = []
    images = frame_images(frames_dir, len(times_gps_s))
    for k, (png, t) in enumerate(zip(images, times_gps_s)):
        if progress is not None:
            progress(f"chromaticity masks: {k:,} / {len(images):,} frames")
        rgb = read_image(png, rgb=True)
        if rgb.shape[:2] != (intr.height, intr.width):
            raise DataFormatError(f"image is {rgb.shape[1]} x {rgb.shape[0]} px; the camera's is {intr.width} x "
                                  f"{intr.height}", path=png)
        out.append(chromaticity_masks(rgb, k, float(t), thresholds, filter_px=filter_px, min_area_px=min_area_px,
                                      source=str(png)))
    return out
