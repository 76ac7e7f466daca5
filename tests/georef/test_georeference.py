"""The chain on the GRAP group's real recording, and the trajectory and rig pieces."""

import dataclasses
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

import mtls.io as mio
from mtls.cli.main import main
from mtls.errors import ConfigError, DataFormatError
from mtls.georef.georeference import georeference
from mtls.georef.rig import Rig
from mtls.georef.trajectory import build_trajectory
from mtls.io.clock import recording_date
from mtls.io.gnss import GnssTrack, read_gnss
from mtls.io.velodyne import read_velodyne
from mtls.pipeline.rigfiles import load_rig
from tests.conftest import ROOT

RIG = ROOT / "examples" / "rig_grap.toml"


@pytest.fixture(scope="module")
def grap(realdata):
    rec = read_velodyne(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap")
    track = read_gnss(realdata / "grap_mtls" / "GNSS_Track_data_sample.txt", date=recording_date(rec))
    traj = build_trajectory(track)
    cloud, qc = georeference(rec, track, traj, load_rig(RIG))
    return rec, track, traj, cloud, qc


def test_output_is_utm31n_near_the_track(grap):
    rec, track, traj, cloud, qc = grap
    assert cloud.crs.to_epsg() == 25831 and cloud.frame.value == "utm"
    antenna = traj.position(cloud["time"])
    assert np.hypot(*(cloud.xyz[:, :2] - antenna[:, :2]).T).max() < 5.0
    assert qc["time"]["source"] == "position_packets" and qc["time"]["pps_status"] == {"locked": 291}
    assert qc["counts"]["output_points"] == cloud.n_points


def test_standing_frames_coincide(grap):
    """The platform stands during frames 0-18; it starts to move within frame 19 (08:03:12.17-12.27 UTC): the
    GNSS fix at 12.35 has moved 8 cm and the scans themselves differ by 2 cm even on a static trajectory, so frame
    19 is held to 3 cm (measured 2.6 cm) and the truly standing frames to 2 cm (see the next test for why)."""
    cloud = grap[3]
    f0 = cKDTree(cloud.xyz[cloud["frame"] == 0])
    for f in range(1, 19):
        assert np.median(f0.query(cloud.xyz[cloud["frame"] == f])[0]) < 0.02, f
    assert np.median(f0.query(cloud.xyz[cloud["frame"] == 19])[0]) < 0.03


def test_frame_19_sees_the_platform_turn(grap):
    """Why frame 19 cannot meet 2 cm from the GNSS track alone (issue 3, item 7): registering frame 19 onto
    frame 0 (point-to-plane ICP) needs a yaw of about 0.6 degrees (0.9 on a static trajectory), while frame 10
    needs less than 0.01 degrees and 1 mm. The platform turns as it starts to move, 0.1-0.2 s before the 5 Hz RTK
    track shows any motion (the fix at 12.15 has moved 4 mm, the next at 12.35 8 cm), and the sample has no
    IMU: a GNSS-only trajectory carries the standing heading through frame 19."""
    import open3d as o3d
    from scipy.spatial.transform import Rotation

    cloud = grap[3]
    origin = cloud.xyz[cloud["frame"] == 0].mean(axis=0)

    def register(frame):
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.xyz[cloud["frame"] == frame] - origin))
        dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.xyz[cloud["frame"] == 0] - origin))
        dst.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.1, max_nn=30))
        reg = o3d.pipelines.registration.registration_icp(
            src, dst, 0.05, np.eye(4), o3d.pipelines.registration.TransformationEstimationPointToPlane())
        yaw = abs(Rotation.from_matrix(reg.transformation[:3, :3].copy()).as_euler("xyz", degrees=True)[2])
        return yaw, float(np.linalg.norm(reg.transformation[:3, 3]))

    yaw_10, shift_10 = register(10)
    yaw_19, _ = register(19)
    assert yaw_10 < 0.05 and shift_10 < 0.005
    assert yaw_19 > 0.4


def test_scan_fan_is_thin_along_the_driving_direction(grap):
    _, _, traj, cloud, _ = grap
    f0 = cloud.xyz[cloud["frame"] == 0][:, :2]
    w, v = np.linalg.eigh(np.cov((f0 - f0.mean(axis=0)).T))
    thin = np.arctan2(v[1, 0], v[0, 0])
    # the driving direction the track shows once the platform moves (first 10 m of motion)
    xy = traj.xyz[:, :2]
    start = np.flatnonzero(np.hypot(*(xy - xy[0]).T) > 0.5)[0]
    end = np.flatnonzero(np.hypot(*(xy - xy[start]).T) > 10.0)[0]
    drive = np.arctan2(*(xy[end] - xy[start])[::-1])
    diff = np.rad2deg(np.abs(np.angle(np.exp(1j * (thin - drive)) ** 2)) / 2)  # axis, not direction
    assert diff < 5.0


def test_gaps_and_outside_track_are_dropped_and_counted(grap):
    rec, track, _, _, _ = grap
    t0 = 1217145809.0
    cut = track.select((track.time_s < t0) | (track.time_s > t0 + 2.0))  # a 2 s hole in the window
    cloud, qc = georeference(rec, cut, build_trajectory(cut, max_gap_s=1.0), load_rig(RIG))
    assert qc["counts"]["dropped_gnss_gap"] > 0
    assert (np.abs(cloud["time"] - (t0 + 1.0)) > 0.9).all()
    short = track.select(track.time_s < 1217145809.5)
    cloud2, qc2 = georeference(rec, short, build_trajectory(short, heading_deg=-101.0), load_rig(RIG))
    assert qc2["counts"]["dropped_outside_track"] > 0 and cloud2["time"].max() <= 1217145809.5
    none = track.select(track.time_s > 1217146000)
    with pytest.raises(DataFormatError, match="no point left"):
        georeference(rec, none, build_trajectory(none, heading_deg=-101.0), load_rig(RIG))


def test_heading_rules():
    t = np.arange(0, 40, 0.2)
    x = np.where(t < 10, 0.0, (t - 10) * 0.5)  # stands 10 s, then drives east at 0.5 m/s
    tr = GnssTrack(t, np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]), "EPSG:25831",
                   np.full(t.size, 4, np.int8))
    traj = build_trajectory(tr)
    np.testing.assert_allclose(traj.yaw_rad, 0.0, atol=1e-9)
    assert traj.heading_source == "course, carried across standstills"
    still = GnssTrack(t, np.zeros((t.size, 3)), "EPSG:25831", np.full(t.size, 4, np.int8))
    with pytest.raises(ConfigError, match="heading"):
        build_trajectory(still)
    assert build_trajectory(still, heading_deg=90).yaw_rad[0] == pytest.approx(np.pi / 2)


def test_rig_toml(tmp_path):
    rig = load_rig(RIG)
    np.testing.assert_allclose(rig.lidar_to_platform @ [0, 1, 0], [0, 0, 1])  # LiDAR Y is up
    np.testing.assert_allclose(rig.lidar_to_platform @ [0, 0, 1], [1, 0, 0])  # LiDAR Z is forward
    np.testing.assert_allclose(rig.lever_arm_m, [-0.06, 0, -0.3])
    paper = load_rig(ROOT / "examples" / "rig_paper.toml")
    assert paper.lever_arm_m[2] == pytest.approx(-1.7) and paper.crop.range_max_m == 4.0
    bad = tmp_path / "r.toml"
    bad.write_text("[rig]\nmount = 'sideways'\n")
    with pytest.raises(ConfigError, match="mount"):
        load_rig(bad)
    bad.write_text("[rig]\nlever = 1\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_rig(bad)
    with pytest.raises(ConfigError):
        Rig(lidar_position_m=(0.0, 1.0))


def test_cli_georef(realdata, tmp_path):
    out = tmp_path / "cloud.laz"
    assert main(["-q", "georef", "--lidar", str(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap"),
                 "--gnss", str(realdata / "grap_mtls" / "GNSS_Track_data_sample.txt"), "--rig", str(RIG),
                 "-o", str(out), "--crs", "EPSG:25831"]) == 0
    pc = mio.read(out)
    assert pc.crs.to_epsg() == 25831 and pc.time_reference.value == "gps" and "reflectance" in pc
    qc = json.loads((tmp_path / "cloud.qc.json").read_text())
    assert qc["qc"]["counts"]["output_points"] == pc.n_points and len(qc["inputs"]["lidar"]["sha256"]) == 64
    assert qc["qc"]["clock_offset"]["offset_s"] == pytest.approx(10.92, abs=0.05)  # if both logs shared one PC


def test_paper_rig_keeps_more(grap):
    rec, track, traj, cloud, _ = grap
    rig = dataclasses.replace(load_rig(ROOT / "examples" / "rig_paper.toml"))
    c2, _ = georeference(rec, track, traj, rig)
    assert c2.n_points > cloud.n_points
