import json

import numpy as np
import pytest

import mtls
import mtls.io as mio
from mtls.cli.main import main
from mtls.cloud import PointCloud
from mtls.cluster.detect import detect
from mtls.errors import ConfigError, DataFormatError
from mtls.evaluate.metrics import evaluate_points
from mtls.params import DetectionParams, detection_params_from_toml
from tests.cluster.scene import apple_scene


@pytest.fixture(scope="module")
def scene():
    return apple_scene()


def test_segmentation_finds_the_apples_and_keeps_stages(scene):
    cloud, truth = scene
    res = detect(cloud, split="none")
    s = evaluate_points(cloud.xyz, res.labels, truth)
    # the scene: 40 apples, 5 of them touching another (apple_scene(pairs=5)): every apple is found, and
    # without a splitter each touching pair is one cluster, so 35 detections identify 35 apples
    assert s.gt == 40 and s.tp_l == 40 and res.n_detections == 35 and s.tp_id == 35
    assert res.labels_segmentation.shape == (cloud.n_points,)
    assert res.threshold_mask.sum() >= res.inlier_mask.sum() > 0
    assert set(res.timings_s) == {"threshold", "outliers", "dbscan", "features", "split", "fp_filter"}


def test_m1_splits_the_touching_pairs(scene):
    cloud, truth = scene
    seg = evaluate_points(cloud.xyz, detect(cloud, split="none", fp_filter=False).labels, truth)
    m1 = evaluate_points(cloud.xyz, detect(cloud, split="m1", fp_filter=False).labels, truth)
    assert seg.tp_id == 35 and m1.tp_id == 40  # the five pairs are split (and M1 over-splits: Table 2)
    assert m1.n_detections > 40 and m1.fdr_id > seg.fdr_id


def test_api_aliases(scene):
    cloud, truth = scene
    res = mtls.detect(cloud, DetectionParams(), split=mtls.SplitMethod.DECISION_TREE)
    s = mtls.score(res, truth, cloud)
    assert s == evaluate_points(cloud.xyz, detect(cloud, split="m2").labels, truth)
    assert (s.gt, s.tp_id, s.n_detections) == (40, 40, 40)  # M2 finds each apple of the scene once


def test_m2_gives_two_apples_to_the_touching_pairs_only(scene):
    cloud, truth = scene
    res = detect(cloud, split="m2")
    assert sorted(res.k_predicted.tolist()) == [1] * 30 + [2] * 5  # 30 lone apples, 5 pairs
    pair_boxes = set(range(35, 40)) | set(range(5))  # apple_scene: apples 35-39 touch apples 0-4
    cov = truth.contains(cloud.xyz[res.labels_segmentation >= 0])
    seg = res.labels_segmentation[res.labels_segmentation >= 0]
    split_ids = res.features_segmentation.ids[res.k_predicted == 2]
    assert set(np.unique(cov[np.isin(seg, split_ids) & (cov >= 0)]).tolist()) == pair_boxes


def test_empty_and_degenerate_inputs():
    empty = PointCloud(np.zeros((0, 3)), {"reflectance": np.zeros(0, np.float32)})
    assert detect(empty).n_detections == 0
    rng = np.random.default_rng(0)
    dark = PointCloud(rng.uniform(0, 1, (500, 3)), {"reflectance": np.full(500, 20.0)})
    res = detect(dark)
    assert res.n_detections == 0 and (res.labels == -1).all()
    noise = PointCloud(rng.uniform(0, 10, (500, 3)), {"reflectance": np.full(500, 80.0)})
    assert detect(noise).n_detections == 0


@pytest.mark.parametrize("cols, match", [
    ({}, "needs a 'reflectance' column"),
    ({"intensity": np.full(10, 200, np.uint16)}, "map it explicitly"),
    ({"reflectance": np.r_[np.full(9, 50.0), np.nan]}, "NaN"),
    ({"reflectance": np.linspace(0, 0.9, 10)}, "0-1 fractions"),
    ({"reflectance": np.linspace(0, 250, 10)}, "raw byte counts"),
])
def test_bad_reflectance(cols, match):
    pc = PointCloud(np.random.default_rng(0).uniform(0, 1, (10, 3)), cols)
    with pytest.raises(DataFormatError, match=match):
        detect(pc)


def test_params_validation_and_toml(tmp_path):
    with pytest.raises(ConfigError, match=r"'dbscan_eps_m' parameter of DetectionParams must be a float in the range"):
        DetectionParams(dbscan_eps_m=-1)
    with pytest.raises(ConfigError, match="sor_k"):
        DetectionParams(sor_k=0)
    good = tmp_path / "d.toml"
    good.write_text("[detect]\nreflectance_min_pct = 55\ndbscan_eps_m = 0.025\nv_k1_m3 = 2e-4\n")
    p = detection_params_from_toml(good)
    assert p.reflectance_min_pct == 55.0 and p.dbscan_eps_m == 0.025 and p.sor_k == 20
    bad = tmp_path / "b.toml"
    bad.write_text("[detect]\nepsilon = 0.03\n")
    with pytest.raises(ConfigError, match="unknown key") as info:
        detection_params_from_toml(bad)
    assert str(bad) in str(info.value)
    syntax = tmp_path / "s.toml"
    syntax.write_text("[detect\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        detection_params_from_toml(syntax)


def test_table_a1_defaults():
    p = DetectionParams()
    assert (p.reflectance_min_pct, p.sor_k, p.sor_alpha, p.dbscan_min_points, p.dbscan_eps_m) == (60, 20, 0, 15, 0.03)
    assert (p.v_k1_m3, p.p_k1, p.r_k1_pct, p.psi_k1, p.p_k2, p.psi_k2, p.v_k2_m3, p.v_k3_m3) == (
        1.5e-4, 85, 67.5, 0.8, 400, 0.6, 1.2e-3, 1.6e-3)
    assert (p.psi_fp, p.r_fp_pct, p.v_fp_m3) == (0.46, 65.25, 1e-3)


def test_cli_detect_and_evaluate(tmp_path, scene, capsys):
    cloud, truth = scene
    src = mio.write(cloud, tmp_path / "tree.laz")
    mtls.write_boxes(truth, tmp_path / "truth.csv")
    out = tmp_path / "out"
    assert main(["detect", str(src), "-o", str(out), "--split", "m3"]) == 0
    for suffix in (".detections.csv", ".detections.geojson", ".labels.las", ".run.json"):
        assert (out / f"tree{suffix}").is_file()
    labels, written = mio.read(out / "tree.labels.las"), mio.read(src)
    # the candidates: the points at or above R_th (Table A1: 60 %), each with its index in the input
    above = np.flatnonzero(np.asarray(written["reflectance"], np.float64) >= 60.0)
    assert "detection_id" in labels and "reflectance" in labels
    np.testing.assert_array_equal(labels["source_index"], above)
    np.testing.assert_array_equal(labels.xyz, written.xyz[above])
    run = json.loads((out / "tree.run.json").read_text())
    assert run["params"]["dbscan_eps_m"] == 0.03 and len(run["inputs"]["cloud"]["sha256"]) == 64
    assert run["counts"]["detections"] > 30 and "dbscan" in run["timings_s"]
    gj = json.loads((out / "tree.detections.geojson").read_text())
    lon, lat, _ = gj["features"][0]["geometry"]["coordinates"]
    assert 0.5 < lon < 1.5 and 41 < lat < 42  # Lleida
    first = {p: (out / f"tree{p}").read_bytes() for p in (".detections.csv", ".detections.geojson", ".labels.las")}
    assert main(["detect", str(src), "-o", str(out), "--split", "m3"]) == 0
    for p, blob in first.items():
        assert (out / f"tree{p}").read_bytes() == blob, f"{p} not byte-identical on a rerun"
    capsys.readouterr()
    assert main(["evaluate", str(out / "tree.labels.las"), "--truth", str(tmp_path / "truth.csv"),
                 "-o", str(tmp_path / "s.json")]) == 0
    assert "Success_L" in capsys.readouterr().out
    assert json.loads((tmp_path / "s.json").read_text())["gt"] == len(truth)


def test_cli_detect_batch_reports_failures(tmp_path, scene):
    cloud, _ = scene
    good = mio.write(cloud.select(np.arange(5000)), tmp_path / "good.npz")
    bad = mio.write(cloud.without_columns("reflectance"), tmp_path / "bad.npz")
    assert main(["detect", str(bad), str(good), "-o", str(tmp_path / "o")]) == 1
    assert (tmp_path / "o" / "good.detections.csv").is_file()


def test_threshold_rule_public_code_keeps_r_above_r_th_only():
    """The public code keeps R > R_th (`ptCloud_all_xyz(:,4) > thresh`): points at exactly 60 % are dropped."""
    from mtls.cluster.detect import _threshold

    r = np.array([59.0, 60.0, 60.0, 61.0, 100.0], np.float32)
    xyz = np.zeros((5, 3))
    assert _threshold(xyz, r, 60.0, "greater")[0].tolist() == [False, False, False, True, True]
    assert _threshold(xyz, r, 60.0, "greater_equal")[0].tolist() == [False, True, True, True, True]
    assert DetectionParams().reflectance_rule == "greater"  # the Table A1 preset follows the public code
    with pytest.raises(ConfigError, match="reflectance_rule"):
        DetectionParams(reflectance_rule="above")


def test_table_a1_preset_uses_the_public_code_segmentation_and_ester_stays_available(scene):
    import dataclasses

    cloud, truth = scene
    p = DetectionParams()
    assert (p.dbscan_core_rule, p.dbscan_growth) == ("more_than", "connected")
    ester = dataclasses.replace(p, reflectance_rule="greater_equal", dbscan_core_rule="at_least",
                                dbscan_growth="core")
    for params in (p, ester):  # both find the 40 apples of the scene with M2
        s = evaluate_points(cloud.xyz, detect(cloud, params).labels, truth)
        assert s.tp_id == 40
