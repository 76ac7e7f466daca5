"""The twin with an Ouster-like 64-beam sensor (OS1-64 beam table): its pcap + metadata JSON, and a ROS 2 bag of
the same pass, through the whole chain to detections and scores against the twin's truth."""

import dataclasses
import shutil

import numpy as np
import pytest

import mtls.io as mio
from mtls.pipeline.georef import georeference_files
from mtls.sim.compare import georef_errors
from mtls.sim.config import preset

pytest.importorskip("ouster.sdk")

CRS = "EPSG:25831"


@pytest.fixture(scope="module")
def ouster_twin(twin_factory):
    cfg = preset("tiny")
    return twin_factory(dataclasses.replace(cfg, scanner=dataclasses.replace(cfg.scanner, model="os1-64")), 5)


@pytest.fixture(scope="module")
def pcap_route(ouster_twin, tmp_path_factory):
    d = ouster_twin.out_dir
    out, _, qc = georeference_files(d / "side_1.pcap", d / "side_1.nmea", d / "rig.toml",
                                    tmp_path_factory.mktemp("ouster_geo") / "geo.las", gnss_crs=CRS,
                                    time_offset_s="auto")
    return mio.read(out), qc


@pytest.mark.slow
def test_the_ouster_twin_georeferences_onto_its_truth(ouster_twin, pcap_route):
    d = ouster_twin.out_dir
    assert (d / "side_1.json").is_file()  # the metadata beside the pcap, found by the reader
    cloud, qc = pcap_route
    assert qc["decoder"]["model"] == "OS-1-64" and qc["time"]["source"] == "sensor_clock"
    assert abs(qc["time_offset_s"]) < 1e-5  # the PTP clock and the GNSS clock agree (the twin's clock_offset_s 0)
    assert set(np.unique(cloud["laser_id"]).tolist()) <= set(range(64)) and cloud["laser_id"].max() >= 60
    err = georef_errors(cloud, ouster_twin.truth)
    assert err["matched_share"] > 0.99
    # what is left is the GNSS noise and the 1 cm range noise: the beam table, the beam origins, the sensor
    # frame and the column times are undone exactly
    budget = np.hypot(ouster_twin.counts["gnss_error_rms_m"]["1"], 0.01) + 0.005
    assert err["rms_3d_m"] <= budget, (err, budget)


@pytest.mark.slow
def test_georef_command_with_metadata_detects_and_scores(ouster_twin, pcap_route, tmp_path):
    """``mtls georef --lidar X.pcap --metadata M.json``: the pcap elsewhere, its metadata named; the same cloud as
    the sidecar route, then the detector and the scores against the twin's truth boxes."""
    from mtls.cli.main import main
    from mtls.io.boxes import read_boxes_csv
    from mtls.pipeline.twincheck import detection_gates, twin_meta
    from mtls.sim.compare import label_boxes

    d = ouster_twin.out_dir
    shutil.copy(d / "side_1.pcap", tmp_path / "pass.pcap")
    out = tmp_path / "pass.las"
    assert main(["georef", "--lidar", str(tmp_path / "pass.pcap"), "--metadata", str(d / "side_1.json"),
                 "--gnss", str(d / "side_1.nmea"), "--gnss-crs", CRS, "--rig", str(d / "rig.toml"),
                 "--time-offset", "auto", "-o", str(out), "-q"]) == 0
    cloud, ref = mio.read(out), pcap_route[0]
    assert cloud.n_points == ref.n_points and np.abs(cloud.xyz - ref.xyz).max() < 1e-6
    # the boxes as the paper's were drawn: around each apple's points in the georeferenced cloud (the twin's
    # apple ids say which points are an apple's)
    meta, boxes = twin_meta(d), label_boxes(cloud, ouster_twin.truth)
    assert len(boxes) >= 0.8 * len(read_boxes_csv(d / "truth_boxes.csv"))  # the OS1-64 sees most of the apples
    scores = detection_gates(cloud, boxes, meta, meta["config"]["scene"]["tree_spacing_m"])
    final = scores["S+M2+FPr"]
    assert final["tp_id"] >= 0.5 * len(boxes) and final["f1"] >= 0.6, scores


@pytest.mark.slow
def test_the_ouster_pass_as_a_ros2_bag_gives_the_pcap_cloud(ouster_twin, pcap_route, tmp_path):
    from scipy.spatial import cKDTree

    from mtls.sim.rosbag2 import write_pass_bag

    d = ouster_twin.out_dir
    bag = write_pass_bag(d, 1, out=tmp_path / "side_1_ros2")
    inner = next(bag.glob("*.mcap"))
    out, _, qc = georeference_files(inner, inner, d / "rig.toml", tmp_path / "bag.las", gnss_crs=CRS)
    assert qc["decoder"]["model"] == "PointCloud2 /points"
    a, b = pcap_route[0], mio.read(out)
    dist, _ = cKDTree(a.xyz).query(b.xyz)
    # the same points, to a step of the LAS grid (0.1 mm) and the float32 of the PointCloud2
    assert abs(a.n_points - b.n_points) <= 1e-3 * a.n_points and np.percentile(dist, 99.9) <= 2e-4


def test_the_ouster_window_by_hand_and_its_limits():
    """Column m of W points at azimuth 360·m/W - 90° (clockwise from the sensor's +y): the twin's default field
    of view, 90° ± 75°, plus the beams' ±3.164° offsets, is columns 289.7 .. 734.3 of 1024, sent as the packets
    of 16 columns holding them: 288 .. 735."""
    from mtls.errors import ConfigError
    from mtls.sim.ouster import OUSTER_MODELS, column_window

    model = OUSTER_MODELS["os1-64"]
    assert column_window(model, 1024, 90.0, 150.0) == (288, 735)
    assert column_window(model, 512, 90.0, 150.0) == (144, 367)  # 144.9 .. 367.2
    with pytest.raises(ConfigError, match="must not cross the start of its rotation"):
        column_window(model, 1024, 270.0, 150.0)


def test_an_unknown_twin_scanner_is_named_with_the_choices(tmp_path):
    from mtls.errors import ConfigError
    from mtls.sim.twin import simulate

    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, scanner=dataclasses.replace(cfg.scanner, model="os2-128"))
    with pytest.raises(ConfigError, match=r"'model' parameter of \[scanner\].*'os1-64'.*Got 'os2-128'"):
        simulate(cfg, 1, tmp_path / "t")
