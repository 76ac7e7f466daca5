import json

import numpy as np
import pytest

import mtls
import mtls.io as mio
from mtls.cli.main import main
from mtls.cluster.detect import detect
from mtls.cluster.learn import detect_with_model, load_model, merge_close, save_model, train
from mtls.cluster.sphere import fit_sphere
from mtls.errors import DataFormatError
from mtls.evaluate.metrics import evaluate_points
from tests.cluster.scene import apple_scene


def test_sphere_fit_known_answer():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cap = d[d[:, 1] < -0.2]
    pts = np.array([336297.0, 4623494.0, 313.0]) + 0.038 * cap + rng.normal(0, 0.001, (len(cap), 3))
    fit = fit_sphere(pts, seed=1)
    assert fit is not None and abs(fit.radius_m - 0.038) < 0.002
    np.testing.assert_allclose(fit.centre, [336297.0, 4623494.0, 313.0], atol=0.002)
    assert fit_sphere(pts[:5]) is None


def test_merge_close():
    xyz = np.array([[0, 0, 0], [0.01, 0, 0], [0.03, 0, 0], [0.04, 0, 0], [1, 0, 0], [1.01, 0, 0]], float)
    labels = np.array([0, 0, 1, 1, 2, 2])
    np.testing.assert_array_equal(merge_close(xyz, labels, 0.05), [0, 0, 0, 0, 2, 2])
    np.testing.assert_array_equal(merge_close(xyz, labels, 0.0), labels)


@pytest.fixture(scope="module")
def trees():
    return [apple_scene(seed=s, n_apples=35, pairs=8, leaves=40_000) for s in (11, 12, 13)]


def test_train_model_file_and_detect(trees, tmp_path):
    model = train([c for c, _ in trees[:2]], [b for _, b in trees[:2]], point_threshold_grid=(0.5,),
                  eps_grid=(0.03,), min_points_grid=(10, 15), sor_alpha_grid=(1.0,), names=["t1", "t2"])
    assert model.training["clouds"][0]["name"] == "t1" and len(model.training["clouds"][0]["sha256"]) == 64
    assert model.features[0] == "n_points" and model.format_version == 3
    assert model.point_features[0] == "reflectance_pct" and model.pair_features[0] == "distance_m"
    assert model.params.dbscan_min_points in (10, 15) and model.training["grid"]["sor_alpha"] == [1.0]
    path = save_model(model, tmp_path / "m.skops")
    back = load_model(path)
    cloud, truth = trees[2]
    labels = detect_with_model(cloud, back)
    assert np.array_equal(labels, detect_with_model(cloud, model))
    cal = evaluate_points(cloud.xyz, labels, truth)
    base = evaluate_points(cloud.xyz, detect(cloud).labels, truth)
    assert cal.f1 >= base.f1 - 0.02 and cal.f1 > 0.7
    assert back.training == model.training and back.params == model.params
    bad = tmp_path / "bad.skops"
    bad.write_bytes(b"not a model")
    with pytest.raises(DataFormatError, match="not an mtls model file"):
        load_model(bad)


def test_cli_train_detect_model_and_sphere(trees, tmp_path):
    paths = []
    for k, (c, b) in enumerate(trees[:2]):
        paths.append((mio.write(c, tmp_path / f"t{k}.npz"), mtls.write_boxes(b, tmp_path / f"t{k}.csv")))
    assert main(["-q", "train", *[str(p) for p, _ in paths], "--truth", *[str(b) for _, b in paths],
                 "-o", str(tmp_path / "model.skops")]) == 0
    test = mio.write(trees[2][0], tmp_path / "test.npz")
    assert main(["-q", "detect", str(test), "-o", str(tmp_path / "out"), "--model", str(tmp_path / "model.skops"),
                 "--sphere-fit"]) == 0
    header = (tmp_path / "out" / "test.detections.csv").read_text().splitlines()[0]
    assert "sphere_diameter_m" in header
    run = json.loads((tmp_path / "out" / "test.run.json").read_text())
    assert run["split"] == "model"
    assert main(["-q", "train", str(paths[0][0]), "--truth", str(paths[0][1]), str(paths[1][1]),
                 "-o", str(tmp_path / "x.skops")]) == 2


def test_reflectance_and_sweep_cli(trees, tmp_path):
    cloud, truth = trees[0]
    cls = np.where(cloud["reflectance"] > 50, 65, 5).astype(np.uint8)
    labelled = mio.write(cloud.with_columns(classification=cls), tmp_path / "l.las")
    assert main(["-q", "reflectance", str(labelled), "-o", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / "reflectance.png").stat().st_size > 1000
    rows = (tmp_path / "r" / "reflectance.csv").read_text().splitlines()
    assert rows[0] == "class,code,n,mean_pct,std_pct" and len(rows) == 4
    boxes = mtls.write_boxes(truth, tmp_path / "b.csv")
    assert main(["-q", "sweep", str(labelled), "--truth", str(boxes), "-o", str(tmp_path / "s"), "--from", "50",
                 "--to", "70", "--step", "10"]) == 0
    sweep = (tmp_path / "s" / "sweep.csv").read_text().splitlines()
    assert len(sweep) == 4 and (tmp_path / "s" / "sweep.png").is_file()


def test_steps_cli(trees, tmp_path):
    cloud, truth = trees[0]
    src = mio.write(cloud, tmp_path / "c.npz")
    boxes = mtls.write_boxes(truth, tmp_path / "b.csv")
    assert main(["-q", "steps", str(src), "--truth", str(boxes), "-o", str(tmp_path / "steps.json")]) == 0
    rows = json.loads((tmp_path / "steps.json").read_text())
    assert [r["step"] for r in rows] == ["S", "S+M1", "S+M2", "S+M3", "S+FPr", "S+M1+FPr", "S+M2+FPr", "S+M3+FPr"]
