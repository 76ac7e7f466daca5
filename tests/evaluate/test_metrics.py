"""The seven cases of Fig. 6, Table 3's arithmetic and the documented open cases."""

import numpy as np
import pytest

from mtls.cloud import Boxes
from mtls.evaluate.metrics import evaluate_points, score_counts

RNG = np.random.default_rng(0)


def blob(centre, n=40, half=0.02):
    return np.asarray(centre, float) + RNG.uniform(-half, half, (n, 3))


def boxes(centres, half=0.04):
    c = np.asarray(centres, float)
    return Boxes(np.arange(len(c)), c - half, c + half)


def run(dets, truth, **kw):
    xyz = np.concatenate(list(dets)) if dets else np.zeros((0, 3))
    ids = np.concatenate([np.full(len(d), i) for i, d in enumerate(dets)]) if dets else np.zeros(0, int)
    return evaluate_points(xyz, ids, truth, **kw)


A, B, C = [0, 0, 0], [0.07, 0, 0], [0.14, 0, 0]


def test_a_one_detection_over_three_apples():
    det = np.concatenate([blob(A), blob(B), blob(C)])
    s = run([det], boxes([A, B, C]))
    assert (s.tp_l, s.fp_l, s.tp_id, s.fp_id) == (3, 0, 1, 0)


def test_b_one_over_one():
    s = run([blob(A)], boxes([A]))
    assert (s.tp_l, s.fp_l, s.tp_id, s.fp_id) == (1, 0, 1, 0)
    assert s.success_l == s.success_id == s.precision == s.f1 == 1.0


def test_c_two_over_two():
    s = run([blob(A), blob([1, 0, 0])], boxes([A, [1, 0, 0]]))
    assert (s.tp_l, s.fp_l, s.tp_id, s.fp_id) == (2, 0, 2, 0)


def test_d_missed_apple():
    s = run([blob(A)], boxes([A, [1, 0, 0]]))
    assert (s.tp_l, s.tp_id, s.gt) == (1, 1, 2) and s.success_l == 0.5


def test_e_two_detections_of_one_apple():
    s = run([blob(A, half=0.015), blob(np.add(A, 0.01), half=0.015)], boxes([A]))
    assert (s.tp_l, s.fp_l, s.tp_id, s.fp_id, s.multi_detections) == (1, 0, 1, 1, 1)


def test_f_detection_on_no_apple():
    s = run([blob([5, 5, 5])], boxes([A]))
    assert (s.tp_l, s.fp_l, s.tp_id, s.fp_id) == (0, 1, 0, 1)


def test_g_iod_below_half():
    det = np.concatenate([blob(A, n=30), blob([0.5, 0, 0], n=40)])  # 30 / 70 inside
    s = run([det], boxes([A]))
    assert (s.tp_l, s.fp_l, s.tp_id, s.fp_id) == (0, 1, 0, 1)


def test_iod_exactly_half_is_positive():
    det = np.concatenate([blob(A, n=40), blob([0.5, 0, 0], n=40)])
    s = run([det], boxes([A]))
    assert (s.tp_l, s.fp_l) == (1, 0)


def test_table3_tree3_arithmetic():
    s = score_counts(gt=136, tp_l=119, fp_l=13, tp_id=112, fp_id=13)
    assert round(100 * s.success_l, 1) == 87.5
    assert round(100 * s.fdr_l, 1) == 9.8
    assert round(100 * s.success_id, 1) == 82.4
    assert round(100 * s.fdr_id, 1) == 10.4
    assert round(s.f1, 3) == 0.858


@pytest.mark.parametrize("row, expected", [
    # Table 2 (tree 3): counts chosen so the published rates follow; Success_L and FDR_L of S: 87.5 / 11.9
    ((136, 119, 16, 100, 16), (87.5, 11.9, 73.5, 13.8)),
    ((136, 119, 22, 112, 23), (87.5, 15.6, 82.4, 17.0)),
])
def test_table2_rows_from_counts(row, expected):
    gt, tp_l, fp_l, tp_id, fp_id = row
    s = score_counts(gt=gt, tp_l=tp_l, fp_l=fp_l, tp_id=tp_id, fp_id=fp_id)
    got = tuple(round(100 * v, 1) for v in (s.success_l, s.fdr_l, s.success_id, s.fdr_id))
    assert got == expected


def test_open_case_merged_plus_single():
    """A detection over A and B while another detection hits B: the documented matching rule."""
    merged = np.concatenate([blob(A), blob(B)])
    s = run([merged, blob(B, n=30, half=0.01)], boxes([A, B]))
    assert (s.tp_l, s.tp_id, s.fp_id, s.multi_detections) == (2, 2, 0, 0)


def test_many_detections_never_negative():
    dets = [np.concatenate([blob(A), blob(B), blob(C)]) for _ in range(4)]
    s = run(dets, boxes([A, B, C]))
    assert s.tp_id == 3 and s.fp_id == 1 and s.tp_id >= 0


def test_positive_detection_hitting_no_box_enough_is_fp():
    det = np.concatenate([blob(A, n=5, half=0.01), blob(B, n=5, half=0.01), blob(C, n=5, half=0.01)])
    s = run([det], boxes([A, B, C]))  # IoD 1 but < 10 points in each box
    assert (s.tp_l, s.fp_l, s.tp_id, s.fp_id) == (0, 1, 0, 1)


def test_one_to_one_mode():
    merged = np.concatenate([blob(A), blob(B)])
    s = run([merged, blob([5, 5, 5])], boxes([A, B, C]), assignment="one_to_one")
    assert s.tp_id == 1 and s.n_detections == 2 and s.f1 == pytest.approx(2 * 1 / (2 + 3))


def test_empty_inputs():
    s = run([], boxes([A]))
    assert s.tp_l == 0 and s.fp_l == 0 and s.f1 == 0.0
    s = run([blob(A)], Boxes([], np.zeros((0, 3)), np.zeros((0, 3))))
    assert s.fp_l == 1 and s.gt == 0


def test_invariant_to_point_order_and_shift():
    dets = [np.concatenate([blob(A), blob(B)]), blob([5, 5, 5]), blob(C)]
    truth = boxes([A, B, C])
    ref = run(dets, truth)
    xyz = np.concatenate(dets)
    ids = np.concatenate([np.full(len(d), i) for i, d in enumerate(dets)])
    perm = RNG.permutation(len(xyz))
    shift = np.array([336297.0, 4623494.0, 312.0])
    moved = Boxes(truth.ids, truth.min_xyz + shift, truth.max_xyz + shift)
    assert evaluate_points(xyz[perm] + shift, ids[perm], moved) == ref


def _points_in_boxes(parts):
    """Detections from (detection id, box centre, number of points) parts; boxes of side 1 m at x = 0, 2, 4..."""
    xyz, ids = [], []
    rng = np.random.default_rng(0)
    for det, centre_x, n in parts:
        xyz.append(rng.uniform([centre_x - 0.4, -0.4, -0.4], [centre_x + 0.4, 0.4, 0.4], (n, 3)))
        ids.append(np.full(n, det))
    return np.concatenate(xyz), np.concatenate(ids)


def _unit_boxes(n):
    c = np.array([[2.0 * i, 0, 0] for i in range(n)])
    return Boxes(np.arange(n), c - 0.5, c + 0.5)


def test_public_code_assignment_by_hand():
    """ClusterLabelAssignment.m + detection_assesment.m worked by hand on three label-cluster matrices."""
    # (a) cluster 0 over apples A (20 pts) and B (15); cluster 1 over B alone (30): A takes 0, B takes 1: TP 2
    xyz, ids = _points_in_boxes([(0, 0.0, 20), (0, 2.0, 15), (1, 2.0, 30)])
    s = evaluate_points(xyz, ids, _unit_boxes(2), assignment="public_code")
    assert (s.tp_id, s.fp_id, s.tp_l, s.fp_l, s.f1) == (2, 0, 2, 0, 1.0)
    # (b) two single-label clusters on A (30 and 12 points): the larger is kept; TP 1 of P 2, FP_L 0
    xyz, ids = _points_in_boxes([(0, 0.0, 30), (1, 0.0, 12)])
    s = evaluate_points(xyz, ids, _unit_boxes(1), assignment="public_code")
    assert (s.tp_id, s.fp_id, s.tp_l, s.fp_l) == (1, 1, 1, 0) and s.f1 == pytest.approx(2 / 3)
    assert s.fdr_id == 0.5 and s.fdr_l == 0.0
    # (c) ties are kept (greedy maxima by equality): two 20-point clusters on A give TP 2; Hungarian gives 1
    xyz, ids = _points_in_boxes([(0, 0.0, 20), (1, 0.0, 20)])
    assert evaluate_points(xyz, ids, _unit_boxes(1), assignment="public_code").tp_id == 2
    assert evaluate_points(xyz, ids, _unit_boxes(1), assignment="one_to_one").tp_id == 1
    # (d) fewer than 10 points in a box do not count, and a cluster with IoD < 0.5 is dropped entirely
    xyz, ids = _points_in_boxes([(0, 0.0, 9), (1, 0.0, 12), (1, 1.0, 20)])  # x = 1: between the boxes
    s = evaluate_points(xyz, ids, _unit_boxes(2), assignment="public_code")
    assert (s.tp_id, s.tp_l, s.fp_l, s.n_detections) == (0, 0, 2, 2)
