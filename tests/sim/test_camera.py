import dataclasses

import numpy as np
import pytest

from mtls.io.image import read_image, write_image
from mtls.sim.config import preset
from mtls.sim.twin import simulate
from mtls.sizing.amodal import diameter_from_masks, size_frame
from mtls.sizing.masks import unpack_masks


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, enabled=True, width_px=480, height_px=360,
                                                              fx_px=450.0, fy_px=450.0),
                              gnss=dataclasses.replace(cfg.gnss, sigma_h_m=0.0, sigma_v_m=0.0))  # exact poses
    return cfg, simulate(cfg, 4, tmp_path_factory.mktemp("cam"))


def test_frames_masks_and_depth(twin):
    cfg, res = twin
    folder = res.out_dir / "camera_1"
    frames = sorted(folder.glob("frame_*.npz"))
    assert frames and (folder / "camera.toml").is_file()
    rgb = read_image(folder / frames[0].name.replace(".npz", ".png"))
    assert rgb.shape == (360, 480, 3) and rgb.dtype == np.uint8
    z = np.load(frames[len(frames) // 2])
    modal, amodal = z["modal"], unpack_masks(z)
    assert (modal >= 0).any()
    for m in amodal:
        assert not ((modal == m.fruit_id) & ~m.full(modal.shape)).any()  # the visible part lies inside the whole
    # depth on an apple ~ the distance to its centre along the optical axis minus its radius
    fid = np.bincount(modal[modal >= 0]).argmax()
    rot, centre = z["camera_rotation_local"], z["camera_centre_local_m"]
    zc = ((res.scene.apple_centre[fid] - centre) @ rot)[2]
    assert abs(np.nanmedian(z["depth_m"][modal == fid]) - (zc - res.scene.apple_radius[fid])) < 0.02


def test_amodal_sizing_on_twin_frames(twin):
    cfg, res = twin
    errors = []
    for f in sorted((res.out_dir / "camera_1").glob("frame_*.npz")):
        z = np.load(f)
        for s in size_frame(z["depth_m"], z["modal"], unpack_masks(z), cfg.camera.fx_px, min_visibility=0.6):
            errors.append(s.diameter_m - 2 * res.scene.apple_radius[s.fruit_id])
    errors = np.array(errors)
    assert errors.size > 10
    # depth is the visible surface, not the centre: a small bias below the diameter, as in the seed (MBE)
    assert np.abs(errors).mean() < 0.006


def test_diameter_formula_known_answer():
    depth = np.full((100, 100), 2.0)
    yy, xx = np.mgrid[:100, :100]
    amodal = (xx - 50) ** 2 + (yy - 50) ** 2 <= 20 ** 2
    modal = amodal & (xx < 50)
    d, zz, vis = diameter_from_masks(depth, modal, amodal, focal_px=500.0)
    assert zz == 2.0 and vis == pytest.approx(0.5, abs=0.03) and d == pytest.approx(2.0 * 40 / 500, rel=0.02)


def test_png_round_trip(tmp_path):
    """Pillow's PNGs: the pixels back, and the header (the PNG specification's IHDR: bit depth, colour type)
    of an RGB frame (8, 2), a grey image (8, 0) and a 16-bit label image (16, 0)."""
    import struct

    img = (np.arange(5 * 7 * 3) % 256).astype(np.uint8).reshape(5, 7, 3)
    labels = (np.arange(5 * 7) * 1000).astype(np.uint16).reshape(5, 7)
    for name, a, depth_colour in (("a", img, (8, 2)), ("g", img[..., 0], (8, 0)), ("l", labels, (16, 0))):
        path = write_image(tmp_path / f"{name}.png", a)
        np.testing.assert_array_equal(read_image(path), a)
        head = path.read_bytes()[:33]
        assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
        assert struct.unpack(">IIBB", head[16:26]) == (7, 5, *depth_colour)
    np.testing.assert_array_equal(read_image(tmp_path / "g.png", rgb=True), np.repeat(img[..., :1], 3, axis=2))
    with pytest.raises(ValueError):
        write_image(tmp_path / "f.png", img.astype(np.float32))
    (tmp_path / "bad.png").write_bytes(b"not a png")
    from mtls.errors import DataFormatError

    with pytest.raises(DataFormatError, match="bad.png"):
        read_image(tmp_path / "bad.png")


def test_the_twin_camera_folder_with_the_camera_model_and_the_georeferenced_track(twin):
    """Issue 15, items 1 and 3: camera.toml read by mtls.sizing.camera, the poses from the GNSS track (RTK noise
    and all) and the mount, the true apple centres (UTM) projected into each frame, against the centroid of the
    apple's amodal mask that the renderer's own ray casting drew. The fixture's GNSS has no noise, so that the
    poses are the renderer's; with RTK noise (2 cm vertical, 30 s correlated) the offset is a few pixels."""
    from mtls.georef.trajectory import build_trajectory
    from mtls.io.gnss import read_gnss
    from mtls.params import load_toml
    from mtls.pipeline.rigfiles import load_camera_toml
    from mtls.sizing.camera import poses_at

    cfg, res = twin
    folder = res.out_dir / "camera_1"
    intr, mount = load_camera_toml(folder / "camera.toml")
    assert (intr.width, intr.height, intr.fx) == (480, 360, 450.0)
    times = load_toml(folder / "camera.toml")["frames"]["time_gps_s"]
    traj = build_trajectory(read_gnss(res.out_dir / "side_1.nmea", crs=f"EPSG:{cfg.site.epsg}"))
    apples = np.genfromtxt(res.out_dir / "truth_apples.csv", delimiter=",", names=True)
    centres = np.column_stack([apples["x_m"], apples["y_m"], apples["z_m"]])
    frames = sorted(folder.glob("frame_*.npz"))
    assert len(frames) == len(times)
    errors = []
    for path, pose in zip(frames, poses_at(traj, mount, times)):
        z = np.load(path)
        u, v = intr.project_camera(pose.to_camera(centres[z["amodal_ids"]]))
        for k, crop in enumerate(unpack_masks(z)):
            mask = crop.full((intr.height, intr.width))
            if mask.sum() < 20 or mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any():
                continue  # whole silhouettes only
            jj, ii = np.nonzero(mask)
            errors.append(np.hypot(ii.mean() + 0.5 - u[k], jj.mean() + 0.5 - v[k]))
    errors = np.array(errors)
    print(f"\n{errors.size} silhouettes: centre error median {np.median(errors):.2f} px, max {errors.max():.2f} px")
    assert errors.size > 50 and np.median(errors) < 0.5 and errors.max() < 1.5
