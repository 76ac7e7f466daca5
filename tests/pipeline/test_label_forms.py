"""Issue 28, item 1: every consumer of ``mtls detect``'s labels gives the same results from either form.

The tiny twin's first side (the label tests' twin) is detected once per test run twice: the default candidates
(the points past R_th with their ``source_index``) and ``--labels all`` (today's full copy). Each consumer
runs on both; the full copy's result is the reference (what every consumer gave before the candidates form).
The consumers that need the points past no threshold (the trees of ``orchard`` and ``count-views``, the other
returns of ``report``, ``train``'s lower floor, a sweep below R_th, the boxes' visibility) read the source
cloud the candidates name, and so does ``size`` (a fruit's scan lines run on through the returns beside it);
the others (``evaluate``, ``steps`` at R_th, ``label``, which is given the cloud) do not.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mtls.errors import SourceCloudError
from tests.conftest import run_mtls

FORMS = ("candidates", "all")


@pytest.fixture(scope="module")
def forms(twin_factory, built_once):
    """(twin folder, {form: detections folder}) of the tiny twin's first side."""
    twin = twin_factory("tiny", 3, georeference=True).out_dir

    def make(folder: Path) -> dict[str, Path]:
        for form in FORMS:
            r = run_mtls("-q", "detect", twin / "georef_side_1.las", "-o", folder / form, "--labels", form)
            assert r.returncode == 0, r.stderr
        return {form: folder / form for form in FORMS}

    return twin, built_once("label_forms_tiny_3", make)


def labels_of(forms, form: str) -> Path:
    return forms[1][form] / "georef_side_1.labels.las"


def test_the_candidates_are_a_small_part_of_the_row(forms):
    small, full = (labels_of(forms, f).stat().st_size for f in FORMS)
    assert small < 0.05 * full  # R_th 60 % keeps a few per cent of the twin's returns


@pytest.mark.parametrize("min_truth_points", [0, 5])
def test_evaluate(forms, min_truth_points):
    from mtls.pipeline.evaluate import evaluate_labels

    twin = forms[0]
    got = [evaluate_labels(labels_of(forms, f), twin / "truth_boxes.csv", min_truth_points=min_truth_points).as_dict()
           for f in FORMS]
    assert got[0] == got[1] and got[1]["n_detections"] > 0


def test_steps(forms):
    from mtls.pipeline.steps import TIMING_KEYS, steps_file

    rows = [[{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in
             steps_file(labels_of(forms, f), forms[0] / "truth_boxes.csv")] for f in FORMS]
    assert rows[0] == rows[1] and len(rows[1]) == 8 and rows[1][-1]["n_detections"] > 0


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return [{k: v for k, v in r.items() if k != "input"} for r in csv.DictReader(fh)]


def test_sweep_below_and_at_the_floor(forms, tmp_path):
    got = []
    for f in FORMS:
        r = run_mtls("-q", "sweep", labels_of(forms, f), "--truth", forms[0] / "truth_boxes.csv", "--param",
                     "detect.reflectance_min_pct=50,60", "-o", tmp_path / f, "--workers", "1")
        assert r.returncode == 0, r.stderr
        got.append(_rows(tmp_path / f / "results.csv"))
    assert got[0] == got[1] and {r["status"] for r in got[1]} == {"ok"}


def test_orchard(forms, tmp_path):
    for f in FORMS:
        r = run_mtls("-q", "orchard", labels_of(forms, f), "--detections", forms[1][f], "-o", tmp_path / f)
        assert r.returncode == 0, r.stderr
    for suffix in (".trees.csv", ".fruit.csv", ".yield.csv"):
        a, b = ((tmp_path / f / f"georef_side_1{suffix}").read_bytes() for f in FORMS)
        assert a == b, suffix
    assert len((tmp_path / "all" / "georef_side_1.trees.csv").read_text().splitlines()) > 1


def test_size_scanline_diameters(forms):
    from mtls.io.detections import read_table_csv
    from mtls.pipeline.size import _scanline_column

    det = forms[1]["all"] / "georef_side_1.detections.csv"
    table = read_table_csv(det, ("id",))
    got = [_scanline_column([det], [table], [labels_of(forms, f)]) for f in FORMS]
    np.testing.assert_array_equal(got[0], got[1])
    assert np.isfinite(got[1]).any()


def test_count_views_trees(forms):
    from mtls.pipeline.count_views import _tree_assigner

    (_, trunks_c, pts_c), (_, trunks_a, pts_a) = (_tree_assigner(None, labels_of(forms, f)) for f in FORMS)
    np.testing.assert_array_equal(trunks_c, trunks_a)
    np.testing.assert_array_equal(pts_c, pts_a)


def test_report(forms, tmp_path):
    pages = []
    for f in FORMS:
        shutil.copytree(forms[1][f], tmp_path / f / "det")
        shutil.copy(forms[0] / "georef_side_1.las", tmp_path / f / "georef_side_1.las")
    # the candidates name their source: the copy beside them (the twin's own file is the recorded path)
    for f in FORMS:
        r = run_mtls("-q", "report", tmp_path / f / "det", "--markdown", tmp_path / f / "report.md")
        assert r.returncode == 0, r.stderr
        pages.append((tmp_path / f / "report.md").read_text().replace(str(tmp_path / f), "DIR"))
    assert pages[0] == pages[1] and "other returns" in pages[1]


@pytest.mark.slow
def test_train(forms, tmp_path):
    from mtls.pipeline.train import train_files

    truth = forms[0] / "truth_boxes.csv"
    models = [train_files([labels_of(forms, f)] * 2, [truth] * 2, tmp_path / f"{f}.skops") for f in FORMS]
    assert models[0].point_threshold == models[1].point_threshold
    assert models[0].params == models[1].params
    assert models[0].training["cross_validated_f1"] == models[1].training["cross_validated_f1"]


def test_label_review_session(forms, tmp_path):
    from mtls.label.session import Session

    cloud = forms[0] / "georef_side_1.las"
    sessions = [Session(cloud, labels_of(forms, f), tmp_path / f) for f in FORMS]
    np.testing.assert_array_equal(sessions[0].detection_id, sessions[1].detection_id)
    assert [c.id for c in sessions[0].candidates] == [c.id for c in sessions[1].candidates]
    np.testing.assert_array_equal(sessions[0]._cand_boxes, sessions[1]._cand_boxes)
    other = tmp_path / "other.las"
    import mtls.io as mio

    pc = mio.read(cloud)
    mio.write(pc.with_xyz(pc.xyz + [0.0, 0.0, 0.01], crs=pc.crs), other)
    with pytest.raises(SourceCloudError, match="other.las"):
        Session(other, labels_of(forms, "candidates"), tmp_path / "wrong")


def test_pipeline_api(forms, tmp_path):
    import mtls
    from mtls.pipeline.evaluate import evaluate_labels

    twin = forms[0]
    res = {}
    for f in FORMS:
        p = mtls.Pipeline(out=tmp_path / f, cloud=[twin / "georef_side_1.las"], truth=twin / "truth_boxes.csv",
                          detect={"labels": f})
        p.run()
        res[f] = json.loads((tmp_path / f / "evaluate" / "scores.json").read_text())
    want = evaluate_labels(labels_of(forms, "all"), twin / "truth_boxes.csv").as_dict()
    assert {k: v for k, v in res["candidates"].items() if k in want} == want
    assert {k: v for k, v in res["all"].items() if k in want} == want
