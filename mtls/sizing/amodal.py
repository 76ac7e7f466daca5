"""Fruit diameter from a depth image and modal/amodal masks (the amodal-sizing seed paper).

For a fruit with visible (modal) mask M and whole (amodal) mask A in a pinhole image:

- z = mean depth over M after trimming depths beyond 2σ of their mean (their code);
- d = 2·√(area(A)/π) pixels, the diameter of the circle of the amodal area;
- D = z · d / f (f the focal length in pixels);
- visibility = area(M) / area(A); the seed measures only fruit with visibility > 0.6.

References
----------
Gené-Mola, J. et al. (2023). Looking behind occlusions: a study on amodal segmentation for
robust on-tree apple fruit size estimation. Computers and Electronics in Agriculture.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mtls.sizing.masks import CropMask

__all__ = ["FruitSize", "diameter_from_masks", "size_frame"]


@dataclass(frozen=True)
class FruitSize:
    fruit_id: int
    diameter_m: float
    depth_m: float
    visibility: float
    modal_px: int
    amodal_px: int


def diameter_from_masks(depth_m: np.ndarray, modal: np.ndarray, amodal: np.ndarray, focal_px: float, *,
                        trim_sigma: float = 2.0) -> tuple[float, float, float]:
    """(diameter m, depth m, visibility) of one fruit; NaN diameter when nothing is visible."""
    m = modal & np.isfinite(depth_m)
    a_px = int(amodal.sum())
    vis = float(modal.sum() / a_px) if a_px else 0.0
    if not m.any() or a_px == 0:
        return float("nan"), float("nan"), vis
    z = depth_m[m].astype(np.float64)
    if z.size > 2 and trim_sigma > 0:
        mu, sd = z.mean(), z.std()
        keep = np.abs(z - mu) <= trim_sigma * sd if sd > 0 else np.ones(z.size, bool)
        z = z[keep]
    zm = float(z.mean())
    d_px = 2.0 * np.sqrt(a_px / np.pi)
    return zm * d_px / focal_px, zm, vis


def size_frame(depth_m: np.ndarray, modal_ids: np.ndarray, amodal: Sequence[CropMask], focal_px: float, *,
               min_visibility: float = 0.0) -> list[FruitSize]:
    """Sizes of every fruit of a frame (``modal_ids``: id per pixel, -1 none; ``amodal``: the whole silhouette
    of each fruit, :class:`~mtls.sizing.masks.CropMask`)."""
    out = []
    for m in amodal:
        modal = m.window(modal_ids) == m.fruit_id  # the visible part lies inside the whole silhouette
        d, z, vis = diameter_from_masks(m.window(depth_m), modal, m.mask, focal_px)
        if vis > min_visibility and np.isfinite(d):
            out.append(FruitSize(m.fruit_id, d, z, vis, int(modal.sum()), m.area_px))
    return out
