"""Several recordings into one cloud: mtls georef with several pcaps, and mtls merge."""

import json

import numpy as np
import pytest

import mtls.io as mio
from mtls.io.detections import read_detections_csv
from tests.conftest import make_cloud, run_mtls


def cli(*args):
    return run_mtls(*args)


def test_merge_keeps_every_point_and_its_source(tmp_path):
    a, b = make_cloud(30, seed=1), make_cloud(20, seed=2)
    pa, pb = mio.write(a, tmp_path / "a.las"), mio.write(b, tmp_path / "b.pcd")
    r = cli("merge", pa, pb, "-o", tmp_path / "ab.laz")
    assert r.returncode == 0, r.stderr
    m = mio.read(tmp_path / "ab.laz")
    assert m.n_points == 50
    np.testing.assert_array_equal(m["point_source_id"], [1] * 30 + [2] * 20)
    np.testing.assert_allclose(m.xyz, np.concatenate([a.xyz, b.xyz]), atol=1e-4)
    np.testing.assert_array_equal(m["reflectance"], np.concatenate([a["reflectance"], b["reflectance"]]))


def test_merge_refuses_other_crs_and_other_columns_unless_told(tmp_path):
    a = make_cloud(10, seed=1)
    other_crs = mio.write(make_cloud(10, seed=2).with_crs("EPSG:32631") if hasattr(a, "with_crs") else
                          type(a)(a.xyz, a.columns, crs="EPSG:32631", frame="utm"), tmp_path / "utm31_wgs84.las")
    pa = mio.write(a, tmp_path / "a.las")
    r = cli("merge", pa, other_crs, "-o", tmp_path / "x.las")
    assert r.returncode == 2 and "reproject" in r.stderr and "utm31_wgs84.las" in r.stderr
    fewer = mio.write(make_cloud(10, seed=3).without_columns("ring"), tmp_path / "fewer.las")
    r = cli("merge", pa, fewer, "-o", tmp_path / "x.las")
    assert r.returncode == 2 and "different columns" in r.stderr and "ring" in r.stderr
    r = cli("merge", pa, fewer, "-o", tmp_path / "x.las", "--columns", "common")
    assert r.returncode == 0 and "ring" not in mio.read(tmp_path / "x.las").column_names


def _foreign_las(path, xyz, reflectance):
    """A LAS 1.4 file as another tool writes it (laspy, point format 6): point_source_id all 0."""
    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = np.array([1e-4] * 3), xyz.min(axis=0)
    header.add_extra_dim(laspy.ExtraBytesParams("reflectance", np.float32))
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.reflectance = reflectance.astype(np.float32)
    las.write(str(path))
    return path


def test_merge_of_foreign_las_numbers_each_input_and_detections_keep_the_pass(tmp_path):
    from tests.cluster.scene import apple_scene

    cloud, _ = apple_scene(seed=3, n_apples=12, pairs=0, leaves=3000)
    x_cut = cloud.xyz[:, 0].min() + 1.5
    left = cloud.xyz[:, 0] < x_cut  # the first file holds the points left of the cut, the second the others
    pa = _foreign_las(tmp_path / "a.las", cloud.xyz[left], cloud["reflectance"][left])
    pb = _foreign_las(tmp_path / "b.las", cloud.xyz[~left], cloud["reflectance"][~left])
    import laspy

    assert not laspy.read(pa).point_source_id.any() and not laspy.read(pb).point_source_id.any()
    r = cli("merge", pa, pb, "-o", tmp_path / "ab.las")
    assert r.returncode == 0, r.stderr
    assert "point_source_id does not tell the inputs apart" in r.stderr and "a.las: all 0" in r.stderr
    m = mio.read(tmp_path / "ab.las")
    np.testing.assert_array_equal(m["point_source_id"], [1] * int(left.sum()) + [2] * int((~left).sum()))
    # the pass survives into the detections: each fruit's file, known from where the test split the points
    r = cli("detect", tmp_path / "ab.las", "-o", tmp_path / "det")
    assert r.returncode == 0, r.stderr
    det = read_detections_csv(tmp_path / "det" / "ab.detections.csv")
    labels = mio.read(tmp_path / "det" / "ab.labels.las")
    assert det["id"].size >= 8
    for d, pass_id, n_passes in zip(det["id"], det["pass_id"], det["n_passes"]):
        in_a = labels.xyz[labels["detection_id"] == d, 0] < x_cut
        assert n_passes == 1 + bool(in_a.any() and not in_a.all())
        assert pass_id == (1 if in_a.sum() >= (~in_a).sum() else 2)


def test_merge_keeps_a_source_column_that_tells_the_inputs_apart_and_renumbers_one_that_does_not():
    from mtls.pipeline.merge import source_ids

    a, b = np.array([1, 1, 2], np.uint16), np.array([3, 3], np.uint16)
    kept, renumbered = source_ids([a, b], [3, 2])  # two georef outputs of different recordings: kept
    assert not renumbered and [k.tolist() for k in kept] == [[1, 1, 2], [3, 3]]
    # two clouds of mtls georef of two recordings each (1, 2 and 1, 2): one number per input and recording
    ids, renumbered = source_ids([np.array([1, 2, 2]), np.array([2, 1])], [3, 2])
    assert renumbered and [k.tolist() for k in ids] == [[1, 2, 2], [4, 3]]
    ids, _ = source_ids([None, np.array([7, 7])], [2, 2])  # a cloud without the column is one source
    assert [k.tolist() for k in ids] == [[1, 1], [2, 2]]


@pytest.mark.slow
def test_georef_of_both_sides_gives_one_cloud(tmp_path):
    import dataclasses

    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, motion=dataclasses.replace(cfg.motion, sides=2))
    twin = simulate(cfg, 4, tmp_path / "twin").out_dir
    for k in (1, 2):
        assert cli("georef", "--lidar", twin / f"side_{k}.pcap", "--gnss", twin / f"side_{k}.nmea", "--rig",
                   twin / "rig.toml", "-o", tmp_path / f"s{k}.las", "--gnss-crs", "EPSG:25831").returncode == 0
    r = cli("georef", "--lidar", twin / "side_1.pcap", twin / "side_2.pcap", "--gnss", twin / "side_1.nmea",
            twin / "side_2.nmea", "--rig", twin / "rig.toml", "-o", tmp_path / "row.las", "--gnss-crs", "EPSG:25831",
            "--no-align-passes")  # the paper's exact chain (the default): each side as georeferenced alone
    assert r.returncode == 0, r.stderr
    assert "pass alignment: off" in r.stdout
    row = mio.read(tmp_path / "row.las")
    s1, s2 = mio.read(tmp_path / "s1.las"), mio.read(tmp_path / "s2.las")
    assert row.n_points == s1.n_points + s2.n_points
    np.testing.assert_array_equal(row["point_source_id"], [1] * s1.n_points + [2] * s2.n_points)
    np.testing.assert_array_equal(row.xyz, np.concatenate([s1.xyz, s2.xyz]))  # each side as georeferenced alone
    qc = json.loads((tmp_path / "row.qc.json").read_text())["qc"]
    assert len(qc["recordings"]) == 2
    assert qc["counts"]["output_points"] == row.n_points
    assert cli("georef", "--lidar", twin / "side_1.pcap", twin / "side_2.pcap", "--gnss", twin / "side_1.nmea",
               twin / "side_2.nmea", twin / "side_1.nmea", "--rig", twin / "rig.toml",
               "-o", tmp_path / "bad.las").returncode == 2
    # the same recordings through a manifest: the same points
    manifest = twin / "recordings.csv"
    manifest.write_text("lidar,gnss,note\nside_1.pcap,side_1.nmea,east side\nside_2.pcap,side_2.nmea,west side\n")
    r = cli("georef", "--manifest", manifest, "--rig", twin / "rig.toml", "-o", tmp_path / "m.las",
            "--gnss-crs", "EPSG:25831", "--no-align-passes")
    assert r.returncode == 0, r.stderr
    m = mio.read(tmp_path / "m.las")
    np.testing.assert_array_equal(m.xyz, row.xyz)
    np.testing.assert_array_equal(m["point_source_id"], row["point_source_id"])
    (twin / "bad.csv").write_text("lidar,gnss\nside_1.pcap,\n")
    r = cli("georef", "--manifest", twin / "bad.csv", "--rig", twin / "rig.toml", "-o", tmp_path / "b.las")
    assert r.returncode == 2 and "bad.csv, line 2" in r.stderr
