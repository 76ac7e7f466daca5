"""Issue 15, item 2: a twin camera worth sizing with (``--preset paper-camera``), and compact amodal masks."""

import numpy as np
import pytest

from mtls.sim.camera import Lighting, _sphere_mask, camera_pose, render_frame
from mtls.sim.config import PRESETS, preset
from mtls.sim.gnss import plan_pass
from mtls.sim.scanner import Raycaster
from mtls.sim.scene import CLASS_APPLE, build_scene
from mtls.sizing.masks import CropMask, pack_masks, unpack_masks


def test_masks_pack_round_trip():
    rng = np.random.default_rng(0)
    masks = [CropMask(int(i), int(rng.integers(0, 50)), int(rng.integers(0, 50)),
                      rng.random((int(rng.integers(1, 9)), int(rng.integers(1, 9)))) > 0.5) for i in range(20)]
    back = unpack_masks(pack_masks(masks))
    assert [m.fruit_id for m in back] == [m.fruit_id for m in masks]
    for a, b in zip(masks, back):
        assert a.box == b.box and np.array_equal(a.mask, b.mask)
        full = a.full((70, 70))
        assert full.sum() == a.area_px and np.array_equal(a.window(full), a.mask)
    assert unpack_masks(pack_masks([])) == []


def test_sphere_silhouette_crop_equals_the_whole_frame_test():
    """The silhouette computed in its box is the ray-sphere test over every pixel of the frame (on the axis,
    off it, at the edge, partly outside, far and near)."""
    cam = preset("paper-camera").camera
    w, h = cam.width_px, cam.height_px
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([(u - w / 2) / cam.fx_px, (v - h / 2) / cam.fy_px, np.ones_like(u)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    for cc, r in (([0.0, 0.0, 2.4], 0.04), ([1.1, -0.6, 2.0], 0.04), ([-1.4, 1.05, 2.4], 0.05),
                  ([0.3, 0.2, 0.3], 0.05), ([1.8, 0.0, 1.6], 0.04), ([0.0, 0.0, 12.0], 0.03)):
        cc = np.array(cc)
        b = d @ cc
        whole = (b * b - cc @ cc + r * r >= 0) & (b > 0)
        got = _sphere_mask(cc, r, cam)
        if got is None:
            assert not whole.any()
            continue
        crop = CropMask(0, got[0], got[1], got[2])
        assert np.array_equal(crop.full((h, w)), whole), cc


@pytest.fixture(scope="module")
def paper_camera():
    cfg = preset("paper-camera")
    scene = build_scene(cfg.scene, 1)
    return cfg, scene


def test_every_apple_is_seen_five_times_per_side(paper_camera):
    """At 0.4 frames/s every apple's centre projects into 7 or more frames of each side (counted from the
    poses, as render_pass places them)."""
    cfg, scene = paper_camera
    cam = cfg.camera
    row_half = cfg.scene.n_trees * cfg.scene.tree_spacing_m / 2
    for side in (1, 2):
        p = plan_pass(side, row_half, cfg.motion)
        views = np.zeros(scene.n_apples, int)
        for t in np.arange(p.standstill_s, p.duration_s, 1.0 / cam.frame_rate_hz):
            centre, rot = camera_pose(p, float(t), cam)
            c = (scene.apple_centre - centre) @ rot
            u = cam.fx_px * c[:, 0] / c[:, 2] + cam.width_px / 2
            v = cam.fy_px * c[:, 1] / c[:, 2] + cam.height_px / 2
            views += (c[:, 2] > 0) & (u >= 0) & (u < cam.width_px) & (v >= 0) & (v < cam.height_px)
        assert views.min() >= 7, (side, np.bincount(views))


@pytest.mark.slow
def test_frames_light_highlights_and_noise(paper_camera):
    """One 960 x 1280 frame: the light differs between frames and across a frame, apples carry highlights
    brighter than any diffuse apple pixel can be, and the sensor noise has the configured spread."""
    import dataclasses

    cfg, scene = paper_camera
    cam = cfg.camera
    caster = Raycaster(scene, scene.vertices)
    p = plan_pass(1, cfg.scene.n_trees * cfg.scene.tree_spacing_m / 2, cfg.motion)
    centre, rot = camera_pose(p, p.duration_s / 2, cam)
    light = Lighting.draw(cam, np.random.default_rng([1, 1, 3, 11]))
    rgb, depth, modal, amodal = render_frame(scene, caster, centre, rot, cam, light, np.random.default_rng(5))
    assert rgb.shape == (1280, 960, 3) and rgb.dtype == np.uint8 and depth.shape == modal.shape == (1280, 960)
    assert len(amodal) > 50 and (modal >= 0).sum() > 20_000
    apple = modal >= 0
    # highlights: near-white apple pixels, which a red apple's diffuse light (green and blue 35-40 x tint x
    # shade x gain) cannot make
    quiet = dataclasses.replace(cam, specular=0.0, noise_sd=0.0)
    flat = render_frame(scene, caster, centre, rot, quiet, light)[0].astype(float)
    assert (flat[apple].min(axis=1) > 150).sum() == 0 and (rgb[apple].min(axis=1) > 150).sum() > 20
    # noise: the same frame without it differs by the configured sigma where nothing clips
    plain = render_frame(scene, caster, centre, rot, dataclasses.replace(cam, noise_sd=0.0), light)[0].astype(float)
    diff = (rgb.astype(float) - plain)[(plain > 20) & (plain < 235)]
    assert diff.std() == pytest.approx(cam.noise_sd, rel=0.1)
    # between frames: another frame's light changes the same view's brightness
    other = Lighting.draw(cam, np.random.default_rng([1, 1, 4, 11]))
    again = render_frame(scene, caster, centre, rot, quiet, other)[0].astype(float)
    assert abs(again.mean() / flat.mean() - 1) > 0.03 or not np.allclose(light.sun, other.sun, atol=0.05)
    # across the frame: the gain field (ramp and vignetting) spans more than 25 %
    from mtls.sim.camera import _gain_field

    g = _gain_field(cam, light)
    assert g.max() / g.min() > 1.25


def test_green_preset_renders_green_apples():
    import dataclasses

    cfg = preset("green")
    cam = dataclasses.replace(cfg.camera, enabled=True, width_px=320, height_px=240)
    scene = build_scene(dataclasses.replace(cfg.scene, n_trees=1), 2)
    p = plan_pass(1, cfg.scene.tree_spacing_m / 2, cfg.motion)
    centre, rot = camera_pose(p, p.duration_s / 2, cam)
    rgb, _, modal, _ = render_frame(scene, Raycaster(scene, scene.vertices), centre, rot, cam)
    px = rgb[modal >= 0].astype(float)
    assert px.shape[0] > 50 and px[:, 1].mean() > 1.2 * px[:, 0].mean()
    assert "paper-camera" in PRESETS and CLASS_APPLE in scene.tri_class


def test_camera_frames_are_deterministic(tmp_path):
    """Same configuration and seed: byte-identical frames, light and noise included; another seed: other frames."""
    import dataclasses

    from mtls.sim.config import PAPER_CAMERA
    from mtls.sim.twin import simulate

    cfg = preset("tiny")
    cam = dict(PAPER_CAMERA, width_px=160, height_px=200, fx_px=120.0, fy_px=120.0, frame_rate_hz=1.0)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, **cam))
    runs = [simulate(cfg, seed, tmp_path / f"r{k}") for k, seed in enumerate((7, 7, 8))]
    names = sorted(p.name for p in (runs[0].out_dir / "camera_1").iterdir())
    assert len(names) > 4
    for name in names:
        a, b = ((r.out_dir / "camera_1" / name).read_bytes() for r in runs[:2])
        assert a == b, name
    png = next(n for n in names if n.endswith(".png"))
    assert (runs[0].out_dir / "camera_1" / png).read_bytes() != (runs[2].out_dir / "camera_1" / png).read_bytes()
