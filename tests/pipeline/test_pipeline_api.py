"""mtls.Pipeline in this process, on a small cloud: the success path (the detector's answer, the scores, the
cache) and the failure paths (a bad option at construction, an input the detect stage cannot read)."""

from __future__ import annotations

import json

import pytest

import mtls
from mtls.errors import ConfigError, InputError
from mtls.params import DetectionParams
from tests.cluster.scene import apple_scene


@pytest.fixture(scope="module")
def row(tmp_path_factory):
    d = tmp_path_factory.mktemp("api")
    cloud, truth = apple_scene(seed=7, n_apples=12, pairs=3, leaves=5000)
    mtls.write(cloud, d / "row.las")
    mtls.write_boxes(truth, d / "truth.csv")
    return d / "row.las", d / "truth.csv", len(truth)


def test_a_pipeline_on_a_cloud_detects_scores_and_caches(row, tmp_path):
    las, truth, n_truth = row
    pipe = mtls.Pipeline(out=tmp_path / "out", cloud=[las], truth=truth,
                         detect={"split": "m1", "fp_filter": False, "reflectance_min_pct": 55})
    # a pipeline joins the views of one fruit unless told otherwise (mtls run's default; mtls detect's is the paper's)
    assert pipe.params == DetectionParams(reflectance_min_pct=55.0, join="passes")
    assert mtls.Pipeline(out=tmp_path / "p", cloud=[las], detect={"join": "none"}).params == DetectionParams()
    res = pipe.run()
    assert res.stages["detect"] == "ran" and res.stages["evaluate"] == "ran"
    # the detector called directly on the same cloud and settings finds the same detections
    ref = mtls.detect(mtls.read(las), DetectionParams(reflectance_min_pct=55.0, join="passes"), split="m1",
                      fp_filter=False)
    assert res.detections == len(ref.detections) > 0
    run = json.loads(res.outputs["detect"]["row.run"].read_text())
    assert run["split"] == "m1" and run["fp_filter"] is False
    assert res.scores is not None and res.scores["gt"] == n_truth  # every box of the scene counts (min_truth_points 0)
    again = mtls.Pipeline(out=tmp_path / "out", cloud=[las], truth=truth,
                          detect={"split": "m1", "fp_filter": False, "reflectance_min_pct": 55}).run()
    assert again.stages["detect"] == "cached" and again.detections == res.detections


def test_a_bad_option_fails_at_construction_not_in_run(row, tmp_path):
    las, _, _ = row
    # defect (a)'s reproduction: Pipeline(cloud=[...], detect={"split": "m4"}).run() raised AttributeError
    with pytest.raises(ConfigError) as exc:
        mtls.Pipeline(out=tmp_path / "out", cloud=[las], detect={"split": "m4"}).run()
    assert exc.value.key == "split" and "Got 'm4' instead" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        mtls.Pipeline(out=tmp_path / "out", cloud=[las], detect={"tile_m": -1})
    assert exc.value.key == "tile_m"
    assert not (tmp_path / "out").exists()


def test_a_detect_stage_failure_names_the_input(row, tmp_path):
    las, _, _ = row
    bad = tmp_path / "broken.las"
    bad.write_bytes(b"LASF" + b"\0" * 50)  # a LAS signature and a truncated header
    pipe = mtls.Pipeline(out=tmp_path / "out", cloud=[las, bad])
    with pytest.raises(InputError) as exc:  # the batch report's failed item (an AttributeError before)
        pipe.run()
    msg = str(exc.value)
    assert msg.startswith(f"detect failed on {bad}") and "internal error" not in msg
    assert (tmp_path / "out" / "detect" / "failed").is_dir()
    # the good cloud of the batch was done all the same
    assert (tmp_path / "out" / "detect" / "row.detections.csv").is_file()
