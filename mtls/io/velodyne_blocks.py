"""Data packets of any model in :mod:`mtls.io.velodyne_models` to returns, vectorised over packets.

The VLP-16 without a calibration file keeps its own decoder (:func:`mtls.io.velodyne.decode_vlp16`,
VeloView's export reproduced to the point); this one serves every model and any laser table.

Conventions:

- per-point time = packet time + the slot's firing offset (:func:`~mtls.io.velodyne_models.firing_offsets_us`);
- firing azimuth = block azimuth + round(rate × (slot time - time of the block's first firing)), in 0.01°,
  mod 36000, where rate (0.01° per µs) is the packet's: the azimuth from its first to its last block over
  the time between them (the VLS-128, whose packet may hold one firing sequence: from the previous
  packet's first block to this one's over the packet period; the first packet takes the second's rate, and
  a packet after a drop the previous rate); this is velodyne_decoder's rule, which the tests hold it to;
- positions from the :class:`~mtls.io.velodyne_calibration.LaserTable` (its module docstring);
- frames, distance 0, and dual-return pairs (last, then strongest; an identical strongest return is kept
  once as ``return_type`` 3) as the VLP-16 decoder.
"""

from __future__ import annotations

import os

import numpy as np

from mtls.errors import DataFormatError
from mtls.io.velodyne_calibration import LaserTable
from mtls.io.velodyne_models import (
    VLS128_BANKS,
    VelodyneModel,
    channel_us,
    firing_offsets_us,
    laser_of_slot,
    packet_period_us,
)

__all__ = ["decode_blocks", "frames_of_blocks"]

#: packets decoded at once (bounds the temporary arrays: 384 slots each)
CHUNK_PACKETS = 8192


def frames_of_blocks(az: np.ndarray, step: int) -> np.ndarray:
    """(P * 12,) frame of each block: a new frame at each block whose azimuth is below the previous one's
    (only the first block of each group of ``step`` blocks fired together counts), -1 before the first wrap."""
    blk = az.reshape(-1)
    wrap = np.zeros(blk.size, bool)
    wrap[1:] = blk[1:] < blk[:-1]
    if step > 1:
        keep = np.zeros(blk.size, bool)
        keep[::step] = True
        wrap &= keep
    return np.cumsum(wrap) - 1


def decode_blocks(arr: np.ndarray, ts: np.ndarray, model: VelodyneModel, table: LaserTable, mode: str, *,
                  keep_partial: bool, source: str | os.PathLike[str] = "") -> tuple[dict[str, np.ndarray], int, int]:
    """Every kept return of the (P, 1206) data packets ``arr`` with times ``ts`` (µs past the hour).

    Returns
    -------
    (columns, frames, dual duplicates removed)
        ``xyz`` and the columns of :class:`~mtls.io.velodyne.Vlp16Recording`'s cloud, in (packet, block,
        slot) order.

    Raises
    ------
    DataFormatError
        For a block flag the model does not use.
    """
    dual = mode == "dual"
    n_pkt = arr.shape[0]
    blocks = arr[:, :1200].reshape(n_pkt, 12, 100)
    flags = blocks[:, :, 0].astype(np.int64) | (blocks[:, :, 1].astype(np.int64) << 8)
    az = blocks[:, :, 2].astype(np.int64) | (blocks[:, :, 3].astype(np.int64) << 8)
    used = 8 if (dual and model.layout == "128") else 12
    if model.layout == "128":
        bank = np.full(flags.shape, -1, np.int64)
        for flag, first in VLS128_BANKS.items():
            bank[flags == flag] = first
        bad = np.argwhere(bank[:, :used] < 0)
        allowed = "0xEEFF, 0xDDFF, 0xCCFF or 0xBBFF"
    else:
        bank = np.zeros(flags.shape, np.int64)
        bad = np.argwhere(flags != 0xEEFF)
        allowed = "0xEEFF"
    if bad.size:
        k, b = bad[0]
        raise DataFormatError(f"data packet {k} block {b}: flag {flags[k, b]:#06x}, expected {allowed} "
                              f"for the {model.name}", path=source)
    channel = channel_us(model, ts, dual)
    offs = firing_offsets_us(model, dual, channel)  # (12, 32)
    group = 4 if model.layout == "128" and not dual else 2 if dual else 1  # blocks fired from one azimuth
    t_first = offs[(np.arange(12) // group) * group, 0]  # (12,) first firing of each block's group
    if model.layout == "128" and dual:
        t_first = np.full(12, offs[0, 0])
    # the rotation rate of each packet (0.01° per s) and the firing azimuths, in single precision on
    # seconds as velodyne_decoder evaluates them, so that ties at .5 round alike
    f32 = np.float32
    offs_s = (offs * 1e-6).astype(f32)
    first_s = (t_first * 1e-6).astype(f32)
    if model.layout == "128":
        single = firing_offsets_us(model, False, channel)
        period_s = (f32(single[4, 0] * 1e-6) - f32(single[0, 0] * 1e-6)) * f32(1 if dual else 3)
        period = packet_period_us(model, dual, channel)
        rate = np.zeros(n_pkt, f32)
        if n_pkt > 1:
            step_az = ((az[1:, 0] - az[:-1, 0]) % 36000).astype(f32)
            gap = np.mod(np.diff(ts.astype(np.int64)), 3_600_000_000)
            r = step_az / period_s
            ok = gap <= 1.5 * period
            good = np.where(ok, np.arange(1, n_pkt), 0)
            np.maximum.accumulate(good, out=good)
            rate[1:] = np.where(good > 0, r[np.maximum(good - 1, 0)], r[0])
            rate[0] = rate[1]
    else:
        span_s = offs_s[11 if not dual else 10, 0] - offs_s[0, 0]
        rate = ((az[:, 11] - az[:, 0]) % 36000).astype(f32) / span_s
    step = (12 if dual else 4) if model.layout == "128" else (2 if dual else 1)
    frame_of_block = frames_of_blocks(az, step).reshape(n_pkt, 12)
    n_frames = int(frame_of_block.max()) + 1 if frame_of_block.size else 0
    slot_laser = laser_of_slot(model)
    ring_of_laser = table.ring_of_laser()
    deg = np.pi / 180.0
    elev = table.elevation_deg * deg
    cos_e, sin_e = np.cos(elev), np.sin(elev)
    out: dict[str, list[np.ndarray]] = {}
    n_dup = 0
    for a in range(0, n_pkt, CHUNK_PACKETS):
        sl = slice(a, min(a + CHUNK_PACKETS, n_pkt))
        raw = blocks[sl, :, 4:].reshape(-1, 12, 32, 3)
        dist = raw[..., 0].astype(np.int64) | (raw[..., 1].astype(np.int64) << 8)
        refl = raw[..., 2]
        keep = dist > 0
        keep[:, used:] = False
        if not keep_partial:
            keep &= (frame_of_block[sl] >= 0)[:, :, None]
        rtype = np.full(dist.shape, 2 if mode == "last" else 1, np.uint8)
        if dual:
            rtype[:, 0::2] = 2
            same = (dist[:, 0::2] == dist[:, 1::2]) & (refl[:, 0::2] == refl[:, 1::2]) & (dist[:, 0::2] > 0)
            same[:, used // 2:] = False
            n_dup += int(same.sum())
            keep[:, 1::2] &= ~same
            rtype[:, 0::2][same] = 3
        p_idx, b_idx, s_idx = np.nonzero(keep)
        laser = slot_laser[s_idx] + bank[sl][p_idx, b_idx]
        d_m = dist[p_idx, b_idx, s_idx] * table.distance_unit_m + table.distance_correction_m[laser]
        turned = az[sl][p_idx, b_idx].astype(f32) + rate[sl][p_idx] * (offs_s[b_idx, s_idx] - first_s[b_idx])
        a100 = np.floor((turned + f32(36000)).astype(np.float64) + 0.5).astype(np.int64) % 36000
        alpha = (a100 / 100.0 - table.azimuth_offset_deg[laser]) * deg
        xy = d_m * cos_e[laser]
        h = table.horizontal_offset_m[laser]
        xyz = np.empty((p_idx.size, 3))
        xyz[:, 0] = xy * np.sin(alpha) - h * np.cos(alpha)
        xyz[:, 1] = xy * np.cos(alpha) + h * np.sin(alpha)
        xyz[:, 2] = d_m * sin_e[laser] + table.vertical_offset_m[laser]
        t_us = ts[sl].astype(np.float64)[p_idx] + offs[b_idx, s_idx]
        cols = {"xyz": xyz, "timestamp_us": np.floor(t_us + 0.5).astype(np.int64), "time_past_hour_s": t_us * 1e-6,
                "laser_id": laser.astype(np.uint8), "ring": ring_of_laser[laser],
                "azimuth_deg": a100 / 100.0, "range_m": d_m,
                "reflectance": refl[p_idx, b_idx, s_idx].astype(np.float32),
                "return_type": rtype[p_idx, b_idx, s_idx], "frame": frame_of_block[sl][p_idx, b_idx].astype(np.int32),
                "packet": (p_idx + a).astype(np.int32)}
        for k, v in cols.items():
            out.setdefault(k, []).append(v)
    if not out:
        return {}, n_frames, n_dup
    return {k: np.concatenate(v) for k, v in out.items()}, n_frames, n_dup
