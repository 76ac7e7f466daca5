"""ROS 2 (and ROS 1) bags: Velodyne packets, PointCloud2 of any driver, NavSatFix, NMEA sentences and Imu.

The bags are written here with rosbags from the digital twin's recording (tests/io/bag_writer.py); the same
recording read as pcap + NMEA log is the independent answer the bag route must reproduce.
"""

import json
import logging
import math

import numpy as np
import pytest

import mtls.io as mio
from mtls.errors import DataFormatError, UsageError
from mtls.io.bags import bag_gnss, bag_imu, bag_pointcloud_recording, bag_topics
from mtls.io.velodyne import read_velodyne, read_velodyne_cloud
from mtls.time import utc_to_gps
from tests.io.bag_writer import Ros1Bag, Ros2Bag, twin_bag, twin_pointcloud_bag

pytest.importorskip("rosbags")

T0 = 1_506_596_390.0  # the twin's first fix, UTC Unix s


@pytest.fixture(scope="module")
def tiny(twin_factory):
    return twin_factory("tiny", 7)


@pytest.fixture(scope="module")
def pcap_route(tiny, tmp_path_factory):
    from mtls.pipeline.georef import georeference_files

    out = tmp_path_factory.mktemp("pcap_route") / "geo.las"
    georeference_files(tiny.out_dir / "side_1.pcap", tiny.out_dir / "side_1.nmea", tiny.out_dir / "rig.toml", out,
                       gnss_crs="EPSG:25831")
    return mio.read(out)


@pytest.mark.slow
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_bag_georeferences_as_the_pcap_and_nmea(tiny, pcap_route, tmp_path, storage):
    from mtls.cli.main import main

    bag = tmp_path / "rec"
    twin_bag(bag, tiny.out_dir, storage=storage)
    inner = next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    out = tmp_path / "geo.las"
    assert main(["georef", "--lidar", str(inner), "--gnss", str(inner), "--rig", str(tiny.out_dir / "rig.toml"),
                 "--gnss-crs", "EPSG:25831", "-o", str(out), "-q"]) == 0
    cloud = mio.read(out)
    assert cloud.n_points == pcap_route.n_points > 10000
    np.testing.assert_array_equal(cloud["time"], pcap_route["time"])
    np.testing.assert_allclose(cloud.xyz, pcap_route.xyz, atol=1e-9)
    qc = json.loads((tmp_path / "geo.qc.json").read_text())
    assert qc["qc"]["time"]["source"] == "nmea_log"  # a bag has no position packets: the hour from its NMEA


def test_info_lists_topics_types_counts_and_spans(tmp_path, capsys):
    from mtls.cli.main import main

    bag = tmp_path / "b"
    with Ros2Bag(bag) as w:
        for k in range(5):
            w.navsatfix("/fix", T0 + 0.2 * k, 41.7, 1.03, 300.0)
        for k in range(3):
            w.imu("/imu", T0 + 0.5 * k, (0.0, 0.0, 0.0, 1.0))
    path = next(bag.glob("*.mcap"))
    assert main(["info", str(path), "--json"]) == 0
    topics = {t["topic"]: t for t in json.loads(capsys.readouterr().out)[0]["topics"]}
    assert topics["/fix"]["msgtype"] == "sensor_msgs/msg/NavSatFix" and topics["/fix"]["count"] == 5
    assert topics["/fix"]["start_s"] == pytest.approx(T0) and topics["/fix"]["end_s"] == pytest.approx(T0 + 0.8)
    assert topics["/imu"]["count"] == 3
    assert main(["info", str(bag)]) == 0  # the rosbag2 folder too
    assert "/imu" in capsys.readouterr().out


def _cloud_bag(path, fields, times, *, stamps=(T0, T0 + 0.1), topic="/points", extra_topic=None, ros1=False):
    """Two PointCloud2 messages of 4 points each at known places; ``times(k)`` the time field of message k."""
    with (Ros1Bag(path) if ros1 else Ros2Bag(path)) as w:
        for k, stamp in enumerate(stamps):
            names = ["x", "y", "z", "intensity"] + ([fields[0]] if fields else [])
            fmts = ["<f4", "<f4", "<f4", "<f4"] + ([fields[1]] if fields else [])
            pts = np.zeros(4, np.dtype({"names": names, "formats": fmts}))
            pts["x"] = [1.0, 2.0, 3.0, 4.0]
            pts["y"] = 0.5
            pts["z"] = -0.25 * k
            pts["intensity"] = [10, 20, 30, 40]
            if fields:
                pts[fields[0]] = times(k)
            w.pointcloud2(topic, stamp, pts, log_t=T0 + k)  # logged in order, whatever the stamps
            if extra_topic:
                w.pointcloud2(extra_topic, stamp, pts)
        if ros1:
            w.navsatfix("/fix", T0, 41.7463, 1.0311, 315.5)
    return path if ros1 else next(path.glob("*.mcap"))


REL = np.array([0.0, 0.01, 0.02, 0.03])  # s after the stamp
TIME_CASES = [  # (field, dtype, values of message k, rule)
    ("t", "<u4", lambda k: np.round(REL * 1e9).astype(np.uint32), "ns after the stamp"),  # Ouster
    ("time", "<f4", lambda k: REL.astype(np.float32), "s after the stamp"),  # velodyne driver
    ("timestamp", "<f8", lambda k: T0 + 0.1 * k + REL, "absolute s"),  # Hesai
    ("time_stamp", "<f8", lambda k: (T0 + 0.1 * k + REL) * 1e9, "absolute ns"),
    ("offset_time", "<u4", lambda k: np.round(REL * 1e9).astype(np.uint32), "ns after the stamp"),  # Livox
]


@pytest.mark.parametrize("field, dtype, values, rule", TIME_CASES)
def test_pointcloud2_time_fields(tmp_path, field, dtype, values, rule):
    path = _cloud_bag(tmp_path / "c", (field, dtype), values)
    rec = bag_pointcloud_recording(path)
    assert rec.counts["time_field"] == f"{field}: {rule}" and rec.model == "PointCloud2 /points"
    cloud = read_velodyne_cloud(path)
    want = utc_to_gps(np.concatenate([T0 + REL, T0 + 0.1 + REL]))
    np.testing.assert_allclose(cloud["time"], want, atol=2e-6)  # float32 seconds near 0.03 s: 2 ns; f8 absolute: 1 µs
    np.testing.assert_allclose(cloud.xyz[:4], np.column_stack([[1, 2, 3, 4], [0.5] * 4, [0] * 4]))
    np.testing.assert_array_equal(cloud["intensity"][:4], [10, 20, 30, 40])
    assert cloud.time_reference.value == "gps"


def test_ros1_bags_hold_the_same_messages(tmp_path):
    path = _cloud_bag(tmp_path / "r1.bag", ("t", "<u4"), TIME_CASES[0][2], ros1=True)
    cloud = read_velodyne_cloud(path)
    np.testing.assert_allclose(cloud["time"], utc_to_gps(np.concatenate([T0 + REL, T0 + 0.1 + REL])), atol=2e-6)
    track = bag_gnss(path, crs="EPSG:25831")
    assert len(track) == 1 and track.fix_quality[0] == 4
    assert {t.topic for t in bag_topics(path)} == {"/points", "/fix"}


def test_pointcloud2_without_time_field_warns_of_the_blur(tmp_path, caplog):
    path = _cloud_bag(tmp_path / "c", None, None)
    with caplog.at_level(logging.WARNING):
        cloud = read_velodyne_cloud(path)
    assert "no time field" in caplog.text and "0.100 s" in caplog.text and "motion blur" in caplog.text
    np.testing.assert_allclose(cloud["time"], utc_to_gps(np.repeat([T0, T0 + 0.1], 4)), atol=1e-6)


def test_bad_bags_get_clear_messages(tmp_path):
    gnss_only = tmp_path / "g"
    with Ros2Bag(gnss_only) as w:
        w.navsatfix("/fix", T0, 41.7, 1.03, 300.0)
    with pytest.raises(DataFormatError, match=r"no LiDAR topic .*the topics are: /fix \(sensor_msgs/msg/NavSatFix\)"):
        read_velodyne(next(gnss_only.glob("*.mcap")))
    two = _cloud_bag(tmp_path / "two", None, None, extra_topic="/points_2")
    with pytest.raises(DataFormatError, match="several LiDAR topics .* --lidar-topic"):
        read_velodyne(two)
    assert read_velodyne(two, lidar_topic="/points_2").model == "PointCloud2 /points_2"
    with pytest.raises(DataFormatError, match="no topic '/nope'"):
        read_velodyne(two, lidar_topic="/nope")
    backwards = _cloud_bag(tmp_path / "back", None, None, stamps=(T0 + 1.0, T0))
    with pytest.raises(DataFormatError, match="out of time order"):
        read_velodyne(backwards)
    with pytest.raises(UsageError, match="decoded by the driver"):
        read_velodyne(two, lidar_topic="/points", sensor="vlp32c")
    with pytest.raises(DataFormatError, match="holds sensor_msgs/msg/NavSatFix, not a GNSS|not a LiDAR"):
        read_velodyne(next(gnss_only.glob("*.mcap")), lidar_topic="/fix")


def test_navsatfix_track(tmp_path):
    import pyproj

    bag = tmp_path / "f"
    lat = 41.7463 + 1e-5 * np.arange(6)
    with Ros2Bag(bag) as w:
        for k in range(6):
            w.navsatfix("/fix", T0 + 0.2 * k, float(lat[k]), 1.0311, 315.5, status=[2, 2, 0, 1, -1, 2][k])
    track = bag_gnss(next(bag.glob("*.mcap")), crs="EPSG:25831")
    keep = [0, 1, 2, 3, 5]  # status -1: no fix
    e, n = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:25831", always_xy=True).transform(
        np.full(5, 1.0311), lat[keep])
    np.testing.assert_allclose(track.xyz[:, 0], e, atol=1e-6)
    np.testing.assert_allclose(track.xyz[:, 1], n, atol=1e-6)
    np.testing.assert_allclose(track.time_s, utc_to_gps(T0 + 0.2 * np.array(keep)), atol=1e-6)
    assert track.fix_quality.tolist() == [4, 4, 1, 2, 4]  # GBAS as RTK fixed, SBAS as DGPS, plain fix as GPS


def test_imu_attitude_from_quaternions(tmp_path):
    bag = tmp_path / "i"
    half = math.radians(30) / 2
    quats = [(0.0, 0.0, math.sin(half), math.cos(half)),  # yaw 30°
             (math.sin(math.radians(10) / 2), 0.0, 0.0, math.cos(math.radians(10) / 2)),  # roll 10°
             (0.0, math.sin(math.radians(-5) / 2), 0.0, math.cos(math.radians(-5) / 2))]  # pitch -5°
    with Ros2Bag(bag) as w:
        for k, q in enumerate(quats):
            w.imu("/imu", T0 + k, q)
    att = bag_imu(next(bag.glob("*.mcap")))
    np.testing.assert_allclose(np.rad2deg(att.rpy_rad), [[0, 0, 30], [10, 0, 0], [0, -5, 0]], atol=1e-9)
    np.testing.assert_allclose(att.time_s, utc_to_gps(T0 + np.arange(3)), atol=1e-6)


def test_bag_topics_of_the_twin_bag(tiny, tmp_path):
    twin_bag(tmp_path / "t", tiny.out_dir, per_scan=200)
    topics = {t.topic: t for t in bag_topics(tmp_path / "t")}
    n_nmea = sum("$" in ln for ln in (tiny.out_dir / "side_1.nmea").read_text().splitlines())
    assert topics["/nmea_sentence"].count == n_nmea
    assert topics["/velodyne_packets"].msgtype == "velodyne_msgs/msg/VelodyneScan"


@pytest.mark.slow
def test_a_pointcloud2_bag_georeferences_as_the_pcap(tiny, pcap_route, tmp_path, caplog):
    """A driver's PointCloud2 (float32 points, float32 time after the stamp) of the twin's pass, through the
    same georeferencing: the points of the pcap route, to float32's rounding."""
    from scipy.spatial import cKDTree

    from mtls.pipeline.georef import georeference_files

    bag = tmp_path / "pc"
    twin_pointcloud_bag(bag, tiny.out_dir)
    out = tmp_path / "geo.las"
    with caplog.at_level(logging.WARNING):
        _, _, qc = georeference_files(bag, bag, tiny.out_dir / "rig.toml", out, gnss_crs="EPSG:25831")
    cloud = mio.read(out)
    # the reflectance's meaning is said, and the detector's threshold is said not to be known to apply
    assert qc["decoder"]["reflectance"].startswith("the driver's 'intensity' field")
    assert "PointCloud2 /points" in caplog.text and "--reflectance-from" in caplog.text
    assert qc["time"]["source"] == "ros_stamps" and qc["decoder"]["model"] == "PointCloud2 /points"
    assert 0 <= pcap_route.n_points - cloud.n_points <= 1e-3 * pcap_route.n_points
    d, i = cKDTree(pcap_route.xyz).query(cloud.xyz)
    missing = np.setdiff1d(np.arange(pcap_route.n_points), i)
    assert np.abs(pcap_route["range_m"][missing] - 4.0).max() < 1e-6  # on the rig's 4 m range crop: float32 ranges
    assert np.percentile(d, 99.9) < 1e-4 and d.max() < 1e-3
    assert np.abs(cloud["time"] - pcap_route["time"][i]).max() < 1e-5


@pytest.mark.slow
def test_imu_from_a_bag_is_the_imu_csv(tiny, tmp_path):
    """The attitude read from sensor_msgs/Imu quaternions georeferences as the same attitude in the IMU CSV."""
    from scipy.spatial.transform import Rotation

    from mtls.pipeline.georef import georeference_files
    from mtls.rotation import rpy_matrices
    from mtls.time import gps_to_utc

    track = mio.gnss.read_nmea(tiny.out_dir / "side_1.nmea")
    t = np.linspace(track.time_s[0], track.time_s[-1], 200)
    rpy = np.deg2rad(np.column_stack([2.0 * np.sin(t - t[0]), np.full(t.size, -1.5), 70 + 0.1 * (t - t[0])]))
    csv = tmp_path / "imu.csv"
    csv.write_text("time,roll_deg,pitch_deg,yaw_deg\n" + "".join(
        f"{a:.17g},{r:.17g},{p:.17g},{y:.17g}\n" for a, (r, p, y) in zip(t, np.rad2deg(rpy))))
    quats = Rotation.from_matrix(rpy_matrices(rpy)).as_quat()  # mtls's own rotation convention, as quaternions
    bag = tmp_path / "imu"
    with Ros2Bag(bag) as w:
        for a, q in zip(gps_to_utc(t), quats):
            w.imu("/imu", float(a), tuple(float(v) for v in q))
    rig = tiny.out_dir / "rig.toml"
    a, _, _ = georeference_files(tiny.out_dir / "side_1.pcap", tiny.out_dir / "side_1.nmea", rig, tmp_path / "a.las",
                                 gnss_crs="EPSG:25831", imu=csv)
    b, _, _ = georeference_files(tiny.out_dir / "side_1.pcap", tiny.out_dir / "side_1.nmea", rig, tmp_path / "b.las",
                                 gnss_crs="EPSG:25831", imu=next(bag.glob("*.mcap")))
    ca, cb = mio.read(a), mio.read(b)
    assert ca.n_points == cb.n_points > 10000
    np.testing.assert_allclose(cb.xyz, ca.xyz, atol=1e-6)  # quaternions and the GPS/UTC round trip: sub-µm
