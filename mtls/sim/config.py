"""Configuration of the digital twin: scene, scanner, motion, GNSS, camera; presets and TOML.

Defaults are the experiment of Gené-Mola et al. (2019), Section 2.1: three Fuji
trees of a tall-spindle row (3.75 m tall), about 140 apples each (77 mm), a VLP-16
mounted vertically 1.8 m high and 2.4 m from the row axis, driven at 0.125 m/s along
both sides, RTK-GNSS at 20 Hz with about 20 mm precision on a 3.5 m mast.

A TOML file has the tables ``[scene]``, ``[scanner]``, ``[motion]``, ``[gnss]``,
``[camera]`` and ``[site]`` whose keys are the fields below; ``preset = "tiny"`` (or
``"paper"``, ``"green"``, ``"dense"``, ``"row"``, ``"rocking"``, ``"paper-camera"``, ``"paper-skin"``) at the
top level starts from a preset.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any

from mtls.errors import ConfigError
from mtls.params import load_toml, params_from_mapping

__all__ = ["SceneConfig", "ScannerConfig", "MotionConfig", "GnssConfig", "CameraConfig", "SiteConfig",
           "TwinConfig", "preset", "load_twin_config", "PRESETS"]


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    n_trees: int = 3
    tree_spacing_m: float = 1.1
    tree_height_m: float = 3.75  # tall spindle, maximum height in the paper
    trunk_radius_m: float = 0.035
    branch_radius_m: float = 0.012
    branches_per_tree: int = 22
    canopy_bottom_m: float = 0.6
    canopy_radius_m: float = 0.7  # half-width of the canopy across the row at its base
    canopy_depth_ratio: float = 0.75  # canopy depth across the row / along it
    leaf_area_density_m2_m3: float = 4.3
    leaf_radius_m: float = 0.028
    leaf_spread_m: float = 0.08
    leaf_upward_bias: float = 0.6
    apples_per_tree: float = 140.0
    apples_per_tree_sd: float = 4.0
    apple_diameter_m: float = 0.077  # Fuji at harvest
    apple_diameter_sd_m: float = 0.006
    cluster_share: float = 0.12  # share of draws that start a touching group of 2-4
    apple_gap_m: float = 0.02  # least clearance between apples of different groups
    neighbour_rows: int = 0
    row_spacing_m: float = 4.0
    ground_margin_m: float = 3.0
    ground_half_width_m: float = 6.0


@dataclass(frozen=True, kw_only=True)
class ScannerConfig:
    # the scanner simulated: a Velodyne (mtls.io.velodyne_models: vlp16, puck-hi-res, hdl32e, vlp32c) or an Ouster
    # (mtls.sim.ouster: os1-64)
    model: str = "vlp16"
    rpm: float = 600.0  # 10 Hz
    fov_center_deg: float = 90.0  # LiDAR azimuth facing the row (LiDAR +X, the platform's left)
    fov_width_deg: float = 150.0
    range_noise_m: float = 0.01  # 1-sigma range noise (VLP-16: +-3 cm typical accuracy)
    max_range_m: float = 100.0
    truth_range_m: float = 6.0  # returns farther than this are in the pcap but not in truth.las
    min_range_m: float = 0.3
    # reflectance model: R = albedo * cos(incidence)^k * (1 + N(0, rel_noise)) + N(0, abs_noise), in %
    leaf_albedo_pct: float = 42.0
    leaf_albedo_sd_pct: float = 9.0
    leaf_minnaert_k: float = 1.0
    wood_albedo_pct: float = 42.0
    wood_albedo_sd_pct: float = 6.0
    wood_rel_noise: float = 0.42
    wood_minnaert_k: float = 1.0
    apple_albedo_pct: float = 56.0  # red and yellow sides of Fuji apples differ: a wide per-apple spread
    apple_albedo_sd_pct: float = 6.0
    apple_minnaert_k: float = 0.5  # glossy skin: less falloff with incidence than a Lambertian surface
    # the albedo's variation over one apple's skin: + this x cos(angle from the apple's bright side), the side drawn
    # per apple from the seed (mtls.sim.scanner.blush_direction); 0: one albedo per apple (README, "The twin's
    # error profile")
    apple_blush_pct: float = 0.0
    apple_blush_outward: float = 0.0  # the bright side's bias out of the canopy (0: uniform; 1: within ~45° of it)
    ground_albedo_pct: float = 22.0
    ground_albedo_sd_pct: float = 6.0
    rel_noise: float = 0.12
    apple_rel_noise: float = 0.32
    abs_noise_pct: float = 2.0


@dataclass(frozen=True, kw_only=True)
class MotionConfig:
    speed_mps: float = 0.125
    row_distance_m: float = 2.4  # LiDAR to the row axis
    lidar_height_m: float = 1.8
    antenna_height_m: float = 3.5
    standstill_s: float = 2.0  # the platform stands at the start of each pass (as in the GRAP recording)
    run_in_m: float = 0.9  # start this far before the first tree's canopy edge
    sides: int = 2
    heading_deg: float = 20.0  # direction of the row (+x of the scene), CCW from east
    clock_offset_s: float = 0.0  # LiDAR clock minus GNSS clock
    # rough ground: the platform rocks about the point on the ground below the LiDAR (mtls.sim.gnss.Pass.rpy)
    roll_amplitude_deg: float = 0.0
    pitch_amplitude_deg: float = 0.0
    yaw_amplitude_deg: float = 0.0  # a yaw wobble about the pass's heading
    rocking_frequency_hz: float = 0.7


@dataclass(frozen=True, kw_only=True)
class GnssConfig:
    rate_hz: float = 20.0
    sigma_h_m: float = 0.014  # per horizontal axis: about 20 mm horizontally (paper: "approx. 20 mm")
    sigma_v_m: float = 0.02
    tau_s: float = 30.0  # Gauss-Markov correlation time of the RTK error
    # a pass-long RTK bias: one constant offset per pass (per horizontal axis / vertical, 1-sigma), drawn from the
    # seed and the side, added to the Gauss-Markov error (real fixes drift by 1-3 cm between passes minutes apart,
    # a new fix or a base-station change between them); 0: none (the default: the Gauss-Markov error alone already
    # puts the paper preset's two sides about 1.3 cm apart, mtls.sim.compare.between_pass_offset)
    pass_bias_h_m: float = 0.0
    pass_bias_v_m: float = 0.0
    latency_s: float = 0.0005  # delivery delay of each NMEA line to the logging PC (network receiver)
    pc_clock_offset_s: float = 1.5  # logging PC clock minus UTC
    pcap_latency_s: float = 0.0005  # LiDAR packet delivery delay to the PC
    imu: bool = False


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    enabled: bool = False
    width_px: int = 320
    height_px: int = 240
    fx_px: float = 300.0
    fy_px: float = 300.0
    frame_rate_hz: float = 2.0
    height_m: float = 1.6
    forward_offset_m: float = 0.3
    apple_rgb: tuple[float, float, float] = (190.0, 40.0, 35.0)  # Fuji red; the green preset's: green
    illumination_gradient: float = 0.0  # brightness ramp across the frame: ±this share at the edges
    vignetting: float = 0.0  # brightness lost at the corners
    exposure_sd: float = 0.0  # frame-to-frame exposure (log-normal spread)
    sun_jitter_deg: float = 0.0  # frame-to-frame turn of the sun's direction
    specular: float = 0.0  # Phong highlight on apples (0: none; 1: white at its peak)
    shininess: float = 40.0
    noise_sd: float = 0.0  # sensor noise, 8-bit levels
    # camera clock minus GNSS clock: each frame is stamped this much late (the mango seed found 0.111 s); the
    # camera.toml's [mount] time_offset_s stays 0, for mtls count-views to estimate
    time_offset_s: float = 0.0


@dataclass(frozen=True, kw_only=True)
class SiteConfig:
    easting_m: float = 336297.0  # Tarassó farm, Agramunt (paper, Section 2.1)
    northing_m: float = 4623494.0
    ground_height_m: float = 312.0
    epsg: int = 25831  # ETRS89 / UTM 31N
    date: str = "2017-09-28"
    start_utc: str = "10:59:50"


@dataclass(frozen=True, kw_only=True)
class TwinConfig:
    scene: SceneConfig = field(default_factory=SceneConfig)
    scanner: ScannerConfig = field(default_factory=ScannerConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    site: SiteConfig = field(default_factory=SiteConfig)
    name: str = "paper"

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _replace(cfg: TwinConfig, **tables: dict[str, Any]) -> TwinConfig:
    kw = {}
    for name, values in tables.items():
        kw[name] = dataclasses.replace(getattr(cfg, name), **values)
    return dataclasses.replace(cfg, **kw)


def preset(name: str) -> TwinConfig:
    """A named configuration: ``paper`` (default), ``tiny`` (a few seconds), ``green`` (green apples,
    54 mm), ``dense`` (another orchard: denser foliage, smaller fruit, more fruit per cluster), ``row`` (the
    paper's trees, 30 of them: a 33 m row, about 280 s of driving per side), ``rocking`` (the paper's run on
rough ground: roll and pitch 0.5°, a 0.2° yaw wobble, at 0.7 Hz), ``paper-camera`` (the paper's twin with
:data:`PAPER_CAMERA` on), ``paper-skin`` (the paper's twin with :data:`PAPER_SKIN`: each apple's reflectance
brighter on its outer side, less noise per return)."""
    base = TwinConfig()
    if name == "paper":
        return base
    if name == "tiny":
        return _replace(dataclasses.replace(base, name="tiny"),
                        scene=dict(n_trees=1, apples_per_tree=25, tree_height_m=2.0, branches_per_tree=8,
                                   canopy_radius_m=0.4, leaf_area_density_m2_m3=1.2),
                        motion=dict(sides=1, standstill_s=1.0, speed_mps=0.5, run_in_m=0.3))
    if name == "green":
        return _replace(dataclasses.replace(base, name="green"),
                        scene=dict(apple_diameter_m=0.054, apple_diameter_sd_m=0.005),
                        scanner=dict(apple_albedo_pct=58.0), camera=dict(apple_rgb=(120.0, 165.0, 55.0)))
    if name == "paper-skin":
        return _replace(dataclasses.replace(base, name="paper-skin"), scanner=PAPER_SKIN)
    if name == "paper-camera":
        return _replace(dataclasses.replace(base, name="paper-camera"), camera=PAPER_CAMERA)
    if name == "dense":
        return _replace(dataclasses.replace(base, name="dense"),
                        scene=dict(leaf_area_density_m2_m3=5.5, apple_diameter_m=0.066, apples_per_tree=170,
                                   cluster_share=0.25, leaf_radius_m=0.024))
    if name == "row":
        return _replace(dataclasses.replace(base, name="row"), scene=dict(n_trees=30))
    if name == "rocking":
        return _replace(dataclasses.replace(base, name="rocking"),
                        motion=dict(roll_amplitude_deg=0.5, pitch_amplitude_deg=0.5, yaw_amplitude_deg=0.2))
    raise ConfigError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}", key="preset")


PRESETS = ("paper", "tiny", "green", "dense", "row", "rocking", "paper-camera", "paper-skin")

#: the scanner of ``paper-skin`` (README, "The twin's error profile"): the apples' reflectance spread moved from
#: each return to the skin. Each apple is brighter on one side, the side facing out of the canopy give or take
#: (``apple_blush_pct`` 20 over the skin, ``apple_blush_outward`` 1.5), and each return varies by 15 % about it
#: (``apple_rel_noise`` 0.15, was 0.32; the real VLP-16 repeats a return within 3 units, 6.7 %, at 40-60 %:
#: ``mtls.sim.errorprofile.repeat_noise`` on the GRAP sample); the albedo 52 % (was 56) keeps Table 1's apples
#: (44.5 ± 17.1 % against 44.35 ± 16.8) and its Gaussian tail (19.0 % of the returns past 60 %, their mean 70.4 %:
#: 17.5 % and 69.1 % for N(44.35, 16.8)). Not the default: closer to the paper's real scans in multi-detections
#: and FDR_ID, further in Success_ID.
PAPER_SKIN = dict(apple_rel_noise=0.15, apple_blush_pct=20.0, apple_blush_outward=1.5, apple_albedo_pct=52.0)

#: the camera of ``paper-camera``: a 1.2 Mpx colour camera held upright (960 × 1280 px, a 1/3" sensor behind a
#: 2.6 mm lens: fx = fy = 700 px) 2.15 m above the ground, looking at the row from the platform: one camera
#: must see apples from 0.4 m to 3.7 m high as near as 1.7 m (85° vertically; at 1100 px the top and bottom
#: of the canopy stay out of view); a 77 mm apple at 2.4 m spans 22 px. At 0.4 frames/s and 0.125 m/s every
#: apple's centre is in 7 or more frames of each side. Light changes across and between frames, highlights,
#: noise.
PAPER_CAMERA = dict(enabled=True, width_px=960, height_px=1280, fx_px=700.0, fy_px=700.0, frame_rate_hz=0.4,
                    height_m=2.15, illumination_gradient=0.25, vignetting=0.35, exposure_sd=0.15, sun_jitter_deg=12.0,
                    specular=0.6, shininess=40.0, noise_sd=3.0)


def load_twin_config(path: str | os.PathLike[str] | None = None, *, preset_name: str | None = None) -> TwinConfig:
    """A :class:`TwinConfig` from a TOML file (over its ``preset``) or a preset name."""
    if path is None:
        return preset(preset_name or "paper")
    doc = load_toml(path)
    try:
        base = preset(str(doc.pop("preset", preset_name or "paper")))
    except ConfigError as exc:
        raise ConfigError(exc.reason, key=exc.key, path=path) from None
    known = {"scene": SceneConfig, "scanner": ScannerConfig, "motion": MotionConfig, "gnss": GnssConfig,
             "camera": CameraConfig, "site": SiteConfig}
    name = str(doc.pop("name", base.name))
    unknown = sorted(set(doc) - set(known))
    if unknown:
        raise ConfigError(f"unknown table(s) {unknown}; known: {sorted(known)} and 'preset', 'name'", path=path)
    kw: dict[str, Any] = {}
    for table, cls in known.items():
        merged = dict(dataclasses.asdict(getattr(base, table)))
        extra = doc.get(table, {})
        bad = sorted(set(extra) - set(merged))
        if bad:
            raise ConfigError(f"[{table}] unknown key(s) {bad}", key=bad[0], path=path)
        merged.update(extra)
        kw[table] = params_from_mapping(cls, merged, path=path, table=table)
    return TwinConfig(name=name, **kw)
