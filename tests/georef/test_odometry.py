"""LiDAR odometry (issue 16): the pieces against independent answers, and the GRAP recording.

On the GRAP sample the platform stands for frames 0-17 and starts to move (and turn) within
frames 18-19 (see test_georeference.py). Item 2 asks for every frame 1-19 within 1.0 cm of frame 0
(median nearest-neighbour distance); frame 19 cannot be: the best rigid placement of it (or of each
quarter of it, registered onto frame 0 on its own) leaves 1.56 cm, because the scanner, 3 cm further
along, samples other surfaces than frame 0 did (test_frame_19_floor).
"""

import json
import logging

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation as R

from mtls.errors import ConfigError
from mtls.georef.fusion import fuse_odometry
from mtls.georef.georeference import georeference
from mtls.georef.odometry import (
    OdometryParams,
    Registration,
    Rotation,
    _out_of_plane,
    deskew,
    matrix_to_rotvec,
    register_rotations,
    rotvec_to_matrix,
    split_rotations,
)
from mtls.georef.rig import Rig
from mtls.georef.trajectory import build_trajectory
from mtls.io.clock import packet_times, point_times, recording_date
from mtls.io.gnss import GnssTrack, read_gnss
from mtls.io.velodyne import read_velodyne
from mtls.pipeline.rigfiles import load_rig
from mtls.rotation import rotation_rpy, rpy_matrices
from tests.conftest import ROOT, run_mtls

RIG = ROOT / "examples" / "rig_grap.toml"


def test_rotation_vectors_match_scipy():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(200, 3))
    w *= (rng.uniform(1e-9, 3.0, 200) / np.linalg.norm(w, axis=1))[:, None]
    np.testing.assert_allclose(rotvec_to_matrix(w), R.from_rotvec(w).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(matrix_to_rotvec(R.from_rotvec(w).as_matrix()), w, atol=1e-9)
    rpy = rng.uniform(-3, 3, (50, 3))
    np.testing.assert_allclose(rpy_matrices(rpy), [rotation_rpy(*a) for a in rpy], atol=1e-12)


def test_deskew_undoes_constant_velocity():
    """Points of a static scene seen by a sensor moving at constant velocity (rotation vector w and translation v
    per period), each at its own time: deskewed, they are the scene in the sensor frame at the mid-time."""
    rng = np.random.default_rng(1)
    world = rng.uniform(-3, 3, (500, 3))
    t = rng.uniform(0.0, 0.1, 500)
    w, v, period, mid = np.array([0.004, -0.01, 0.02]), np.array([0.01, -0.03, 0.05]), 0.1, 0.05
    # sensor pose at time t relative to the mid-time frame: exp(s·w), s·v (x_mid = R(s) x_t + s v)
    s = (t - mid) / period
    seen = np.array([R.from_rotvec(si * w).inv().apply(p - si * v) for si, p in zip(s, world)])
    motion = np.eye(4)
    motion[:3, :3], motion[:3, 3] = R.from_rotvec(w).as_matrix(), v
    np.testing.assert_allclose(deskew(seen, t, mid, motion, period), world, atol=1e-12)


def test_out_of_plane_adds_variance():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(6, 6))
    info = a @ a.T + 6 * np.eye(6)
    out = _out_of_plane(info, 0.05, np.deg2rad(1.0))
    extra = np.linalg.inv(out) - np.linalg.inv(info)
    np.testing.assert_allclose(np.diag(extra), [np.deg2rad(1.0) ** 2] * 2 + [0, 0, 0, 0.05 ** 2], atol=1e-9)
    np.testing.assert_allclose(extra - np.diag(np.diag(extra)), 0, atol=1e-9)


def test_bad_params():
    with pytest.raises(ConfigError, match="voxel_m"):
        OdometryParams(voxel_m=0)
    with pytest.raises(ConfigError, match="estimation"):
        OdometryParams(estimation="gicp")
    with pytest.raises(ConfigError, match="max_correspondence_m"):
        OdometryParams(max_correspondence_m=())


def _synthetic_rocking(n=40, period=0.1):
    """A platform driving east at 0.5 m/s, rolling and pitching 0.5 deg at 0.7 Hz; the paper's rig."""
    rig = Rig(mount="vertical", lidar_position_m=(0.0, 0.0, 1.8), antenna_position_m=(0.0, 0.0, 3.5))
    t = 100.0 + period * np.arange(n)
    ph = 2 * np.pi * 0.7 * (t - t[0])
    rpy = np.column_stack([np.deg2rad(0.5) * np.sin(ph), np.deg2rad(0.5) * np.cos(ph), np.full(n, 0.3)])
    ground = np.column_stack([0.5 * (t - t[0]) * np.cos(0.3), 0.5 * (t - t[0]) * np.sin(0.3), np.zeros(n)])
    rp = rpy_matrices(rpy)
    antenna = ground + rp @ np.array(rig.antenna_position_m)
    lidar_r = rp @ rig.lidar_to_platform
    lidar_o = antenna + rp @ rig.lever_arm_m
    regs = []
    for k in range(1, n):
        tr = np.eye(4)
        tr[:3, :3] = lidar_r[k - 1].T @ lidar_r[k]
        tr[:3, 3] = lidar_r[k - 1].T @ (lidar_o[k] - lidar_o[k - 1])
        regs.append(Registration(k, tr, 1.0, 0.005, 3000, np.diag([1e8] * 3 + [1e8] * 3)))
    return rig, t, rpy, antenna, regs


def test_fusion_recovers_a_rocking_platform():
    """Exact relative motions and noise-free fixes at 20 Hz: the fused poses are the true ones, roll and pitch
    included (the antenna's extra motion on its mast and the odometry make them visible)."""
    rig, t, rpy, antenna, regs = _synthetic_rocking(100)  # 7 whole cycles: level on average
    tf = np.arange(t[0], t[-1] + 1e-9, 0.05)
    # fixes: the true antenna, linear between rotations (the model's own interpolation)
    g = np.column_stack([np.interp(tf, t, antenna[:, k]) for k in range(3)])
    track = GnssTrack(tf, g, "EPSG:25831", np.full(tf.size, 4, np.int8))
    gnss = build_trajectory(track, heading_deg=np.rad2deg(0.3))
    fused = fuse_odometry(t, regs, track, gnss, rig, OdometryParams(axial_sigma_m=0, out_of_plane_sigma_deg=0))
    # within the pull of the weak priors (level on average, smooth platform): 0.4 mm and 0.01 deg measured
    np.testing.assert_allclose(fused.antenna_xyz, antenna, atol=1e-3)
    np.testing.assert_allclose(fused.rpy_rad, rpy, atol=np.deg2rad(0.02))
    # GNSS-only georeferencing assumes a level platform: 0.5 deg wrong
    assert np.abs(gnss.rpy(t)[:, :2] - rpy[:, :2]).max() > np.deg2rad(0.45)


@pytest.fixture(scope="module")
def grap(realdata):
    rec = read_velodyne(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap")
    track = read_gnss(realdata / "grap_mtls" / "GNSS_Track_data_sample.txt", date=recording_date(rec))
    return rec, track, build_trajectory(track), load_rig(RIG)


def _rotations(grap):
    rec, track, _, rig = grap
    pc = rec.cloud
    t_gps, _ = point_times(rec, packet_unix=packet_times(rec, gnss=track))
    keep = np.logical_and.reduce(list(rig.crop.mask(pc.xyz, pc["range_m"]).values()))
    return split_rotations(pc.xyz[keep], t_gps[keep], pc["frame"][keep])


def test_registration_recovers_a_known_motion(grap):
    """Frame 6 of the standing platform (less than 1 mm and 0.01 deg from frame 5) moved by a known in-plane
    motion: the registration onto frame 5 gives that motion back."""
    rots = _rotations(grap)[5:7]
    motion = np.eye(4)
    motion[:3, :3] = R.from_rotvec([0.0, 0.0, np.deg2rad(0.4)]).as_matrix()  # about the LiDAR's axis
    motion[:3, 3] = [0.012, -0.008, 0.0]
    moved = (rots[1].xyz - motion[:3, 3]) @ motion[:3, :3]  # T^-1 · x_6, so that x_5 = T · moved
    src = Rotation(rots[1].frame, moved, rots[1].time_s, rots[1].mid_time_s)
    reg = register_rotations([rots[0], src], OdometryParams(deskew=False))[0]
    assert reg.ok and reg.fitness > 0.95
    np.testing.assert_allclose(reg.transform[:3, 3], motion[:3, 3], atol=1.0e-3)
    assert np.rad2deg(np.linalg.norm(matrix_to_rotvec(reg.transform[:3, :3] @ motion[:3, :3].T))) < 0.03
    # registering voxel centroids instead of returns sticks to no motion: about 80 % of the shift
    assert reg.transform[0, 3] > 0.0115


def _nn_median_cm(cloud):
    f0 = cKDTree(cloud.xyz[cloud["frame"] == 0])
    return np.array([np.median(f0.query(cloud.xyz[cloud["frame"] == f])[0]) * 100 for f in range(20)])


@pytest.fixture(scope="module")
def grap_odometry(grap):
    rec, track, traj, rig = grap
    return georeference(rec, track, traj, rig), georeference(rec, track, traj, rig, odometry="icp")


def test_grap_frames_coincide_with_odometry(grap_odometry):
    """Item 2 on the GRAP sample (the rig's crop): frames 1-18 within 1.0 cm of frame 0 (GNSS only: frame 18 at
    1.11 cm); frame 19 improves on GNSS only (2.56 cm) but stays above its 1.56 cm floor (next test)."""
    (gnss_cloud, _), (cloud, qc) = grap_odometry
    gnss_d, d = _nn_median_cm(gnss_cloud), _nn_median_cm(cloud)
    assert gnss_d[18] > 1.05 and gnss_d[19] > 2.4
    assert (d[1:19] <= 1.0).all(), d
    assert 1.56 <= d[19] < gnss_d[19] - 0.3
    o = qc["odometry"]
    assert o["status"] == "fused" and o["registered"] == 19 and o["failed"] == 0
    assert qc["heading_source"] == "GNSS + LiDAR odometry"
    per = o["per_rotation"]
    assert [e["frame"] for e in per] == list(range(20))
    # the QC's motion per rotation: the standing frames barely move, frame 19 moves ~3 cm along the LiDAR's Z
    assert max(np.linalg.norm(e["motion_m"]) for e in per[1:18]) < 0.01
    assert 0.02 < per[19]["motion_m"][2] < 0.04


def test_frame_19_floor(grap):
    """Why frame 19 cannot reach 1.0 cm: each quarter of it registered on its own onto frame 0 (point-to-plane,
    coarse to fine) still leaves a median nearest-neighbour distance above 1.5 cm."""
    import open3d as o3d

    rots = _rotations(grap)
    reg = o3d.pipelines.registration
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rots[0].xyz))
    dst.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.1, max_nn=30))
    f19 = rots[19]
    q = np.quantile(f19.time_s, np.linspace(0, 1, 5))
    part = np.clip(np.searchsorted(q, f19.time_s, side="right") - 1, 0, 3)
    placed = np.empty_like(f19.xyz)
    for i in range(4):
        m = part == i
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(f19.xyz[m]))
        t = np.eye(4)
        for dist in (0.05, 0.03, 0.02):
            t = reg.registration_icp(src, dst, dist, t, reg.TransformationEstimationPointToPlane(),
                                     reg.ICPConvergenceCriteria(1e-8, 1e-8, 50)).transformation
        placed[m] = f19.xyz[m] @ t[:3, :3].T + t[:3, 3]
    assert np.median(cKDTree(rots[0].xyz).query(placed)[0]) > 0.015


def test_fallbacks_to_gnss_alone(grap, caplog):
    rec, track, traj, rig = grap
    gnss_cloud, _ = georeference(rec, track, traj, rig)
    cases = {"too sparse for odometry": OdometryParams(min_points=50_000),
             "diverges from the GNSS": OdometryParams(max_disagreement_m=1e-4),
             "too short for odometry": OdometryParams(min_rotations=25)}
    for why, params in cases.items():
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="mtls.georef.georeference"):
            cloud, qc = georeference(rec, track, traj, rig, odometry="icp", odometry_params=params)
        assert qc["odometry"]["status"] == "fallback" and why in qc["odometry"]["fallback_reason"]
        assert any(why in r.getMessage() and "GNSS alone" in r.getMessage() for r in caplog.records)
        np.testing.assert_array_equal(cloud.xyz, gnss_cloud.xyz)
        assert qc["heading_source"] == "course, carried across standstills"
    sparse = georeference(rec, track, traj, rig, odometry="icp", odometry_params=cases["too sparse for odometry"])[1]
    assert sparse["odometry"]["failures"] == {"too few points": 19}
    with pytest.raises(ConfigError, match="odometry"):
        georeference(rec, track, traj, rig, odometry="kiss")


def test_cli_odometry(realdata, tmp_path):
    d = realdata / "grap_mtls"

    cli = run_mtls
    base = ["georef", "--lidar", d / "velodyne_data_20frames_sample.pcap", "--gnss", d / "GNSS_Track_data_sample.txt",
            "--rig", RIG, "-o", tmp_path / "g.las", "--odometry", "icp"]
    r = cli(*base)
    assert r.returncode == 0, r.stderr
    assert "odometry (icp): fused with the GNSS; 19 of 19 rotations registered" in r.stdout
    qc = json.loads((tmp_path / "g.qc.json").read_text())
    assert qc["qc"]["odometry"]["registered"] == 19 and qc["params"]["odometry"] == "icp"
    assert qc["params"]["odometry_params"]["voxel_m"] == OdometryParams().voxel_m
    r = cli("-q", "report", tmp_path, "-o", tmp_path / "report.html")
    page = (tmp_path / "report.html").read_text()
    assert r.returncode == 0 and "Odometry per rotation: g.qc.json" in page and "Fused roll and pitch" in page
    assert "19 of 19 rotations registered" in page
    bad = tmp_path / "o.toml"
    bad.write_text("[odometry]\nvoxel = 0.1\n")
    r = cli(*base, "--odometry-config", bad)
    assert r.returncode == 2 and "o.toml" in r.stderr and "voxel" in r.stderr
    bad.write_text("[odometry]\nmin_points = 50000\n")
    r = cli(*base, "--odometry-config", bad)
    assert r.returncode == 0 and "GNSS ALONE: too sparse for odometry" in r.stdout
