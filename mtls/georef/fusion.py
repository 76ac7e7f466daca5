"""GNSS + LiDAR odometry: one 6-DoF platform pose per rotation, by sparse least squares.

Unknowns: per rotation k (at its mid-time t_k) the antenna position a_k (UTM, m) and the
platform attitude θ_k = (roll, pitch, yaw) (rad, R = Rz·Ry·Rx as :mod:`mtls.georef.rig`).
The LiDAR's pose follows through the rig: orientation R(θ_k)·B, origin a_k + R(θ_k)·l (B the
boresight, l the lever arm from the antenna), so a tilt moves the antenna on its mast more
than the LiDAR, and the fixes see it. Residuals, each divided by its standard deviation:

- **GNSS**: each fix inside the rotations' span against the antenna position interpolated
  linearly between the rotations around it; σ from the fix's GST (``$GPGST``) when the log has
  it, else from its fix quality (:data:`FIX_SIGMA_M`);
- **odometry**: each successful registration's relative LiDAR motion against the one the
  poses imply, δ = log(T_pred · T_meas⁻¹), weighted by the registration's information matrix;
- **priors**: roll and pitch toward 0 (``tilt_sigma_deg``), yaw toward the GNSS course
  (``yaw_sigma_deg``), or all three toward the IMU's attitude when the trajectory has one
  (``imu_sigma_deg``); and the second differences between rotations of the platform origin's
  position (``smooth_sigma_m``: the platform drives smoothly while the antenna rocks on its
  mast, so the fixes' extra motion shows the tilt) and of the attitude (``smooth_sigma_deg``).
  They hold the poses where a registration failed (GNSS alone there) and what relative
  motions cannot see (the attitude's mean, the motion out of the scan plane).

Where the registrations' motion along the LiDAR's axis agrees with the GNSS's over a window of
rotations (:func:`axial_check`), the registrations are trusted in all six degrees of freedom
(``trusted_axial_sigma_m``, ``trusted_out_of_plane_sigma_deg``) and the smoothness between them is
loosened (``trusted_smooth_sigma_m``, ``trusted_smooth_sigma_deg``), so the platform may start, stop
and turn as the LiDAR saw it; elsewhere the motion out of the scan plane stays with the GNSS and a
smoothly moving platform. On the GRAP sample (the platform starts to move in its last rotation) this
places frame 19 at 1.69 cm from frame 0 (median nearest neighbour; GNSS alone 2.56 cm, the guard
everywhere 2.10 cm, a rigid placement 1.67 cm); on the rocking twin, driving along the axis, the
check fails almost everywhere and the guard holds.

Solved by Levenberg-Marquardt on the sparse normal equations (a forward-difference Jacobian
coloured by rotation), starting from the GNSS-only trajectory. Within a rotation the pose moves as the rotation was
deskewed (constant velocity), so that each return is placed as its registration placed it; between
samples, positions and roll/pitch/yaw are interpolated linearly.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from mtls.georef.odometry import (
    OdometryParams,
    Registration,
    Rotation,
    matrix_to_rotvec,
    out_of_plane,
    rotvec_to_matrix,
)
from mtls.georef.rig import Rig
from mtls.georef.trajectory import Attitude, Trajectory
from mtls.io.gnss import FIX_QUALITY, GnssTrack
from mtls.rotation import rpy_matrices

__all__ = ["fuse_odometry", "FusedPoses", "FIX_SIGMA_M", "odometry_qc", "odometry_summary", "axial_check"]

log = logging.getLogger(__name__)

#: (horizontal, vertical) 1-σ per fix quality, m, where the log carries no GST; unknown quality: RTK fixed
FIX_SIGMA_M: dict[str, tuple[float, float]] = {
    "rtk_fixed": (0.02, 0.03), "rtk_float": (0.2, 0.3), "dgps": (0.5, 1.0), "pps": (0.5, 1.0), "gps": (2.0, 4.0),
    "dead_reckoning": (5.0, 10.0), "manual": (5.0, 10.0), "simulation": (0.02, 0.03), "invalid": (50.0, 50.0),
}


def _fix_sigmas(track: GnssTrack, idx: np.ndarray) -> np.ndarray:
    """(n, 3) σ of E, N, h for the fixes ``idx``."""
    out = np.empty((idx.size, 3))
    q = track.fix_quality[idx]
    for k, code in enumerate(q):
        h, v = FIX_SIGMA_M.get(FIX_QUALITY.get(int(code), "rtk_fixed"), FIX_SIGMA_M["rtk_fixed"])
        out[k] = (h, h, v)
    if track.sigma_m is not None:
        gst = track.sigma_m[idx][:, [1, 0, 2]]  # (lat, lon, alt) -> (E, N, h)
        ok = np.isfinite(gst).all(axis=1) & (gst > 0).all(axis=1)
        out[ok] = np.maximum(gst[ok], 0.005)
    return out


@dataclass
class FusedPoses:
    """The fused platform poses at the rotations' mid-times."""

    time_s: np.ndarray  #: (N,) GNSS clock
    antenna_xyz: np.ndarray  #: (N, 3)
    rpy_rad: np.ndarray  #: (N, 3)
    gnss_disagreement_m: np.ndarray  #: (N,) fused antenna minus the GNSS-only trajectory's, horizontal + vertical
    cost: float
    iterations: int
    #: (N - 1,) per registration: its motion along the LiDAR's axis agreed with the GNSS's (:func:`axial_check`)
    axial_trusted: np.ndarray | None = None
    #: (N - 1,) the odometry's minus the GNSS's displacement along the axis, summed over the check's window, m
    axial_excess_m: np.ndarray | None = None

    def trajectory(self, base: Trajectory, rotations: list[Rotation], rig: Rig, samples: int = 5) -> Trajectory:
        """A :class:`Trajectory` through these poses: within each rotation the pose at its mid-time moved
        by the rotation's own deskew motion (so every return lands where its registration put it),
        sampled ``samples`` times from its first to its last return and interpolated linearly."""
        b, lever = rig.lidar_to_platform, rig.lever_arm_m
        rp = rpy_matrices(self.rpy_rad)
        times, ant, att = [], [], []
        for k, rot in enumerate(rotations):
            ts = (np.linspace(rot.time_s.min(), rot.time_s.max(), samples) if rot.n_points
                  else np.array([rot.mid_time_s]))
            s = (ts - rot.mid_time_s) / rot.period_s
            w = matrix_to_rotvec(rot.deskew_motion[:3, :3])
            q = rp[k] @ b @ rotvec_to_matrix(s[:, None] * w)  # LiDAR orientation at ts
            o = self.antenna_xyz[k] + rp[k] @ lever + (s[:, None] * rot.deskew_motion[:3, 3]) @ (rp[k] @ b).T
            plat = q @ b.T
            times.append(ts)
            ant.append(o - plat @ lever)
            att.append(np.column_stack([np.arctan2(plat[:, 2, 1], plat[:, 2, 2]),
                                        -np.arcsin(np.clip(plat[:, 2, 0], -1, 1)),
                                        np.arctan2(plat[:, 1, 0], plat[:, 0, 0])]))
        t = np.concatenate(times)
        order = np.argsort(t, kind="stable")
        t, a, th = t[order], np.vstack(ant)[order], np.unwrap(np.vstack(att)[order], axis=0)
        return Trajectory(t, a, th[:, 2].copy(), base.crs, base.max_gap_s, Attitude(t, th),
                          "GNSS + LiDAR odometry", base.report)


def fuse_odometry(node_time_s: np.ndarray, registrations: list[Registration], track: GnssTrack,
                  gnss_traj: Trajectory, rig: Rig, params: OdometryParams = OdometryParams()) -> FusedPoses:
    """Poses per rotation from the GNSS fixes, the registrations between consecutive rotations and the rig.

    Parameters
    ----------
    node_time_s
        Mid-times of the rotations (N,), GNSS clock.
    registrations
        ``N - 1`` results of :func:`~mtls.georef.odometry.register_rotations` (rotation k + 1 onto k).
    track, gnss_traj
        The fixes and the GNSS-only trajectory (the starting point, and the yaw prior).
    rig
        Boresight and lever arm.
    """
    p = params
    t = np.asarray(node_time_s, np.float64)
    n = t.size
    b = rig.lidar_to_platform
    lever = rig.lever_arm_m
    antenna_p = np.asarray(rig.antenna_position_m, np.float64)  # the platform origin is at -R·antenna_p
    x0_a = gnss_traj.position(t)
    origin = x0_a.mean(axis=0)
    prior = gnss_traj.rpy(t)  # roll, pitch 0 and the course; or the IMU's attitude
    imu = gnss_traj.attitude is not None
    tilt_prior, yaw_prior = prior[:, :2], prior[:, 2]
    x0 = np.concatenate([(x0_a - origin).ravel(), prior.ravel()])
    fix = np.flatnonzero((track.time_s >= t[0]) & (track.time_s <= t[-1]))
    g_sig = _fix_sigmas(track, fix)
    sigma_h = float(np.median(g_sig[:, :2])) if fix.size else FIX_SIGMA_M["rtk_fixed"][0]
    trusted, excess = axial_check(registrations, x0_a + rpy_matrices(prior) @ lever, rpy_matrices(prior) @ b,
                                  sigma_h, p)
    # odometry constraints: the guard on the motion out of the scan plane, or the smaller trusted variance
    info = [out_of_plane(r.icp_information, p.trusted_axial_sigma_m, np.deg2rad(p.trusted_out_of_plane_sigma_deg))
            if trusted[k] and r.icp_information is not None else r.information for k, r in enumerate(registrations)]
    pairs = [(k, k + 1, r) for k, r in enumerate(registrations) if r.ok]
    oi = np.array([i for i, _, _ in pairs], np.int64)
    oj = np.array([j for _, j, _ in pairs], np.int64)
    r_meas = np.array([r.transform[:3, :3] for *_, r in pairs]).reshape(-1, 3, 3)
    t_meas = np.array([r.transform[:3, 3] for *_, r in pairs]).reshape(-1, 3)
    whiten = np.array([np.linalg.cholesky(info[k] + 1e-9 * np.eye(6) * max(np.trace(info[k]), 1.0)).T
                       for k, *_ in pairs]).reshape(-1, 6, 6)
    # GNSS fixes inside the span
    g_xyz = track.xyz[fix] - origin
    j1 = np.clip(np.searchsorted(t, track.time_s[fix], side="right"), 1, n - 1)
    j0 = j1 - 1
    w = ((track.time_s[fix] - t[j0]) / np.maximum(t[j1] - t[j0], 1e-9))[:, None]
    tilt_s = np.deg2rad(p.imu_sigma_deg if imu else p.tilt_sigma_deg)
    yaw_s = np.deg2rad(p.imu_sigma_deg if imu else p.yaw_sigma_deg)
    # the second difference at rotation k + 1 spans registrations k and k + 1: looser where both are trusted
    both = trusted[:-1] & trusted[1:] if n >= 3 else np.zeros(0, bool)
    sm_a = np.where(both, p.trusted_smooth_sigma_m, p.smooth_sigma_m)[:, None]
    sm_t = np.deg2rad(np.where(both, p.trusted_smooth_sigma_deg, p.smooth_sigma_deg))[:, None]

    def residuals(x: np.ndarray) -> np.ndarray:
        a = x[:3 * n].reshape(n, 3)
        th = x[3 * n:].reshape(n, 3)
        rp = rpy_matrices(th)
        rl = rp @ b
        o = a + rp @ lever
        parts = []
        if oi.size:
            r_pred = np.einsum("kji,kjl->kil", rl[oi], rl[oj])
            t_pred = np.einsum("kji,kj->ki", rl[oi], o[oj] - o[oi])
            r_d = r_pred @ np.transpose(r_meas, (0, 2, 1))
            delta = np.hstack([matrix_to_rotvec(r_d), t_pred - np.einsum("kij,kj->ki", r_d, t_meas)])
            parts.append(np.einsum("kij,kj->ki", whiten, delta).ravel())
        if fix.size:
            parts.append((((1 - w) * a[j0] + w * a[j1] - g_xyz) / g_sig).ravel())
        parts.append(((th[:, :2] - tilt_prior) / tilt_s).ravel())
        parts.append(np.angle(np.exp(1j * (th[:, 2] - yaw_prior))) / yaw_s)
        if n >= 3:
            g = a - rp @ antenna_p  # the platform origin: it moves smoothly, the antenna rocks on its mast
            parts.append(((g[2:] - 2 * g[1:-1] + g[:-2]) / sm_a).ravel())
            parts.append(((th[2:] - 2 * th[1:-1] + th[:-2]) / sm_t).ravel())
        return np.concatenate(parts)

    # the rotations each residual row touches (first, count), in the order residuals() stacks them
    first, span = [], []

    def block(start: np.ndarray, count: int, width: int) -> None:
        first.append(np.repeat(start, width))
        span.append(np.full(start.size * width, count))

    block(oi, 2, 6)
    block(j0, 2, 3)
    block(np.arange(n), 1, 2)
    block(np.arange(n), 1, 1)
    if n >= 3:
        block(np.arange(n - 2), 3, 3)
        block(np.arange(n - 2), 3, 3)
    x, cost, iterations = _levenberg_marquardt(residuals, x0, np.concatenate(first), np.concatenate(span), n)
    a = x[:3 * n].reshape(n, 3) + origin
    th = x[3 * n:].reshape(n, 3)
    disagreement = np.linalg.norm(a - x0_a, axis=1)
    return FusedPoses(t, a, th, disagreement, cost, iterations, trusted, excess)


def axial_check(registrations: list[Registration], lidar_xyz: np.ndarray, lidar_r: np.ndarray, sigma_h_m: float,
                params: OdometryParams) -> tuple[np.ndarray, np.ndarray]:
    """Which registrations' motion along the LiDAR's axis (and out of its scan plane) to trust.

    A VLP-16 sees the direction of its axis only through its 16 rings, and point-to-plane ICP can hold
    the rings of one rotation on those of the last: on the rocking twin, driving along the axis at
    12 mm per rotation, the registrations give 38 % of the true axial motion (and 42 % of the rotation
    tilting the scan plane about its X); on the GRAP sample, starting to move, 27 mm where the GNSS
    says 30 mm. So the registrations' axial motions, summed over ``axial_check_window`` registrations
    each side, are compared with the GNSS-only trajectory's displacement along the axis over the same
    registrations; where they differ by more than ``axial_check_sigmas`` times that displacement's
    standard deviation (√2 ``sigma_h_m``), the guard (``axial_sigma_m``, ``out_of_plane_sigma_deg``,
    ``smooth_sigma_*``) stays, else the ``trusted_*`` values replace it.

    Parameters
    ----------
    registrations
        ``N - 1`` results, rotation k + 1 onto k; failed ones are never trusted and are left out of the sums.
    lidar_xyz, lidar_r
        (N, 3) LiDAR origins and (N, 3, 3) orientations of the GNSS-only trajectory at the rotations.
    sigma_h_m
        Horizontal 1-σ of one fix.

    Returns
    -------
    (N - 1,) trusted flags and (N - 1,) the odometry's minus the GNSS's axial displacement over the window, m.
    """
    m = len(registrations)
    ok = np.array([r.ok for r in registrations], bool)
    if m == 0 or params.axial_check_sigmas <= 0:
        return np.zeros(m, bool), np.full(m, np.nan)
    odo = np.array([r.transform[2, 3] for r in registrations]) * ok
    step = np.einsum("ki,ki->k", lidar_r[:-1, :, 2], lidar_xyz[1:] - lidar_xyz[:-1]) * ok
    c_odo, c_gnss = np.concatenate([[0.0], np.cumsum(odo)]), np.concatenate([[0.0], np.cumsum(step)])
    k = np.arange(m)
    lo, hi = np.clip(k - params.axial_check_window, 0, m), np.clip(k + params.axial_check_window + 1, 0, m)
    excess = (c_odo[hi] - c_odo[lo]) - (c_gnss[hi] - c_gnss[lo])
    trusted = ok & (np.abs(excess) <= params.axial_check_sigmas * np.sqrt(2.0) * sigma_h_m)
    return trusted, excess


def _jacobian(fun, x: np.ndarray, f0: np.ndarray, first: np.ndarray, span: np.ndarray, n: int,
              step: float = 1e-7):
    """Forward-difference Jacobian (sparse) of residuals whose row r touches only the ``span[r]`` (1-3)
    consecutive rotations from ``first[r]``: 18 evaluations, each perturbing one unknown of every
    third rotation (unknowns laid out as positions (n, 3) then attitudes (n, 3))."""
    from scipy.sparse import csr_matrix

    nodes = np.arange(n)
    rows, cols, vals = [], [], []
    for colour in range(3):
        offset = (colour - first) % 3
        touched = offset < span
        k_star = first + offset  # the perturbed rotation among the row's
        r_idx = np.flatnonzero(touched)
        perturbed = nodes[nodes % 3 == colour]
        for c in range(6):
            xp = x.copy()
            col = perturbed * 3 + c if c < 3 else 3 * n + perturbed * 3 + (c - 3)
            xp[col] += step
            df = (fun(xp) - f0)[r_idx] / step
            nz = df != 0
            rows.append(r_idx[nz])
            kk = k_star[r_idx[nz]]
            cols.append(kk * 3 + c if c < 3 else 3 * n + kk * 3 + (c - 3))
            vals.append(df[nz])
    return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(f0.size, 6 * n))


def _levenberg_marquardt(fun, x0: np.ndarray, first: np.ndarray, span: np.ndarray, n: int, *,
                         max_iterations: int = 30, tol: float = 1e-10) -> tuple[np.ndarray, float, int]:
    """Levenberg-Marquardt on the sparse normal equations; returns (x, ½|f|², iterations)."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    x = x0.copy()
    f = fun(x)
    cost = 0.5 * float(f @ f)
    lam = 1e-6
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 - the iteration count is returned
        jac = _jacobian(fun, x, f, first, span, n)
        jtj = (jac.T @ jac).tocsc()
        g = jac.T @ f
        d = jtj.diagonal() + 1e-12
        while True:
            dx = spsolve(jtj + diags(lam * d), -g)
            x_new = x + dx
            f_new = fun(x_new)
            c_new = 0.5 * float(f_new @ f_new)
            if c_new <= cost or lam > 1e8:
                break
            lam *= 10.0
        if c_new > cost:
            break
        done = cost - c_new <= tol * max(cost, 1e-30) or float(np.abs(dx).max()) < 1e-9
        x, f, cost = x_new, f_new, c_new
        lam = max(lam / 10.0, 1e-12)
        if done:
            break
    return x, cost, it


def odometry_qc(rotations: list[Any], registrations: list[Registration], fused: FusedPoses | None,
                status: str, reason: str | None) -> dict[str, Any]:
    """Per-rotation QC (points, fitness, residual, motion, failure, GNSS disagreement, attitude) and a summary."""
    per = []
    for k, rot in enumerate(rotations):
        reg = registrations[k - 1] if 0 < k <= len(registrations) else None
        entry: dict[str, Any] = {"frame": rot.frame, "time_gps_s": round(rot.mid_time_s, 6), "points": rot.n_points}
        if reg is not None:
            w = matrix_to_rotvec(reg.transform[:3, :3])
            entry.update(registered=reg.ok, fitness=round(reg.fitness, 4),
                         rmse_m=None if not np.isfinite(reg.rmse_m) else round(reg.rmse_m, 5),
                         motion_m=[round(float(v), 5) for v in reg.transform[:3, 3]],
                         rotation_deg=[round(float(v), 4) for v in np.rad2deg(w)])
            if not reg.ok:
                entry["failure"] = reg.reason
        if (reg is not None and fused is not None and fused.axial_trusted is not None
                and fused.axial_excess_m is not None):
            entry["axial_trusted"] = bool(fused.axial_trusted[k - 1])
            ex = float(fused.axial_excess_m[k - 1])
            entry["axial_excess_m"] = round(ex, 5) if np.isfinite(ex) else None
        if fused is not None:
            entry["gnss_disagreement_m"] = round(float(fused.gnss_disagreement_m[k]), 5)
            entry["rpy_deg"] = [round(float(v), 4) for v in np.rad2deg(fused.rpy_rad[k])]
        per.append(entry)
    ok = [r for r in registrations if r.ok]
    failures: dict[str, int] = {}
    for r in registrations:
        if not r.ok:
            key = (r.reason or "failed").split(" (")[0].split(" <")[0].split(" 0")[0]
            failures[key] = failures.get(key, 0) + 1
    summary: dict[str, Any] = {
        "method": "icp", "status": status, "fallback_reason": reason, "rotations": len(rotations),
        "registered": len(ok), "failed": len(registrations) - len(ok), "failures": failures,
        "median_fitness": round(float(np.median([r.fitness for r in ok])), 4) if ok else None,
        "median_rmse_m": round(float(np.median([r.rmse_m for r in ok])), 5) if ok else None,
        "median_motion_m": round(float(np.median([r.translation_m for r in ok])), 5) if ok else None,
    }
    if fused is not None:
        summary["max_gnss_disagreement_m"] = round(float(fused.gnss_disagreement_m.max()), 5)
        summary["median_gnss_disagreement_m"] = round(float(np.median(fused.gnss_disagreement_m)), 5)
        summary["max_tilt_deg"] = round(float(np.rad2deg(np.abs(fused.rpy_rad[:, :2]).max())), 4)
        summary["solver_iterations"] = fused.iterations
        if fused.axial_trusted is not None:
            summary["axial_trusted"] = int(fused.axial_trusted.sum())
    summary["per_rotation"] = per
    return summary


def odometry_summary(o: dict[str, Any]) -> str:
    """One line on the LiDAR odometry: fused or GNSS alone (and why), registrations, agreement with the GNSS."""
    head = f"odometry ({o['method']}): "
    regs = f"{o['registered']} of {max(o['rotations'] - 1, 0)} rotations registered"
    if o["failed"]:
        regs += " (" + ", ".join(f"{k} {v}" for k, v in o["failures"].items()) + ")"
    if o["status"] != "fused":
        return head + f"GNSS ALONE: {o['fallback_reason']}; {regs}"
    return (head + f"fused with the GNSS; {regs}; median fitness {o['median_fitness']:.3f}, residual "
            f"{o['median_rmse_m'] * 1e3:.1f} mm, motion {o['median_motion_m'] * 1e3:.1f} mm per rotation; antenna vs "
            f"GNSS median {o['median_gnss_disagreement_m'] * 1e3:.1f} mm, "
            f"max {o['max_gnss_disagreement_m'] * 1e3:.1f} mm;"
            f" tilt up to {o['max_tilt_deg']:.2f} deg"
            + (f"; axial motion trusted in {o['axial_trusted']} of {o['registered']}" if "axial_trusted" in o else ""))
