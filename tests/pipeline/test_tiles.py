"""Tiled runs equal untiled runs exactly: the neighbourhood stages tile by tile, LAS read and written in chunks.

The untiled functions are the reference (themselves checked against scikit-learn, SciPy and the
authors' dbscan.m in tests/cluster); here a tiled answer must be the same bits.
"""

import hashlib
import json

import numpy as np
import pytest

import mtls.io as mio
from mtls.cluster.dbscan import dbscan
from mtls.cluster.knn import mean_knn_distance
from mtls.cluster.order import canonical_order
from mtls.cluster.pointfeatures import point_features
from mtls.cluster.tiles import plan_tiles, tiled_dbscan, tiled_mean_knn_distance, tiled_point_features
from mtls.io.las import LasLayout, read_las_chunks, write_las, write_las_chunks
from mtls.pipeline.files import estimate_whole_run_bytes
from tests.conftest import run_mtls


def _row_of_blobs(seed: int = 0) -> np.ndarray:
    """Apple-sized blobs every ~7 cm along a 6 m row (at 20 degrees, UTM offsets), with sparse noise and
    a far group of outliers: with 0.25 m tiles, one blob in five straddles a tile edge."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 6.0, 0.07) + rng.uniform(0, 0.02, 86)
    centres = np.c_[t, rng.uniform(-0.2, 0.2, t.size), rng.uniform(0.5, 3.0, t.size)]
    blobs = (centres[:, None, :] + rng.normal(0, 0.012, (t.size, 120, 3))).reshape(-1, 3)
    noise = np.c_[rng.uniform(0, 6, 3000), rng.uniform(-0.5, 0.5, 3000), rng.uniform(0, 3.5, 3000)]
    p = np.round(np.concatenate([blobs, noise, noise[:40] + [40.0, 0, 0]]), 3)  # mm grid: many distance ties
    a = np.deg2rad(20.0)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return p @ rot.T + [336297.0, 4623494.0, 312.0]


def test_plan_follows_the_row_axis():
    p = _row_of_blobs()
    plan = plan_tiles(p, 0.5)
    assert abs(np.rad2deg(np.arctan2(plan.axis[1], plan.axis[0])) - 20.0) < 1.0
    # 46 m along the row (40 m of it to the far cluster of outliers) in tiles of 0.5 m
    assert 90 <= plan.n_tiles <= 93
    own = plan.owner(plan.along(p))
    assert own.min() == 0 and own.max() == plan.n_tiles - 1


@pytest.mark.parametrize("core_rule,growth", [("at_least", "core"), ("more_than", "connected")])
def test_tiled_dbscan_is_the_untiled_one(core_rule, growth):
    p = _row_of_blobs()
    plan = plan_tiles(p, 0.25)
    la, ca = dbscan(p, eps_m=0.03, min_points=15, core_rule=core_rule, growth=growth)
    lb, cb = tiled_dbscan(p, plan, eps_m=0.03, min_points=15, core_rule=core_rule, growth=growth)
    np.testing.assert_array_equal(lb, la)
    np.testing.assert_array_equal(cb, ca)
    own = plan.owner(plan.along(p))
    spans = [np.unique(own[la == c]).size for c in range(la.max() + 1)]
    assert la.max() >= 60 and sum(s > 1 for s in spans) >= 10  # many clusters cross tile edges


def test_tiled_knn_and_point_features_are_the_same_bits():
    p = _row_of_blobs(1)
    plan = plan_tiles(p, 0.5)
    np.testing.assert_array_equal(tiled_mean_knn_distance(p, 20, plan), mean_knn_distance(p, 20))
    r = np.random.default_rng(2).uniform(0, 100, p.shape[0])
    o = canonical_order(p, r)
    np.testing.assert_array_equal(tiled_point_features(p[o], r[o], plan), point_features(p[o], r[o]))


@pytest.mark.slow
def test_chunked_las_reading_and_writing_are_the_whole_file(tmp_path):
    p = _row_of_blobs()
    rng = np.random.default_rng(3)
    cloud = mio.PointCloud(p, {"reflectance": rng.uniform(0, 100, len(p)).astype(np.float32),
                               "intensity": rng.integers(0, 255, len(p)).astype(np.uint16),
                               "time": 1.3e9 + np.arange(len(p)) * 1e-5},
                           crs="EPSG:25831", frame="utm", time_reference="gps")
    src = write_las(cloud, tmp_path / "a.laz")
    chunks = list(read_las_chunks(src, 1000))
    assert len(chunks) == -(-len(p) // 1000)
    whole = mio.read(src)
    assert mio.PointCloud.concatenate(chunks).equals(whole)
    layout = LasLayout.of(chunks[0])
    for c in chunks[1:]:
        layout = layout.merged(LasLayout.of(c))
    for ext in ("las", "laz"):
        a = write_las(whole, tmp_path / f"whole.{ext}", provenance={"k": 1})
        b = write_las_chunks(lambda: iter(chunks), layout, tmp_path / f"chunks.{ext}", provenance={"k": 1})
        assert a.read_bytes() == b.read_bytes()
    # the Extra Bytes VLR carries the column's true range (laspy alone would record its first point's)
    import laspy

    eb = laspy.read(tmp_path / "whole.las").header.vlrs.get("ExtraBytesVlr")[0].extra_bytes_structs
    refl = next(s for s in eb if s.format_name() == "reflectance")
    assert float(refl.min[0]) == float(cloud["reflectance"].min()) and float(refl.max[0]) == float(
        cloud["reflectance"].max())


@pytest.fixture(scope="module")
def row(tmp_path_factory):
    """A twin row of 6 trees, one side, georeferenced (about 0.7 M points)."""
    d = tmp_path_factory.mktemp("row")
    (d / "twin.toml").write_text('preset = "tiny"\n[scene]\nn_trees = 6\ntree_spacing_m = 1.1\n'
                                 'apples_per_tree = 40\n')
    assert cli("-q", "simulate", "--config", d / "twin.toml", "--seed", "3", "-o", d / "twin").returncode == 0
    r = cli("-q", "georef", "--lidar", d / "twin" / "side_1.pcap", "--gnss", d / "twin" / "side_1.nmea",
            "--rig", d / "twin" / "rig.toml", "-o", d / "row.las")
    assert r.returncode == 0, r.stderr
    return d / "row.las"


@pytest.fixture(scope="module")
def model_file(tmp_path_factory, scene_model):
    from mtls.calibrate.learn import save_model

    return save_model(scene_model, tmp_path_factory.mktemp("model") / "m.skops")


def cli(*args):
    return run_mtls(*args)


def digests(out, stem="row"):
    return {k: hashlib.sha256((out / f"{stem}.{k}").read_bytes()).hexdigest()
            for k in ("detections.csv", "detections.geojson", "labels.las")}


@pytest.mark.slow
@pytest.mark.parametrize("with_model", [False, True])
def test_a_row_in_1_m_tiles_gives_the_untiled_bytes(row, model_file, tmp_path, with_model):
    extra = ["--model", model_file] if with_model else []
    whole, tiled = tmp_path / "whole", tmp_path / "tiled"
    assert cli("-q", "detect", row, "-o", whole, *extra).returncode == 0
    r = cli("-q", "detect", row, "-o", tiled, "--tile-m", "1", "--chunk-points", "100000", *extra)
    assert r.returncode == 0, r.stderr
    assert digests(tiled) == digests(whole)
    run = json.loads((tiled / "row.run.json").read_text())
    assert run["execution"]["chunked_read"] and run["execution"]["chunks"] >= 7
    n = run["counts"]["detections"]
    assert n >= 100 and run["counts"]["input_points"] == mio.read(row).n_points
    # the test means something: many detections straddle the 1 m tile edges
    labels = mio.read(tiled / "row.labels.las")
    ids = np.asarray(labels["detection_id"])
    sel = ids >= 0
    plan = plan_tiles(labels.xyz[np.asarray(labels["reflectance"]) > 60], 1.0)
    own = plan.owner(plan.along(labels.xyz[sel]))
    straddling = sum(np.unique(own[ids[sel] == d]).size > 1 for d in np.unique(ids[sel]))
    assert straddling >= 3  # 7 of 114 (paper), 4 (model) on seed 3: an apple is 8 cm of each 1 m tile


@pytest.mark.slow
def test_a_small_memory_budget_tiles_by_itself(row, tmp_path):
    whole, auto = tmp_path / "whole", tmp_path / "auto"
    assert cli("-q", "detect", row, "-o", whole).returncode == 0
    r = cli("-v", "detect", row, "-o", auto, "--memory-gb", "0.05")
    assert r.returncode == 0, r.stderr
    assert "above the 0.05 GB budget: tiles of 10 m" in r.stderr
    run = json.loads((auto / "row.run.json").read_text())
    assert run["execution"]["tile_m"] == 10.0 and run["execution"]["memory_estimate_bytes"] == \
        estimate_whole_run_bytes(row)
    assert digests(auto) == digests(whole)
