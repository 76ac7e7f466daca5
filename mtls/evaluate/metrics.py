"""Localisation and identification metrics, exactly as Gené-Mola et al. (2019), Section 2.4.

A detection is *positive* when IoD >= 0.5. A positive detection *hits* a
ground-truth apple when at least ``min_points_in_box`` of its points lie in that
apple's box (10 in the public MATLAB code, ``LabelClusterMatrix.m``).

Localisation
    TP_L = apples hit by at least one positive detection (a detection over K apples
    gives K); FP_L = detections with IoD < 0.5; Success_L = TP_L / GT;
    FDR_L = FP_L / (TP_L + FP_L).

Identification
    TP_ID = positive detections - ΣN_m; FP_ID = FP_L + ΣN_m; Success_ID = recall =
    TP_ID / GT; FDR_ID = FP_ID / (TP_ID + FP_ID); precision = TP_ID / (TP_ID + FP_ID);
    F1 = 2PR / (P + R).

Rules for the cases the paper leaves open (documented choices):

- ΣN_m = positive detections - (size of a maximum matching between positive
  detections and the apples they hit), each detection identifying at most one
  apple and each apple identified at most once. It equals the paper's Σ(n - 1)
  whenever no apple is hit both by a detection over several apples and by another
  detection; in that case (a detection over apples A and B plus one over B) it
  gives TP_ID = 2, not 1, and it can never go negative.
- A positive detection that hits no apple with ``min_points_in_box`` points (its
  inside points are spread thinly over several boxes) detects nothing: it counts
  in FP_L and FP_ID.

``assignment="one_to_one"``: detections and apples are matched one to one maximising
shared points (Hungarian, scipy's ``linear_sum_assignment``), TP = matches, precision =
TP / detections, recall = TP / GT, F1 = 2·TP / (detections + GT).

``assignment="public_code"`` is the authors' public MATLAB code line by line
(``LabelClusterMatrix.m``, ``ClusterLabelAssignment.m``, ``detection_assesment.m``): the
label-cluster matrix keeps counts of at least ``min_points_in_box`` and clusters with
IoD >= 0.5; each label takes its largest single-label cluster, or else its largest
multi-label cluster; each cluster then keeps its largest label (greedy row and column
maxima, ties kept); TP = the pairs left, TP_L = labels hit, FP_L = clusters hitting
no label, FDR_L = FP_L / (TP_L + FP_L), FDR_ID = (P - TP) / P, F1 = 2·TP / (P + T).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt
from scipy import sparse

from mtls.cloud import Boxes
from mtls.evaluate.iod import Overlap, overlap

__all__ = ["Scores", "score_counts", "score_overlap", "evaluate_points", "visible_boxes", "IOD_THRESHOLD"]

IOD_THRESHOLD = 0.5


def _ratio(a: float, b: float) -> float:
    return float(a) / float(b) if b else 0.0


@dataclass(frozen=True)
class Scores:
    """The localisation/identification table of one evaluation."""

    gt: int
    n_detections: int
    tp_l: int
    fp_l: int
    tp_id: int
    fp_id: int
    multi_detections: int  #: ΣN_m
    success_l: float
    fdr_l: float
    success_id: float
    fdr_id: float
    precision: float
    recall: float
    f1: float
    assignment: str = "paper"

    def as_dict(self) -> dict:
        return asdict(self)

    def table(self) -> str:
        """The table as text, in the paper's units (% and F1)."""
        return (
            f"GT {self.gt}  detections {self.n_detections}  ({self.assignment})\n"
            f"localisation:   TP_L {self.tp_l:4d}  FP_L {self.fp_l:4d}  Success_L {100 * self.success_l:5.1f} %  "
            f"FDR_L {100 * self.fdr_l:5.1f} %\n"
            f"identification: TP_ID {self.tp_id:3d}  FP_ID {self.fp_id:3d}  Success_ID {100 * self.success_id:5.1f} %  "
            f"FDR_ID {100 * self.fdr_id:5.1f} %\n"
            f"precision {100 * self.precision:5.1f} %  recall {100 * self.recall:5.1f} %  F1 {self.f1:.3f}"
        )


def score_counts(*, gt: int, tp_l: int, fp_l: int, tp_id: int, fp_id: int, multi_detections: int | None = None,
                 n_detections: int | None = None) -> Scores:
    """The paper's rates from its counts (reproduces Tables 2 and 3 from their counts)."""
    precision = _ratio(tp_id, tp_id + fp_id)
    recall = _ratio(tp_id, gt)
    f1 = _ratio(2 * precision * recall, precision + recall)
    m = fp_id - fp_l if multi_detections is None else multi_detections
    return Scores(
        gt=gt, n_detections=(tp_id + fp_id) if n_detections is None else n_detections, tp_l=tp_l, fp_l=fp_l,
        tp_id=tp_id, fp_id=fp_id, multi_detections=m, success_l=_ratio(tp_l, gt), fdr_l=_ratio(fp_l, tp_l + fp_l),
        success_id=recall, fdr_id=_ratio(fp_id, tp_id + fp_id), precision=precision, recall=recall, f1=f1,
    )


def score_overlap(ov: Overlap, n_gt: int, *, min_points_in_box: int = 10, iod_threshold: float = IOD_THRESHOLD,
                  assignment: str = "paper") -> Scores:
    """Scores from an :class:`Overlap` and the number of ground-truth apples."""
    if assignment not in ("paper", "one_to_one", "public_code"):
        raise ValueError(f"assignment must be 'paper', 'one_to_one' or 'public_code'; got {assignment!r}")
    n_det = ov.detection_ids.size
    counts = ov.counts.tocsr()
    hits = counts.multiply(counts >= min_points_in_box).tocsr() if n_det else counts
    hits.eliminate_zeros()
    positive = ov.iod >= iod_threshold
    if assignment == "one_to_one":
        from scipy.optimize import linear_sum_assignment

        h = hits.multiply(positive[:, None]).toarray() if n_det and n_gt else np.zeros((n_det, n_gt))
        tp = 0
        if h.size and h.max() > 0:
            rows, cols = linear_sum_assignment(-h)
            tp = int((h[rows, cols] > 0).sum())
        precision, recall = _ratio(tp, n_det), _ratio(tp, n_gt)
        return Scores(gt=n_gt, n_detections=n_det, tp_l=tp, fp_l=n_det - tp, tp_id=tp, fp_id=n_det - tp,
                      multi_detections=0, success_l=recall, fdr_l=_ratio(n_det - tp, n_det), success_id=recall,
                      fdr_id=_ratio(n_det - tp, n_det), precision=precision, recall=recall,
                      f1=_ratio(2 * tp, n_det + n_gt), assignment="one_to_one")
    if assignment == "public_code":
        return _score_public_code(hits, positive, n_det, n_gt)
    pos_hits = hits[np.flatnonzero(positive)] if n_det else hits
    hits_any = np.asarray(pos_hits.sum(axis=1)).ravel() > 0 if pos_hits.shape[0] else np.zeros(0, bool)
    n_pos = int(hits_any.sum())  # positive detections that hit an apple
    empty_pos = int(positive.sum()) - n_pos  # positive but hitting nothing: FP (documented rule)
    tp_l = int((np.asarray(pos_hits.sum(axis=0)).ravel() > 0).sum()) if pos_hits.shape[0] else 0
    fp_l = int((~positive).sum()) + empty_pos
    if n_pos:
        from scipy.sparse.csgraph import maximum_bipartite_matching

        graph = sparse.csr_matrix((pos_hits[hits_any] > 0).astype(np.int8))
        match = maximum_bipartite_matching(graph, perm_type="column")
        matched = int((match >= 0).sum())
    else:
        matched = 0
    multi = n_pos - matched
    tp_id = n_pos - multi
    fp_id = fp_l + multi
    return score_counts(gt=n_gt, tp_l=tp_l, fp_l=fp_l, tp_id=tp_id, fp_id=fp_id, multi_detections=multi,
                        n_detections=n_det)


def _greedy_public_code(lcm: np.ndarray) -> np.ndarray:
    """``ClusterLabelAssignment.m``: the final label x cluster assignment (bool) from the thresholded LCM."""
    lab = lcm > 0
    one_label = lab.sum(axis=0) == 1  # clusters over one label
    col = lab & one_label[None, :]
    crowded = col & (col.sum(axis=1) > 1)[:, None]  # labels with several single-label clusters
    w = np.where(crowded, lcm, 0)
    col_loc = col & (w == w.max(axis=1, initial=0)[:, None])
    assigned = col_loc.sum(axis=1) > 0
    multi = lab & ~col
    w = np.where(multi, lcm, 0)
    multi_loc = ~assigned[:, None] & multi & (w == w.max(axis=1, initial=0)[:, None])
    loc = col_loc | multi_loc
    w = np.where(loc, lcm, 0)
    return loc & (w == w.max(axis=0, initial=0)[None, :])


def _score_public_code(hits: sparse.csr_matrix, positive: np.ndarray, n_det: int, n_gt: int) -> Scores:
    """``detection_assesment.m`` on the label-cluster matrix of ``LabelClusterMatrix.m``."""
    lcm = (hits.multiply(positive[:, None]).T.toarray() if n_det and n_gt else np.zeros((n_gt, n_det)))
    final = _greedy_public_code(lcm)
    clusters_in_label = int((lcm.sum(axis=0) > 1).sum())
    labels_detected = int((lcm.sum(axis=1) > 1).sum())
    tp = int(final.sum())
    fp_l = n_det - clusters_in_label
    return Scores(gt=n_gt, n_detections=n_det, tp_l=labels_detected, fp_l=fp_l, tp_id=tp, fp_id=n_det - tp,
                  multi_detections=(n_det - tp) - fp_l, success_l=_ratio(labels_detected, n_gt),
                  fdr_l=_ratio(fp_l, labels_detected + fp_l), success_id=_ratio(tp, n_gt),
                  fdr_id=_ratio(n_det - tp, n_det), precision=_ratio(tp, n_det), recall=_ratio(tp, n_gt),
                  f1=_ratio(2 * tp, n_det + n_gt), assignment="public_code")


def visible_boxes(truth: Boxes, xyz: npt.ArrayLike, min_points: int) -> Boxes:
    """The truth boxes holding at least ``min_points`` of the cloud's points (all of them when 0).

    A person labelling a cloud boxes the apples it shows; a simulation's or a field count's truth
    also holds the apples the scanner never saw. With ``min_points`` such apples are left out, as
    the paper's labelling leaves them out.
    """
    if min_points <= 0 or len(truth) == 0:
        return truth
    _, box = truth.point_pairs(xyz)  # every box a point lies in (boxes of touching apples overlap)
    counts = np.bincount(box, minlength=len(truth))
    return truth.select(np.flatnonzero(counts >= min_points))


def evaluate_points(xyz: npt.ArrayLike, detection_id: npt.ArrayLike, truth: Boxes, *, min_points_in_box: int = 10,
                    iod_threshold: float = IOD_THRESHOLD, assignment: str = "paper",
                    pairs: tuple[np.ndarray, np.ndarray] | None = None) -> Scores:
    """Score per-point detection ids (-1 none) against ground-truth boxes.

    Parameters
    ----------
    xyz
        Points, shape (N, 3), in the boxes' frame.
    detection_id
        Detection per point, int (N,), -1 for none.
    truth
        One box per labelled apple (GT = ``len(truth)``).
    min_points_in_box
        Points of a detection inside a box for the detection to hit that apple.
    iod_threshold
        IoD for a positive detection (0.5 in the paper).
    assignment
        ``"paper"`` (default, Section 2.4), ``"one_to_one"`` (Hungarian) or ``"public_code"`` (the
        authors' MATLAB scoring).
    pairs
        Every (point, box) pair of ``xyz`` (``truth.point_pairs(xyz)``), to score several labellings of
        the same points without finding them again.
    """
    return score_overlap(overlap(xyz, detection_id, truth, pairs=pairs), len(truth),
                         min_points_in_box=min_points_in_box, iod_threshold=iod_threshold, assignment=assignment)
