"""The compiled transform and GNSS-gap test against their whole-array NumPy definitions."""

import numpy as np
import pytest

from mtls.georef.rig import Rig
from mtls.georef.trajectory import Attitude, Trajectory
from mtls.georef.transform import transform_points, transform_points_numpy, valid_times


def _trajectory(rng, attitude: bool) -> Trajectory:
    m = 400
    ts = 1.3e9 + np.cumsum(rng.uniform(0.05, 0.15, m))
    ts[200:] += 3.0  # a 3 s GNSS gap
    xyz = np.column_stack([336000 + np.cumsum(rng.normal(0, 0.01, m)), 4623000 + np.cumsum(rng.normal(0, 0.01, m)),
                           300 + rng.normal(0, 0.01, m)])
    yaw = np.cumsum(rng.normal(0, 0.5, m))  # wraps past ±pi: unwrapped before interpolating
    att = Attitude(ts[::3].copy(), rng.normal(0, 0.05, (ts[::3].size, 3))) if attitude else None
    return Trajectory(ts, xyz, yaw, None, 1.0, att)


@pytest.mark.parametrize("attitude", [False, True])
def test_kernel_equals_the_numpy_transform(attitude):
    rng = np.random.default_rng(3)
    traj = _trajectory(rng, attitude)
    rig = Rig(boresight_rpy_deg=(1.0, -2.0, 3.0), lidar_position_m=(0.1, 0.2, 1.8), antenna_position_m=(0, -0.3, 3.5))
    n = 20000
    t = np.sort(rng.uniform(traj.time_s[0] - 1, traj.time_s[-1] + 1, n))  # before, inside and after the track
    t[:7] = traj.time_s[:7]  # exactly on fixes
    t[-3:] = traj.time_s[-1]
    p = rng.normal(0, 3, (n, 3))
    got = transform_points(p, t, traj, rig)
    want = transform_points_numpy(p, t, traj, rig)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-8)  # an ulp of UTM northing is 9e-10 m
    np.testing.assert_array_equal(valid_times(traj, t), traj.valid(t))
    shuffled = rng.permutation(n)  # out of time order: the brackets are searched, not stepped
    np.testing.assert_array_equal(transform_points(p[shuffled], t[shuffled], traj, rig), got[shuffled])


def test_kernel_on_no_point():
    rng = np.random.default_rng(4)
    traj = _trajectory(rng, False)
    assert transform_points(np.zeros((0, 3)), np.zeros(0), traj, Rig()).shape == (0, 3)
    assert valid_times(traj, np.zeros(0)).shape == (0,)


def test_an_index_reads_the_points_in_place():
    rng = np.random.default_rng(6)
    traj = _trajectory(rng, True)
    n = 5000
    t = np.sort(rng.uniform(traj.time_s[0], traj.time_s[-1], n))
    p = rng.normal(0, 3, (n, 3))
    sel = np.flatnonzero(rng.random(n) < 0.7)
    np.testing.assert_array_equal(transform_points(p, t, traj, Rig(), index=sel),
                                  transform_points(p[sel], t[sel], traj, Rig()))
    with pytest.raises(IndexError):
        transform_points(p, t, traj, Rig(), index=np.array([n]))
