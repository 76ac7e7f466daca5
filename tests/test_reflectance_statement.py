"""Each reader states what its reflectance means; the statement travels with the cloud (selections, LAS, PCD,
PLY) and the detector reads it back: a threshold in % of diffuse reflectance on a driver's raw intensity is
warned of, naming the sensor and --reflectance-from; on calibrated reflectivity (Velodyne, Ouster) it is not."""

import json
import logging

import numpy as np
import pytest

import mtls.io as mio
from mtls.cloud import PointCloud
from mtls.cluster.detect import detect
from mtls.io.velodyne import VELODYNE_REFLECTIVITY, read_velodyne_cloud
from mtls.pipeline.inputs import map_reflectance
from mtls.reflectance import reflectance_statement, statement_of, threshold_warning
from tests.io import velodyne_synth

HOUR = 1_506_596_400.0  # 2017-09-28 11:00 UTC


def _apples(statement):
    """Two 6 cm balls of 400 points at 80 % and a scatter at 20 %: what the detector finds is known."""
    rng = np.random.default_rng(1)
    ball = rng.normal(size=(800, 3))
    ball = 0.03 * ball / np.linalg.norm(ball, axis=1, keepdims=True)
    ball[400:] += [0.5, 0.0, 0.0]
    leaves = rng.uniform(-1, 1, (300, 3))
    r = np.r_[np.full(800, 80.0), np.full(300, 20.0)].astype(np.float32)
    meta = {"reflectance": statement} if statement else None
    return PointCloud(np.r_[ball, leaves], {"reflectance": r}, metadata=meta)


def test_the_velodyne_reader_states_calibrated_reflectivity(tmp_path):
    payloads, stamps = velodyne_synth.build("vlp16", 40)
    velodyne_synth.write_pcap(tmp_path / "v.pcap", payloads, stamps, HOUR)
    st = statement_of(read_velodyne_cloud(tmp_path / "v.pcap"))
    assert st == {"scale": "calibrated_reflectivity", "sensor": "VLP-16", "meaning": VELODYNE_REFLECTIVITY}
    assert "101-255 retro-reflectors" in st["meaning"] and "0-100" in st["meaning"]


def test_the_ouster_reader_states_its_calibration(tmp_path):
    pytest.importorskip("ouster.sdk")
    from mtls.io.ouster import OUSTER_REFLECTIVITY
    from mtls.sim.ouster import OUSTER_MODELS, ouster_metadata, write_ouster_pcap

    model = OUSTER_MODELS["os1-64"]
    r = np.zeros((64, 1024), np.uint32)
    r[:, 300:320] = 4000
    frame = {"frame_id": 1, "range_mm": r, "reflectivity": np.full((64, 1024), 50, np.uint8),
             "timestamp_ns": (1_790_000_000 * 10**9 + np.arange(1024) * 97_656).astype(np.uint64),
             "valid": np.arange(1024) // 16 == 19, "host_ns": 1_790_000_000 * 10**9 + np.arange(64) * 1_562_500}
    frame["range_mm"][:, ~frame["valid"]] = 0
    for valid, scale in ((True, "calibrated_reflectivity"), (False, "raw")):
        meta = ouster_metadata(model, columns=1024, fps=10, window=(288, 735), serial="992200000007", init_id=7)
        meta["calibration_status"]["reflectivity"]["valid"] = valid
        pcap, _ = write_ouster_pcap(tmp_path / f"o{valid}.pcap", meta, [frame])
        st = statement_of(read_velodyne_cloud(pcap))
        assert st["scale"] == scale and st["sensor"] == "OS-1-64"
        assert st["meaning"] == OUSTER_REFLECTIVITY if valid else "calibration" in st["meaning"]


def test_the_statement_survives_selections_and_the_mtls_formats(tmp_path):
    st = reflectance_statement("raw", sensor="PointCloud2 /points", meaning="the driver's 'intensity' field")
    cloud = _apples(st)
    assert statement_of(cloud[cloud["reflectance"] > 50]) == st
    assert statement_of(cloud.with_columns(extra=np.zeros(cloud.n_points))) == st
    for ext in ("las", "laz", "pcd", "ply"):
        back = mio.read(mio.write(cloud, tmp_path / f"c.{ext}"))
        assert statement_of(back) == st, ext
    other = _apples(reflectance_statement("calibrated_reflectivity", sensor="VLP-16"))
    assert statement_of(PointCloud.concatenate([cloud, other])) is None  # the join cannot say one meaning
    assert statement_of(PointCloud.concatenate([cloud, cloud])) == st
    with pytest.raises(ValueError, match="reflectance scale must be one of"):
        reflectance_statement("counts", sensor="x")


def test_the_detector_warns_on_raw_intensity_read_back_from_a_las(tmp_path, caplog):
    raw = reflectance_statement("raw", sensor="PointCloud2 /points", meaning="the driver's 'intensity' field as it "
                                "is (its scale is the driver's)")
    path = mio.write(_apples(raw), tmp_path / "raw.las")
    with caplog.at_level(logging.WARNING, logger="mtls.cluster.detect"):
        res = detect(mio.read(path), split="none", fp_filter=False)
    assert res.n_detections == 2  # the warning does not change the answer
    assert "PointCloud2 /points" in caplog.text and "--reflectance-from" in caplog.text and "60 %" in caplog.text
    caplog.clear()
    for st in (reflectance_statement("calibrated_reflectivity", sensor="VLP-16", meaning=VELODYNE_REFLECTIVITY),
               None):  # a cloud from another tool states nothing: its values are judged by their range alone
        with caplog.at_level(logging.WARNING, logger="mtls.cluster.detect"):
            assert detect(mio.read(mio.write(_apples(st), tmp_path / "c.las")), split="none",
                          fp_filter=False).n_detections == 2
        assert "--reflectance-from" not in caplog.text


def test_mapping_the_column_states_percent():
    raw = reflectance_statement("raw", sensor="PointCloud2 /points")
    cloud = _apples(raw).with_columns(intensity=np.r_[np.full(800, 200.0), np.full(300, 50.0)])
    assert threshold_warning(cloud, 60.0) is not None
    mapped = map_reflectance(cloud, column="intensity", scale=0.4)
    st = statement_of(mapped)
    assert st["scale"] == "percent" and st["sensor"] == "PointCloud2 /points" and "intensity × 0.4" in st["meaning"]
    assert threshold_warning(mapped, 60.0) is None
    np.testing.assert_allclose(mapped["reflectance"][:2], [80.0, 80.0])
    assert json.loads(json.dumps(st)) == st  # JSON-ready, as the formats store it
