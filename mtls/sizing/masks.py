"""Per-fruit masks stored by their bounding box: a 1280 × 960 frame holds hundreds of apples, and a
full-frame boolean mask per apple would take 1.2 MB each.

A :class:`CropMask` is a fruit id, the top-left pixel (row, column) of its box and the boolean crop.
:func:`pack_masks` / :func:`unpack_masks` turn a list of them into four arrays for an ``.npz``
(``<prefix>_ids``, ``<prefix>_boxes`` as ``[row0, col0, row1, col1)``, the crops flattened and
concatenated in ``<prefix>_crops``, and ``<prefix>_offsets`` into it) and back.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["CropMask", "pack_masks", "unpack_masks"]


@dataclass(frozen=True)
class CropMask:
    """One fruit's mask: ``mask`` covers rows ``row0 .. row0 + h`` and columns ``col0 .. col0 + w``."""

    fruit_id: int
    row0: int
    col0: int
    mask: np.ndarray  #: (h, w) bool

    @property
    def area_px(self) -> int:
        return int(self.mask.sum())

    @property
    def box(self) -> tuple[int, int, int, int]:
        """(row0, col0, row1, col1), half-open."""
        return self.row0, self.col0, self.row0 + self.mask.shape[0], self.col0 + self.mask.shape[1]

    def window(self, image: np.ndarray) -> np.ndarray:
        """The part of a full-frame ``image`` under the box."""
        r0, c0, r1, c1 = self.box
        return image[r0:r1, c0:c1]

    def full(self, shape: tuple[int, int]) -> np.ndarray:
        """The mask in a full frame of ``shape`` (rows, columns)."""
        out = np.zeros(shape, bool)
        r0, c0, r1, c1 = self.box
        out[r0:r1, c0:c1] = self.mask
        return out


def pack_masks(masks: Sequence[CropMask], prefix: str = "amodal") -> dict[str, np.ndarray]:
    """The arrays an ``.npz`` stores ``masks`` as (see the module docstring)."""
    sizes = [m.mask.size for m in masks]
    return {
        f"{prefix}_ids": np.array([m.fruit_id for m in masks], np.int32),
        f"{prefix}_boxes": np.array([m.box for m in masks], np.int32).reshape(-1, 4),
        f"{prefix}_crops": (np.concatenate([m.mask.ravel() for m in masks]) if masks else np.zeros(0, bool)),
        f"{prefix}_offsets": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
    }


def unpack_masks(arrays: Mapping[str, np.ndarray], prefix: str = "amodal") -> list[CropMask]:
    """:func:`pack_masks`' arrays (an opened ``.npz``) back into masks."""
    ids, boxes = arrays[f"{prefix}_ids"], arrays[f"{prefix}_boxes"]
    crops, offsets = arrays[f"{prefix}_crops"], arrays[f"{prefix}_offsets"]
    out = []
    for k, (fid, (r0, c0, r1, c1)) in enumerate(zip(ids, boxes)):
        flat = crops[offsets[k]:offsets[k + 1]]
        out.append(CropMask(int(fid), int(r0), int(c0), flat.reshape(int(r1 - r0), int(c1 - c0)).astype(bool)))
    return out
