"""Per-tree and per-fruit tables of a row: counts, sizes, fruit heights and canopy geometry.

For each tree of a :class:`~mtls.orchard.trees.TreeRow` (points and fruit assigned by
``tree_of``), one row of:

- ``tree_id``, ``x_m``, ``y_m``: the tree and its trunk (the cloud's CRS, UTM);
- ``fruit``: detections on the tree (the fruit the scanner found); with truth boxes, ``truth_fruit``: the
  labelled fruit whose box centre is on the tree, by the same rule (``tree_of``), so the two counts of a tree
  are of one and the same tree; ``fruit_diameter_mean_m`` and ``fruit_diameter_sd_m`` from the
  detections' sizes when known (a sphere fit, the scan lines or the cameras), else NaN;
  ``fruit_height_mean_m``: mean height of the fruit above the local ground;
- the canopy, from the tree's returns more than ``canopy_min_m`` above the ground:
  ``canopy_height_m`` (99th percentile of the height above ground), ``canopy_width_m`` across the
  row and ``canopy_length_m`` along it (1st-99th percentile spans), ``cross_section_m2`` (the
  canopy's silhouette on the vertical plane along the row: occupied ``voxel_m`` squares),
  ``volume_voxels_m3`` (occupied ``voxel_m`` cubes, 5 cm by default) and ``volume_hull_m3`` (the
  convex hull of the canopy returns);
- ``returns``: the tree's returns.

Tree ids count from 0 along the row axis (``tree_of``), in every table (trees, fruit, yield, the report).

The fruit table has one row per detection: ``id`` (as in the detections CSV), ``tree_id`` (-1
outside every tree), ``x_m``, ``y_m``, ``z_m``, ``height_m`` above the ground and ``diameter_m``
(NaN when unknown).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from mtls.orchard.trees import TreeRow

__all__ = ["tree_table", "fruit_table", "block_summary", "count_regression", "VOXEL_M"]

VOXEL_M = 0.05  #: voxel side of the canopy volume and cross-section, m


def _span(v: np.ndarray) -> float:
    return float(np.percentile(v, 99) - np.percentile(v, 1)) if v.size else float("nan")


def _hull_volume(p: np.ndarray) -> float:
    if p.shape[0] < 4:
        return 0.0
    from scipy.spatial import ConvexHull, QhullError

    try:
        return float(ConvexHull(p - p.mean(axis=0)).volume)
    except QhullError:  # flat or degenerate
        return 0.0


def fruit_table(trees: TreeRow, ids: npt.ArrayLike, xyz: npt.ArrayLike,
                diameter_m: npt.ArrayLike | None = None) -> list[dict[str, Any]]:
    """One dict per detection (see the module notes)."""
    p = np.asarray(xyz, np.float64).reshape(-1, 3)
    tree = trees.tree_of(p)
    h = trees.height_above_ground(p)
    d = np.full(p.shape[0], np.nan) if diameter_m is None else np.asarray(diameter_m, np.float64)
    return [{"id": int(i), "tree_id": int(t), "x_m": float(x), "y_m": float(y), "z_m": float(z),
             "height_m": float(hh), "diameter_m": float(dd)}
            for i, t, (x, y, z), hh, dd in zip(np.asarray(ids).tolist(), tree, p, h, d)]


def tree_table(trees: TreeRow, cloud_xyz: npt.ArrayLike, fruit: list[dict[str, Any]], *,
               canopy_min_m: float = 0.5, voxel_m: float = VOXEL_M,
               truth_xyz: npt.ArrayLike | None = None) -> list[dict[str, Any]]:
    """One dict per tree (see the module notes), from the row's cloud and its :func:`fruit_table`; with
    ``truth_xyz`` (the labelled fruit's centres) the ``truth_fruit`` column too."""
    p = np.asarray(cloud_xyz, np.float64).reshape(-1, 3)
    tree = trees.tree_of(p)
    s, u = trees.row.along(p), trees.row.across(p)
    h = p[:, 2] - trees.ground.at(s)
    f_tree = np.array([f["tree_id"] for f in fruit], np.int64)
    f_h = np.array([f["height_m"] for f in fruit], np.float64)
    f_d = np.array([f["diameter_m"] for f in fruit], np.float64)
    t_tree = None if truth_xyz is None else trees.tree_of(np.asarray(truth_xyz, np.float64).reshape(-1, 3))
    rows = []
    for k, (x, y) in enumerate(trees.trunk_xy):
        mine = tree == k
        canopy = mine & (h > canopy_min_m)
        cs, cu, ch = s[canopy], u[canopy], h[canopy]
        vox = np.unique(np.floor(np.column_stack([cs, cu, ch]) / voxel_m).astype(np.int64), axis=0)
        sil = np.unique(np.floor(np.column_stack([cs, ch]) / voxel_m).astype(np.int64), axis=0)
        on = f_tree == k
        sizes = f_d[on & np.isfinite(f_d)]
        row: dict[str, Any] = {"tree_id": k, "x_m": float(x), "y_m": float(y), "fruit": int(on.sum())}
        if t_tree is not None:
            row["truth_fruit"] = int((t_tree == k).sum())
        rows.append(row | {
            "fruit_diameter_mean_m": float(sizes.mean()) if sizes.size else float("nan"),
            "fruit_diameter_sd_m": float(sizes.std()) if sizes.size > 1 else float("nan"),
            "fruit_height_mean_m": float(f_h[on].mean()) if on.any() else float("nan"),
            "canopy_height_m": float(np.percentile(ch, 99)) if ch.size else float("nan"),
            "canopy_width_m": _span(cu), "canopy_length_m": _span(cs),
            "cross_section_m2": float(sil.shape[0] * voxel_m ** 2),
            "volume_voxels_m3": float(vox.shape[0] * voxel_m ** 3),
            "volume_hull_m3": _hull_volume(p[canopy]),
            "returns": int(mine.sum()),
        })
    return rows


def block_summary(rows_by_name: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One dict per row of the block (its name, trees, fruit, fruit per tree), then the block's total."""
    out: list[dict[str, Any]] = []
    for name, trees in rows_by_name.items():
        fruit = sum(t["fruit"] for t in trees)
        out.append({"row": name, "trees": len(trees), "fruit": fruit,
                    "fruit_per_tree": fruit / len(trees) if trees else float("nan")})
    n_trees = sum(r["trees"] for r in out)
    n_fruit = sum(r["fruit"] for r in out)
    out.append({"row": "block", "trees": n_trees, "fruit": n_fruit,
                "fruit_per_tree": n_fruit / n_trees if n_trees else float("nan")})
    return out


def count_regression(true_counts: npt.ArrayLike, lidar_counts: npt.ArrayLike) -> tuple[float, float]:
    """(slope, R²) of LiDAR counts against true counts per tree, the line through the origin.

    slope = Σxy / Σx² (the share of the fruit the scanner counts); R² = 1 - Σ(y - slope·x)² / Σ(y - ȳ)²,
    the share of the between-tree variance the line explains (as the mango yield seed reports its
    LiDAR counts against harvest counts). NaN when the true counts are all zero or the LiDAR counts
    do not vary.
    """
    x = np.asarray(true_counts, np.float64)
    y = np.asarray(lidar_counts, np.float64)
    if x.shape != y.shape or x.size == 0:
        raise ValueError(f"need as many true as LiDAR counts, at least one; got {x.shape} and {y.shape}")
    sxx = float(x @ x)
    if sxx == 0:
        return float("nan"), float("nan")
    slope = float(x @ y) / sxx
    ss_tot = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - float(((y - slope * x) ** 2).sum()) / ss_tot if ss_tot > 0 else float("nan")
    return slope, r2
