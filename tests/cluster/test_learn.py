import json

import numpy as np
import pytest

import mtls
import mtls.io as mio
from mtls.calibrate.learn import detect_with_model, load_model, merge_close, save_model, train
from mtls.cli.main import main
from mtls.cluster.detect import detect
from mtls.cluster.sphere import fit_sphere
from mtls.errors import DataFormatError
from mtls.evaluate.metrics import evaluate_points
from mtls.params import DetectionParams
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


def _ransac_one_sample_at_a_time(points, seed, iterations=200, inlier_m=0.01, radius_range_m=(0.015, 0.08)):
    """The sphere fit as a plain loop (a sample drawn, its sphere solved by least squares, its inliers counted), as
    mtls fitted it before its samples were scored together: (centre, radius, inliers) or None."""
    p = np.asarray(points, np.float64)
    origin = p.mean(axis=0)
    q = p - origin
    rng = np.random.default_rng(seed)

    def algebraic(s):
        sol = np.linalg.lstsq(np.column_stack([2 * s, np.ones(len(s))]), (s * s).sum(axis=1), rcond=None)[0]
        r2 = sol[3] + sol[:3] @ sol[:3]
        return sol[:3], np.sqrt(r2) if r2 > 0 else np.nan

    best = None
    for _ in range(iterations):
        c, r = algebraic(q[rng.choice(len(q), 4, replace=False)])
        if radius_range_m[0] <= r <= radius_range_m[1]:
            inl = np.abs(np.linalg.norm(q - c, axis=1) - r) <= inlier_m
            if best is None or inl.sum() > best.sum():
                best = inl
    if best is None or best.sum() < 8:
        return None
    c, r = algebraic(q[best])
    return (c + origin, r, int(best.sum())) if radius_range_m[0] <= r <= radius_range_m[1] else None


def test_sphere_fit_scores_its_samples_as_a_loop_would():
    """The fit draws the same samples as a one-at-a-time RANSAC loop and keeps the same one (the first with the
    most inliers): caps, whole spheres, two touching fruit, leaf clutter and a flat patch with no sphere."""
    rng = np.random.default_rng(4)
    clouds = []
    for k in range(40):
        d = rng.normal(size=(rng.integers(20, 600), 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        r = rng.uniform(0.02, 0.05)
        pts = r * d[d[:, 1] < rng.uniform(-0.5, 1.0)] + rng.normal(0, rng.uniform(0.0005, 0.004), (1, 3))
        if k % 4 == 1:  # a second fruit beside it
            pts = np.vstack([pts, pts + [2 * r, 0, 0]])
        if k % 4 == 2:  # leaves around it
            pts = np.vstack([pts, rng.uniform(-0.08, 0.08, (len(pts) // 2, 3))])
        if k % 4 == 3:  # a flat patch
            pts = np.column_stack([rng.uniform(-0.05, 0.05, (len(pts), 2)), np.zeros(len(pts))])
        clouds.append(np.array([336297.0, 4623494.0, 313.0]) + pts)
    found = 0
    for k, pts in enumerate(clouds):
        fit, ref = fit_sphere(pts, seed=k), _ransac_one_sample_at_a_time(pts, seed=k) if len(pts) >= 8 else None
        assert (fit is None) == (ref is None), k
        if fit is not None:
            found += 1
            assert fit.inliers == ref[2], k
            np.testing.assert_allclose(fit.centre, ref[0], rtol=0, atol=1e-9)
            assert abs(fit.radius_m - ref[1]) < 1e-9, k
    assert found >= 25


def test_merge_close():
    xyz = np.array([[0, 0, 0], [0.01, 0, 0], [0.03, 0, 0], [0.04, 0, 0], [1, 0, 0], [1.01, 0, 0]], float)
    labels = np.array([0, 0, 1, 1, 2, 2])
    np.testing.assert_array_equal(merge_close(xyz, labels, 0.05), [0, 0, 0, 0, 2, 2])
    np.testing.assert_array_equal(merge_close(xyz, labels, 0.0), labels)


@pytest.fixture(scope="module")
def trees():
    return [apple_scene(seed=s, n_apples=35, pairs=8, leaves=40_000) for s in (11, 12, 13)]


@pytest.mark.slow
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
    # 35 well-separated apples, 8 of them touching another: Table A1 finds them all, and so must the model
    # trained on two other such trees (one error at most)
    assert base.f1 == 1.0 and cal.f1 >= 0.97 and cal.gt == 35
    assert back.training == model.training and back.params == model.params
    bad = tmp_path / "bad.skops"
    bad.write_bytes(b"not a model")
    with pytest.raises(DataFormatError, match="not an mtls model file"):
        load_model(bad)


@pytest.mark.slow
def test_cli_train_detect_model_and_sphere(trees, tmp_path):
    paths = []
    for k, (c, b) in enumerate(trees[:2]):
        paths.append((mio.write(c, tmp_path / f"t{k}.npz"), mtls.write_boxes(b, tmp_path / f"t{k}.csv")))
    assert main(["-q", "train", *[str(p) for p, _ in paths], "--truth", *[str(b) for _, b in paths],
                 "-o", str(tmp_path / "model.skops")]) == 0
    test = mio.write(trees[2][0], tmp_path / "test.npz")
    assert main(["-q", "detect", str(test), "-o", str(tmp_path / "out"), "--model", str(tmp_path / "model.skops"),
                 "--sphere-fit"]) == 0
    import csv

    with (tmp_path / "out" / "test.detections.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    diam = np.array([float(r["sphere_diameter_m"]) for r in rows])
    # apple_scene's radii are N(38, 3) mm: the median sphere diameter of the 35 apples is 76 mm, give or take
    assert abs(len(rows) - 35) <= 1 and np.isfinite(diam).mean() > 0.9 and 0.070 < np.nanmedian(diam) < 0.082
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
    r = np.asarray(cloud["reflectance"], np.float64)
    apples = dict(zip(rows[0].split(","), rows[3].split(",")))  # the code-65 row, computed again with NumPy
    assert apples["class"] == "apples" and int(apples["n"]) == int((r > 50).sum())
    assert float(apples["mean_pct"]) == pytest.approx(r[r > 50].mean(), abs=0.01)
    boxes = mtls.write_boxes(truth, tmp_path / "b.csv")
    assert main(["-q", "sweep", str(labelled), "--truth", str(boxes), "-o", str(tmp_path / "s"), "--param",
                 "detect.reflectance_min_pct=50:70:10", "--no-fp-filter"]) == 0
    import csv

    with (tmp_path / "s" / "results.csv").open() as fh:
        sweep = [r for r in csv.DictReader(fh) if r["input"] == "pooled"]
    assert [float(r["detect.reflectance_min_pct"]) for r in sweep] == [50.0, 60.0, 70.0]
    for row in sweep:  # each row is the detector at that R_th before FP removal (Fig. 7a), scored directly
        th = float(row["detect.reflectance_min_pct"])
        res = detect(mio.read(labelled), DetectionParams(reflectance_min_pct=th), fp_filter=False)
        assert float(row["f1"]) == pytest.approx(evaluate_points(cloud.xyz, res.labels, truth).f1, abs=1e-6), th
        assert row["fp_filter"] == "false" and row["split"] == "m2"


def test_steps_cli(trees, tmp_path):
    cloud, truth = trees[0]
    src = mio.write(cloud, tmp_path / "c.npz")
    boxes = mtls.write_boxes(truth, tmp_path / "b.csv")
    assert main(["-q", "steps", str(src), "--truth", str(boxes), "-o", str(tmp_path / "steps.json")]) == 0
    rows = json.loads((tmp_path / "steps.json").read_text())
    assert [r["step"] for r in rows] == ["S", "S+M1", "S+M2", "S+M3", "S+FPr", "S+M1+FPr", "S+M2+FPr", "S+M3+FPr"]
