"""``simulate``: the digital twin of the MTLS experiment, writing every raw input with its truth.

Outputs in the output folder:

- ``side_<k>.pcap``: the VLP-16 recording of each side (data and position packets);
- ``side_<k>.nmea``: the RTK-GNSS log of each side (GGA + RMC + GST, PC-clock prefixed);
- ``rig.toml``: the rig geometry (the paper's, :mod:`mtls.georef.rig` format);
- ``truth_boxes.csv``: one axis-aligned box per apple (the boxes contract, UTM);
- ``truth_apples.csv``: apple id, tree, centre, diameter, touching group;
- ``truth.las``: every return at its true UTM position, with ``classification``
  (2 ground, 5 leaf, 64 trunk/branch, 65 apple), ``apple_id`` (-1 elsewhere),
  ``reflectance``, ``time`` (GPS s), ``laser_id``, ``side``;
- ``twin.json``: the resolved configuration, seed, versions and counts.

Same configuration and seed: byte-identical outputs. The twin is one set
(:func:`mtls.io.atomic.output_set`): every file is written into a hidden staging folder and renamed
into the output folder at the end, ``twin.json`` last, so an interrupted ``simulate`` leaves the
earlier twin or none (never a pcap without its ``twin.json``); a twin that replaces another removes
the other's files it does not have, and what ``--check`` made of it.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import Boxes, PointCloud, TimeReference
from mtls.georef.rig import MOUNTS
from mtls.io.atomic import atomic_path, output_set
from mtls.io.boxes import write_boxes_csv
from mtls.io.las import write_las
from mtls.io.velodyne import ELEVATION_DEG
from mtls.provenance import software_versions
from mtls.sim.config import TwinConfig
from mtls.sim.gnss import Pass, gauss_markov, pass_bias, plan_pass, write_nmea_log
from mtls.sim.ouster import is_ouster_model
from mtls.sim.packets import encode_data_packets, position_packet, rmc_sentence, write_pcap
from mtls.sim.scanner import Raycaster, cast_returns, firing_schedule
from mtls.sim.scene import CLASS_APPLE, Scene, build_scene
from mtls.time import unix_from_datetime, utc_to_gps

__all__ = ["simulate", "TwinResult", "local_to_utm", "tree_of_points"]

log = logging.getLogger(__name__)


@dataclass
class TwinResult:
    out_dir: Path
    files: dict[str, Path]
    truth: PointCloud
    boxes: Boxes
    scene: Scene
    counts: dict[str, Any] = field(default_factory=dict)


def local_to_utm(cfg: TwinConfig) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): UTM = R @ local + t (row along the configured heading)."""
    a = np.deg2rad(cfg.motion.heading_deg)
    r = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return r, np.array([cfg.site.easting_m, cfg.site.northing_m, cfg.site.ground_height_m])


def _rig_toml(cfg: TwinConfig) -> str:
    m = cfg.motion
    return (
        "# Rig of the digital twin (mtls simulate): the paper's geometry.\n"
        "[rig]\n"
        f'name = "mtls digital twin ({cfg.name})"\n'
        'mount = "vertical"\n'
        "boresight_rpy_deg = [0.0, 0.0, 0.0]\n"
        f"lidar_position_m = [0.0, 0.0, {m.lidar_height_m!r}]\n"
        f"antenna_position_m = [0.0, 0.0, {m.antenna_height_m!r}]\n\n"
        "[crop]\n"
        "range_max_m = 4.0\n"
    )


def _velodyne_pass(p: Pass, cfg: TwinConfig, scene: Scene, caster: Raycaster, seed: int, utc0: float,
                   rot: np.ndarray, trans: np.ndarray, out_dir: Path, rng: np.random.Generator,
                   progress) -> tuple[dict[str, Path], list[tuple]]:
    """One pass recorded by the Velodyne of ``cfg.scanner.model``: ``side_<k>.pcap`` (data and position packets)."""
    sc, mo, gn = cfg.scanner, cfg.motion, cfg.gnss
    sched = firing_schedule(p.duration_s, sc, start_azimuth_deg=float(rng.uniform(0, 360)))
    from mtls.io.velodyne_models import model_by_name, packet_period_us

    vmodel = model_by_name(sc.model)
    elevation = ELEVATION_DEG if sc.model == "vlp16" else vmodel.elevation_deg
    unit_m = 0.002 if sc.model == "vlp16" else vmodel.distance_unit_m
    npk = sched.packet_time_s.size
    chan = np.broadcast_to(sched.channel[None, None, :], sched.firing_time_s.shape)
    half = sc.fov_width_deg / 2
    rel = (sched.firing_azimuth_deg - sc.fov_center_deg + 180.0) % 360.0 - 180.0
    fire = np.abs(rel) <= half
    dist = np.zeros(sched.firing_time_s.shape, np.uint16)
    refl = np.zeros(sched.firing_time_s.shape, np.uint8)
    idx = np.flatnonzero(fire.ravel())
    mount = MOUNTS["vertical"]
    yaw = p.yaw_local_rad
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
    to_local = rz @ mount
    truth_parts = []
    chunk = 1_500_000
    for s in range(0, idx.size, chunk):
        sel = idx[s:s + chunk]
        t = sched.firing_time_s.ravel()[sel]
        az = np.deg2rad(sched.firing_azimuth_deg.ravel()[sel])
        om = np.deg2rad(elevation[chan.ravel()[sel]])
        d_l = np.column_stack([np.cos(om) * np.sin(az), np.cos(om) * np.cos(az), np.sin(om)])
        if p.rocks:  # the platform's attitude at each firing
            att = p.attitude(t)
            d = np.einsum("nij,nj->ni", att @ mount, d_l)
            origin = p.position(t) + att[:, :, 2] * mo.lidar_height_m
        else:
            d = d_l @ to_local.T
            origin = p.position(t) + [0.0, 0.0, mo.lidar_height_m]
        ret = cast_returns(caster, origin, d, sc, rng, seed)
        ok, cls, rf = ret.ok, ret.cls, ret.reflectance_pct
        q = np.clip(np.floor(ret.measured_range_m / unit_m + 0.5), 1, 65535).astype(np.uint16)
        flat = sel[ok]
        dist.ravel()[flat] = q
        refl.ravel()[flat] = rf
        near = ret.true_range_m <= sc.truth_range_m
        truth_parts.append((ret.hit[near], t[ok][near], chan.ravel()[flat][near], cls[near],
                            np.where(cls == CLASS_APPLE, ret.obj, -1)[near], rf[near]))
        if progress:
            progress(f"side {p.side}: {min(s + chunk, idx.size):,} / {idx.size:,} rays")
    # clocks: recording time t -> true UTC; the LiDAR counter runs clock_offset_s ahead of the GNSS clock
    utc_pkt = utc0 + sched.packet_time_s
    lidar_clock = utc_pkt + mo.clock_offset_s
    counter_us = np.floor((lidar_clock % 3600.0) * 1e6 + 0.5).astype(np.int64) % 3_600_000_000
    data = encode_data_packets(sched.block_azimuth_cdeg, dist, refl, counter_us, model=vmodel.product_id)
    period_s = 12 * 110.592e-6 if sc.model == "vlp16" else packet_period_us(vmodel, False) * 1e-6
    host = utc_pkt + gn.pc_clock_offset_s + gn.pcap_latency_s + period_s
    items = [(float(host[k]), 2368, data[k].tobytes()) for k in range(npk)]
    # position packets: ~ 1 per 7 data packets, carrying the LiDAR GPS's $GPRMC of the last full second
    import pyproj

    to_geo = pyproj.Transformer.from_crs(f"EPSG:{cfg.site.epsg}", "EPSG:4326", always_xy=True)
    pos_items = []
    for k in range(0, npk, 7):
        t_true = utc_pkt[k]
        sec = np.floor(t_true) - 1.0
        d = dt.datetime.fromtimestamp(float(sec), dt.timezone.utc)
        sod = d.hour * 3600 + d.minute * 60 + d.second
        xy = rot @ p.position([t_true - utc0])[0] + trans
        lon, lat = to_geo.transform(xy[0], xy[1])
        rmc = rmc_sentence(sod, d.strftime("%d%m%y"), lat, lon, 0.0, 0.0)
        c_us = int(np.floor(((t_true + mo.clock_offset_s) % 3600.0) * 1e6 + 0.5))
        pos_items.append((float(host[k] + 0.0003), 8308, position_packet(c_us, rmc)))
    merged = sorted(items + pos_items, key=lambda it: it[0])
    if progress:
        progress(f"side {p.side}: writing {len(merged):,} packets to side_{p.side}.pcap")
    pcap = write_pcap(out_dir / f"side_{p.side}.pcap", merged)
    return {f"pcap_{p.side}": pcap}, truth_parts


def _check_velodyne_model(name: str) -> None:
    """Raise a ConfigError naming every scanner the twin simulates unless ``name`` is a Velodyne model."""
    from mtls.errors import ConfigError
    from mtls.io.velodyne_models import SENSOR_NAMES, model_by_name
    from mtls.sim.ouster import OUSTER_MODELS

    try:
        model_by_name(name)
    except ConfigError:
        names = sorted(set(SENSOR_NAMES) - {"auto"}) + sorted(OUSTER_MODELS)
        raise ConfigError(f"The 'model' parameter of [scanner] must be one of {names}. Got {name!r} instead.",
                          key="model") from None


def _simulate_side(p: Pass, cfg: TwinConfig, scene: Scene, caster: Raycaster, seed: int, utc0: float,
                   rot: np.ndarray, trans: np.ndarray, out_dir: Path, progress) -> tuple[dict, dict]:
    sc, mo, gn = cfg.scanner, cfg.motion, cfg.gnss
    rng = np.random.default_rng([seed, p.side, 1])
    if is_ouster_model(sc.model):
        from mtls.sim.ouster import simulate_ouster_pass

        lidar_files, truth_parts = simulate_ouster_pass(p, cfg, caster, seed, utc0, out_dir, rng, progress)
    else:
        lidar_files, truth_parts = _velodyne_pass(p, cfg, scene, caster, seed, utc0, rot, trans, out_dir, rng,
                                                  progress)
    import pyproj

    to_geo = pyproj.Transformer.from_crs(f"EPSG:{cfg.site.epsg}", "EPSG:4326", always_xy=True)
    # GNSS: true antenna track (local -> UTM) + correlated RTK noise, at gn.rate_hz over the recording (+-1 s)
    dt_g = 1.0 / gn.rate_hz
    # receivers output at whole epochs of UTC (multiples of 1/rate); recording time = UTC - utc0
    first = np.ceil((utc0 - 1.0) * gn.rate_hz)
    last = np.floor((utc0 + p.duration_s + 1.0) * gn.rate_hz)
    t_g = np.arange(first, last + 1) / gn.rate_hz - utc0
    grng = np.random.default_rng([seed, p.side, 2])
    up = p.attitude(t_g)[:, :, 2] if p.rocks else np.array([0.0, 0.0, 1.0])
    ant_local = p.position(t_g) + up * mo.antenna_height_m
    ant = ant_local @ rot.T + trans
    noise = np.column_stack([gauss_markov(t_g.size, dt_g, gn.sigma_h_m, gn.tau_s, grng),
                             gauss_markov(t_g.size, dt_g, gn.sigma_h_m, gn.tau_s, grng),
                             gauss_markov(t_g.size, dt_g, gn.sigma_v_m, gn.tau_s, grng)])
    noise = noise + pass_bias(gn, seed, p.side)  # one offset for the whole pass (GnssConfig.pass_bias_h_m)
    meas = ant + noise
    rec_window = (t_g >= 0) & (t_g <= p.duration_s)
    gnss_rms = float(np.sqrt((noise[rec_window] ** 2).sum(axis=1).mean()))
    lon, lat = to_geo.transform(meas[:, 0], meas[:, 1])
    moving = (t_g > p.standstill_s)
    speed = np.where(moving, p.speed_mps, 0.0)
    course = (90.0 - (cfg.motion.heading_deg + np.rad2deg(p.yaw_local_rad))) % 360.0
    nmea = write_nmea_log(out_dir / f"side_{p.side}.nmea", utc0 + t_g, np.asarray(lat), np.asarray(lon),
                          meas[:, 2], speed, np.full(t_g.size, course), gn)
    files = {**lidar_files, f"nmea_{p.side}": nmea, f"gnss_error_rms_m_{p.side}": gnss_rms}
    if gn.imu:  # attitude at 100 Hz: the platform's (heading of the pass and any rocking), 0.05° noise
        t_i = np.arange(-1.0, p.duration_s + 1.0, 0.01)
        irng = np.random.default_rng([seed, p.side, 3])
        rock = np.rad2deg(p.rpy(t_i))
        yaw_deg = cfg.motion.heading_deg + np.rad2deg(p.yaw_local_rad) + rock[:, 2]
        att = np.column_stack([utc_to_gps(utc0 + t_i), rock[:, 0] + irng.normal(0, 0.05, t_i.size),
                               rock[:, 1] + irng.normal(0, 0.05, t_i.size), yaw_deg + irng.normal(0, 0.05, t_i.size)])
        with atomic_path(out_dir / f"side_{p.side}.imu.csv") as tmp:
            tmp.write_text("time,roll_deg,pitch_deg,yaw_deg\n" + "\n".join(
                f"{a!r},{b!r},{c!r},{d!r}" for a, b, c, d in att.tolist()) + "\n")
        files[f"imu_{p.side}"] = out_dir / f"side_{p.side}.imu.csv"
    pts = np.concatenate([tp[0] for tp in truth_parts]) if truth_parts else np.zeros((0, 3))
    truth = {
        "xyz": pts @ rot.T + trans,
        "time": utc_to_gps(utc0 + np.concatenate([tp[1] for tp in truth_parts])) if truth_parts else np.zeros(0),
        "laser_id": np.concatenate([tp[2] for tp in truth_parts]).astype(np.uint8) if truth_parts else np.zeros(0),
        "classification": np.concatenate([tp[3] for tp in truth_parts]) if truth_parts else np.zeros(0, np.uint8),
        "apple_id": np.concatenate([tp[4] for tp in truth_parts]).astype(np.int32) if truth_parts else np.zeros(0),
        "reflectance": np.concatenate([tp[5] for tp in truth_parts]).astype(np.float32) if truth_parts else
        np.zeros(0, np.float32),
    }
    truth["side"] = np.full(truth["time"].size, p.side, np.uint8)
    return files, truth


def simulate(cfg: TwinConfig, seed: int, out_dir: str | os.PathLike[str], *,
             progress: Callable[[str], None] | None = None) -> TwinResult:
    """Simulate the configured experiment and write its raw files and truth (see the module docstring)."""
    if not is_ouster_model(cfg.scanner.model):
        _check_velodyne_model(cfg.scanner.model)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = build_scene(cfg.scene, seed)
    if progress:
        progress(f"scene: {scene.n_apples} apples, {scene.triangles.shape[0]:,} triangles")
    rot, trans = local_to_utm(cfg)
    caster = Raycaster(scene, scene.vertices)  # cast in the local frame (float32 is exact enough there)
    date = dt.date.fromisoformat(cfg.site.date)
    hh, mm, ss = (int(v) for v in cfg.site.start_utc.split(":"))
    utc0 = unix_from_datetime(dt.datetime(date.year, date.month, date.day, hh, mm, ss))
    with output_set(out, "twin.json", members=_replaced_names(out)) as staged:  # the twin appears whole
        files, truth, boxes, counts = _write_twin(cfg, seed, scene, caster, rot, trans, utc0, staged.stage, progress)
    files = {k: staged.final(v) for k, v in files.items()}
    return TwinResult(out, files, truth, boxes, scene, counts)


def _replaced_names(out: Path) -> list[str]:
    """What an earlier twin in ``out`` holds (its twin.json's files) and what was made from it (``--check``):
    removed when the new twin replaces it, so that no file of the old one is left beside the new."""
    names = ["checks.json", "labelled_boxes.csv"]
    try:
        names += [str(v) for v in json.loads((out / "twin.json").read_text())["files"].values()]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    sides = [n.split("_", 1)[1].split(".", 1)[0] for n in names if n.startswith("side_")]
    names += [f"georef_side_{k}{ext}" for k in sorted(set(sides)) for ext in (".las", ".qc.json")]
    return [n for n in names if "/" not in n and n not in ("", ".", "..")]


def _write_twin(cfg: TwinConfig, seed: int, scene: Scene, caster: Raycaster, rot: np.ndarray, trans: np.ndarray,
                utc0: float, out: Path, progress) -> tuple[dict[str, Path], PointCloud, Boxes, dict[str, Any]]:
    """Every file of the twin into ``out`` (the staging folder), twin.json last: (files, truth, boxes, counts)."""
    row_half = cfg.scene.n_trees * cfg.scene.tree_spacing_m / 2
    files: dict[str, Any] = {}
    truths = []
    gnss_rms = {}
    for side in range(1, cfg.motion.sides + 1):
        p = plan_pass(side, row_half, cfg.motion)
        f, tr = _simulate_side(p, cfg, scene, caster, seed, utc0, rot, trans, out, progress)
        gnss_rms[side] = f.pop(f"gnss_error_rms_m_{side}")
        if cfg.camera.enabled:
            from mtls.sim.camera import render_pass

            cam_files = render_pass(scene, caster, p, cfg.camera, out, utc0, seed=seed,
                                    antenna_height_m=cfg.motion.antenna_height_m, progress=progress)
            f[f"camera_{side}"] = cam_files[-1].parent
        files.update(f)
        truths.append(tr)
        utc0 = float(np.ceil(utc0 + p.duration_s + 60.0))  # the turn at the row end
    cols = {k: np.concatenate([t[k] for t in truths]) for k in truths[0] if k != "xyz"}
    xyz = np.concatenate([t["xyz"] for t in truths])
    truth = PointCloud(xyz, cols, crs=f"EPSG:{cfg.site.epsg}", frame="utm", time_reference=TimeReference.GPS)
    centres = scene.apple_centre @ rot.T + trans
    r = scene.apple_radius[:, None]
    boxes = Boxes(np.arange(scene.n_apples), centres - r, centres + r, crs=f"EPSG:{cfg.site.epsg}")
    files["truth_boxes"] = write_boxes_csv(boxes, out / "truth_boxes.csv")
    with atomic_path(out / "truth_apples.csv") as tmp:
        rows = ["id,tree,x_m,y_m,z_m,diameter_m,group"]
        rows += [f"{i},{scene.apple_tree[i]},"
                 f"{float(centres[i, 0])!r},{float(centres[i, 1])!r},{float(centres[i, 2])!r},"
                 f"{float(2 * scene.apple_radius[i])!r},{scene.apple_group[i]}" for i in range(scene.n_apples)]
        tmp.write_text("\n".join(rows) + "\n")
    files["truth_apples"] = out / "truth_apples.csv"
    files["truth"] = write_las(truth, out / "truth.las")
    with atomic_path(out / "rig.toml") as tmp:
        tmp.write_text(_rig_toml(cfg))
    files["rig"] = out / "rig.toml"
    counts = {
        "apples": scene.n_apples, "triangles": int(scene.triangles.shape[0]), "returns": truth.n_points,
        "apples_in_groups": int((scene.apple_group >= 0).sum()),
        "returns_by_class": {str(c): int((truth["classification"] == c).sum()) for c in (2, 5, 64, 65)},
        "gnss_error_rms_m": {str(k): v for k, v in gnss_rms.items()},
    }
    meta = {"config": cfg.as_dict(), "seed": seed, "software": software_versions(), "counts": counts,
            "files": {k: v.name for k, v in files.items()}, "tree_x_local_m": scene.tree_x.tolist(),
            "local_to_utm": {"rotation": rot.tolist(), "translation": trans.tolist()}}
    (out / "twin.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    files["meta"] = out / "twin.json"
    return files, truth, boxes, counts


def tree_of_points(xyz_utm: np.ndarray, cfg: TwinConfig, tree_x_local: np.ndarray) -> np.ndarray:
    """Index of the tree each point belongs to (nearest trunk along the row), -1 beyond half a spacing."""
    from mtls.orchard.trees import Row, assign_trees

    _, trans = local_to_utm(cfg)
    row = Row((float(trans[0]), float(trans[1])), float(np.deg2rad(cfg.motion.heading_deg)),
              tuple(float(x) for x in tree_x_local))
    return assign_trees(row, xyz_utm)
