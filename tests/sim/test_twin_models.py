"""The twin with another scanner: a VLP-32C by its laser and timing tables, through the whole chain."""

import dataclasses

import numpy as np
import pytest

import mtls.io as mio
from mtls.io.velodyne import read_velodyne
from mtls.pipeline.georef import georeference_files
from mtls.sim.compare import georef_errors
from mtls.sim.config import preset
from mtls.sim.twin import simulate


@pytest.fixture(scope="module")
def vlp32c_twin(tmp_path_factory):
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, scanner=dataclasses.replace(cfg.scanner, model="vlp32c"))
    return simulate(cfg, 5, tmp_path_factory.mktemp("twin_vlp32c"))


@pytest.mark.slow
def test_vlp32c_twin_is_a_vlp32c_recording(vlp32c_twin):
    pcap = vlp32c_twin.out_dir / "side_1.pcap"
    rec = read_velodyne(pcap)
    assert rec.model == "VLP-32C" and rec.model_byte == 0x28 and rec.counts["dropped_packets"] == 0
    assert set(np.unique(rec.cloud["laser_id"]).tolist()) <= set(range(32)) and rec.cloud["ring"].max() >= 25
    vd = pytest.importorskip("velodyne_decoder")
    theirs = sum(len(c[1]) for c in vd.read_pcap(str(pcap), vd.Config(model=vd.Model.VLP32C)))
    assert abs(theirs - rec.cloud.n_points) / rec.cloud.n_points < 0.05  # its scans start at a cut angle


@pytest.mark.slow
def test_vlp32c_twin_georeferences_onto_its_truth(vlp32c_twin, tmp_path):
    d = vlp32c_twin.out_dir
    out, _, qc = georeference_files(d / "side_1.pcap", d / "side_1.nmea", d / "rig.toml", tmp_path / "geo.las",
                                    gnss_crs="EPSG:25831", time_offset_s="auto")
    assert qc["decoder"]["model"] == "VLP-32C"
    err = georef_errors(mio.read(out), vlp32c_twin.truth)
    assert err["matched_share"] > 0.9
    # the VLP-32C's azimuth offsets (up to 4.2°: 29 cm at 4 m) and 4 mm counts, undone exactly by the decoder:
    # what is left is the GNSS noise, the range noise and the 4 mm quantisation
    budget = np.hypot(vlp32c_twin.counts["gnss_error_rms_m"]["1"], 0.01) + 0.005
    assert err["rms_3d_m"] <= budget, (err, budget)


@pytest.mark.slow
def test_the_twins_ros2_bag_runs_the_chain_to_scores(twin_factory, tmp_path):
    """The twin's pass written as a ROS 2 bag (PointCloud2 + NavSatFix), georeferenced from the bag alone, then
    detected and scored against the twin's truth boxes: the answer of the pcap + NMEA route."""
    from scipy.spatial import cKDTree

    from mtls.io.boxes import read_boxes_csv
    from mtls.pipeline.twincheck import detection_gates, twin_meta
    from mtls.sim.rosbag2 import write_pass_bag

    tiny = twin_factory("tiny", 7)
    d = tiny.out_dir
    bag = write_pass_bag(d, 1, out=tmp_path / "side_1_ros2")
    inner = next(bag.glob("*.mcap"))
    a, _, _ = georeference_files(d / "side_1.pcap", d / "side_1.nmea", d / "rig.toml", tmp_path / "a.las",
                                 gnss_crs="EPSG:25831")
    b, _, qc = georeference_files(inner, inner, d / "rig.toml", tmp_path / "b.las", gnss_crs="EPSG:25831")
    ca, cb = mio.read(a), mio.read(b)
    assert qc["decoder"]["model"] == "PointCloud2 /points" and qc["gnss_track"]["source"].endswith(":/fix")
    dist, _ = cKDTree(ca.xyz).query(cb.xyz)
    assert abs(ca.n_points - cb.n_points) <= 1e-3 * ca.n_points and np.percentile(dist, 99.9) < 1e-4
    meta, boxes = twin_meta(d), read_boxes_csv(d / "truth_boxes.csv")
    spacing = meta["config"]["scene"]["tree_spacing_m"]
    sa, sb = detection_gates(ca, boxes, meta, spacing), detection_gates(cb, boxes, meta, spacing)
    for stage in ("S", "S+M2", "S+M2+FPr"):  # the tiny twin's scores, whatever they are, the same from the bag
        assert abs(sa[stage]["f1"] - sb[stage]["f1"]) <= 0.02, (stage, sa[stage], sb[stage])
        assert abs(sa[stage]["tp_id"] - sb[stage]["tp_id"]) <= 1, (stage, sa[stage], sb[stage])
    assert sb["S+M2+FPr"]["tp_id"] > 0


@pytest.mark.slow
def test_simulate_writes_the_ros2_bag(tmp_path):
    from mtls.cli.main import main
    from mtls.io.bags import bag_topics

    assert main(["simulate", "--preset", "tiny", "--seed", "3", "-o", str(tmp_path / "t"), "--ros2-bag", "-q"]) == 0
    topics = {t.topic: t for t in bag_topics(tmp_path / "t" / "side_1_ros2")}
    assert topics["/points"].msgtype == "sensor_msgs/msg/PointCloud2" and topics["/points"].count > 10
    assert topics["/fix"].msgtype == "sensor_msgs/msg/NavSatFix" and topics["/fix"].count > 100
