"""The camera model (issue 15, item 1): analytic cases, the distortion round trip, rays, visibility, camera.toml."""

import numpy as np
import pytest

from mtls.errors import ConfigError
from mtls.pipeline.rigfiles import load_camera_toml
from mtls.rotation import rotation_rpy
from mtls.sizing.camera import Intrinsics, Mount, Pose, poses_at, visible

INTR = Intrinsics(fx=1100.0, fy=1105.0, cx=640.0, cy=480.0, width=1280, height=960, k1=-0.12, k2=0.05,
                  p1=0.001, p2=-0.0007, k3=-0.01)


def test_a_point_on_the_optical_axis_lands_on_the_principal_point():
    u, v = INTR.project_camera([[0.0, 0.0, 2.4], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    assert (u[0], v[0]) == (640.0, 480.0)
    assert np.isnan(u[1:]).all() and np.isnan(v[1:]).all()  # at or behind the camera: no pixel


def test_pinhole_projection_by_hand():
    plain = Intrinsics(fx=1000.0, fy=1000.0, cx=500.0, cy=400.0, width=1000, height=800)
    u, v = plain.project_camera([[0.1, -0.05, 2.0]])
    assert (u[0], v[0]) == pytest.approx((500 + 1000 * 0.05, 400 - 1000 * 0.025))
    # a 77 mm apple 2.4 m away spans 1100 * 0.077 / 2.4 = 35.3 px (the scale)
    a, _ = INTR.project_camera([[-0.0385, 0, 2.4], [0.0385, 0, 2.4]])
    assert abs((a[1] - a[0]) - 1100 * 0.077 / 2.4) < 0.1


def test_known_rotations_and_a_mount():
    r = rotation_rpy(0, 0, np.pi / 2)  # yaw 90°: x to y
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rotation_rpy(np.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    # a camera 2 m east of a point, looking west (its z axis along world -x, its y axis down, world -z)
    look_west = np.column_stack([[0, 1, 0], [0, 0, -1], [-1, 0, 0]])  # camera x, y, z in world axes
    pose = Pose(np.array([336002.0, 4623000.0, 301.0]), look_west)
    cam = pose.to_camera([[336000.0, 4623000.0, 301.0], [336000.0, 4623000.5, 301.0]])
    np.testing.assert_allclose(cam[0], [0, 0, 2.0], atol=1e-9)
    np.testing.assert_allclose(cam[1], [0.5, 0, 2.0], atol=1e-9)
    np.testing.assert_allclose(pose.to_world(cam), [[336000.0, 4623000.0, 301.0], [336000.0, 4623000.5, 301.0]])
    # the mount: a lever arm in the platform frame, rotated by the platform's heading
    m = Mount(lever_arm_m=(0.5, 0.0, 1.0), rpy_deg=(0, 0, 0))
    p = m.pose([10.0, 20.0, 0.0], rotation_rpy(0, 0, np.pi / 2))
    np.testing.assert_allclose(p.centre, [10.0, 20.5, 1.0], atol=1e-12)


def test_distortion_round_trip_to_a_millionth_of_a_pixel():
    u, v = np.meshgrid(np.linspace(0, 1279, 41), np.linspace(0, 959, 31))
    rays = INTR.rays(u.ravel(), v.ravel())
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)
    u2, v2 = INTR.project_camera(rays * 3.0)
    assert np.abs(u2 - u.ravel()).max() < 1e-6 and np.abs(v2 - v.ravel()).max() < 1e-6
    # and the other way: distort, then undistort, on normalised coordinates
    x, y = np.meshgrid(np.linspace(-0.55, 0.55, 23), np.linspace(-0.42, 0.42, 19))
    xd, yd = INTR.distort(x, y)
    xu, yu = INTR.undistort(xd, yd)
    assert np.abs(xu - x).max() * INTR.fx < 1e-6 and np.abs(yu - y).max() * INTR.fy < 1e-6
    # by hand at one point: r² = 0.05, radial = 1 - 0.12 * 0.05 + 0.05 * 0.0025 - 0.01 * 0.000125
    xd1, yd1 = INTR.distort(0.2, 0.1)
    radial = 1 - 0.12 * 0.05 + 0.05 * 0.05 ** 2 - 0.01 * 0.05 ** 3
    assert xd1 == pytest.approx(0.2 * radial + 2 * 0.001 * 0.02 - 0.0007 * (0.05 + 2 * 0.04))
    assert yd1 == pytest.approx(0.1 * radial + 0.001 * (0.05 + 2 * 0.01) + 2 * -0.0007 * 0.02)


def test_visibility_by_a_z_buffer_of_the_cloud():
    pose = Pose(np.zeros(3), np.eye(3))  # camera at the origin looking along +z
    rng = np.random.default_rng(0)
    wall = np.column_stack([rng.uniform(-0.2, 0.2, 20000), rng.uniform(-0.2, 0.2, 20000), np.full(20000, 2.0)])
    pts = np.array([[0.0, 0.0, 3.0],   # behind the wall
                    [0.0, 0.0, 1.5],   # in front of it
                    [0.0, 0.0, 2.02],  # on it (within the tolerance)
                    [1.5, 0.0, 3.0],   # beside the wall, nothing in front
                    [0.0, 0.0, -1.0],  # behind the camera
                    [50.0, 0.0, 1.0]])  # outside the image
    got = visible(pts, pose, INTR, wall, tolerance_m=0.05, pixel_block=4)
    assert got.tolist() == [False, True, True, True, False, False]


def test_camera_toml_and_its_errors(tmp_path):
    p = tmp_path / "camera.toml"
    p.write_text("[intrinsics]\nfx = 1100.0\nfy = 1100.0\ncx = 640.0\ncy = 480.0\nwidth = 1280\nheight = 960\n"
                 "k1 = -0.1\n[mount]\nlever_arm_m = [0.2, 0.0, 1.5]\nrpy_deg = [0.0, 0.0, 90.0]\n"
                 "time_offset_s = 0.11\n")
    intr, mount = load_camera_toml(p)
    assert intr.k1 == -0.1 and intr.width == 1280 and mount.time_offset_s == 0.11
    assert mount.lever_arm_m == (0.2, 0.0, 1.5)
    p.write_text("[intrinsics]\nfx = -5\nfy = 1\ncx = 0\ncy = 0\nwidth = 10\nheight = 10\n")
    with pytest.raises(ConfigError, match="fx must be a positive") as exc:
        load_camera_toml(p)
    assert exc.value.key == "fx" and "camera.toml" in str(exc.value)
    p.write_text("[intrinsics]\nfx = 1\nfy = 1\ncx = 0\ncy = 0\nwidth = 10\nheight = 10\nk9 = 1\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_camera_toml(p)
    p.write_text("[intrinsics]\nfx = 1\nfy = 1\ncx = 0\ncy = 0\nwidth = 10\nheight = 10\n[mount]\nrpy_deg = [1, 2]\n")
    with pytest.raises(ConfigError, match="three numbers"):
        load_camera_toml(p)
    p.write_text("[mount]\n")
    with pytest.raises(ConfigError, match=r"no \[intrinsics\]"):
        load_camera_toml(p)


def test_poses_from_the_trajectory_and_the_mount():
    """The frame at camera time t is taken at GNSS time t - offset; centre = antenna + R(yaw) lever arm; the same
    rotation convention as the LiDAR's georeferencing (checked against mtls.georef.georeference.transform_points)."""
    from mtls.georef.georeference import transform_points
    from mtls.georef.rig import Rig

    class Track:  # the antenna moving east at 0.125 m/s, heading 30° (CCW from east), a little roll
        def position(self, t):
            t = np.asarray(t, float)
            return np.column_stack([336000 + 0.125 * t, 4623000 + 0 * t, 300 + 0 * t])

        def rpy(self, t):
            t = np.asarray(t, float)
            return np.column_stack([np.full(t.size, 0.02), np.zeros(t.size), np.full(t.size, np.radians(30))])

    mount = Mount(lever_arm_m=(0.3, 0.2, -1.5), rpy_deg=(0, 0, 0), time_offset_s=0.11)
    (pose,) = poses_at(Track(), mount, [10.11])  # GNSS time 10.0
    rig = Rig(mount="identity", lidar_position_m=(0.3, 0.2, 2.0), antenna_position_m=(0.0, 0.0, 3.5))  # lever l
    want = transform_points(np.zeros((1, 3)), np.array([10.0]), Track(), rig)[0]
    np.testing.assert_allclose(pose.centre, want, atol=1e-9)
    # a camera-frame point 2 m ahead, mapped by the pose and by the LiDAR's transform with the same rotation
    p_cam = np.array([[0.1, -0.2, 2.0]])
    want = transform_points(p_cam, np.array([10.0]), Track(), rig)[0]
    np.testing.assert_allclose(pose.to_world(p_cam)[0], want, atol=1e-9)


def test_label_image_keeps_the_front_surface():
    """Two points on the optical axis, 2 m (tree 3) and 4 m (tree 7) away, and one 1 m to the right at 2 m
    (tree 5): the axis's block shows tree 3; the other lands f·0.5 = 250 px right of the centre."""
    from mtls.sizing.camera import Intrinsics, Pose, label_image, labels_at

    intr = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    pose = Pose(np.zeros(3), np.eye(3))
    img = label_image(pose, intr, [[0.0, 0, 4.0], [0.0, 0, 2.0], [1.0, 0, 2.0]], [7, 3, 5], block_px=4)
    assert img.shape == (120, 160)
    assert labels_at(img, [[320.0, 240.0], [570.5, 240.0], [100.0, 100.0], [-5.0, 0.0]]).tolist() == [3, 5, -1, -1]
    assert (img >= 0).sum() == 2
