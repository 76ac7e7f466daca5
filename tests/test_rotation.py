"""mtls.rotation: the one roll-pitch-yaw convention, in radians, and the degree fields that feed it."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mtls.georef.rig import Rig
from mtls.rotation import rotation_rpy, rpy_matrices
from mtls.sizing.camera import Mount, poses_at

S, C = 0.5, np.sqrt(3) / 2  # sin and cos of 30°


def test_single_axes_are_the_hand_derived_matrices():
    s2 = np.sqrt(2) / 2
    np.testing.assert_allclose(rotation_rpy(np.pi / 6, 0, 0), [[1, 0, 0], [0, C, -S], [0, S, C]], atol=1e-15)
    np.testing.assert_allclose(rotation_rpy(0, np.pi / 4, 0), [[s2, 0, s2], [0, 1, 0], [-s2, 0, s2]], atol=1e-15)
    np.testing.assert_allclose(rotation_rpy(0, 0, np.pi / 2), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)


def test_composition_is_yaw_after_pitch_after_roll():
    # roll 90°, then yaw 90°: x -> x -> y; y -> z -> z; z -> -y -> x (by hand, applying Rx first)
    r = rotation_rpy(np.pi / 2, 0, np.pi / 2)
    np.testing.assert_allclose(r, np.column_stack([[0, 1, 0], [0, 0, 1], [1, 0, 0]]), atol=1e-15)
    # the other order (Rx Rz) would send x to y then to z: not this convention
    assert not np.allclose(r @ [1, 0, 0], [0, 0, 1])


def test_matches_scipy_extrinsic_xyz():
    rng = np.random.default_rng(3)
    rpy = rng.uniform(-np.pi, np.pi, (200, 3))
    want = Rotation.from_euler("xyz", rpy).as_matrix()  # extrinsic x, y, z = Rz Ry Rx
    np.testing.assert_allclose(rpy_matrices(rpy), want, atol=1e-14)
    np.testing.assert_allclose([rotation_rpy(*a) for a in rpy[:20]], want[:20], atol=1e-14)


def test_degree_fields_are_converted_once():
    # a rig's boresight in degrees: 30° of yaw on top of the identity mount
    rig = Rig(mount="identity", boresight_rpy_deg=(0.0, 0.0, 30.0))
    np.testing.assert_allclose(rig.lidar_to_platform, [[C, -S, 0], [S, C, 0], [0, 0, 1]], atol=1e-15)
    # a camera mount in degrees: roll -90° turns the camera's z (optical axis) to the platform's +y
    m = Mount(rpy_deg=(-90.0, 0.0, 0.0))
    pose = m.pose([0.0, 0.0, 0.0], np.eye(3))
    np.testing.assert_allclose(pose.rotation @ [0, 0, 1], [0, 1, 0], atol=1e-15)


class _Track:
    """A trajectory standing still at the origin, heading 90° (radians, as Trajectory.rpy gives)."""

    def position(self, t):
        return np.zeros((len(t), 3))

    def rpy(self, t):
        return np.tile([0.0, 0.0, np.pi / 2], (len(t), 1))


def test_poses_at_takes_the_trajectory_in_radians():
    m = Mount(lever_arm_m=(1.0, 0.0, 0.0))
    (p,) = poses_at(_Track(), m, [5.0])
    np.testing.assert_allclose(p.rotation, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    assert p.centre == pytest.approx([0.0, 1.0, 0.0], abs=1e-15)  # the lever arm turned from +x to +y
