"""Fruit masks without a network: the r-g chromaticity segmentation of the end-effector seed.

1. chromaticity r = R/(R+G+B), g = G/(R+G+B);
2. the decision functions d1 = 0.09 r − 0.11 g (fruit against leaf) and d2 = 0.12 r − 0.06 g (fruit
   against branch); a pixel is fruit where d1 >= t1 and d2 >= t2, the thresholds calibrated on one
   labelled frame (:func:`calibrate_thresholds`: the pair that maximises the pixels' F1);
3. a low-pass filter (the share of fruit pixels in a ``filter_px`` window above one half), connected
   components (8-connected, holes filled: a specular highlight fails the colour test), region features
   (area, centroid, major and minor axes from the second moments);
4. the shape area factor SAF = area / (π (major/2)²); SAF > 0.75: a single, unoccluded fruit (the
   seed's threshold), the only components sized (their visible mask is taken as the whole).

The components are :class:`~mtls.sizing.masks.CropMask` like any other mask source, so an external
segmenter plugs into the same interface (:class:`~mtls.sizing.size.FrameMasks`).

References
----------
Bulanon, D.M. et al. (2002). A segmentation algorithm for the automatic recognition of Fuji apples at
harvest. Biosystems Engineering 83(4), 405-412 (the decision functions, as the end-effector seed uses them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mtls.sizing.masks import CropMask

__all__ = ["decision_values", "calibrate_thresholds", "segment", "Region", "SINGLE_FRUIT_SAF"]

#: the seed's shape area factor above which a segment is a single, unoccluded fruit
SINGLE_FRUIT_SAF = 0.75


def decision_values(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d1, d2) per pixel of an (H, W, 3) image."""
    x = np.asarray(rgb, np.float64)
    s = x.sum(axis=-1)
    s = np.where(s > 0, s, 1.0)
    r, g = x[..., 0] / s, x[..., 1] / s
    return 0.09 * r - 0.11 * g, 0.12 * r - 0.06 * g


def calibrate_thresholds(rgb: np.ndarray, fruit: np.ndarray, *, candidates: int = 60) -> tuple[float, float, float]:
    """(t1, t2, pixel F1): the thresholds on d1 and d2 that best separate the labelled ``fruit`` pixels
    (bool (H, W)) from the rest, searched over ``candidates`` quantiles of each function."""
    d1, d2 = decision_values(rgb)
    f = np.asarray(fruit, bool)
    if not f.any():
        from mtls.errors import InputError

        raise InputError("the calibration frame has no fruit pixel")
    q = np.linspace(0.0, 1.0, candidates)
    grid1 = np.unique(np.quantile(d1[f], q))
    grid2 = np.unique(np.quantile(d2[f], q))
    best = (-np.inf, np.inf, 0.0)
    n_fruit = f.sum()
    for t1 in grid1:
        a = d1 >= t1
        for t2 in grid2:
            pred = a & (d2 >= t2)
            tp = (pred & f).sum()
            if tp == 0:
                continue
            f1 = 2 * tp / (pred.sum() + n_fruit)
            if f1 > best[2]:
                best = (float(t1), float(t2), float(f1))
    return best


@dataclass(frozen=True)
class Region:
    """One connected component: its mask, area, centroid (column, row), axes (px) and shape area factor."""

    mask: CropMask
    area_px: int
    centroid_px: tuple[float, float]
    major_px: float
    minor_px: float

    @property
    def shape_area_factor(self) -> float:
        return float(self.area_px / (np.pi * (self.major_px / 2) ** 2)) if self.major_px > 0 else 0.0

    @property
    def single(self) -> bool:
        return self.shape_area_factor > SINGLE_FRUIT_SAF


def segment(rgb: np.ndarray, t1: float, t2: float, *, filter_px: int = 5, min_area_px: int = 30) -> list[Region]:
    """The fruit components of an image (see the module docstring); ids 1, 2, ... in scan order."""
    from scipy import ndimage

    d1, d2 = decision_values(rgb)
    fruit = (d1 >= t1) & (d2 >= t2)
    if filter_px > 1:
        fruit = ndimage.uniform_filter(fruit.astype(np.float64), size=filter_px) > 0.5
    labels, n = ndimage.label(fruit, structure=np.ones((3, 3)))
    out: list[Region] = []
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        m = ndimage.binary_fill_holes(labels[sl] == k)  # a highlight is not a hole in the fruit
        area = int(m.sum())
        if area < min_area_px:
            continue
        rr, cc = np.nonzero(m)
        y, x = rr + sl[0].start + 0.5, cc + sl[1].start + 0.5
        cov = np.cov(np.vstack([x, y])) if area > 1 else np.zeros((2, 2))
        ev = np.sort(np.linalg.eigvalsh(cov))[::-1]
        # the axes of the ellipse with the same second moments (a disc of diameter D has variance D²/16)
        major, minor = 4 * np.sqrt(max(ev[0], 0) + 1 / 12), 4 * np.sqrt(max(ev[1], 0) + 1 / 12)
        out.append(Region(CropMask(len(out) + 1, sl[0].start, sl[1].start, m), area, (float(x.mean()),
                                                                                   float(y.mean())),
                          float(major), float(minor)))
    return out
