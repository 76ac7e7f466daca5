"""Fruit masks from a COCO annotation document (pycocotools' RLE and polygons), in the frames' mask interface.

The file is a COCO ``instances`` JSON: ``images`` (``id``, ``file_name``, ``width``, ``height``) and
``annotations`` (``image_id``, ``segmentation``: an RLE, compressed or not, or polygons). Each annotation
is one fruit in one image; ``segmentation`` is its visible (modal) mask and an optional
``amodal_segmentation`` (same encodings) its whole silhouette, as amodal datasets add one; without it the
visible mask is taken as the whole (visibility 1). An image is matched to a frame by the stem of its
``file_name`` (``frame_0007.png`` -> ``frame_0007``); frames that no image names have no masks.
:func:`coco_masks` gives, per frame stem, the modal label image (the annotation's index in its image per
pixel, -1 none; later annotations over earlier ones) and the amodal crops (:class:`~mtls.sizing.masks.CropMask`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import PurePosixPath
from typing import Any

import numpy as np

from mtls.errors import DataFormatError
from mtls.sizing.masks import CropMask

__all__ = ["coco_masks", "encode_rle"]


def _decode(seg: Any, h: int, w: int, path: str | os.PathLike[str] | None, where: str) -> tuple[int, int, np.ndarray]:
    """The mask's bounding box's top-left pixel (row, column) and the boolean crop under it."""
    from pycocotools import mask as cm

    try:
        if isinstance(seg, list):  # polygons [[x0, y0, x1, y1, ...], ...]
            rle = cm.merge(cm.frPyObjects(seg, h, w))
        elif isinstance(seg, dict) and isinstance(seg.get("counts"), list):  # uncompressed RLE
            rle = cm.frPyObjects(seg, h, w)
        elif isinstance(seg, dict) and isinstance(seg.get("counts"), (str, bytes)):
            rle = dict(seg)
            if isinstance(rle["counts"], str):
                rle["counts"] = rle["counts"].encode("ascii")
        else:
            raise TypeError("not an RLE (size, counts) or a list of polygons")
        size = [int(v) for v in rle["size"]]
        if size != [h, w]:
            raise DataFormatError(f"{where}: the mask is {size[1]} x {size[0]} px; the image's is {w} x {h}",
                                  path=path)
        x0, y0, bw, bh = (int(round(v)) for v in cm.toBbox(rle))
        m = cm.decode(rle)
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        raise DataFormatError(f"{where}: undecodable segmentation ({exc})", path=path) from None
    m = m if m.ndim == 2 else m[..., 0]
    return y0, x0, m[y0:y0 + bh, x0:x0 + bw].astype(bool)


def coco_masks(doc: Mapping[str, Any], width: int, height: int, *, path: str | os.PathLike[str] | None = None
               ) -> dict[str, tuple[np.ndarray, list[CropMask]]]:
    """Per frame stem: (modal label image (height, width) int64, amodal crops); see the module docstring.

    ``doc`` is the parsed file (:func:`mtls.io.masks.read_coco_json`); ``path`` names it in the errors.

    Raises
    ------
    DataFormatError
        Naming the file: no ``images``/``annotations``, an image not ``width`` x ``height`` px, an
        annotation of an unknown image, an undecodable segmentation.
    """
    if not isinstance(doc, Mapping) or not isinstance(doc.get("images"), list) or not isinstance(
            doc.get("annotations"), list):
        raise DataFormatError("a COCO file needs 'images' and 'annotations' lists", path=path)
    images: dict[Any, dict[str, Any]] = {}
    for k, im in enumerate(doc["images"]):
        try:
            iid, name, w, h = im["id"], str(im["file_name"]), int(im["width"]), int(im["height"])
        except (KeyError, TypeError, ValueError):
            raise DataFormatError(f"images[{k}]: needs id, file_name, width and height", path=path) from None
        if (w, h) != (width, height):
            raise DataFormatError(f"images[{k}] ({name}) is {w} x {h} px; the camera's is {width} x {height}",
                                  path=path)
        images[iid] = {"stem": PurePosixPath(name.replace("\\", "/")).stem, "anns": []}
    for k, ann in enumerate(doc["annotations"]):
        if not isinstance(ann, dict) or ann.get("image_id") not in images:
            got = ann.get("image_id") if isinstance(ann, dict) else ann
            raise DataFormatError(f"annotations[{k}]: image_id {got!r} names no image", path=path)
        if "segmentation" not in ann:
            raise DataFormatError(f"annotations[{k}]: no segmentation", path=path)
        images[ann["image_id"]]["anns"].append((k, ann))
    out: dict[str, tuple[np.ndarray, list[CropMask]]] = {}
    for im in images.values():
        modal = np.full((height, width), -1, np.int64)
        whole: list[CropMask] = []
        for fid, (k, ann) in enumerate(im["anns"]):
            r0, c0, vis = _decode(ann["segmentation"], height, width, path, f"annotations[{k}]")
            modal[r0:r0 + vis.shape[0], c0:c0 + vis.shape[1]][vis] = fid
            if "amodal_segmentation" in ann:
                a0, b0, full = _decode(ann["amodal_segmentation"], height, width, path, f"annotations[{k}] amodal")
                # the whole fruit holds its visible part: their union, in the box around both
                top, left = min(r0, a0), min(c0, b0)
                bottom = max(r0 + vis.shape[0], a0 + full.shape[0])
                right = max(c0 + vis.shape[1], b0 + full.shape[1])
                u = np.zeros((bottom - top, right - left), bool)
                u[a0 - top:a0 - top + full.shape[0], b0 - left:b0 - left + full.shape[1]] |= full
                u[r0 - top:r0 - top + vis.shape[0], c0 - left:c0 - left + vis.shape[1]] |= vis
                r0, c0, vis = top, left, u
            if vis.any():
                whole.append(CropMask(fid, r0, c0, vis))
        out[im["stem"]] = (modal, whole)
    return out


def encode_rle(mask: np.ndarray) -> dict[str, Any]:
    """A boolean (H, W) mask as a compressed COCO RLE (``size``, ``counts`` as text), by pycocotools."""
    from pycocotools import mask as cm

    rle = cm.encode(np.asfortranarray(np.asarray(mask, np.uint8)))
    return {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}
