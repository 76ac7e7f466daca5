"""LiDAR odometry (issue 16): the pieces against independent answers, and the GRAP recording.

On the GRAP sample the platform stands for frames 0-17 and starts to move (and turn) within
frames 18-19 (see test_georeference.py). Item 2 asks for every frame 1-19 within 1.0 cm of frame 0
(median nearest-neighbour distance); frame 19 cannot be: the best rigid placement of the cropped
rotation onto frame 0 leaves 1.67 cm (each quarter on its own: above 1.5 cm; the uncropped rotations,
with more of the scene in common, 1.32 cm), because the scanner, 3 cm further along, samples other
surfaces than frame 0 did (test_frame_19_floor). Issue 25 item 7 asked for 1.45 cm, below that floor.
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
    deskew,
    matrix_to_rotvec,
    out_of_plane,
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
    out = out_of_plane(info, 0.05, np.deg2rad(1.0))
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
    assert reg.ok and reg.fitness > 0.85  # returns within the last stage's 3 cm of the map (0.87 measured)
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
    1.11 cm). Frame 19 (issue 25 item 7): GNSS only 2.56 cm, the fusion before the axial check 2.10 cm (the
    motion along the LiDAR's axis and out of its scan plane left to the GNSS, a stiff platform), now 1.69 cm
    measured, within 0.03 cm of the 1.67 cm floor of a rigid placement (next test)."""
    (gnss_cloud, _), (cloud, qc) = grap_odometry
    gnss_d, d = _nn_median_cm(gnss_cloud), _nn_median_cm(cloud)
    assert gnss_d[18] > 1.05 and gnss_d[19] > 2.4
    assert (d[1:19] <= 1.0).all(), d
    assert 1.66 <= d[19] <= 1.75, d[19]  # the floor below, and well under the old fusion's 2.10
    assert d[19] < gnss_d[19] - 0.8
    o = qc["odometry"]
    assert o["status"] == "fused" and o["registered"] == 19 and o["failed"] == 0
    # the GNSS (no GST: RTK fixed, 2 cm) agrees with the registrations' motion along the axis: all trusted
    assert o["axial_trusted"] == 19
    assert qc["heading_source"] == "GNSS + LiDAR odometry"
    per = o["per_rotation"]
    assert [e["frame"] for e in per] == list(range(20))
    # the QC's motion per rotation: the standing frames barely move, frame 19 moves 2.7 cm along the LiDAR's Z,
    # which is south in the world; the GNSS-only trajectory moves 3 cm south between the rotations' mid-times
    assert max(np.linalg.norm(e["motion_m"]) for e in per[1:18]) < 0.01
    assert 0.025 < per[19]["motion_m"][2] < 0.029
    assert all(abs(e["axial_excess_m"]) < 0.01 for e in per[1:])


def _rigid_onto(src_xyz, dst_xyz):
    """Median nearest-neighbour distance (m) of ``src_xyz`` after point-to-plane ICP onto ``dst_xyz`` (Open3D;
    stages 5, 3, 2 cm, 50 iterations each), and the transformation."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst_xyz))
    dst.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.1, max_nn=30))
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_xyz))
    t = np.eye(4)
    for dist in (0.05, 0.03, 0.02):
        t = reg.registration_icp(src, dst, dist, t, reg.TransformationEstimationPointToPlane(),
                                 reg.ICPConvergenceCriteria(1e-8, 1e-8, 50)).transformation
    return float(np.median(cKDTree(dst_xyz).query(src_xyz @ t[:3, :3].T + t[:3, 3])[0])), t


@pytest.mark.slow
def test_frame_19_floor(grap):
    """Why frame 19 cannot reach 1.0 cm, nor issue 25's 1.45 cm: the best rigid placement of the cropped rotation
    (what georeferencing places) onto frame 0 leaves 1.67 cm, each quarter of it registered on its own still above
    1.5 cm; only the uncropped rotations, with more of the scene in common, reach 1.32 cm (the issue's floor)."""
    import open3d as o3d

    rots = _rotations(grap)
    whole, _ = _rigid_onto(rots[19].xyz, rots[0].xyz)
    assert 0.0160 < whole < 0.0172, whole  # 1.67 cm measured
    rec, track, _, _ = grap
    pc = rec.cloud
    raw, _ = _rigid_onto(pc.xyz[pc["frame"] == 19], pc.xyz[pc["frame"] == 0])
    assert 0.0127 < raw < 0.0137, raw  # 1.32 cm measured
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
    assert "axial motion trusted in 19 of 19" in r.stdout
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


def test_axial_check_trusts_only_agreeing_motion():
    """A LiDAR driving along its axis (the rig's Z) 12 mm per rotation: registrations giving that motion are trusted,
    registrations holding 38 % of it (the ring-on-ring lock of the rocking twin) are not, nor a failed one; the
    excess is the hand-summed difference over the window."""
    from mtls.georef.fusion import axial_check

    n, step = 30, 0.012
    axis = np.array([0.0, -1.0, 0.0])  # the LiDAR's Z points south
    lidar_r = np.repeat(np.column_stack([[1.0, 0, 0], [0, 0, 1.0], axis])[None], n, axis=0)
    lidar_xyz = np.outer(np.arange(n) * step, axis)

    def regs(scale, fail=()):
        out = []
        for k in range(1, n):
            tr = np.eye(4)
            tr[2, 3] = scale * step
            out.append(Registration(k, tr, 1.0, 0.005, 1000, np.eye(6), k not in fail))
        return out

    p = OdometryParams(axial_check_window=5)
    trusted, excess = axial_check(regs(1.0, fail=(7,)), lidar_xyz, lidar_r, 0.005, p)
    assert trusted.sum() == n - 2 and not trusted[6]
    np.testing.assert_allclose(excess, 0.0, atol=1e-12)
    trusted, excess = axial_check(regs(0.38), lidar_xyz, lidar_r, 0.005, p)
    assert not trusted.any()
    np.testing.assert_allclose(excess[10], 11 * step * (0.38 - 1.0))  # 11 registrations in the window
    np.testing.assert_allclose(excess[0], 6 * step * (0.38 - 1.0))  # the window clipped at the start
    # within 3·√2·σ of agreement: 0.38 of the motion, but σ 10 cm
    assert axial_check(regs(0.38), lidar_xyz, lidar_r, 0.1, p)[0].all()
    assert not axial_check(regs(1.0), lidar_xyz, lidar_r, 0.005, OdometryParams(axial_check_sigmas=0))[0].any()
