"""Issue 28, item 1: ``<stem>.labels.las`` as large as the answer (mtls.io.labels), its full copy and its source.

One small synthetic tree (``apple_scene``) is detected once per test run in three ways: the default candidates,
``--labels all`` and a tiled, chunked candidates run; and once with its reflectance taken from another column.
The candidates are checked against NumPy's threshold of the file's own reflectance and hashlib's SHA-256 of the
file; the full copy against the candidates by the indices; ``mtls labels expand`` against ``--labels all`` byte
for byte.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

import mtls.io as mio
from mtls.errors import SourceCloudError
from mtls.io.labels import expand_labels, labelled_cloud, read_labels
from mtls.io.las import read_mtls_records
from tests.cluster.scene import apple_scene
from tests.conftest import run_mtls

FLOOR = 60.0  #: R_th of Table A1, the default detector's candidate floor


def _detect(folder: Path) -> Path:
    cloud, boxes = apple_scene(seed=5, n_apples=12, pairs=3, leaves=6_000)
    src = mio.write(cloud, folder / "tree.las")
    mio.write(cloud.with_columns(intensity=np.round(np.asarray(cloud["reflectance"], np.float64) * 2.55)
                                 .astype(np.uint16)).without_columns("reflectance"), folder / "raw.las")
    for out, extra in (("cand", []), ("all", ["--labels", "all"]), ("tiled", ["--tile-m", "0.5", "--chunk-points",
                                                                              "5000"])):
        r = run_mtls("-q", "detect", src, "-o", folder / out, *extra)
        assert r.returncode == 0, r.stderr
    mapped = ["--reflectance-from", "intensity", "--reflectance-scale", str(1 / 2.55)]
    for out, extra in (("raw_cand", []), ("raw_all", ["--labels", "all"])):
        r = run_mtls("-q", "detect", folder / "raw.las", "-o", folder / out, *mapped, *extra)
        assert r.returncode == 0, r.stderr
    from mtls.io.boxes import write_boxes_csv

    write_boxes_csv(boxes, folder / "truth.csv")
    return folder


@pytest.fixture(scope="module")
def runs(built_once):
    return built_once("labels_forms_scene_5", _detect)


def test_the_candidates_are_the_points_past_the_threshold_with_their_index(runs):
    src = mio.read(runs / "tree.las")
    lab = mio.read(runs / "cand" / "tree.labels.las")
    r = np.asarray(src["reflectance"], np.float64)
    above = np.flatnonzero(r >= FLOOR)
    assert 0 < above.size < src.n_points
    assert lab["source_index"].dtype == np.uint32
    np.testing.assert_array_equal(lab["source_index"], above)
    np.testing.assert_array_equal(lab.xyz, src.xyz[above])
    for name in src.column_names:  # every column of the input, as it is there
        np.testing.assert_array_equal(lab[name], src[name][above])
    full = mio.read(runs / "all" / "tree.labels.las")  # today's full copy: the ids on the same points
    np.testing.assert_array_equal(lab["detection_id"], full["detection_id"][above])
    rest = np.setdiff1d(np.arange(src.n_points), above)
    assert (full["detection_id"][rest] == -1).all() and (lab["detection_id"] >= 0).sum() > 100


def test_the_labels_name_their_source_and_its_sha256(runs):
    records = read_mtls_records(runs / "cand" / "tree.labels.las")
    sha = hashlib.sha256((runs / "tree.las").read_bytes()).hexdigest()
    source = records[3]["source"]
    assert Path(source["path"]) == (runs / "tree.las").resolve() and source["relative"] == "../tree.las"
    assert source["sha256"] == sha and source["n_points"] == mio.read(runs / "tree.las").n_points
    assert records[3]["floor_pct"] == FLOOR and records[2]["inputs"]["cloud"]["sha256"] == sha
    assert records[2] == read_mtls_records(runs / "all" / "tree.labels.las")[2]  # the same provenance record
    assert 3 not in read_mtls_records(runs / "all" / "tree.labels.las")


def test_a_tiled_run_writes_the_same_candidates(runs):
    assert (runs / "tiled" / "tree.labels.las").read_bytes() == (runs / "cand" / "tree.labels.las").read_bytes()


@pytest.mark.parametrize("kind", ["cand", "tiled", "raw_cand"])
def test_expand_rebuilds_labels_all_byte_for_byte(runs, kind, tmp_path):
    full = "raw_all" if kind == "raw_cand" else "all"  # raw: the reflectance mapped as the detector mapped it
    stem = "raw" if kind == "raw_cand" else "tree"
    r = run_mtls("labels", "expand", runs / kind / f"{stem}.labels.las", "-o", tmp_path / "full.las")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "full.las").read_bytes() == (runs / full / f"{stem}.labels.las").read_bytes()


def test_the_source_is_read_only_where_it_is_needed(runs, tmp_path):
    first, moved = tmp_path / "first", tmp_path / "moved"
    first.mkdir()
    shutil.copy(runs / "tree.las", first / "tree.las")
    assert run_mtls("-q", "detect", first / "tree.las", "-o", first / "cand").returncode == 0
    shutil.move(first / "cand", moved / "cand")
    (first / "tree.las").unlink()
    labels = moved / "cand" / "tree.labels.las"
    lab = labelled_cloud(labels)  # the candidates alone: no source read (there is none at the recorded paths)
    assert "source_index" not in lab and lab.n_points == mio.read(labels).n_points
    assert labelled_cloud(labels, min_reflectance_pct=70.0).n_points == lab.n_points
    with pytest.raises(SourceCloudError) as missing:
        labelled_cloud(labels, whole=True)
    assert str(labels) in str(missing.value) and str(first / "tree.las") in str(missing.value)
    with pytest.raises(SourceCloudError):
        labelled_cloud(labels, min_reflectance_pct=50.0)  # below the floor: the candidates are not enough
    shutil.copy(runs / "tree.las", moved / "tree.las")  # moved together: found beside, by the relative path
    full = mio.read(runs / "all" / "tree.labels.las")
    assert labelled_cloud(labels, whole=True).equals(full)
    assert labelled_cloud(runs / "all" / "tree.labels.las").equals(full)  # a full copy reads as it is


def test_a_changed_or_missing_source_is_a_clear_error_naming_both_files(runs, tmp_path):
    shutil.copytree(runs / "cand", tmp_path / "cand")
    labels = tmp_path / "cand" / "tree.labels.las"
    src = tmp_path / "tree.las"
    cloud = mio.read(runs / "tree.las")
    mio.write(cloud.with_xyz(cloud.xyz + [0.0, 0.0, 0.01], crs=cloud.crs), src)  # another cloud, the same name
    r = run_mtls("labels", "expand", labels, "-o", tmp_path / "full.las", "--source", src)
    assert r.returncode == 2 and str(labels) in r.stderr and str(src) in r.stderr and "SHA-256" in r.stderr
    assert not (tmp_path / "full.las").exists()
    r = run_mtls("labels", "expand", labels, "-o", tmp_path / "full.las", "--source", tmp_path / "nowhere.las")
    assert r.returncode == 2 and str(labels) in r.stderr and "nowhere.las" in r.stderr and "missing" in r.stderr
    r = run_mtls("labels", "expand", runs / "all" / "tree.labels.las", "-o", tmp_path / "full.las")
    assert r.returncode == 2 and "full copy" in r.stderr


def test_read_labels_of_either_form(runs):
    cand, full = read_labels(runs / "cand" / "tree.labels.las"), read_labels(runs / "all" / "tree.labels.las")
    assert cand.is_candidates and not full.is_candidates and full.source_index is None
    assert cand.source is not None and cand.source.n_points == full.points.n_points
    assert cand.provenance == full.provenance


def test_an_expand_that_fails_half_way_leaves_no_file(runs, tmp_path, monkeypatch):
    """Issue 28, item 6: the full copy is written under a temporary name; a failure while its points are written
    (here the source's second chunk) leaves neither a partial file nor the temporary one."""
    import mtls.io.labels as labels_module

    calls = {"n": 0}
    real = labels_module._mapped

    def failing(cloud, rec, path):
        calls["n"] += 1
        if calls["n"] == 5:  # pass 1 maps the source's 3 chunks; pass 2 fails on its second
            raise OSError("disk full")
        return real(cloud, rec, path)

    monkeypatch.setattr(labels_module, "_mapped", failing)
    with pytest.raises(OSError, match="disk full"):
        expand_labels(runs / "cand" / "tree.labels.las", tmp_path / "full.las", chunk_points=5_000)
    assert calls["n"] == 5 and list(tmp_path.iterdir()) == []


def test_candidates_that_lost_their_source_record_are_refused(runs, tmp_path):
    """``mtls convert`` (or another tool) keeps the columns, not mtls's labels VLR: the file cannot pass for a
    full copy."""
    from mtls.errors import DataFormatError

    r = run_mtls("convert", runs / "cand" / "tree.labels.las", tmp_path / "tree.labels.laz")
    assert r.returncode == 0, r.stderr
    with pytest.raises(DataFormatError, match="without the record naming it"):
        labelled_cloud(tmp_path / "tree.labels.laz")
