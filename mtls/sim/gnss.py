"""The twin's platform motion and RTK-GNSS: speed profile, antenna track, correlated noise, NMEA log.

The platform stands for ``standstill_s`` and then drives at ``speed_mps`` parallel to
the row (row on its left). The RTK error is a first-order Gauss-Markov process per
axis (σ ``sigma_h_m`` / ``sigma_v_m``, correlation time ``tau_s``): successive fixes
are correlated, as RTK errors are. A pass-long bias (``pass_bias_h_m`` / ``pass_bias_v_m``, off by default) adds one
constant offset per pass, drawn from the seed and the side (:func:`pass_bias`): the drift of RTK fixes between
passes minutes apart. The log holds GGA, RMC and GST (the configured σ) sentences with real
checksums, each line prefixed with the logging PC's clock (UTC + ``pc_clock_offset_s``
+ ``latency_s``), the way loggers record them.
"""

from __future__ import annotations

import datetime as dt
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mtls.io.atomic import atomic_path
from mtls.rotation import rpy_matrices
from mtls.sim.config import GnssConfig, MotionConfig
from mtls.sim.packets import gga_sentence, gst_sentence, rmc_sentence

__all__ = ["Pass", "plan_pass", "gauss_markov", "pass_bias", "write_nmea_log"]


@dataclass
class Pass:
    """One drive along the row, in the scene's local frame (x along the row, y across, z up)."""

    side: int  #: 1 or 2
    duration_s: float
    x_start_m: float
    y_m: float
    direction: float  #: +1 drives toward +x, -1 toward -x
    speed_mps: float
    standstill_s: float
    rocking_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: roll, pitch, yaw-wobble amplitudes
    rocking_hz: float = 0.7

    def position(self, t: npt.ArrayLike) -> np.ndarray:
        """Platform origin (on the ground below the LiDAR) at recording times ``t``, (N, 3)."""
        t = np.asarray(t, np.float64)
        s = self.speed_mps * np.clip(t - self.standstill_s, 0.0, None)
        x = self.x_start_m + self.direction * s
        return np.column_stack([x, np.full_like(x, self.y_m), np.zeros_like(x)])

    @property
    def yaw_local_rad(self) -> float:
        return 0.0 if self.direction > 0 else np.pi

    def rpy(self, t: np.ndarray) -> np.ndarray:
        """The platform's rocking (roll, pitch, yaw wobble; rad) at recording times ``t``, (N, 3):
        roll A_r·sin(ωt), pitch A_p·sin(ωt + π/2), yaw A_y·sin(ωt/2 + 1), ω = 2π·``rocking_hz``."""
        t = np.asarray(t, np.float64)
        w = 2 * np.pi * self.rocking_hz * t
        a = np.deg2rad(self.rocking_deg)
        return np.column_stack([a[0] * np.sin(w), a[1] * np.sin(w + np.pi / 2), a[2] * np.sin(w / 2 + 1.0)])

    @property
    def rocks(self) -> bool:
        return any(self.rocking_deg)

    def attitude(self, t: np.ndarray) -> np.ndarray:
        """Platform -> local frame rotations at times ``t``, (N, 3, 3): Rz(heading + wobble)·Ry(pitch)·Rx(roll),
        about the point on the ground below the LiDAR."""
        rpy = self.rpy(t)
        rpy[:, 2] += self.yaw_local_rad
        return rpy_matrices(rpy)


def plan_pass(side: int, row_half_length_m: float, motion: MotionConfig) -> Pass:
    """The drive of one side: from before the first canopy to after the last, at the configured speed."""
    fan_half = motion.row_distance_m * np.tan(np.deg2rad(15.0))  # the 30° beam fan along the row
    half = row_half_length_m + motion.run_in_m + fan_half
    length = 2 * half
    duration = motion.standstill_s + length / motion.speed_mps
    rocking = (motion.roll_amplitude_deg, motion.pitch_amplitude_deg, motion.yaw_amplitude_deg)
    hz = motion.rocking_frequency_hz
    if side == 1:
        return Pass(1, duration, -half, -motion.row_distance_m, 1.0, motion.speed_mps, motion.standstill_s,
                    rocking_deg=rocking, rocking_hz=hz)
    return Pass(2, duration, half, motion.row_distance_m, -1.0, motion.speed_mps, motion.standstill_s,
                rocking_deg=rocking, rocking_hz=hz)


def gauss_markov(n: int, dt_s: float, sigma: float, tau_s: float, rng: np.random.Generator) -> np.ndarray:
    """A stationary first-order Gauss-Markov sequence of ``n`` samples (σ, correlation time τ)."""
    phi = np.exp(-dt_s / tau_s) if tau_s > 0 else 0.0
    out = np.empty(n)
    out[0] = rng.normal(0, sigma)
    drive = rng.normal(0, sigma * np.sqrt(1 - phi * phi), n)
    for k in range(1, n):
        out[k] = phi * out[k - 1] + drive[k]
    return out


def pass_bias(cfg: GnssConfig, seed: int, side: int) -> np.ndarray:
    """The pass-long RTK bias of one pass (x, y, z in m): N(0, ``pass_bias_h_m``) per horizontal axis and
    N(0, ``pass_bias_v_m``) vertically, drawn from ``(seed, side)``; zeros when both are 0."""
    if not (cfg.pass_bias_h_m or cfg.pass_bias_v_m):
        return np.zeros(3)
    draw = np.random.default_rng([seed, side, 4]).normal(0.0, 1.0, 3)
    return draw * np.array([cfg.pass_bias_h_m, cfg.pass_bias_h_m, cfg.pass_bias_v_m])


def write_nmea_log(path: str | os.PathLike[str], utc_unix: np.ndarray, lat: np.ndarray, lon: np.ndarray,
                   h: np.ndarray, speed_mps: np.ndarray, course_deg: np.ndarray, cfg: GnssConfig) -> Path:
    """Write GGA + RMC + GST per epoch, each line prefixed with the logging PC's clock (Unix s)."""
    out = Path(path)
    lines = []
    for t, la, lo, hh, v, c in zip(utc_unix, lat, lon, h, speed_mps, course_deg):
        d = dt.datetime.fromtimestamp(float(t), dt.timezone.utc)
        sod = d.hour * 3600 + d.minute * 60 + d.second + d.microsecond * 1e-6
        pc = t + cfg.pc_clock_offset_s + cfg.latency_s
        lines.append(f"{pc:.6f} {gga_sentence(sod, la, lo, hh)}")
        lines.append(f"{pc:.6f} {rmc_sentence(sod, d.strftime('%d%m%y'), la, lo, v, c)}")
        lines.append(f"{pc:.6f} {gst_sentence(sod, cfg.sigma_h_m, cfg.sigma_h_m, cfg.sigma_v_m)}")
    with atomic_path(out) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="ascii")
    return out
