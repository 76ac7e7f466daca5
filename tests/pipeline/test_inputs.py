"""Inputs from files, folders and patterns; truth matched by stem."""

import subprocess
import sys

import pytest

import mtls.io as mio
from mtls.errors import UsageError
from mtls.pipeline.inputs import expand_inputs, match_truth, output_stem
from tests.conftest import make_cloud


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
    r = subprocess.run([sys.executable, "-m", "mtls.cli.main", "detect", str(tree / "empty"), "-o",
                        str(tree / "out")], capture_output=True, text=True)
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
    r = subprocess.run([sys.executable, "-m", "mtls.cli.main", "detect", str(tmp_path / "in"), "-o",
                        str(tmp_path / "out"), "--workers", "1"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "out").glob("*.detections.csv")) == ["t0.detections.csv",
                                                                                 "t1.detections.csv"]
