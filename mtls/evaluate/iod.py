"""Intersection over detection (IoD) and detection-box overlap counts, from points.

IoD_i = (points of detection i inside any ground-truth box) / (points of detection i)
(Gené-Mola et al. 2019, Section 2.4). Boxes may overlap (touching apples): a point
inside two boxes counts once for IoD and once for each box in the overlap counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import sparse

from mtls.cloud import Boxes

__all__ = ["Overlap", "points_in_boxes", "overlap"]


def points_in_boxes(xyz: npt.ArrayLike, boxes: Boxes) -> tuple[np.ndarray, np.ndarray]:
    """Every (point, box) pair with the point inside the (closed) box: :meth:`Boxes.point_pairs`."""
    return boxes.point_pairs(xyz)


@dataclass(frozen=True)
class Overlap:
    """How detections and ground-truth boxes share points."""

    detection_ids: np.ndarray  #: int64 (D,): detection ids, ascending
    n_points: np.ndarray  #: int64 (D,): points per detection
    n_inside: np.ndarray  #: int64 (D,): points inside any box
    counts: sparse.csr_matrix  #: (D, M) points of detection d inside box m

    @property
    def iod(self) -> np.ndarray:
        """IoD per detection, float64 (D,)."""
        return np.divide(self.n_inside, self.n_points, out=np.zeros(self.n_points.size), where=self.n_points > 0)

    def dominant_box(self, min_points: int = 1) -> np.ndarray:
        """Per detection, the index of the box holding most of its points; -1 below ``min_points``, int64 (D,)."""
        if not self.detection_ids.size or not self.counts.shape[1]:
            return np.full(self.detection_ids.size, -1, np.int64)
        c = self.counts.tocsr()
        best = np.asarray(c.argmax(axis=1)).ravel()
        top = np.asarray(c.max(axis=1).todense()).ravel()
        return np.where(top >= min_points, best, -1).astype(np.int64)


def overlap(xyz: npt.ArrayLike, detection_id: npt.ArrayLike, boxes: Boxes, *,
            pairs: tuple[np.ndarray, np.ndarray] | None = None) -> Overlap:
    """Overlap of per-point detection ids (-1 = none) with ground-truth boxes.

    ``pairs``: :func:`points_in_boxes` of all of ``xyz``, when the caller scores several labellings of
    the same points (a sweep); the overlap is the same as without it.
    """
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    det = np.asarray(detection_id, dtype=np.int64)
    sel = np.flatnonzero(det >= 0)
    ids, inv = np.unique(det[sel], return_inverse=True)
    n_det = ids.size
    n_points = np.bincount(inv, minlength=n_det).astype(np.int64)
    if pairs is None:
        pi, bi = points_in_boxes(p[sel], boxes)
    else:  # the pairs of the labelled points, numbered as in ``sel``
        rank = np.full(det.size, -1, np.int64)
        rank[sel] = np.arange(sel.size)
        keep = rank[pairs[0]] >= 0
        pi, bi = rank[pairs[0][keep]], pairs[1][keep]
    inside_any = np.zeros(sel.size, bool)
    inside_any[pi] = True
    n_inside = np.bincount(inv[inside_any], minlength=n_det).astype(np.int64)
    counts = sparse.csr_matrix((np.ones(pi.size, np.int64), (inv[pi], bi)), shape=(n_det, len(boxes)))
    counts.sum_duplicates()
    return Overlap(ids.astype(np.int64), n_points, n_inside, counts)
