"""Mask files of camera frames: one file per frame (``.npz``, ``.npy``, a label ``.png``) or a COCO JSON file.

The arrays come back as they are stored; :mod:`mtls.sizing` turns them into fruit masks
(:func:`mtls.sizing.masks.unpack_masks`, :func:`mtls.sizing.size.label_masks`,
:func:`mtls.sizing.coco.coco_masks`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mtls.errors import DataFormatError

__all__ = ["MASK_SUFFIXES", "read_mask_file", "read_coco_json"]

#: the mask files of a frame, in the order they are looked for
MASK_SUFFIXES = (".npz", ".npy", ".png")


def read_mask_file(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The arrays of one frame's mask file.

    - ``.npz`` (as the twin writes it): every array it holds (``modal``, ids per visible pixel, -1 none; the
      amodal silhouettes of :func:`~mtls.sizing.masks.pack_masks`; ``depth_m``);
    - ``.npy``: ``{"modal": the label image}``;
    - ``.png`` (8 or 16-bit grey): ``{"modal": the label image as int64}``.

    Raises
    ------
    DataFormatError
        For an ``.npz`` without ``modal``, a label image with colour channels, or another suffix.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".npz":
        with np.load(p) as z:
            arrays = {k: np.asarray(z[k]) for k in z.files}
        if "modal" not in arrays:
            raise DataFormatError(f"a mask .npz needs a 'modal' array; it holds {sorted(arrays)}", path=p)
        return arrays
    if suffix == ".npy":
        return {"modal": np.load(p)}
    if suffix == ".png":
        from mtls.io.image import read_image

        modal = read_image(p).astype(np.int64)
        if modal.ndim != 2:
            raise DataFormatError(f"a label image must be one channel (8 or 16-bit grey); got {modal.shape}", path=p)
        return {"modal": modal}
    raise DataFormatError(f"not a mask file: expected one of {list(MASK_SUFFIXES)}", path=p)


def read_coco_json(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A COCO annotation file's document (``images``, ``annotations``), checked to be a JSON object.

    Raises
    ------
    DataFormatError
        Naming the file: unreadable, not JSON, or not a JSON object.
    """
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataFormatError(f"not a COCO JSON file ({exc})", path=path) from None
    if not isinstance(doc, dict):
        raise DataFormatError("a COCO file needs 'images' and 'annotations' lists", path=path)
    return doc
