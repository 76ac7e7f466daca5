"""The commands and the API take the same path: mtls evaluate / mtls steps and Pipeline give the same numbers,
and every truth input is read by one function, read_truth (a boxes CSV or an LFuji-air folder)."""

import json

import numpy as np
import pytest

import mtls.io as mio
from mtls.cli.main import main
from mtls.cloud import Boxes, PointCloud
from mtls.errors import DataFormatError
from mtls.io.boxes import read_truth, write_boxes_csv
from mtls.pipeline.evaluate import evaluate_labels
from mtls.pipeline.pipeline import Pipeline
from tests.cluster.scene import apple_scene

OFF = np.array([336297.0, 4623494.0, 312.0])
COUNTS = ("gt", "n_detections", "tp_l", "fp_l", "tp_id", "fp_id", "multi_detections")


def _uniform(rng, lo, hi, n):
    return OFF + rng.uniform(lo, hi, (n, 3))


@pytest.fixture
def hand_labels(tmp_path):
    """Box 1 holds detection 1's 20 points; box 2 three points of no detection; detection 2 lies outside both."""
    rng = np.random.default_rng(0)
    xyz = np.concatenate([_uniform(rng, [0.2, 0.2, 0.2], [0.8, 0.8, 0.8], 20),   # in box 1, detection 1
                          _uniform(rng, [2.2, 0.2, 0.2], [2.8, 0.8, 0.8], 3),    # in box 2, no detection
                          _uniform(rng, [5.2, 0.2, 0.2], [5.8, 0.8, 0.8], 15)])  # in no box, detection 2
    det = np.concatenate([np.full(20, 1), np.full(3, -1), np.full(15, 2)]).astype(np.int32)
    labels = tmp_path / "hand.labels.las"
    mio.write(PointCloud(xyz, {"detection_id": det}, crs="EPSG:25831", frame="utm"), labels)
    truth = tmp_path / "hand_truth.csv"
    write_boxes_csv(Boxes(np.array([1, 2]), OFF + np.array([[0, 0, 0], [2, 0, 0]]),
                          OFF + np.array([[1, 1, 1], [3, 1, 1]])), truth)
    return labels, truth


def _cli_scores(labels, truth, out, *extra):
    assert main(["-q", "evaluate", str(labels), "--truth", str(truth), "-o", str(out), *map(str, extra)]) == 0
    return json.loads(out.read_text())


def test_min_truth_points_leaves_out_a_box_with_fewer_points_hand_counts(hand_labels, tmp_path):
    labels, truth = hand_labels
    # every box counts: GT 2; detection 1 hits box 1 (20 >= 10 points, IoD 1), detection 2 hits nothing (IoD 0)
    everything = _cli_scores(labels, truth, tmp_path / "all.json")
    assert {k: everything[k] for k in COUNTS} == {"gt": 2, "n_detections": 2, "tp_l": 1, "fp_l": 1, "tp_id": 1,
                                                 "fp_id": 1, "multi_detections": 0}
    assert (everything["recall"], everything["precision"], everything["f1"]) == (0.5, 0.5, 0.5)
    # min_truth_points 5: box 2 holds 3 of the cloud's points, fewer than 5: GT 1, the same hits
    visible = _cli_scores(labels, truth, tmp_path / "five.json", "--min-truth-points", 5)
    assert {k: visible[k] for k in COUNTS} == {"gt": 1, "n_detections": 2, "tp_l": 1, "fp_l": 1, "tp_id": 1,
                                              "fp_id": 1, "multi_detections": 0}
    assert visible["recall"] == 1.0 and visible["precision"] == 0.5 and visible["f1"] == pytest.approx(2 / 3)
    # 3 points are enough at min_truth_points 3 (at least N)
    assert _cli_scores(labels, truth, tmp_path / "three.json", "--min-truth-points", 3)["gt"] == 2
    # the command's numbers are those of the function the Pipeline's evaluate stage calls
    for n, doc in ((0, everything), (5, visible)):
        assert evaluate_labels(labels, truth, min_truth_points=n).as_dict() == doc


def _scene(tmp_path):
    """apple_scene's cloud plus three leaf-dark points (R 10 %) in an extra truth box away from the leaves."""
    cloud, boxes = apple_scene(seed=0, n_apples=10, pairs=2, leaves=3000)
    rng = np.random.default_rng(1)
    lost = _uniform(rng, [4.01, 0.01, 1.01], [4.09, 0.09, 1.09], 3)
    xyz = np.concatenate([cloud.xyz, lost])
    refl = np.concatenate([cloud["reflectance"], np.full(3, 10.0, np.float32)])
    path = tmp_path / "row.npz"
    mio.write(PointCloud(xyz, {"reflectance": refl}, crs="EPSG:25831", frame="utm"), path)
    truth = tmp_path / "truth.csv"
    write_boxes_csv(Boxes(np.append(boxes.ids, 99), np.vstack([boxes.min_xyz, OFF + [4.0, 0.0, 1.0]]),
                          np.vstack([boxes.max_xyz, OFF + [4.1, 0.1, 1.1]]), crs="EPSG:25831"), truth)
    return path, truth, len(boxes)


def test_mtls_evaluate_and_steps_equal_the_pipeline_with_min_truth_points(tmp_path):
    cloud, truth, n_apples = _scene(tmp_path)
    res = Pipeline(out=tmp_path / "out", cloud=[cloud], truth=truth, evaluate={"min_truth_points": 5},
                   steps=True).run()
    labels = res.outputs["detect"]["row.labels"]
    mine = _cli_scores(labels, truth, tmp_path / "cli.json", "--min-truth-points", 5)
    assert res.scores == dict(mine, options={"assignment": "paper", "min_points_in_box": 10, "min_truth_points": 5})
    assert mine["gt"] == n_apples  # the extra box holds 3 points, fewer than 5: left out
    # without min_truth_points both count the extra box; its points are below R_th, so no detection hits it
    every = _cli_scores(labels, truth, tmp_path / "cli0.json")
    assert every["gt"] == n_apples + 1 and {k: every[k] for k in COUNTS[1:]} == {k: mine[k] for k in COUNTS[1:]}
    res0 = Pipeline(out=tmp_path / "out0", cloud=[cloud], truth=truth).run()
    assert {k: v for k, v in res0.scores.items() if k != "options"} == every
    # the per-step table: mtls steps --min-truth-points 5 equals the pipeline's steps.json, timings aside
    assert main(["-q", "steps", str(cloud), "--truth", str(truth), "--min-truth-points", "5", "-o",
                 str(tmp_path / "steps.json")]) == 0
    rows = json.loads((tmp_path / "steps.json").read_text())
    assert all("seconds" in r for r in rows)
    timeless = [{k: v for k, v in r.items() if k not in ("seconds", "timings_s")} for r in rows]
    assert timeless == json.loads((tmp_path / "out" / "steps" / "steps.json").read_text())
    assert {r["gt"] for r in rows} == {n_apples}


def test_read_truth_reads_a_boxes_csv_and_an_lfuji_folder(tmp_path):
    boxes = Boxes(np.array([3, 7]), np.array([[0.0, 1.0, 2.0], [10.0, 11.0, 12.0]]),
                  np.array([[0.5, 1.5, 2.5], [10.25, 11.25, 12.25]]))
    csv = write_boxes_csv(boxes, tmp_path / "b.csv")
    got = read_truth(csv)
    np.testing.assert_array_equal(got.ids, [3, 7])
    np.testing.assert_array_equal(got.min_xyz, boxes.min_xyz)
    np.testing.assert_array_equal(got.max_xyz, boxes.max_xyz)
    folder = tmp_path / "lfuji"
    folder.mkdir()
    (folder / "apple_12.txt").write_text("1 2 3\n1.5 2.25 3.5\n1.25 2.5 3\n")  # box [1, 2, 3] - [1.5, 2.5, 3.5]
    (folder / "apple_4.txt").write_text("0,0,0\n0.1,0.2,0.3\n")
    got = read_truth(folder, crs="EPSG:25831")
    order = np.argsort(got.ids)
    np.testing.assert_array_equal(got.ids[order], [4, 12])
    np.testing.assert_allclose(got.min_xyz[order], [[0, 0, 0], [1, 2, 3]])
    np.testing.assert_allclose(got.max_xyz[order], [[0.1, 0.2, 0.3], [1.5, 2.5, 3.5]])
    assert got.crs is not None


def test_read_truth_names_a_point_cloud_and_says_what_truth_is(tmp_path, hand_labels):
    labels, _ = hand_labels
    with pytest.raises(DataFormatError, match="looks like a point cloud \\(LAS\\).*boxes CSV.*LFuji-air") as e:
        read_truth(labels)
    assert e.value.path == str(labels)
    renamed = tmp_path / "cloud.dat"  # a LAS under another name: found by its first bytes
    renamed.write_bytes(labels.read_bytes())
    with pytest.raises(DataFormatError, match="looks like a point cloud \\(LAS\\)"):
        read_truth(renamed)
    other = tmp_path / "other.csv"
    other.write_text("x,y,z\n1,2,3\n")
    with pytest.raises(DataFormatError, match="header lacks.*truth is a boxes CSV or an LFuji-air") as e:
        read_truth(other)
    assert e.value.path == str(other) and e.value.line == 1
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFormatError, match="no files matching.*LFuji-air"):
        read_truth(tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="missing.csv"):
        read_truth(tmp_path / "missing.csv")


def test_mtls_evaluate_with_a_cloud_as_truth_is_an_input_error_naming_it(hand_labels, capsys):
    labels, _ = hand_labels
    assert main(["evaluate", str(labels), "--truth", str(labels)]) == 2
    err = capsys.readouterr().err
    assert f"{labels}: looks like a point cloud (LAS), not ground truth" in err and "--truth" in err
