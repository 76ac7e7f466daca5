"""Sweeps: grids over any setting, each stage run once per distinct setting, the same scores as detect + evaluate."""

import dataclasses
import json

import numpy as np
import pytest

import mtls
import mtls.io as mio
from mtls.cluster.detect import STAGE_PARAMS, detect, stage_key
from mtls.errors import ConfigError
from mtls.evaluate.metrics import evaluate_points
from mtls.evaluate.sweep import Range, expand_grid, parse_grid, parse_param_shorthand, pooled_scores, sweep_cloud
from mtls.params import DetectionParams, tomllib
from tests.cluster.scene import apple_scene
from tests.conftest import run_mtls, run_mtls_process


def cli(*args):
    return run_mtls(*args)


@pytest.fixture(scope="module")
def scene():
    return apple_scene(seed=21, n_apples=30, pairs=8, leaves=30_000)


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    d = tmp_path_factory.mktemp("labelled")
    for s in (31, 32):
        c, b = apple_scene(seed=s, n_apples=25, pairs=6, leaves=25_000)
        mio.write(c, d / f"t{s}.las")
        mtls.write_boxes(b, d / f"t{s}.csv")
    return d


def test_every_detector_parameter_belongs_to_exactly_one_stage():
    names = [f for fields in STAGE_PARAMS.values() for f in fields]
    assert sorted(names) == sorted(f.name for f in dataclasses.fields(DetectionParams))
    assert len(names) == len(set(names))
    p = DetectionParams()
    # a stage's key holds its own values and those of every stage above it, in order
    assert stage_key(p, "points") == (60.0, "greater", 20, 0.0)
    assert stage_key(p, "segments")[:4] == stage_key(p, "points") and stage_key(p, "segments")[4:6] == (15, 0.03)


def test_each_combination_equals_detect_and_evaluate_and_each_stage_runs_once_per_setting(scene):
    cloud, truth = scene
    grid = parse_grid({"detect": {"reflectance_min_pct": [55, 65], "dbscan_eps_m": [0.02, 0.03]},
                       "split": ["none", "m1", "m2", "m3"], "fp_filter": [True, False]})
    combos = expand_grid(grid)
    assert len(combos) == 2 * 2 * 4 * 2
    rows = sweep_cloud(cloud, truth, combos)
    for c, row in zip(combos, rows):
        res = detect(cloud, c.params, split=c.split, fp_filter=c.fp_filter)
        s = evaluate_points(cloud.xyz, res.labels, truth)
        assert row["combination"] == c.index
        assert (row["tp_l"], row["fp_l"], row["tp_id"], row["fp_id"], row["n_detections"]) == \
            (s.tp_l, s.fp_l, s.tp_id, s.fp_id, s.n_detections), c.label()
        assert row["f1"] == s.f1
    ran = [stage for row in rows for stage in row["stages_run"]]
    assert ran.count("points") == 2  # one per R_th
    assert ran.count("segments") == 4  # one per (R_th, eps)
    assert ran.count("split") == 16  # one per (R_th, eps, split); the FP filter reuses it
    assert ran.count("fp_filter") == ran.count("evaluate") == 32


def test_grid_order_ranges_and_random_draws():
    combos = expand_grid(parse_grid({"detect": {"reflectance_min_pct": [50, 60]}, "split": ["m1", "m2", "m3"]}))
    assert [(c.params.reflectance_min_pct, c.split) for c in combos] == \
        [(50, "m1"), (50, "m2"), (50, "m3"), (60, "m1"), (60, "m2"), (60, "m3")]  # the last key fastest
    assert combos[0].fp_filter is True and combos[0].params.dbscan_eps_m == 0.03  # Table A1 elsewhere
    assert Range(40.0, 80.0, 2.5).values() == [40.0 + 2.5 * i for i in range(17)]
    g = parse_grid({"detect": {"dbscan_eps_m": {"min": 0.02, "max": 0.05}, "dbscan_min_points": {"min": 5, "max": 9}},
                    "split": ["m1", "m2"]})
    a = expand_grid(g, random=20, seed=3)
    b = expand_grid(g, random=20, seed=3)
    assert [c.values for c in a] == [c.values for c in b]  # the same seed, the same draws
    assert [c.values for c in a] != [c.values for c in expand_grid(g, random=20, seed=4)]
    for c in a:
        assert 0.02 <= c.params.dbscan_eps_m <= 0.05 and 5 <= c.params.dbscan_min_points <= 9
        assert isinstance(c.params.dbscan_min_points, int) and c.split in ("m1", "m2")
    assert parse_param_shorthand(["detect.reflectance_min_pct=40:80:2.5", "split=m1,m2"]) == \
        {"detect.reflectance_min_pct": {"min": 40.0, "max": 80.0, "step": 2.5}, "split": ["m1", "m2"]}


@pytest.mark.parametrize("doc, key, words", [
    ({"detect": {"no_such_key": [1, 2]}}, "detect.no_such_key", "unknown sweep key"),
    ({"colour": ["red"]}, "colour", "unknown sweep key"),
    ({"detect": {"dbscan_eps_m": []}}, "detect.dbscan_eps_m", "empty list"),
    ({"detect": {"dbscan_eps_m": {"min": 0.05, "max": 0.02}}}, "detect.dbscan_eps_m", "empty range"),
    ({"detect": {"dbscan_eps_m": {"min": 0.02, "max": 0.05, "step": 0}}}, "detect.dbscan_eps_m", "step"),
    ({"split": ["m9"]}, "split", "The 'split' parameter of the sweep grid must be one of {'none', 'm1', 'm2', 'm3'}"),
    ({"detect": {"dbscan_eps_m": [-1.0]}}, "dbscan_eps_m", "range (0.0, inf)"),
])
def test_a_bad_grid_names_the_key(doc, key, words, tmp_path):
    with pytest.raises(ConfigError) as exc:
        parse_grid(doc, path=tmp_path / "g.toml")
    assert exc.value.key == key and words in str(exc.value) and "g.toml" in str(exc.value)


def test_a_range_without_a_step_needs_random_and_a_seed():
    g = parse_grid({"detect": {"dbscan_eps_m": {"min": 0.02, "max": 0.05}}})
    with pytest.raises(ConfigError, match="--random"):
        expand_grid(g)
    with pytest.raises(ConfigError, match="--seed"):
        expand_grid(g, random=5)


def test_pooled_scores_sum_the_counts():
    rows = [dict(gt=10, tp_l=8, fp_l=1, tp_id=7, fp_id=2, multi_detections=1, n_detections=9),
            dict(gt=20, tp_l=18, fp_l=3, tp_id=17, fp_id=4, multi_detections=1, n_detections=21)]
    s = pooled_scores(rows)
    # by hand: precision 24/30, recall 24/30, F1 = 0.8; Success_L 26/30; FDR_L 4/30
    assert (s.precision, s.recall, s.f1) == pytest.approx((0.8, 0.8, 0.8))
    assert s.success_l == pytest.approx(26 / 30) and s.fdr_l == pytest.approx(4 / 30)


@pytest.mark.slow
def test_sweep_cli_results_best_toml_and_workers(labelled, tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text('detect.reflectance_min_pct = [55, 65]\ndetect.dbscan_eps_m = [0.02, 0.03]\n'
                    'split = ["m2", "m3"]\n')
    ins = [labelled / "t31.las", labelled / "t32.las"]
    r = cli("sweep", *ins, "--truth", labelled, "-o", tmp_path / "a", "--grid", grid, "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "report: " in r.stdout and (tmp_path / "a" / "report.html").is_file()
    assert (tmp_path / "a" / "report.md").read_text().startswith("# mtls sweep")
    # local worker processes started from the command, as a user runs it
    r2 = run_mtls_process("sweep", *ins, "--truth", labelled, "-o", tmp_path / "b", "--grid", grid, "--workers", "2")
    assert r2.returncode == 0, r2.stderr
    for name in ("results.csv", "best.toml"):  # where the work ran changes nothing
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    doc = json.loads((tmp_path / "b" / "sweep.json").read_text())
    assert doc["where"] == "2 local worker processes" and doc["format"] == "mtls-sweep-1"
    assert len(doc["task_seconds"]) == 4  # 2 inputs x 2 thresholds
    import csv

    rows = list(csv.DictReader((tmp_path / "a" / "results.csv").open()))
    assert len(rows) == 8 * 3  # 8 combinations x (2 inputs + the pooled row)
    pooled = [r for r in rows if r["input"] == "pooled"]
    for p in pooled:  # the pooled row sums the inputs' counts
        per = [r for r in rows if r["combination"] == p["combination"] and r["input"] != "pooled"]
        assert int(p["tp_id"]) == sum(int(r["tp_id"]) for r in per) and int(p["gt"]) == 50
    best = max(pooled, key=lambda r: (float(r["f1"]), -int(r["combination"])))
    cfg = tomllib.loads((tmp_path / "a" / "best.toml").read_text())
    assert cfg["split"] == best["split"] and cfg["detect"]["dbscan_eps_m"] == float(best["detect.dbscan_eps_m"])
    # best.toml as it is: mtls detect finds the detections the sweep counted
    d = cli("-q", "detect", ins[0], "-o", tmp_path / "det", "--config", tmp_path / "a" / "best.toml")
    assert d.returncode == 0, d.stderr
    n = len((tmp_path / "det" / "t31.detections.csv").read_text().splitlines()) - 1
    row = next(r for r in rows if r["combination"] == best["combination"] and r["input"].endswith("t31.las"))
    assert n == int(row["n_detections"])
    run = json.loads((tmp_path / "det" / "t31.run.json").read_text())
    assert run["split"] == best["split"]


def test_a_partly_failed_sweep_writes_its_report_marking_the_failures(labelled, tmp_path):
    bad = tmp_path / "t99.las"
    bad.write_bytes(b"LASF" + b"\0" * 300)
    (tmp_path / "t99.csv").write_bytes((labelled / "t31.csv").read_bytes())
    r = cli("sweep", labelled / "t31.las", bad, "--truth", labelled / "t31.csv", tmp_path / "t99.csv", "-o",
            tmp_path / "s", "--param", "detect.reflectance_min_pct=55,65", "--workers", "1")
    assert r.returncode == 1 and "t99.las" in r.stderr and "failed" in r.stderr
    import csv

    rows = list(csv.DictReader((tmp_path / "s" / "results.csv").open()))
    assert {r["status"] for r in rows if r["input"].endswith("t99.las")} == {"failed"}
    assert {r["status"] for r in rows if r["input"] == "pooled"} == {"partial"}
    page = (tmp_path / "s" / "report.html").read_text()
    assert page.count('<tr class="failed">') == 2 and "t99.las" in page
    assert "Traceback" in (tmp_path / "s" / "failed" / "t99.log").read_text()


@pytest.mark.parametrize("text, words", [
    ('detect.no_such_key = [1, 2]\n', "no_such_key"),
    ('detect.dbscan_eps_m = []\n', "empty list"),
    ('detect.dbscan_eps_m = {min = 0.05, max = 0.02}\n', "empty range"),
])
def test_a_bad_grid_file_is_a_usage_error_naming_file_and_key(labelled, tmp_path, text, words):
    grid = tmp_path / "bad_grid.toml"
    grid.write_text(text)
    r = cli("sweep", labelled / "t31.las", "--truth", labelled / "t31.csv", "-o", tmp_path / "s", "--grid", grid)
    assert r.returncode == 2 and "bad_grid.toml" in r.stderr and words in r.stderr
    assert not (tmp_path / "s" / "results.csv").exists()


def test_random_sweeps_repeat_byte_for_byte(labelled, tmp_path):
    grid = tmp_path / "g.toml"
    grid.write_text("detect.dbscan_eps_m = {min = 0.02, max = 0.04}\ndetect.reflectance_min_pct = [55, 60, 65]\n")
    for out in ("a", "b"):  # the same folder name: the page's title is the folder's
        assert cli("-q", "sweep", labelled / "t31.las", "--truth", labelled / "t31.csv", "-o", tmp_path / out / "s",
                   "--grid", grid, "--random", "4", "--seed", "7", "--workers", "1").returncode == 0
    a, b = tmp_path / "a" / "s", tmp_path / "b" / "s"
    assert (a / "results.csv").read_bytes() == (b / "results.csv").read_bytes()
    assert (a / "report.html").read_bytes() == (b / "report.html").read_bytes()
    assert len((a / "results.csv").read_text().splitlines()) == 1 + 4 * 2
    assert cli("sweep", labelled / "t31.las", "--truth", labelled / "t31.csv", "-o", tmp_path / "c", "--grid", grid,
               "--random", "4").returncode == 2  # a draw needs an explicit seed


def test_threshold_sweep_is_fig_7a(scene):
    from mtls.evaluate.sweep import threshold_sweep

    cloud, truth = scene
    rows = threshold_sweep(cloud, truth, [55.0, 70.0])
    for row in rows:
        res = detect(cloud, DetectionParams(reflectance_min_pct=row["reflectance_min_pct"]), fp_filter=False)
        assert row["f1"] == evaluate_points(cloud.xyz, res.labels, truth).f1
    assert np.isfinite([r["precision"] for r in rows]).all()

