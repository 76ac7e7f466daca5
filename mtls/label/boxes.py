"""Boxes the labeller proposes: a candidate's box, a split into K fruit, a fruit fitted where the user clicks, and
the places where fruit-like returns lie that no box covers (the "look for misses" view).

All work on arrays (the cloud's ``xyz`` and ``reflectance``); :class:`CloudIndex` answers the neighbourhood
questions with one SciPy kd-tree over the fruit-like points, built once per session.

- :func:`candidate_box`: the axis-aligned box of a detection's points and the fruit-like returns connected to
  them, padded by :data:`PAD_M` (as a person boxes a fruit around its returns, :func:`mtls.sim.compare.label_boxes`).
- :func:`split_boxes`: the detection's points cut into K by the detector's own splitter (seeded K-means,
  :func:`mtls.cluster.split.split_clusters`), each part boxed.
- :func:`fit_box`: the fruit-like returns (reflectance at least :data:`FIT_FLOOR_SHARE` of the floor) connected
  to the clicked point within :data:`GROW_STEP_M` and no farther than :data:`FRUIT_RADIUS_M` from it, boxed
  (each edge at least :data:`MIN_EDGE_SHARE` of the median fruit's); a click where no such return lies gets a
  box of the median fruit's size centred on the click.
- :func:`miss_sites`: DBSCAN clusters of the fruit-like returns (as for a fit) outside every detection and every
  fruit box.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from mtls.cluster.split import split_clusters

__all__ = ["PAD_M", "FRUIT_RADIUS_M", "GROW_STEP_M", "DEFAULT_EDGE_M", "CloudIndex", "points_box", "candidate_box",
           "split_boxes", "fit_box", "miss_sites", "in_box"]

PAD_M = 0.005  #: padding around a fruit's returns, m (label_boxes' 5 mm)
FRUIT_RADIUS_M = 0.08  #: the farthest a fitted fruit's returns lie from the click, m (an apple is 6-9 cm across)
GROW_STEP_M = 0.02  #: returns of one fruit lie within this of each other, m
DEFAULT_EDGE_M = 0.075  #: the edge of a box added where no fruit-like return lies and no fruit is known yet, m
MIN_FIT_POINTS = 3  #: fewer fruit-like returns than this: the click's box is the median fruit's size
CROP_CELL_M = 0.25  #: the cells the cloud is sorted into for crops, m
#: a return is fruit-like for a fit at this share of the detector's threshold: a missed fruit is one whose returns
#: fell below it (on the twins the apples' median reflectance is 41 %, the leaves' 26 %, R_th 60 %)
FIT_FLOOR_SHARE = 0.6
#: a fitted box is at least this share of the median fruit's edge along each axis, centred on its returns (a fruit
#: seen by a few returns is still a fruit's size)
MIN_EDGE_SHARE = 0.8


def points_box(xyz: np.ndarray, pad_m: float = PAD_M) -> tuple[float, ...]:
    """The padded axis-aligned box of points (N >= 1, shape (N, 3)) as xmin, ymin, zmin, xmax, ymax, zmax."""
    lo, hi = xyz.min(axis=0) - pad_m, xyz.max(axis=0) + pad_m
    return tuple(float(v) for v in (*lo, *hi))


def in_box(xyz: np.ndarray, box: tuple[float, ...] | list[float]) -> np.ndarray:
    """Mask of the points inside the closed box."""
    b = np.asarray(box, np.float64)
    return np.all((xyz >= b[:3]) & (xyz <= b[3:]), axis=1)


def candidate_box(xyz: np.ndarray, index: CloudIndex | None = None, *,
                  default_edge_m: float = DEFAULT_EDGE_M) -> tuple[float, ...]:
    """The box proposed for one detection: its points and, with ``index``, the fruit-like returns connected to them.

    A detection holds the returns above the detector's threshold, often the fruit's bright cap; the proposal adds
    the returns at :data:`FIT_FLOOR_SHARE` of the threshold that connect to the detection's points within
    :data:`GROW_STEP_M` and lie within :data:`FRUIT_RADIUS_M` of their centre (the fruit's dimmer flanks), and
    gives each edge at least :data:`MIN_EDGE_SHARE` of ``default_edge_m``, as :func:`fit_box` does for a click.
    """
    if index is None or index.tree is None:
        return points_box(xyz)
    c = xyz.mean(axis=0)
    near = np.asarray(index.tree.query_ball_point(c, FRUIT_RADIUS_M), np.int64)
    p = np.vstack([xyz, index.xyz[index.fit_like[near]]]) if near.size else xyz
    comp = _components(p)
    keep = np.isin(comp, comp[: xyz.shape[0]])
    return _at_least(points_box(p[keep]), MIN_EDGE_SHARE * default_edge_m)


def _at_least(box: tuple[float, ...], edge_m: float) -> tuple[float, ...]:
    """The box widened about its centre so that each edge is at least ``edge_m``."""
    b = np.asarray(box)
    mid, half = (b[:3] + b[3:]) / 2, np.maximum((b[3:] - b[:3]) / 2, edge_m / 2)
    return tuple(float(v) for v in (*(mid - half), *(mid + half)))


def split_boxes(xyz: np.ndarray, k: int, *, seed: int = 0) -> list[tuple[float, ...]]:
    """Boxes of the ``k`` parts of one detection's points by seeded K-means (the detector's splitter).

    Parameters
    ----------
    xyz
        The detection's points, (N, 3), N >= k.
    k
        The parts, 2-4.
    seed
        K-means' seed (the detector's ``kmeans_seed``).

    Returns
    -------
    list of box tuples, in the order of each part's lowest point index (the splitter's order).
    """
    p = np.ascontiguousarray(xyz, np.float64)
    labels = split_clusters(p, np.zeros(p.shape[0], np.int64), np.array([0]), np.array([k]), seed=seed, n_init=10)
    parts = [np.flatnonzero(labels == lab) for lab in dict.fromkeys(labels.tolist())]  # first-seen order
    return [points_box(p[idx]) for idx in parts if idx.size]


class CloudIndex:
    """The cloud's points sorted into cells (for crops) and a kd-tree of its fruit-like returns (for fits and misses).

    Parameters
    ----------
    xyz
        Every point, (N, 3), float64.
    reflectance_pct
        Reflectance per point, %, (N,).
    floor_pct
        A return at least this reflective is fruit-like.
    """

    def __init__(self, xyz: np.ndarray, reflectance_pct: np.ndarray, floor_pct: float) -> None:
        from scipy.spatial import cKDTree

        self.xyz = np.ascontiguousarray(xyz, np.float64)
        self.reflectance = np.asarray(reflectance_pct, np.float32)
        self.floor_pct = float(floor_pct)
        # a grid of CROP_CELL_M cells: a crop gathers the cells it overlaps (one run of keys per x, y column)
        self.origin = self.xyz.min(axis=0) if self.xyz.size else np.zeros(3)
        cells = np.floor((self.xyz - self.origin) / CROP_CELL_M).astype(np.int64)
        self.dims = cells.max(axis=0) + 1 if cells.size else np.ones(3, np.int64)
        key = (cells[:, 0] * self.dims[1] + cells[:, 1]) * self.dims[2] + cells[:, 2]
        self.by_cell = np.argsort(key, kind="stable")
        self.sorted_key = key[self.by_cell]
        self.fruit_like = np.flatnonzero(self.reflectance >= self.floor_pct)
        self.fit_like = np.flatnonzero(self.reflectance >= FIT_FLOOR_SHARE * self.floor_pct)
        self.tree = cKDTree(self.xyz[self.fit_like]) if self.fit_like.size else None

    def crop(self, centre: npt.ArrayLike, half_m: float) -> np.ndarray:
        """Indices of the points within ``half_m`` of ``centre`` along every axis (a cube), ascending."""
        c = np.asarray(centre, np.float64)
        lo = np.maximum(np.floor((c - half_m - self.origin) / CROP_CELL_M).astype(np.int64), 0)
        hi = np.minimum(np.floor((c + half_m - self.origin) / CROP_CELL_M).astype(np.int64), self.dims - 1)
        parts = []
        for ix in range(lo[0], hi[0] + 1):
            for iy in range(lo[1], hi[1] + 1):
                base = (ix * self.dims[1] + iy) * self.dims[2]
                a, b = np.searchsorted(self.sorted_key, [base + lo[2], base + hi[2] + 1])
                parts.append(self.by_cell[a:b])
        idx = np.sort(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
        keep = np.all(np.abs(self.xyz[idx] - c) <= half_m, axis=1)
        return idx[keep]

    def nearest_fruit_like(self, xy: npt.ArrayLike, radius_m: float = 0.1) -> np.ndarray | None:
        """The fruit-like return nearest to a top-view position (x, y) within ``radius_m``, or None."""
        if self.fit_like.size == 0:
            return None
        q = np.asarray(xy, np.float64)
        p = self.xyz[self.fit_like]
        d = np.hypot(p[:, 0] - q[0], p[:, 1] - q[1])
        k = int(np.argmin(d))
        return p[k].copy() if d[k] <= radius_m else None

    def fit_box(self, at: npt.ArrayLike, default_edge_m: float = DEFAULT_EDGE_M) -> tuple[float, ...]:
        """See :func:`fit_box`."""
        return fit_box(self, at, default_edge_m=default_edge_m)


def fit_box(index: CloudIndex, at: npt.ArrayLike, *, default_edge_m: float = DEFAULT_EDGE_M) -> tuple[float, ...]:
    """A fruit box where the user clicked: the connected fruit-like returns around ``at`` (module notes).

    Parameters
    ----------
    index
        The session's :class:`CloudIndex`.
    at
        The clicked position (x, y, z), the cloud's CRS.
    default_edge_m
        The cube's edge when no fruit-like return is near (the median fruit's edge, once there are fruit).
    """
    c = np.asarray(at, np.float64).reshape(3)
    if index.tree is not None:
        near = np.asarray(index.tree.query_ball_point(c, FRUIT_RADIUS_M), np.int64)
        if near.size >= MIN_FIT_POINTS:
            p = index.xyz[index.fit_like[near]]
            comp = _components(p)
            grown = np.flatnonzero(comp == comp[int(np.argmin(np.linalg.norm(p - c, axis=1)))])
            if grown.size >= MIN_FIT_POINTS:
                return _at_least(points_box(p[grown]), MIN_EDGE_SHARE * default_edge_m)
    h = default_edge_m / 2
    return tuple(float(v) for v in (*(c - h), *(c + h)))


def _components(p: np.ndarray) -> np.ndarray:
    """Component of each point of ``p`` when points within :data:`GROW_STEP_M` of each other are connected."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(p).query_pairs(GROW_STEP_M, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])) if len(pairs) else ([], ([], [])),
                   shape=(len(p), len(p)))
    return connected_components(g, directed=False)[1]


def miss_sites(index: CloudIndex, claimed: np.ndarray, boxes: list[tuple[float, ...]], *, eps_m: float = 0.015,
               min_points: int = 8) -> list[tuple[float, ...]]:
    """Centres of the clusters of fruit-like returns that no detection holds and no fruit box covers.

    Parameters
    ----------
    index
        The session's :class:`CloudIndex`.
    claimed
        bool (N,): the points of some detection.
    boxes
        The fruit boxes so far.
    eps_m, min_points
        DBSCAN's ε and minPts for the clusters (a fruit's returns lie within 2 cm of each other).

    Returns
    -------
    list of (x, y, z), the clusters' mean positions, largest cluster first.
    """
    from mtls.cluster.dbscan import dbscan

    idx = index.fit_like[~claimed[index.fit_like]]
    p = index.xyz[idx]
    for b in boxes:
        if p.shape[0] == 0:
            break
        p = p[~in_box(p, b)]
    if p.shape[0] < min_points:
        return []
    labels, _ = dbscan(p, eps_m=eps_m, min_points=min_points)
    ok = labels >= 0
    if not ok.any():
        return []
    ids, counts = np.unique(labels[ok], return_counts=True)
    sums = np.zeros((ids.size, 3))
    pos = np.searchsorted(ids, labels[ok])
    np.add.at(sums, pos, p[ok])
    centres = sums / counts[:, None]
    order = np.lexsort((ids, -counts))
    return [tuple(float(v) for v in centres[k]) for k in order]
