"""The labels as other commands read them: a scripted labeller who knows the twin's truth reviews every detection
through the session's API, and ``mtls evaluate --truth LABELS_DIR/boxes.csv`` (and the LFuji-air folder) scores a
perfect detector (the twin's own apple of each return) F1 1.0 against them: the boxes are the truth."""

import json

import numpy as np
import pytest

from mtls.io.boxes import read_boxes_csv, read_lfuji_boxes
from mtls.label.export import fruit_boxes
from mtls.label.session import Session
from tests.conftest import run_mtls
from tests.label.labeller import Truth, label_by_api

pytestmark = pytest.mark.slow  # the tiny twin, simulated and georeferenced (about 45 s, once per run)


@pytest.fixture(scope="module")
def labelled(twin_review, tmp_path_factory):
    cloud, det, truth_las = twin_review
    out = tmp_path_factory.mktemp("labels") / "labels"
    truth = Truth.of(cloud, truth_las)
    session = Session(cloud, det, out)
    try:
        counts = label_by_api(session, truth)
        fruit = dict(session.state.fruit)
    finally:
        session.close()
    perfect = truth.labelled_cloud(cloud, out.parent / "perfect" / "georef_side_1.labels.las")
    return cloud, det, out, truth, counts, fruit, perfect


def test_the_labeller_meets_every_kind_of_candidate(labelled):
    _, _, out, truth, counts, fruit, _ = labelled
    assert {"accept", "reject", "split", "add"} <= set(counts), counts
    assert len(fruit) == len(truth.members)  # one box per visible apple
    record = json.loads((out / "label.json").read_text())
    assert record["fruit"] == len(fruit) and record["status"]["pending"] == 0
    assert record["actions"] == {op: counts.get(op, 0) for op in record["actions"]}


def test_evaluate_scores_the_truth_f1_one_against_the_labels(labelled, tmp_path):
    cloud, _, out, truth, _, _, perfect = labelled
    r = run_mtls("evaluate", perfect, "--truth", out / "boxes.csv", "-o", tmp_path / "scores.json")
    assert r.returncode == 0, r.stderr
    scores = json.loads((tmp_path / "scores.json").read_text())
    assert scores["gt"] == len(truth.members) and scores["f1"] == 1.0, scores
    # the LFuji-air folder, matched to the labelled cloud by its stem
    r = run_mtls("evaluate", perfect.parent, "--truth", out / "ground_truth", "-o", tmp_path / "lfuji.json")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "lfuji.json").read_text())["f1"] == 1.0


def test_the_three_forms_hold_the_same_boxes(labelled):
    cloud, _, out, _, _, fruit, _ = labelled
    csv_boxes = read_boxes_csv(out / "boxes.csv")
    lfuji = read_lfuji_boxes(out / "ground_truth" / "georef_side_1")
    assert sorted(csv_boxes.ids.tolist()) == sorted(fruit)
    # the corners written as vertices give the same boxes back, to the bit (the folder lists them in name order)
    assert lfuji.select(np.argsort(lfuji.ids)).equals(csv_boxes)
    for fid, f in fruit.items():
        k = csv_boxes.ids.tolist().index(fid)
        assert tuple(csv_boxes.min_xyz[k]) + tuple(csv_boxes.max_xyz[k]) == f.box
    rows = (out / "reviewed.csv").read_text().splitlines()
    assert rows[0] == "id,x_m,y_m,z_m,n_points,status,fruit,probability,review_rank"
    assert all(line.split(",")[5] in ("accepted", "rejected", "split", "merged") for line in rows[1:])


def test_resume_gives_the_same_state_and_export_the_same_bytes(labelled):
    cloud, det, out, _, _, fruit, _ = labelled
    before = (out / "boxes.csv").read_bytes()
    again = Session(cloud, det, out)
    try:
        assert again.state.fruit == fruit and fruit_boxes(again.state).equals(read_boxes_csv(out / "boxes.csv"))
    finally:
        again.journal.close()
    (out / "boxes.csv").unlink()
    r = run_mtls("label", cloud, "--detections", det, "-o", out, "--export")
    assert r.returncode == 0, r.stderr
    assert (out / "boxes.csv").read_bytes() == before


def test_steps_takes_the_labels_as_they_are(labelled, tmp_path):
    cloud, _, out, _, _, _, _ = labelled
    r = run_mtls("steps", cloud, "--truth", out / "boxes.csv", "-o", tmp_path / "steps.json")
    assert r.returncode == 0, r.stderr
    steps = json.loads((tmp_path / "steps.json").read_text())
    assert steps  # Table 2's rows, scored against the labels
