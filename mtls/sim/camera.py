"""The twin's RGB camera: a pinhole on the platform, colour by ray casting, modal and amodal apple masks, depth.

The camera looks at the row from the platform (its optical axis along the platform's
left, the LiDAR's +X), ``height_m`` above the ground and ``forward_offset_m`` ahead of
the LiDAR. Pixel (u, v) sees along K⁻¹ (u + ½, v + ½, 1) with K = [[fx, 0, cx],
[0, fy, cy], [0, 0, 1]], cx = W/2, cy = H/2 (camera frame: x right, y down, z forward).
Colours are per class (leaf green, wood brown, apple ``apple_rgb`` with a per-apple tint,
ground grey-brown, sky blue) under Lambert shading from the sun plus ambient light; each
frame draws its own light (:class:`Lighting`: the sun turned by up to ``sun_jitter_deg``, an
exposure gain), the brightness varies across the frame (a ramp of ``illumination_gradient``
in a random direction, ``vignetting`` toward the corners), apples carry a Phong highlight
(``specular``, ``shininess``), and the sensor adds Gaussian noise (``noise_sd``, 8-bit
levels); every draw comes from the twin's seed, the side and the frame number.

Per frame the outputs are ``frame_NNNN.png`` (RGB) and ``frame_NNNN.npz`` with
``depth_m`` (float32, z along the optical axis, NaN for sky), ``modal`` (int32 apple id
per pixel, -1 elsewhere: what is visible), and for every apple whose sphere projects into
the image its whole silhouette (occlusion ignored) in its bounding box, stored as
:func:`mtls.sizing.masks.pack_masks` writes them (``amodal_ids``, ``amodal_boxes``,
``amodal_crops``, ``amodal_offsets``; :func:`mtls.sizing.masks.unpack_masks` reads them), so
visibility = modal area / amodal area, as in the amodal-sizing seed. ``camera.toml``
records intrinsics, mount and frame times; the times are the camera clock's, late by
``time_offset_s`` (truth in ``twin.json``; the npz's ``time_s`` is the true recording time).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mtls.io.atomic import atomic_path
from mtls.io.image import write_image
from mtls.sim.config import CameraConfig
from mtls.sim.gnss import Pass
from mtls.sim.scanner import Raycaster, object_normals
from mtls.sim.scene import CLASS_APPLE, CLASS_GROUND, CLASS_LEAF, CLASS_WOOD, Scene
from mtls.sizing.masks import pack_masks
from mtls.time import utc_to_gps

__all__ = ["camera_pose", "render_frame", "render_pass", "Lighting"]

_COLOURS = {CLASS_LEAF: (60, 130, 45), CLASS_WOOD: (110, 80, 55), CLASS_APPLE: (190, 40, 35), CLASS_GROUND: (120, 105,
                                                                                                              85)}
_SKY = np.array([150, 190, 235], np.float64)
_SUN = np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])


def camera_pose(p: Pass, t: float, cam: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), rotation camera -> local (3, 3)) at recording time ``t``; the camera rocks with the
    platform (:meth:`Pass.attitude`)."""
    att = p.attitude(np.array([t]))[0]  # platform -> local
    fwd, left, up = att[:, 0], att[:, 1], att[:, 2]
    centre = p.position([t])[0] + up * cam.height_m + fwd * cam.forward_offset_m
    # camera z = left (toward the row), y = down, x = z × y... right-handed: x = y × z
    z, y = left, -up
    x = np.cross(y, z)
    return centre, np.column_stack([x, y, z])


@dataclass(frozen=True)
class Lighting:
    """One frame's light: the sun's direction, the exposure gain, and the direction of the brightness ramp
    across the frame (radians in the image plane)."""

    sun: np.ndarray
    gain: float
    ramp_angle_rad: float

    @classmethod
    def draw(cls, cam: CameraConfig, rng: np.random.Generator) -> Lighting:
        """The lighting of a frame: the configured sun turned by up to ``sun_jitter_deg``, an exposure gain of
        log-normal spread ``exposure_sd`` and a ramp in a random direction."""
        sun = _SUN
        if cam.sun_jitter_deg > 0:
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            ang = np.deg2rad(rng.uniform(-cam.sun_jitter_deg, cam.sun_jitter_deg))
            sun = (sun * np.cos(ang) + np.cross(axis, sun) * np.sin(ang)
                   + axis * (axis @ sun) * (1 - np.cos(ang)))
        gain = float(np.exp(rng.normal(0.0, cam.exposure_sd))) if cam.exposure_sd > 0 else 1.0
        return cls(sun / np.linalg.norm(sun), gain, float(rng.uniform(0, 2 * np.pi)))


def _gain_field(cam: CameraConfig, light: Lighting) -> np.ndarray:
    """Brightness across the frame (H·W,): exposure × (1 + ramp) × (1 - vignetting · r²), r = 1 at the corners."""
    w, h = cam.width_px, cam.height_px
    u, v = np.meshgrid((np.arange(w) + 0.5) / w * 2 - 1, (np.arange(h) + 0.5) / h * 2 - 1)
    ramp = 1 + cam.illumination_gradient * (u * np.cos(light.ramp_angle_rad) + v * np.sin(light.ramp_angle_rad))
    vig = 1 - cam.vignetting * (u * u + v * v) / 2
    return (light.gain * ramp * vig).ravel()


def _sphere_mask(cc: np.ndarray, r: float, cam: CameraConfig) -> tuple[int, int, np.ndarray] | None:
    """The pixels whose rays meet a sphere of radius ``r`` centred at ``cc`` (camera frame): the whole
    (amodal) silhouette, inside the image, as (row0, col0, crop); None when none."""
    w, h = cam.width_px, cam.height_px
    dist = float(np.linalg.norm(cc))
    if cc[2] <= r or dist <= r:
        return None
    # a box around the projected centre: the silhouette's rays lie within α = asin(r/|c|) of the centre's,
    # whose angle off the axis is θ; on the image that is at most f·(tan(θ + α) - tan θ) pixels away
    alpha = np.arcsin(r / dist)
    zc = cc[2]
    theta = np.arctan2(np.hypot(cc[0], cc[1]), zc)
    u0, v0 = cam.fx_px * cc[0] / zc + w / 2, cam.fy_px * cc[1] / zc + h / 2
    rad = max(cam.fx_px, cam.fy_px) * (np.tan(min(theta + alpha, np.deg2rad(89.0))) - np.tan(theta)) + 2
    c0, c1 = int(max(0, np.floor(u0 - rad))), int(min(w, np.ceil(u0 + rad)))
    r0, r1 = int(max(0, np.floor(v0 - rad))), int(min(h, np.ceil(v0 + rad)))
    if c0 >= c1 or r0 >= r1:
        return None
    uu, vv = np.meshgrid(np.arange(c0, c1) + 0.5, np.arange(r0, r1) + 0.5)
    d = np.stack([(uu - w / 2) / cam.fx_px, (vv - h / 2) / cam.fy_px, np.ones_like(uu)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    # ray-sphere: |t d - c|^2 = r^2 has a root when (d·c)^2 - |c|^2 + r^2 >= 0 (d unit)
    b = d @ cc
    m = (b * b - cc @ cc + r * r >= 0) & (b > 0)
    if not m.any():
        return None
    return r0, c0, m


def render_frame(scene: Scene, caster: Raycaster, centre: np.ndarray, rot: np.ndarray, cam: CameraConfig,
                 light: Lighting | None = None, rng: np.random.Generator | None = None):
    """RGB (H, W, 3) uint8, depth (H, W) float32, modal ids (H, W) int32, amodal masks (list of
    :class:`~mtls.sizing.masks.CropMask`, occlusion ignored).

    Colour: the class's albedo (the apple's ``apple_rgb`` with a per-apple tint) × (ambient + Lambert from
    the sun) × the frame's gain field, plus a Phong highlight on apples (``specular``, ``shininess``),
    plus sensor noise (``noise_sd``, from ``rng``).
    """
    from mtls.sizing.masks import CropMask

    light = light or Lighting(_SUN, 1.0, 0.0)
    w, h = cam.width_px, cam.height_px
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d_cam = np.stack([(u - w / 2) / cam.fx_px, (v - h / 2) / cam.fy_px, np.ones_like(u)], axis=-1).reshape(-1, 3)
    d = d_cam @ rot.T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origins = np.broadcast_to(centre, d.shape)
    dist, tri, fn = caster.cast(np.ascontiguousarray(origins), d)
    hit = np.isfinite(dist)
    rgb = np.broadcast_to(_SKY, d.shape).copy()
    depth = np.full(d.shape[0], np.nan, np.float32)
    modal = np.full(d.shape[0], -1, np.int32)
    if hit.any():
        d_hit, dist_hit, tri_hit = d[hit], dist[hit], tri[hit]  # gathered once: the rays that meet the scene
        pts = centre + d_hit * dist_hit[:, None]
        cls = scene.tri_class[tri_hit]
        n = object_normals(scene, tri_hit, pts, fn[hit])
        n = np.where((np.sum(n * d_hit, axis=1) > 0)[:, None], -n, n)  # face the camera
        shade = 0.35 + 0.65 * np.clip(n @ light.sun, 0.0, 1.0)
        palette = np.zeros((max(max(_COLOURS), int(cls.max(initial=0))) + 1, 3))  # a class's colour, 0 unlisted
        for c, col in _COLOURS.items():
            palette[c] = col
        base = palette[cls]
        apple = cls == CLASS_APPLE
        base[apple] = cam.apple_rgb
        obj = scene.tri_object[tri_hit]
        tint = ((obj[apple] * 2654435761) % 97) / 97.0
        base[apple] = base[apple] * (0.8 + 0.4 * tint[:, None])
        col = base * shade[:, None]
        if cam.specular > 0 and apple.any():  # Phong: the sun mirrored about the normal, seen along -d
            na, da = n[apple], d_hit[apple]
            refl = 2 * (na @ light.sun)[:, None] * na - light.sun
            col[apple] += 255 * cam.specular * np.clip(np.sum(refl * -da, axis=1), 0, 1)[:, None] ** cam.shininess
        rgb[hit] = col
        depth[hit] = (dist_hit * (d_hit @ rot[:, 2])).astype(np.float32)
        modal[np.flatnonzero(hit)[apple]] = obj[apple]
    rgb *= _gain_field(cam, light)[:, None]
    if cam.noise_sd > 0:
        rgb += (rng or np.random.default_rng(0)).normal(0.0, cam.noise_sd, rgb.shape)
    # amodal: every sphere in front of the camera whose silhouette reaches the image
    c_cam = (scene.apple_centre - centre) @ rot
    masks = []
    for a in np.flatnonzero(c_cam[:, 2] > scene.apple_radius):
        got = _sphere_mask(c_cam[a], float(scene.apple_radius[a]), cam)
        if got is not None:
            masks.append(CropMask(int(a), got[0], got[1], got[2]))
    rgb = np.clip(np.rint(rgb, out=rgb), 0, 255, out=rgb).astype(np.uint8)
    return rgb.reshape(h, w, 3), depth.reshape(h, w), modal.reshape(h, w), masks


def render_pass(scene: Scene, caster: Raycaster, p: Pass, cam: CameraConfig, out_dir: Path,
                utc0: float, *, antenna_height_m: float | None = None, seed: int = 0,
                progress: Callable[[str], None] | None = None) -> list[Path]:
    """Render the frames of one pass into ``out_dir/camera_<side>/``; returns the files written.

    ``camera.toml`` holds ``[intrinsics]`` and, with ``antenna_height_m``, ``[mount]`` as
    :func:`mtls.pipeline.rigfiles.load_camera_toml` reads them (the lever arm from the GNSS antenna in the
    platform frame: x forward, y left, z up; the camera looking left: roll -90°), and ``[frames]``
    with each frame's GPS time, so that the folder works with the georeferenced trajectory as it is.
    ``progress`` is called before each frame with the frames rendered so far (``side 1 camera: 3 / 40 frames``).
    """
    folder = out_dir / f"camera_{p.side}"
    folder.mkdir(parents=True, exist_ok=True)
    times = np.arange(p.standstill_s, p.duration_s, 1.0 / cam.frame_rate_hz)
    stamps = times + cam.time_offset_s  # the camera clock's (late by time_offset_s)
    files = []
    for k, t in enumerate(times):
        if progress is not None:
            progress(f"side {p.side} camera: {k} / {times.size} frames")
        centre, rot = camera_pose(p, float(t), cam)
        rng = np.random.default_rng([seed, p.side, k, 11])
        rgb, depth, modal, amodal = render_frame(scene, caster, centre, rot, cam, Lighting.draw(cam, rng), rng)
        files.append(write_image(folder / f"frame_{k:04d}.png", rgb, compress_level=1))  # noisy frames: speed
        with atomic_path(folder / f"frame_{k:04d}.npz") as tmp:
            with tmp.open("wb") as fh:
                masks: dict[str, Any] = pack_masks(amodal)  # as savez's **kwds
                np.savez_compressed(fh, depth_m=depth, modal=modal, **masks,
                                    camera_centre_local_m=centre, camera_rotation_local=rot, time_s=np.float64(t))
        files.append(folder / f"frame_{k:04d}.npz")
    toml = (
        "# Pinhole camera of the digital twin (mtls.sim.camera)\n[camera]\n"
        f"width_px = {cam.width_px}\nheight_px = {cam.height_px}\nfx_px = {cam.fx_px!r}\nfy_px = {cam.fy_px!r}\n"
        f"cx_px = {cam.width_px / 2!r}\ncy_px = {cam.height_px / 2!r}\nframe_rate_hz = {cam.frame_rate_hz!r}\n"
        f"height_m = {cam.height_m!r}\nforward_offset_m = {cam.forward_offset_m!r}\n"
        'optical_axis = "platform left (toward the row)"\n'
        f"frame_utc_unix_s = [{', '.join(repr(float(utc0 + t)) for t in stamps)}]\n"
        "\n[intrinsics]  # mtls.sizing.camera: pixel (i, j) spans [i, i + 1) x [j, j + 1); no distortion\n"
        f"fx = {float(cam.fx_px)!r}\nfy = {float(cam.fy_px)!r}\ncx = {cam.width_px / 2!r}\ncy = {cam.height_px / 2!r}\n"
        f"width = {cam.width_px}\nheight = {cam.height_px}\n"
    )
    if antenna_height_m is not None:
        toml += ("\n[mount]  # camera minus GNSS antenna, platform frame (x forward, y left, z up); "
                 "camera -> platform\n"
                 f"lever_arm_m = [{float(cam.forward_offset_m)!r}, 0.0, {float(cam.height_m - antenna_height_m)!r}]\n"
                 "rpy_deg = [-90.0, 0.0, 0.0]\ntime_offset_s = 0.0\n")
    toml += f"\n[frames]\ntime_gps_s = [{', '.join(repr(float(utc_to_gps(utc0 + t))) for t in stamps)}]\n"
    with atomic_path(folder / "camera.toml") as tmp:
        tmp.write_text(toml)
    files.append(folder / "camera.toml")
    return files
