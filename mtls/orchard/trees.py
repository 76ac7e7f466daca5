"""Trees along a row: found in the cloud, or given; fruit assigned to them, and per-tree counts.

A row is a straight line (an origin and a heading); trees are positions along it
(distances from the origin, metres). With known trunks (:func:`assign_trees`) a fruit
belongs to the tree whose trunk is nearest along the row, within half the local spacing;
fruit beyond the first and last trees by more than that belong to none (-1).

:func:`find_trees` finds the trees in the cloud itself:

1. the row axis: the principal direction of the points' horizontal spread;
2. the ground (:mod:`mtls.orchard.ground`): a low percentile of the heights per metre along the row;
3. the trunks (:mod:`mtls.orchard.trunks`): narrow vertical columns in a slice above the ground;
   the row axis is then fitted to the trunks (a line through them) and steps 2-3 run again;
4. the canopy boundary between two neighbouring trunks: the midpoint (the trunk spacing), unless
   the canopy between them (returns more than ``canopy_min_m`` above the ground, within
   ``canopy_half_width_m`` of the axis; counts per 5 cm along the row, a running mean over 15 cm)
   shows a clear gap in the middle half of the interval, thinner than ``gap_ratio`` (0.3) times the
   interval's median density: then the boundary is the gap's thinnest point. Canopies that touch
   (the tall-spindle twin) are cut at the midpoint, trees with a gap at the gap. Outwards, where
   no neighbour shares the canopy, the first and last trees reach one trunk spacing from their trunk.

Every point and every detection then gets the id (0, 1, ... along the row axis) of the tree
whose interval holds it, -1 outside them all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mtls.errors import InputError
from mtls.orchard.ground import GroundModel, fit_ground
from mtls.orchard.trunks import Trunks, find_trunks

__all__ = ["Row", "assign_trees", "count_per_tree", "row_from_points", "TreeRow", "find_trees", "trees_from_positions",
           "check_straight", "MAX_BEND_DEG"]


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
    positions = () if tree_positions_m is None else np.asarray(tree_positions_m, np.float64).ravel()
    return Row((float(c[0]), float(c[1])), heading, tuple(float(x) for x in positions))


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


@dataclass(frozen=True)
class TreeRow:
    """The trees of a row found in its cloud (see :func:`find_trees`)."""

    row: Row  #: the axis fitted to the trunks; ``tree_positions_m`` the trunks along it
    ground: GroundModel  #: ground height along ``row``'s axis
    trunks: Trunks  #: along and across ``row``'s axis
    boundaries_m: np.ndarray  #: the canopy boundaries between neighbouring trees, along the axis
    limits_m: tuple[float, float]  #: the first tree's outer edge and the last one's

    @property
    def n_trees(self) -> int:
        return len(self.trunks)

    @property
    def trunk_xy(self) -> np.ndarray:
        """(n_trees, 2): each trunk's position (the cloud's CRS, UTM)."""
        d = np.array([np.cos(self.row.heading_rad), np.sin(self.row.heading_rad)])
        n = np.array([-d[1], d[0]])
        return np.asarray(self.row.origin_xy) + self.trunks.s_m[:, None] * d + self.trunks.u_m[:, None] * n

    def tree_of(self, xyz: npt.ArrayLike) -> np.ndarray:
        """int64: the tree (0-based along the axis) of each point, -1 outside every tree."""
        s = self.row.along(xyz)
        k = np.searchsorted(self.boundaries_m, s)
        return np.where((s >= self.limits_m[0]) & (s <= self.limits_m[1]), k, -1).astype(np.int64)

    def height_above_ground(self, xyz: npt.ArrayLike) -> np.ndarray:
        p = np.asarray(xyz, np.float64).reshape(-1, 3)
        return p[:, 2] - self.ground.at(self.row.along(p))


def _axis(xy: np.ndarray) -> Row:
    c = xy.mean(axis=0)
    _, _, vt = np.linalg.svd(xy - c, full_matrices=False)
    d = vt[0]
    if d[0] < 0 or (d[0] == 0 and d[1] < 0):  # a fixed sense: the same axis for both sides of a row
        d = -d
    return Row((float(c[0]), float(c[1])), float(np.arctan2(d[1], d[0])), ())


#: the most a row may turn from the straight axis fitted to its trunks, degrees, over a few trunk spacings
MAX_BEND_DEG = 5.0


def check_straight(row: Row, trunk_xy: np.ndarray, *, max_bend_deg: float = MAX_BEND_DEG, window: int = 4) -> None:
    """Raise :class:`InputError` when the trunks turn away from the row's straight axis by more than ``max_bend_deg``.

    Trees are cut along one straight axis: where a row bends, the cut planes cross the canopies at an
    angle and fruit go to the wrong tree. The direction of the row between trunk k and trunk k + ``window``
    (a few spacings, so that a trunk's few centimetres of noise do not count) is compared with the axis.
    """
    t = np.asarray(trunk_xy, np.float64).reshape(-1, 2)
    if t.shape[0] < 3:
        return
    pts = np.column_stack([t, np.zeros(t.shape[0])])
    s, u = row.along(pts), row.across(pts)
    o = np.argsort(s)
    s, u, t = s[o], u[o], t[o]
    w = min(window, s.size - 1)
    ang = np.degrees(np.arctan2(u[w:] - u[:-w], s[w:] - s[:-w]))
    k = int(np.argmax(np.abs(ang)))
    if abs(ang[k]) > max_bend_deg:
        raise InputError(f"the row curves: between trees {k} and {k + w} (trunk at E {t[k, 0]:.2f}, N {t[k, 1]:.2f}) "
                         f"it turns {abs(ang[k]):.1f}° from the straight axis through its {s.size} trunks (at most "
                         f"{max_bend_deg:g}°); trees are cut along a straight axis, so cut the cloud into straight "
                         f"parts and run each")


def _boundary(s: np.ndarray, a: float, b: float, gap_ratio: float) -> float:
    """The canopy boundary between trunks at a < b: the thinnest 15 cm of canopy in the middle half of [a, b]
    when it is a clear gap (below ``gap_ratio`` times the interval's median density), else the midpoint."""
    mid = 0.5 * (a + b)
    edges = np.arange(a, b + 0.05, 0.05)
    if edges.size < 6:
        return mid
    counts = np.histogram(s[(s >= a) & (s <= b)], bins=edges)[0].astype(np.float64)
    if counts.sum() == 0:
        return mid
    smooth = np.convolve(counts, np.ones(3) / 3.0, mode="same")
    centres = 0.5 * (edges[:-1] + edges[1:])
    inner = (centres >= a + 0.25 * (b - a)) & (centres <= a + 0.75 * (b - a))
    if not inner.any() or smooth[inner].min() > gap_ratio * np.median(smooth):
        return mid  # touching canopies: the trunk spacing decides
    c, v = centres[inner], smooth[inner]
    best = np.flatnonzero(v == v.min())
    return float(c[best[np.argmin(np.abs(c[best] - mid))]])  # ties: nearest the midpoint


def find_trees(xyz: npt.ArrayLike, *, slice_m: tuple[float, float] = (0.15, 0.55), canopy_min_m: float = 0.5,
               canopy_half_width_m: float = 1.5, gap_ratio: float = 0.3, lone_half_width_m: float = 0.75,
               max_bend_deg: float = MAX_BEND_DEG, **trunk_options) -> TreeRow:
    """Find the ground, the trunks and the trees of a row in its cloud (UTM, metres; see the module notes).

    Raises
    ------
    InputError
        When the cloud holds no ground or no trunk (with what was looked for), or when the row curves
        (:func:`check_straight`).
    """
    p = np.asarray(xyz, np.float64).reshape(-1, 3)
    if p.shape[0] < 100:
        raise InputError(f"{p.shape[0]} points: too few to find trees in")
    row = _axis(p[:, :2])
    trunks = Trunks(np.zeros(0), np.zeros(0), np.zeros(0, np.int64))
    for _ in range(2):  # the axis from the points, then from the trunks
        s, u = row.along(p), row.across(p)
        ground = fit_ground(s, p[:, 2])
        trunks = find_trunks(s, u, p[:, 2] - ground.at(s), slice_m=slice_m, **trunk_options)
        if len(trunks) < 2:
            break
        d = np.array([np.cos(row.heading_rad), np.sin(row.heading_rad)])
        n = np.array([-d[1], d[0]])
        xy = np.asarray(row.origin_xy) + trunks.s_m[:, None] * d + trunks.u_m[:, None] * n
        new = _axis(xy)
        if np.dot([np.cos(new.heading_rad), np.sin(new.heading_rad)], d) < 0:
            new = Row(new.origin_xy, new.heading_rad + np.pi, ())
        row = new
    if len(trunks) == 0:
        raise InputError(f"no trunk found: no narrow vertical column of returns {slice_m[0]:g}-{slice_m[1]:g} m above "
                         "the ground (a cloud cropped above the trunks, or trees without a clear trunk: give the "
                         "trunk positions instead)")
    if len(trunks) > 1:
        check_straight(row, xy, max_bend_deg=max_bend_deg)
    return _tree_row(p, row, ground, trunks, canopy_min_m, canopy_half_width_m, gap_ratio, lone_half_width_m)


def _tree_row(p: np.ndarray, row: Row, ground: GroundModel, trunks: Trunks, canopy_min_m: float,
              canopy_half_width_m: float, gap_ratio: float, lone_half_width_m: float) -> TreeRow:
    s, u = row.along(p), row.across(p)
    h = p[:, 2] - ground.at(s)
    canopy = s[(h > canopy_min_m) & (np.abs(u) <= canopy_half_width_m)]
    ts = trunks.s_m
    bounds = np.array([_boundary(canopy, ts[i], ts[i + 1], gap_ratio) for i in range(ts.size - 1)])
    if ts.size > 1:  # outwards, no neighbour shares the canopy: a tree reaches as far as one trunk spacing
        limits = (float(ts[0] - (ts[1] - ts[0])), float(ts[-1] + (ts[-1] - ts[-2])))
    else:
        limits = (float(ts[0] - lone_half_width_m), float(ts[0] + lone_half_width_m))
    return TreeRow(Row(row.origin_xy, row.heading_rad, tuple(float(x) for x in ts)), ground, trunks, bounds, limits)


def trees_from_positions(xyz: npt.ArrayLike, trunk_xy: npt.ArrayLike, *, canopy_min_m: float = 0.5,
                         canopy_half_width_m: float = 1.5, gap_ratio: float = 0.3,
                         lone_half_width_m: float = 0.75, max_bend_deg: float = MAX_BEND_DEG) -> TreeRow:
    """A :class:`TreeRow` from known trunk positions (UTM x, y; any order): the axis through them, the ground and
    the boundaries from the cloud as :func:`find_trees` computes them. Trees are numbered along the axis."""
    p = np.asarray(xyz, np.float64).reshape(-1, 3)
    t = np.asarray(trunk_xy, np.float64).reshape(-1, 2)
    if t.shape[0] == 0:
        raise InputError("no trunk positions given")
    if p.shape[0] < 100:
        raise InputError(f"{p.shape[0]} points: too few to find the ground in")
    row = _axis(t) if t.shape[0] > 1 else _axis(p[:, :2])
    check_straight(row, t, max_bend_deg=max_bend_deg)
    ground = fit_ground(row.along(p), p[:, 2])
    pts = np.column_stack([t, np.zeros(t.shape[0])])
    s, u = row.along(pts), row.across(pts)
    o = np.argsort(s)
    trunks = Trunks(s[o], u[o], np.zeros(o.size, np.int64))
    return _tree_row(p, row, ground, trunks, canopy_min_m, canopy_half_width_m, gap_ratio, lone_half_width_m)
