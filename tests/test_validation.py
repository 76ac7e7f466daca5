"""Every parameter checked where its object is built: a bad value is a ConfigError (exit 2) naming the key, the
value and what is allowed, in scikit-learn's words, through every entry point; never a worker's "internal error".

The bad values and the allowed ones are written here by hand from the parameters' documentation (Table A1's
ranges, the options of mtls detect, georef and evaluate), not taken from the objects under test.
"""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

import mtls
from mtls.cli.main import main
from mtls.errors import ConfigError
from mtls.params import DetectionParams, EvaluateOptions, GeorefOptions, detect_settings_from_toml
from mtls.pipeline.detect import DetectJob
from mtls.pipeline.pipeline import DETECT_OPTIONS, EVALUATE_OPTIONS, GEOREF_OPTIONS, Pipeline
from tests.cluster.scene import apple_scene

#: one bad value per DetectionParams field (out of Table A1's range, the wrong type, or an unknown option)
BAD_DETECT = {
    "reflectance_min_pct": 300.0, "reflectance_rule": "greatest", "sor_k": 0, "sor_alpha": "high",
    "dbscan_min_points": 0, "dbscan_eps_m": 0.0, "dbscan_core_rule": "most", "dbscan_growth": "all",
    "v_k1_m3": -1.0, "p_k1": -1, "r_k1_pct": -1.0, "psi_k1": 1.5, "p_k2": 2.5, "psi_k2": -0.1, "v_k2_m3": -1.0,
    "v_k3_m3": -1.0, "psi_fp": 2.0, "r_fp_pct": -5.0, "v_fp_m3": -1.0, "m1_pixel_m": 0.0, "m1_kernel_px": 0,
    "m1_sigma_px": -3.5, "kmeans_seed": -1, "kmeans_n_init": 0, "volume_method": "bounding_box",
    "psi_basis": "moments", "alpha_shrink": 1.5, "join": "views", "join_rms_frac": 0.0, "join_gap_frac": -0.1,
    "join_diameter_min_m": -0.04, "join_diameter_max_m": 0.04, "join_pass_gap_s": 0.0,
}
#: the allowed values of the string options, as the parameters' documentation lists them
ALLOWED = {
    "reflectance_rule": ("greater", "greater_equal"), "dbscan_core_rule": ("more_than", "at_least"),
    "dbscan_growth": ("connected", "core"), "volume_method": ("convex_hull", "alpha_shape"),
    "psi_basis": ("singular_values", "eigenvalues"), "join": ("none", "passes"), "split": ("none", "m1", "m2", "m3"),
    "assignment": ("paper", "one_to_one", "public_code"), "odometry": ("none", "icp"),
    "align_method": ("icp", "spheres"),
    "gnss_format": ("auto", "nmea", "grap", "csv"), "labels": ("candidates", "all"),
}
#: the [detect] options besides Table A1 (mtls detect's)
BAD_DETECT_OPTIONS = {"split": "m4", "fp_filter": "yes", "sphere_fit": "no", "tile_m": -1.0, "memory_gb": 0.0,
                      "chunk_points": 0, "model": 5, "labels": "some"}
BAD_GEOREF = {"crs": 1.5, "gnss_format": "gpx", "gnss_crs": [25831], "date": "yesterday", "time_offset_s": "soon",
              "max_gap_s": 0.0, "smooth_window": 0, "heading_deg": "north", "imu": 3, "odometry": "lidar",
              "align_passes": "yes", "align_method": "kiss"}
BAD_EVALUATE = {"assignment": "greedy", "min_points_in_box": -1, "min_truth_points": 1.5}


def test_the_tables_above_name_every_parameter():
    assert set(BAD_DETECT) == {f.name for f in dataclasses.fields(DetectionParams)}
    assert set(BAD_DETECT_OPTIONS) == set(DETECT_OPTIONS)
    assert set(BAD_GEOREF) == set(GEOREF_OPTIONS) == {f.name for f in dataclasses.fields(GeorefOptions)}
    assert set(BAD_EVALUATE) == set(EVALUATE_OPTIONS) == {f.name for f in dataclasses.fields(EvaluateOptions)}


def _toml(v) -> str:
    return json.dumps(v)  # a JSON string, number, bool or list is TOML too


def assert_names(text: str, key: str, value) -> None:
    """The message in scikit-learn's style, naming the key, the value and (for a string option) what is allowed."""
    assert "internal error" not in text
    assert re.search(rf"The '{key}' parameter of [\w\[\] ]+ must be .+\. Got .+ instead\.", text), text
    assert f"Got {value!r} instead" in text, text
    for choice in ALLOWED.get(key, ()):
        assert repr(choice) in text, text


@pytest.fixture(scope="module")
def cloud_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("v")
    cloud, truth = apple_scene(seed=5, n_apples=10, pairs=2, leaves=4000)
    mtls.write(cloud, d / "row.las")
    mtls.write_boxes(truth, d / "truth.csv")
    return d / "row.las"


# -- in-process objects -------------------------------------------------------------------------------------
@pytest.mark.parametrize("key", sorted(BAD_DETECT))
def test_detection_params(key):
    with pytest.raises(ConfigError) as exc:
        DetectionParams(**{key: BAD_DETECT[key]})
    assert exc.value.key == key
    assert_names(str(exc.value), key, BAD_DETECT[key])


@pytest.mark.parametrize("key", sorted(BAD_DETECT) + sorted(BAD_DETECT_OPTIONS))
def test_pipeline_detect_table(key, cloud_file, tmp_path):
    value = {**BAD_DETECT, **BAD_DETECT_OPTIONS}[key]
    with pytest.raises(ConfigError) as exc:
        Pipeline(out=tmp_path / "out", cloud=[cloud_file], detect={key: value})
    assert exc.value.key == key
    assert_names(str(exc.value), key, value)
    assert not (tmp_path / "out").exists()  # nothing ran


@pytest.mark.parametrize("table, key", [("georef", k) for k in sorted(BAD_GEOREF)]
                         + [("evaluate", k) for k in sorted(BAD_EVALUATE)])
def test_pipeline_georef_and_evaluate_tables(table, key, tmp_path):
    value = (BAD_GEOREF if table == "georef" else BAD_EVALUATE)[key]
    with pytest.raises(ConfigError) as exc:
        Pipeline(out=tmp_path, lidar=["a.pcap"], gnss=["a.nmea"], rig="rig.toml", truth="t.csv",
                 **{table: {key: value}})
    assert exc.value.key == key
    if key == "date":
        assert "ISO date" in str(exc.value) and "'yesterday'" in str(exc.value)
    elif key == "time_offset_s":
        assert "must be 'auto' or a finite float. Got 'soon' instead." in str(exc.value)
    else:
        assert_names(str(exc.value), key, value)


def test_pipeline_steps_is_a_bool(cloud_file, tmp_path):
    with pytest.raises(ConfigError, match="The 'steps' parameter of Pipeline must be an instance of 'bool'"):
        Pipeline(out=tmp_path, cloud=[cloud_file], steps="yes")


@pytest.mark.parametrize("kwargs, key", [
    ({"split": "m4"}, "split"), ({"fp_filter": 1}, "fp_filter"), ({"tile_m": 0.0}, "tile_m"),
    ({"memory_gb": -2.0}, "memory_gb"), ({"chunk_points": 0.5}, "chunk_points"), ({"params": {}}, "params"),
    ({"reflectance": {"scale": 0.0}}, "reflectance_scale"), ({"reflectance": {"max": 99.0}}, "reflectance_max"),
    ({"reflectance": {"from": 3}}, "reflectance_from"),
])
def test_detect_job(kwargs, key):
    with pytest.raises(ConfigError) as exc:
        DetectJob(out_dir="out", **kwargs)
    assert exc.value.key == key and "internal error" not in str(exc.value)
    assert f"The '{key}' parameter of DetectJob must be" in str(exc.value)


def test_string_options_are_kept_as_their_plain_value():
    # a member or another case is accepted and stored as the documented string: JSON and hashes do not change
    from mtls.enums import PsiBasis

    p = DetectionParams(reflectance_rule="GREATER_EQUAL", psi_basis=PsiBasis.EIGENVALUES)
    assert p.reflectance_rule == "greater_equal" and type(p.reflectance_rule) is str
    assert type(p.psi_basis) is str and p.psi_basis == "eigenvalues"
    job = DetectJob(out_dir="o", split=mtls.SplitMethod.DECISION_TREE)
    assert job.split == "m2" and type(job.split) is str
    assert dataclasses.asdict(DetectionParams()) == dataclasses.asdict(DetectionParams(dbscan_growth="CONNECTED"))


def test_split_method_and_tiles_raise_config_errors():
    with pytest.raises(ConfigError) as exc:  # defect (b): a bare ValueError before, "internal error" in a worker
        mtls.SplitMethod.parse("m4")
    assert exc.value.key == "split" and "{'none', 'm1', 'm2', 'm3'}. Got 'm4' instead." in str(exc.value)
    from mtls.cluster.tiles import plan_tiles

    with pytest.raises(ConfigError) as exc:
        plan_tiles(np.zeros((3, 3)), -1)
    assert exc.value.key == "tile_m" and str(exc.value).endswith(
        "The 'tile_m' parameter of plan_tiles must be a float in the range (0.0, inf). Got -1 instead.")
    assert plan_tiles(np.zeros((3, 3)), np.float32(2.0)).tile_m == 2.0  # a NumPy scalar is a number


# -- the command line ---------------------------------------------------------------------------------------
def _main(capsys, *argv) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("key", sorted(BAD_DETECT) + ["split", "fp_filter"])
def test_mtls_detect_config(key, cloud_file, tmp_path, capsys):
    value = {**BAD_DETECT, **BAD_DETECT_OPTIONS}[key]
    places = ["detect"] + (["top"] if key in ("split", "fp_filter") else [])  # split, fp_filter: both spellings
    for place in places:
        cfg = tmp_path / f"{place}.toml"
        line = f"{key} = {_toml(value)}\n"
        cfg.write_text(line + "[detect]\n" if place == "top" else "[detect]\n" + line)
        code, err = _main(capsys, "detect", cloud_file, "-o", tmp_path / "out", "--config", cfg)
        assert code == 2, err
        assert_names(err, key, value)
        assert f"{place}.toml" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("option, value, key", [
    ("--tile-m", "-1", "tile_m"), ("--memory-gb", "0", "memory_gb"), ("--chunk-points", "0", "chunk_points"),
    ("--reflectance-scale", "0", "reflectance_scale"), ("--reflectance-max", "50", "reflectance_max"),
])
def test_mtls_detect_options(option, value, key, cloud_file, tmp_path, capsys):
    code, err = _main(capsys, "detect", cloud_file, "-o", tmp_path / "out", option, value)
    assert code == 2, err
    assert_names(err, key, float(value) if key != "chunk_points" else int(value))
    assert not (tmp_path / "out").exists()  # checked before any input ran


def test_mtls_detect_split_choice_is_a_usage_error(cloud_file, tmp_path, capsys):
    code, err = _main(capsys, "detect", cloud_file, "-o", tmp_path / "out", "--split", "m4")
    assert code == 2 and "invalid choice: 'm4'" in err and "internal error" not in err


def _pipeline_toml(path, cloud_file, table: str, key: str, value) -> None:
    if table == "detect":
        inp = f'cloud = ["{cloud_file}"]\n'
    else:
        inp = 'lidar = ["a.pcap"]\ngnss = ["a.nmea"]\nrig = "rig.toml"\ntruth = "t.csv"\n'
    path.write_text(f'out = "out"\n[input]\n{inp}[{table}]\n{key} = {_toml(value)}\n')


@pytest.mark.parametrize("table, key", [("detect", k) for k in sorted({**BAD_DETECT, **BAD_DETECT_OPTIONS})]
                         + [("georef", k) for k in sorted(BAD_GEOREF)]
                         + [("evaluate", k) for k in sorted(BAD_EVALUATE)])
def test_mtls_run_pipeline_toml(table, key, cloud_file, tmp_path, capsys):
    value = {"detect": {**BAD_DETECT, **BAD_DETECT_OPTIONS}, "georef": BAD_GEOREF, "evaluate": BAD_EVALUATE}[table][key]
    p = tmp_path / "p.toml"
    _pipeline_toml(p, cloud_file, table, key, value)
    code, err = _main(capsys, "run", p)
    assert code == 2, err
    assert "p.toml" in err and "internal error" not in err
    if key not in ("date", "time_offset_s"):
        assert_names(err, key, value)
    assert not (tmp_path / "out").exists()  # defect (b): the value never reaches the detect stage's worker


@pytest.mark.parametrize("key", sorted(BAD_DETECT) + ["split", "detect.split", "fp_filter", "detect.fp_filter"])
def test_mtls_sweep_grid_and_param(key, cloud_file, tmp_path, capsys):
    name = key.removeprefix("detect.")
    value = {**BAD_DETECT, **BAD_DETECT_OPTIONS}[name]
    truth = cloud_file.parent / "truth.csv"
    grid = tmp_path / "grid.toml"
    flat = key if key in ("split", "fp_filter", "detect.split", "detect.fp_filter") else f"detect.{key}"
    grid.write_text(f"{flat} = [{_toml(value)}]\n")
    code, err = _main(capsys, "sweep", cloud_file, "--truth", truth, "-o", tmp_path / "g", "--grid", grid)
    assert code == 2, err
    assert_names(err, name, value)
    assert "grid.toml" in err
    # --param KEY=VALUE: the command line's text, read as a number, a bool or a string
    text = str(value).lower() if isinstance(value, bool) else str(value)
    code, err = _main(capsys, "sweep", cloud_file, "--truth", truth, "-o", tmp_path / "p", "--param", f"{flat}={text}")
    assert code == 2, err
    assert_names(err, name, value)
    assert not (tmp_path / "g").exists() and not (tmp_path / "p").exists()


def test_mtls_sweep_grid_range_checks_its_ends(cloud_file, tmp_path, capsys):
    grid = tmp_path / "grid.toml"
    grid.write_text("[detect]\npsi_fp = {min = 0.5, max = 1.5, step = 0.5}\n")
    code, err = _main(capsys, "sweep", cloud_file, "--truth", cloud_file.parent / "truth.csv", "-o", tmp_path / "g",
                      "--grid", grid)
    assert code == 2
    assert_names(err, "psi_fp", 1.5)


# -- issue 24: split and fp_filter in [detect], or at the top ------------------------------------------------
def test_split_and_fp_filter_in_detect_or_at_the_top(tmp_path):
    inside, top, both, clash = (tmp_path / f"{n}.toml" for n in ("inside", "top", "both", "clash"))
    inside.write_text('[detect]\nsplit = "m1"\nfp_filter = false\nsor_k = 10\n')
    top.write_text('split = "m1"\nfp_filter = false\n[detect]\nsor_k = 10\n')
    both.write_text('split = "m1"\n[detect]\nsplit = "m1"\nfp_filter = false\nsor_k = 10\n')
    clash.write_text('split = "m1"\n[detect]\nsplit = "m3"\n')
    expected = (DetectionParams(sor_k=10), "m1", False)
    assert detect_settings_from_toml(inside) == detect_settings_from_toml(top) == detect_settings_from_toml(both) \
        == expected
    with pytest.raises(ConfigError) as exc:
        detect_settings_from_toml(clash)
    assert exc.value.key == "split" and "given twice" in str(exc.value) and "clash.toml" in str(exc.value)


def test_mtls_detect_config_with_split_in_detect_runs_it(cloud_file, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[detect]\nsplit = "none"\nfp_filter = false\nreflectance_min_pct = 50\n')
    code, err = _main(capsys, "-q", "detect", cloud_file, "-o", tmp_path / "out", "--config", cfg)
    assert code == 0, err
    run = json.loads((tmp_path / "out" / "row.run.json").read_text())
    assert run["split"] == "none" and run["fp_filter"] is False and run["params"]["reflectance_min_pct"] == 50.0
    ref = mtls.detect(mtls.read(cloud_file), DetectionParams(reflectance_min_pct=50.0), split="none", fp_filter=False)
    assert run["counts"]["detections"] == len(ref.detections)


def test_a_sweep_grid_takes_split_in_detect(tmp_path):
    from mtls.evaluate.sweep import expand_grid, parse_grid

    a = expand_grid(parse_grid({"split": ["m1", "none"], "fp_filter": [False]}))
    b = expand_grid(parse_grid({"detect": {"split": ["m1", "none"], "fp_filter": [False]}}))
    assert [(c.split, c.fp_filter) for c in a] == [(c.split, c.fp_filter) for c in b] == [("m1", False),
                                                                                           ("none", False)]
    with pytest.raises(ConfigError, match="given twice"):
        parse_grid({"split": ["m1"], "detect": {"split": ["m2"]}})
