"""Per-point features (known shapes) and the pair table / merge of nearby detections."""

import pickle

import numpy as np
import pytest

from mtls.calibrate.learn import MODEL_FORMAT, load_model
from mtls.cluster.pairs import PAIR_FEATURES, merge_pairs, pair_table
from mtls.cluster.pointfeatures import POINT_FEATURES, point_features
from mtls.errors import DataFormatError


def test_point_features_of_a_line_a_plane_and_a_ball():
    rng = np.random.default_rng(0)
    line = np.column_stack([np.linspace(0, 1, 200), np.zeros(200), np.zeros(200)]) + [300000.0, 4600000.0, 300.0]
    plane = np.column_stack([rng.uniform(0, 1, 400), rng.uniform(0, 1, 400), np.zeros(400)])
    ball = rng.normal(size=(400, 3)) * 0.01
    cols = {n: i for i, n in enumerate(POINT_FEATURES)}
    f_line = point_features(line, np.full(200, 50.0))
    f_plane = point_features(plane, np.full(400, 70.0))
    f_ball = point_features(ball, np.where(np.arange(400) % 2, 40.0, 80.0))
    assert f_line.shape == (200, len(POINT_FEATURES))
    assert np.median(f_line[:, cols["linearity"]]) > 0.99
    assert np.median(f_plane[:, cols["planarity"]]) > 0.5 and np.median(f_plane[:, cols["sphericity"]]) < 0.05
    assert np.median(f_ball[:, cols["sphericity"]]) > 0.1
    # the neighbours' reflectance: a line of 50 % everywhere, a ball half 40 % half 80 %
    np.testing.assert_allclose(f_line[:, cols["nn_reflectance_mean_pct"]], 50.0)
    assert f_line[:, cols["nn_share_above_60pct"]].max() == 0.0
    assert 0.2 < np.median(f_ball[:, cols["nn_share_above_60pct"]]) < 0.8
    assert f_ball[:, cols["nn_reflectance_max_pct"]].min() == 80.0
    # spacing of the line is 1/199 m: the 15 neighbours lie at 1..8 steps
    np.testing.assert_allclose(np.median(f_line[:, cols["nn_mean_distance_m"]]), 4.25 / 199, rtol=0.05)
    assert point_features(np.zeros((0, 3)), np.zeros(0)).shape == (0, len(POINT_FEATURES))
    assert point_features(line[:3], np.full(3, 50.0)).shape == (3, len(POINT_FEATURES))


def test_pair_table_and_merge():
    # three detections: 0 and 1 are 4 cm apart, 2 is 1 m away
    xyz = np.array([[0, 0, 0], [0.01, 0, 0], [0.04, 0, 0.0], [0.05, 0, 0], [1, 0, 0], [1.01, 0, 0]], float)
    labels = np.array([5, 5, 7, 7, 9, 9])
    t = np.array([0.0, 0.0, 60.0, 60.0, 0.0, 0.0])
    ids, pairs, x = pair_table(xyz, labels, t)
    np.testing.assert_array_equal(ids, [5, 7, 9])
    np.testing.assert_array_equal(pairs, [[0, 1]])
    assert x.shape == (1, len(PAIR_FEATURES))
    col = dict(zip(PAIR_FEATURES, x[0]))
    assert col["distance_m"] == pytest.approx(0.04) and col["time_apart_s"] == pytest.approx(60.0)
    assert col["union_extent_max_m"] == pytest.approx(0.05) and col["n_points_min"] == 2
    np.testing.assert_array_equal(merge_pairs(labels, ids, pairs, [True]), [5, 5, 5, 5, 9, 9])
    np.testing.assert_array_equal(merge_pairs(labels, ids, pairs, [False]), labels)
    _, p0, x0 = pair_table(xyz, labels)  # without time
    assert x0[0, PAIR_FEATURES.index("time_apart_s")] == 0.0
    assert pair_table(xyz[:2], labels[:2])[1].shape == (0, 2)


def test_an_old_model_file_is_refused(tmp_path):
    import skops.io as sio

    old = tmp_path / "old.skops"
    sio.dump({"mtls_model": MODEL_FORMAT - 1}, old)
    with pytest.raises(DataFormatError, match=f"expected {MODEL_FORMAT}"):
        load_model(old)
    legacy = tmp_path / "old.pkl"
    legacy.write_bytes(pickle.dumps({"mtls_model": 2, "model": None}))
    with pytest.raises(DataFormatError, match="pickle"):
        load_model(legacy)
