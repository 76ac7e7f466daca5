"""The twin's VLP-16: firing schedule, ray casting, range noise and a physical reflectance model.

Timing and geometry are the VLP-16's (FACTS.md): 16 channels at the elevations of
:data:`~mtls.io.velodyne.ELEVATION_DEG`, two firing sequences per 110.592 µs block,
2.304 µs between channels, 12 blocks per packet, the azimuth turning at ``rpm``
(10 Hz: 0.2° per block pair). A firing hits only within the configured sector
(``fov_center_deg`` ± ``fov_width_deg``/2); elsewhere the distance is 0 (no return),
as a VLP-16 with a restricted field of view reports.

Rays are cast with Open3D's ``RaycastingScene``. The range gets Gaussian noise and is
quantised to 2 mm. Reflectance (calibrated, %, 0-100 as the sensor reports it) is

    R = albedo · cos(θ)^k · (1 + N(0, rel_noise)) + N(0, abs_noise), rounded to an integer,

with θ the incidence angle (smooth normals on apples and branches), k a Minnaert
exponent per material (1 = Lambertian) and the albedo drawn once per object
(leaf, branch, apple) from a normal distribution: the per-class statistics of
Table 1 come out of this physics, they are not sampled (``mtls simulate --check``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mtls.io.velodyne import BLOCK_US, CHANNEL_US, SEQUENCE_US
from mtls.sim.config import ScannerConfig
from mtls.sim.scene import CLASS_APPLE, CLASS_LEAF, CLASS_WOOD, Scene

__all__ = ["FiringSchedule", "firing_schedule", "Raycaster", "reflectance_model", "object_normals", "Returns",
           "cast_returns", "blush_direction"]


@dataclass
class FiringSchedule:
    """Every firing of a recording, packet by packet."""

    packet_time_s: np.ndarray  #: (P,) time of each packet's first firing, recording clock (s)
    block_azimuth_cdeg: np.ndarray  #: (P, 12) reported block azimuths, 0.01°
    firing_time_s: np.ndarray  #: (P, 12, 32)
    firing_azimuth_deg: np.ndarray  #: (P, 12, 32) true azimuth of each firing
    channel: np.ndarray  #: (32,)


def firing_schedule(duration_s: float, cfg: ScannerConfig, *, start_azimuth_deg: float = 0.0) -> FiringSchedule:
    """Firings of a strongest-return VLP-16 (or ``cfg.model``) over ``duration_s`` seconds from time 0.

    Another model fires by its manual's timing table (:func:`~mtls.io.velodyne_models.firing_offsets_us`);
    ``channel`` is then the laser id of each slot, and each laser points at the firing azimuth minus its
    azimuth offset (what the decoder adds back)."""
    if cfg.model != "vlp16":
        return _model_schedule(duration_s, cfg, start_azimuth_deg)
    packet_us = 12 * BLOCK_US
    n = int(np.ceil(duration_s * 1e6 / packet_us))
    seq = np.repeat([0, 1], 16)
    chan = np.tile(np.arange(16), 2)
    t_pkt = np.arange(n) * packet_us * 1e-6
    t_blk = t_pkt[:, None] + np.arange(12)[None, :] * BLOCK_US * 1e-6
    t_fire = t_blk[:, :, None] + (seq * SEQUENCE_US + chan * CHANNEL_US)[None, None, :] * 1e-6
    rate = 360.0 * cfg.rpm / 60.0  # deg/s
    az_fire = (start_azimuth_deg + rate * t_fire) % 360.0
    az_blk = np.floor(((start_azimuth_deg + rate * t_blk) % 360.0) * 100.0 + 0.5).astype(np.int64) % 36000
    return FiringSchedule(t_pkt, az_blk, t_fire, az_fire, chan)


def _model_schedule(duration_s: float, cfg: ScannerConfig, start_azimuth_deg: float) -> FiringSchedule:
    from mtls.io.velodyne_models import firing_offsets_us, laser_of_slot, model_by_name, packet_period_us

    model = model_by_name(cfg.model)
    if model.layout == "128":
        from mtls.errors import ConfigError

        raise ConfigError("the twin simulates the 16- and 32-laser Velodynes, not the VLS-128", key="model")
    packet_us = packet_period_us(model, False)
    n = int(np.ceil(duration_s * 1e6 / packet_us))
    offs = firing_offsets_us(model, False)  # (12, 32) µs after the packet
    t_pkt = np.arange(n) * packet_us * 1e-6
    t_fire = t_pkt[:, None, None] + offs[None] * 1e-6
    rate = 360.0 * cfg.rpm / 60.0
    t_blk = t_pkt[:, None] + offs[None, :, 0] * 1e-6
    az_blk = np.floor(((start_azimuth_deg + rate * t_blk) % 360.0) * 100.0 + 0.5).astype(np.int64) % 36000
    laser = laser_of_slot(model)
    az_fire = (start_azimuth_deg + rate * t_fire - model.azimuth_offset_deg[laser][None, None, :]) % 360.0
    return FiringSchedule(t_pkt, az_blk, t_fire, az_fire, laser)


def _hash_normal(obj: np.ndarray, seed: int) -> np.ndarray:
    """A standard normal value per object id, deterministic (splitmix64 + Box-Muller)."""
    def mix(z):
        z = (z + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
        z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(0xFFFFFFFFFFFFFFFF)
        z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(0xFFFFFFFFFFFFFFFF)
        return z ^ (z >> np.uint64(31))

    with np.errstate(over="ignore"):
        base = obj.astype(np.uint64) * np.uint64(2) + np.uint64(seed) * np.uint64(0x1000003)
        u1 = (mix(base) >> np.uint64(11)).astype(np.float64) / 2.0**53
        u2 = (mix(base + np.uint64(1)) >> np.uint64(11)).astype(np.float64) / 2.0**53
    return np.sqrt(-2.0 * np.log(np.maximum(u1, 1e-300))) * np.cos(2 * np.pi * u2)


def object_normals(scene: Scene, tri: np.ndarray, hit: np.ndarray, face_normal: np.ndarray) -> np.ndarray:
    """Smooth normals: radial on apples and cylinders, the face normal on leaves and ground."""
    n = face_normal.astype(np.float64).copy()
    cls = scene.tri_class[tri]
    obj = scene.tri_object[tri]
    a = cls == CLASS_APPLE
    if a.any():
        c = scene.apple_centre[obj[a]]
        d = hit[a] - c
        n[a] = d / np.linalg.norm(d, axis=1, keepdims=True)
    w = cls == CLASS_WOOD
    if w.any():
        ax = scene.wood_axis[obj[w]]
        p0, p1 = ax[:, 0], ax[:, 1]
        u = (p1 - p0) / np.linalg.norm(p1 - p0, axis=1, keepdims=True)
        d = hit[w] - p0
        radial = d - np.sum(d * u, axis=1, keepdims=True) * u
        norm = np.linalg.norm(radial, axis=1, keepdims=True)
        n[w] = np.where(norm > 1e-9, radial / np.maximum(norm, 1e-12), n[w])
    return n


def blush_direction(obj: np.ndarray, seed: int, outward: np.ndarray | None = None, bias: float = 0.0) -> np.ndarray:
    """The unit vector of each apple's bright side (:attr:`ScannerConfig.apple_blush_pct`), (N, 3).

    A direction uniform on the sphere, fixed by the apple's id and the seed; with ``bias`` > 0, ``bias`` times
    the unit vectors ``outward`` (N, 3) is added before normalising (the side of the fruit that faces out of the
    canopy, toward the light)."""
    key = obj.astype(np.int64) * 8 + 7  # class slots 0-6 hold the albedos' keys (obj * 8 + class code mod 8)
    v = np.column_stack([_hash_normal(key, seed + 1 + k) for k in range(3)])
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    if bias > 0 and outward is not None:
        v = v + bias * outward
        v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    return v


def reflectance_model(cls: np.ndarray, obj: np.ndarray, cos_inc: np.ndarray, cfg: ScannerConfig,
                      rng: np.random.Generator, seed: int, normals: np.ndarray | None = None,
                      outward: np.ndarray | None = None) -> np.ndarray:
    """Reflectance in % (integers 0-100) of hits, from class, object albedo and incidence.

    With ``cfg.apple_blush_pct`` > 0 an apple's albedo varies over its skin: ``+ apple_blush_pct · (n · b)``,
    ``n`` the outward normal at the hit (``normals``, required then) and ``b`` the apple's bright side
    (:func:`blush_direction`, biased by ``cfg.apple_blush_outward`` toward ``outward``: per hit, the unit vector
    from the row's axis to its apple, across the row)."""
    mean = np.select([cls == CLASS_LEAF, cls == CLASS_WOOD, cls == CLASS_APPLE],
                     [cfg.leaf_albedo_pct, cfg.wood_albedo_pct, cfg.apple_albedo_pct], cfg.ground_albedo_pct)
    sd = np.select([cls == CLASS_LEAF, cls == CLASS_WOOD, cls == CLASS_APPLE],
                   [cfg.leaf_albedo_sd_pct, cfg.wood_albedo_sd_pct, cfg.apple_albedo_sd_pct], cfg.ground_albedo_sd_pct)
    k = np.select([cls == CLASS_LEAF, cls == CLASS_WOOD, cls == CLASS_APPLE],
                  [cfg.leaf_minnaert_k, cfg.wood_minnaert_k, cfg.apple_minnaert_k], 1.0)
    key = obj.astype(np.int64) * 8 + cls.astype(np.int64)
    albedo = mean + sd * _hash_normal(key, seed)
    if cfg.apple_blush_pct > 0:
        if normals is None:
            raise ValueError("apple_blush_pct > 0 needs the hits' normals")
        a = np.flatnonzero(cls == CLASS_APPLE)
        out = None if outward is None else outward[a]
        b = blush_direction(obj[a], seed, out, cfg.apple_blush_outward)
        albedo[a] += cfg.apple_blush_pct * np.sum(normals[a] * b, axis=1)
    albedo = np.maximum(albedo, 1.0)
    c = np.clip(cos_inc, 0.0, 1.0)
    rel = np.select([cls == CLASS_APPLE, cls == CLASS_WOOD], [cfg.apple_rel_noise, cfg.wood_rel_noise], cfg.rel_noise)
    r = albedo * c**k * (1.0 + rel * rng.standard_normal(c.size)) + cfg.abs_noise_pct * rng.standard_normal(c.size)
    return np.clip(np.floor(r + 0.5), 0, 100)


class Raycaster:
    """Open3D ray casting over a :class:`Scene` (vertices already in the world frame)."""

    def __init__(self, scene: Scene, vertices_world: np.ndarray) -> None:
        import open3d as o3d

        self._o3d = o3d
        self._cpu = o3d.core.Device("CPU:0")
        self.scene = scene
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(vertices_world, np.float32), dtype=o3d.core.float32, device=self._cpu),
            o3d.core.Tensor(np.ascontiguousarray(scene.triangles, np.uint32), dtype=o3d.core.uint32, device=self._cpu),
        )

    def cast(self, origins: np.ndarray, directions: np.ndarray, chunk: int = 2_000_000):
        """Distance (inf on a miss), triangle index and face normal of each ray."""
        n = origins.shape[0]
        dist = np.full(n, np.inf)
        tri = np.full(n, -1, np.int64)
        nrm = np.zeros((n, 3), np.float32)
        for s in range(0, n, chunk):
            rays = np.concatenate([origins[s:s + chunk], directions[s:s + chunk]], axis=1).astype(np.float32)
            ans = self._rc.cast_rays(self._o3d.core.Tensor(rays, dtype=self._o3d.core.float32, device=self._cpu))
            d = ans["t_hit"].numpy()
            hit = np.isfinite(d)
            dist[s:s + chunk] = np.where(hit, d, np.inf)
            prim = ans["primitive_ids"].numpy().astype(np.int64)
            tri[s:s + chunk] = np.where(hit, prim, -1)
            nrm[s:s + chunk] = ans["primitive_normals"].numpy()
        return dist, tri, nrm


@dataclass
class Returns:
    """What the rays that returned measured: ``ok`` selects them among the rays cast."""

    ok: np.ndarray  #: bool (N,): a hit within the scanner's range limits
    true_range_m: np.ndarray  #: (M,) the distance to the hit along the ray
    measured_range_m: np.ndarray  #: (M,) with the range noise
    hit: np.ndarray  #: (M, 3) where the rays hit (the frame of the origins)
    cls: np.ndarray  #: (M,) class of the surface hit
    obj: np.ndarray  #: (M,) object id of the surface hit
    reflectance_pct: np.ndarray  #: (M,) uint8, the reflectance model's integers


def cast_returns(caster: Raycaster, origin: np.ndarray, direction: np.ndarray, cfg: ScannerConfig,
                 rng: np.random.Generator, seed: int) -> Returns:
    """Cast rays and measure what returns: range noise, smooth normals, incidence and reflectance."""
    scene = caster.scene
    rng_hit, tri, fn = caster.cast(origin, direction)
    ok = np.isfinite(rng_hit) & (rng_hit >= cfg.min_range_m) & (rng_hit <= cfg.max_range_m)
    r_true = rng_hit[ok]
    r_meas = r_true + cfg.range_noise_m * rng.standard_normal(int(ok.sum()))
    hit_pts = origin[ok] + direction[ok] * r_true[:, None]
    tri_ok = tri[ok]
    normals = object_normals(scene, tri_ok, hit_pts, fn[ok])
    cos_inc = np.abs(np.sum(normals * direction[ok], axis=1))
    cls = scene.tri_class[tri_ok]
    obj = scene.tri_object[tri_ok]
    outward = None
    if cfg.apple_blush_pct > 0 and cfg.apple_blush_outward > 0:
        outward = np.zeros((cls.size, 3))
        a = cls == CLASS_APPLE
        outward[a, 1] = np.where(scene.apple_centre[obj[a], 1] >= 0, 1.0, -1.0)  # local frame: y across the row
    rf = reflectance_model(cls, obj, cos_inc, cfg, rng, seed, normals, outward).astype(np.uint8)
    return Returns(ok, r_true, r_meas, hit_pts, cls, obj, rf)
