"""Trunks in a slice above the ground: narrow vertical columns of returns.

Between the ground and the canopy's lowest branches a tree shows its trunk: a column a few
centimetres wide, seen over the whole height of the slice. Leaves and low shoots that reach into
the slice are scattered, or short. So the returns of the slice (``slice_m`` above the local
ground, 0.15-0.55 m by default) are clustered in the horizontal plane (DBSCAN, ``eps_m``), and a
cluster is a trunk when it is narrow (its central 90 % spans at most ``max_width_m`` along and
across the row), covers at least ``min_cover`` of the slice's 5 cm height bins, and holds
``min_points`` returns. Two trunks closer than ``min_spacing_m`` along the row are one (a forked
trunk, or a stake beside it): the one with more returns is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["Trunks", "find_trunks"]


@dataclass(frozen=True)
class Trunks:
    """Trunks found, in order along the row."""

    s_m: np.ndarray  #: position along the row axis, m
    u_m: np.ndarray  #: signed distance from the axis, m
    n_points: np.ndarray  #: returns of the trunk in the slice

    def __len__(self) -> int:
        return int(self.s_m.size)


def find_trunks(s_m: npt.ArrayLike, u_m: npt.ArrayLike, height_m: npt.ArrayLike, *,
                slice_m: tuple[float, float] = (0.15, 0.55), eps_m: float = 0.04, min_points: int = 15,
                max_width_m: float = 0.2, min_cover: float = 0.6, min_spacing_m: float = 0.4) -> Trunks:
    """Trunks among points at ``s_m`` along and ``u_m`` across the row, ``height_m`` above the ground."""
    from mtls.cluster.dbscan import dbscan

    s = np.asarray(s_m, np.float64)
    u = np.asarray(u_m, np.float64)
    h = np.asarray(height_m, np.float64)
    lo, hi = slice_m
    sel = np.flatnonzero((h >= lo) & (h <= hi))
    empty = Trunks(np.zeros(0), np.zeros(0), np.zeros(0, np.int64))
    if sel.size < min_points:
        return empty
    plane = np.column_stack([s[sel], u[sel], np.zeros(sel.size)])
    labels, _ = dbscan(plane, eps_m=eps_m, min_points=min_points)
    n_bins = max(1, int(round((hi - lo) / 0.05)))
    found = []
    for c in range(int(labels.max()) + 1):
        m = labels == c
        if m.sum() < min_points:
            continue
        cs, cu, ch = s[sel][m], u[sel][m], h[sel][m]
        ws = np.percentile(cs, 95) - np.percentile(cs, 5)
        wu = np.percentile(cu, 95) - np.percentile(cu, 5)
        cover = np.unique(np.clip(((ch - lo) / (hi - lo) * n_bins).astype(np.int64), 0, n_bins - 1)).size / n_bins
        if ws <= max_width_m and wu <= max_width_m and cover >= min_cover:
            found.append((float(np.median(cs)), float(np.median(cu)), int(m.sum())))
    if not found:
        return empty
    found.sort()
    kept = [found[0]]
    for t in found[1:]:
        if t[0] - kept[-1][0] < min_spacing_m:
            if t[2] > kept[-1][2]:
                kept[-1] = t
        else:
            kept.append(t)
    a = np.array(kept)
    return Trunks(a[:, 0], a[:, 1], a[:, 2].astype(np.int64))
