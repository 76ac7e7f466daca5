"""Inputs from files, folders and patterns; truth matched by stem."""

from pathlib import Path

import pytest

import mtls.io as mio
from mtls.errors import UsageError
from mtls.pipeline.inputs import expand_inputs, match_truth, output_stem
from tests.conftest import make_cloud, run_mtls


@pytest.fixture
def tree(tmp_path):
    (tmp_path / "row1").mkdir()
    (tmp_path / "row1" / "deep").mkdir()
    for p in ("row1/b.laz", "row1/a.pcd", "row1/deep/c.npz", "row1/notes.md", "row1/.hidden.las",
              "row1/a.detections.csv", "row1/a.run.json"):
        (tmp_path / p).write_bytes(b"x")
    return tmp_path


def test_folders_patterns_and_files_in_a_stable_order(tree):
    got = expand_inputs([tree / "row1"])
    assert [p.name for p in got] == ["a.pcd", "b.laz"]  # sorted; no outputs, hidden files or other types
    got = expand_inputs([tree / "row1"], recursive=True)
    assert [p.relative_to(tree).as_posix() for p in got] == ["row1/a.pcd", "row1/b.laz", "row1/deep/c.npz"]
    got = expand_inputs([str(tree / "row1" / "*.laz"), tree / "row1" / "a.pcd", tree / "row1"])
    assert [p.name for p in got] == ["b.laz", "a.pcd"]  # items in the order given, duplicates dropped
    got = expand_inputs([str(tree / "**" / "*.npz")], recursive=True)
    assert [p.name for p in got] == ["c.npz"]
    assert [p.name for p in expand_inputs([tree / "row1" / "notes.md"])] == ["notes.md"]  # a file is taken as given


def test_a_folder_or_pattern_with_nothing_is_a_usage_error(tree):
    (tree / "empty").mkdir()
    with pytest.raises(UsageError, match="empty: no cloud file"):
        expand_inputs([tree / "empty"])
    with pytest.raises(UsageError, match="matches no file"):
        expand_inputs([str(tree / "*.xyz")])
    r = run_mtls("detect", tree / "empty", "-o", tree / "out")
    assert r.returncode == 2 and "no cloud file" in r.stderr


def test_truth_by_stem(tmp_path):
    truth = tmp_path / "truth"
    truth.mkdir()
    (truth / "t1.csv").write_text("x")
    (truth / "t2_truth.csv").write_text("x")
    (truth / "t3").mkdir()
    inputs = [tmp_path / "t1.laz", tmp_path / "t2.labels.las", tmp_path / "t3.pcd"]
    assert [p.name for p in match_truth(inputs, [truth])] == ["t1.csv", "t2_truth.csv", "t3"]
    with pytest.raises(UsageError, match="t4.laz"):
        match_truth(inputs + [tmp_path / "t4.laz"], [truth])
    with pytest.raises(UsageError, match="3 input"):
        match_truth(inputs, [truth / "t1.csv", truth / "t1.csv"])
    assert output_stem("tree3.labels.las") == "tree3" and output_stem("a.b.pcd") == "a.b"


def test_detect_takes_a_folder(tmp_path):
    from tests.cluster.scene import apple_scene

    (tmp_path / "in").mkdir()
    for k in range(2):
        mio.write(apple_scene(seed=k, n_apples=8, pairs=0, leaves=2000)[0], tmp_path / "in" / f"t{k}.las")
    mio.write(make_cloud(10), tmp_path / "in" / "skip.ply").rename(tmp_path / "in" / "skip.md")
    r = run_mtls("detect", tmp_path / "in", "-o", tmp_path / "out", "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "out").glob("*.detections.csv")) == ["t0.detections.csv",
                                                                                 "t1.detections.csv"]


def test_info_convert_evaluate_and_steps_take_folders(tmp_path):
    import json

    import mtls
    from tests.cluster.scene import apple_scene

    src = tmp_path / "in"
    truth = tmp_path / "truth"
    src.mkdir()
    truth.mkdir()
    for k in range(2):
        cloud, boxes = apple_scene(seed=k, n_apples=10, pairs=2, leaves=3000)
        mio.write(cloud, src / f"t{k}.npz")
        mtls.write_boxes(boxes, truth / f"t{k}.csv")

    cli = run_mtls
    r = cli("info", "--json", src)
    assert r.returncode == 0 and [d["n_points"] for d in json.loads(r.stdout)] == [
        mio.read(src / "t0.npz").n_points, mio.read(src / "t1.npz").n_points]
    assert cli("convert", src, "-o", tmp_path / "laz", "--to", "laz").returncode == 0
    assert sorted(p.name for p in (tmp_path / "laz").iterdir()) == ["t0.laz", "t1.laz"]
    assert cli("convert", src, "-o", tmp_path / "x").returncode == 2  # -o without --to
    assert cli("detect", tmp_path / "laz", "-o", tmp_path / "det", "--workers", "1").returncode == 0
    r = cli("evaluate", tmp_path / "det", "--truth", truth, "-o", tmp_path / "scores.json")
    assert r.returncode == 0, r.stderr
    scores = json.loads((tmp_path / "scores.json").read_text())
    assert [Path(k).name for k in scores] == ["t0.labels.las", "t1.labels.las"]
    assert all(v["gt"] == 10 and v["tp_id"] == 10 for v in scores.values())  # 10 apples each, M2 finds them
    r = cli("steps", tmp_path / "laz", "--truth", truth, "-o", tmp_path / "steps.json")
    assert r.returncode == 0 and len(json.loads((tmp_path / "steps.json").read_text())) == 2
    r = cli("evaluate", tmp_path / "det", "--truth", tmp_path)  # no <stem>.csv there
    assert r.returncode == 2 and "no truth in" in r.stderr
