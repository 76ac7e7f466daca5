"""LiDAR odometry on the twin (issue 16, item 3): a rocking platform and a smooth one, against the truth.

Both twins are the paper's first side with a good RTK fix (σ 5 mm horizontal, 7.5 mm vertical, in the
log's GST), so that the error of GNSS-only georeferencing is the rocking's and not the receiver's
(with the paper's 14 mm Gauss-Markov error the fix's own bias, the same with or without odometry,
dominates both). ``rocking``: roll and pitch 0.5 deg, a 0.2 deg yaw wobble, at 0.7 Hz, about the ground
point below the LiDAR, the antenna on its 3.5 m mast. Errors are the RMS 3D distance of every
georeferenced return to its true position (matched by laser and firing time).
Measured (seed 3): rocking 3.83 cm GNSS only, 1.61 cm with odometry; smooth 1.389 and 1.399 cm; with
the twin's IMU, rocking 1.45 and 1.42 cm. Driving along the LiDAR's axis, the registrations give only a
third of the axial motion, and the axial check (mtls.georef.fusion.axial_check) trusts 1 of 530 (rocking)
and 2 of 530 (smooth) registrations in all six degrees of freedom: the guard holds the rest.
"""

import pytest

from mtls.georef.georeference import georeference
from mtls.georef.trajectory import build_trajectory
from mtls.io import read
from mtls.io.clock import recording_date
from mtls.io.gnss import read_gnss
from mtls.io.imu import read_imu_csv
from mtls.io.velodyne import read_velodyne
from mtls.pipeline.rigfiles import load_rig
from mtls.sim.compare import georef_errors
from mtls.sim.config import _replace, preset
from mtls.sim.twin import simulate

#: two paper-sized odometry twins, georeferenced with and without ICP odometry (40 s of CPU measured)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    out = {}
    for name in ("rocking", "paper"):
        cfg = _replace(preset(name), motion=dict(sides=1), gnss=dict(sigma_h_m=0.005, sigma_v_m=0.0075, imu=True))
        d = tmp_path_factory.mktemp(name)
        simulate(cfg, 3, d)
        rec = read_velodyne(d / "side_1.pcap")
        track = read_gnss(d / "side_1.nmea", date=recording_date(rec))
        out[name] = (d, rec, track, load_rig(d / "rig.toml"), read(d / "truth.las"))
    return out


def _rms(twin, *, odometry=None, imu=False):
    d, rec, track, rig, truth = twin
    traj = build_trajectory(track, attitude=read_imu_csv(d / "side_1.imu.csv") if imu else None)
    cloud, qc = georeference(rec, track, traj, rig, odometry=odometry)
    return georef_errors(cloud, truth)["rms_3d_m"], qc


def test_rocking_platform_error_halved(twins):
    gnss, _ = _rms(twins["rocking"])
    fused, qc = _rms(twins["rocking"], odometry="icp")
    assert gnss > 0.03  # the rocking, not the receiver: 3.8 cm against 1.4 cm on the smooth run
    assert fused <= 0.5 * gnss, (fused, gnss)
    o = qc["odometry"]
    assert o["status"] == "fused" and o["registered"] > 0.8 * (o["rotations"] - 1)
    assert 0.3 < o["max_tilt_deg"] < 1.0  # it sees the 0.5 deg rocking


def test_smooth_run_no_worse(twins):
    """No rocking: GNSS-only georeferencing's level-platform assumption is exactly right, and odometry can only
    tie with it. Held to within 2 % (measured +0.7 %, 0.1 mm)."""
    gnss, _ = _rms(twins["paper"])
    fused, qc = _rms(twins["paper"], odometry="icp")
    assert qc["odometry"]["status"] == "fused"
    assert fused <= 1.02 * gnss, (fused, gnss)
    assert qc["odometry"]["max_tilt_deg"] < 0.3


def test_imu_attitude_fused(twins):
    """With the IMU the attitude comes from it; odometry fused on top does not lose it."""
    imu, _ = _rms(twins["rocking"], imu=True)
    both, qc = _rms(twins["rocking"], odometry="icp", imu=True)
    assert qc["odometry"]["status"] == "fused"
    assert both <= 1.02 * imu and imu < 0.5 * _rms(twins["rocking"])[0]
