"""Assigning fruit to trees along a row, and per-tree counts.

A row is a straight line (an origin and a heading); trees are positions along it
(distances from the origin, metres). A fruit belongs to the tree whose trunk is
nearest along the row, within half the local spacing; fruit beyond the first and last
trees by more than that belong to none (-1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mtls.errors import InputError

__all__ = ["Row", "assign_trees", "count_per_tree", "row_from_points"]


@dataclass(frozen=True)
class Row:
    origin_xy: tuple[float, float]  #: a point on the row axis (UTM, m)
    heading_rad: float  #: direction of the row axis, CCW from east
    tree_positions_m: tuple[float, ...]  #: trunks, distance along the axis from the origin

    def along(self, xyz: npt.ArrayLike) -> np.ndarray:
        """Distance of points along the row axis (m)."""
        p = np.asarray(xyz, np.float64).reshape(-1, 3)
        d = np.array([np.cos(self.heading_rad), np.sin(self.heading_rad)])
        return (p[:, :2] - np.asarray(self.origin_xy)) @ d

    def across(self, xyz: npt.ArrayLike) -> np.ndarray:
        """Signed distance of points from the row axis (m, left positive)."""
        p = np.asarray(xyz, np.float64).reshape(-1, 3)
        n = np.array([-np.sin(self.heading_rad), np.cos(self.heading_rad)])
        return (p[:, :2] - np.asarray(self.origin_xy)) @ n


def row_from_points(xyz: npt.ArrayLike, tree_positions_m: npt.ArrayLike | None = None) -> Row:
    """The row axis fitted to points (principal direction of their horizontal spread)."""
    p = np.asarray(xyz, np.float64).reshape(-1, 3)[:, :2]
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    heading = float(np.arctan2(vt[0, 1], vt[0, 0]))
    return Row((float(c[0]), float(c[1])), heading, tuple(float(x) for x in (tree_positions_m or ())))


def assign_trees(row: Row, xyz: npt.ArrayLike) -> np.ndarray:
    """Tree index (0-based, in the order of ``row.tree_positions_m``) of each point, -1 for none."""
    pos = np.asarray(row.tree_positions_m, np.float64)
    if pos.size == 0:
        raise InputError("the row has no tree positions")
    s = row.along(xyz)
    order = np.argsort(pos)
    sp = pos[order]
    k = np.clip(np.searchsorted(sp, s), 1, max(sp.size - 1, 1)) if sp.size > 1 else np.zeros(s.size, np.int64)
    if sp.size > 1:
        left = np.abs(s - sp[k - 1]) <= np.abs(sp[k] - s)
        k = np.where(left, k - 1, k)
        spacing = np.diff(sp)
        half = np.concatenate([[spacing[0]], spacing, [spacing[-1]]]) / 2.0
        reach = np.maximum(half[k], half[k + 1])
        far = np.abs(s - sp[k]) > reach
    else:
        far = np.zeros(s.size, bool)
    return np.where(far, -1, order[k])


def count_per_tree(row: Row, fruit_xyz: npt.ArrayLike) -> np.ndarray:
    """Number of fruit per tree (int64, one entry per tree position)."""
    t = assign_trees(row, fruit_xyz)
    return np.bincount(t[t >= 0], minlength=len(row.tree_positions_m))
