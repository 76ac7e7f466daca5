"""A calibrated camera: intrinsics with OpenCV-style distortion, a pose, projection, rays and visibility.

Frames and conventions:

- camera frame: x right, y down, z forward along the optical axis (OpenCV);
- image coordinates: continuous pixels, pixel (i, j) covering [i, i + 1) x [j, j + 1), its centre at
  (i + ½, j + ½) (so a centred principal point is cx = W/2, as the twin's camera writes it);
- distortion: OpenCV's model on normalised coordinates (x, y) = (X/Z, Y/Z), r² = x² + y²:
  x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²),
  y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y, then u = fx x_d + cx, v = fy y_d + cy;
- a pose is the camera's centre in the world (UTM) and the rotation from camera to world axes:
  p_cam = Rᵀ (p_world - centre).

:func:`camera_from_mapping` takes ``[intrinsics]`` (fx, fy, cx, cy, width, height, k1, k2, p1, p2, k3) and
``[mount]`` (lever_arm_m, rpy_deg, time_offset_s) of a parsed ``camera.toml``, naming the file and key of a
bad value.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from mtls.errors import ConfigError
from mtls.rotation import rotation_rpy, rpy_matrices

__all__ = ["Intrinsics", "Mount", "Pose", "camera_from_mapping", "poses_at", "visible", "label_image",
           "labels_at"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels and OpenCV distortion coefficients."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a positive number of pixels; got {v!r}", key=name)
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name} must be a positive integer of pixels; got {v!r}", key=name)
        for name in ("cx", "cy", "k1", "k2", "p1", "p2", "k3"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{name} must be a finite number; got {v!r}", key=name)

    @property
    def matrix(self) -> np.ndarray:
        """K, (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def distort(self, x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Normalised coordinates through the distortion model (see the module docstring)."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return xd, yd

    def undistort(self, xd: npt.ArrayLike, yd: npt.ArrayLike, *, iterations: int = 50,
                  tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
        """Invert :meth:`distort` by Newton's method on the 2 x 2 Jacobian (to ``tol`` in normalised units)."""
        xd = np.asarray(xd, np.float64)
        yd = np.asarray(yd, np.float64)
        x, y = xd.copy(), yd.copy()
        for _ in range(iterations):
            fx_, fy_ = self.distort(x, y)
            ex, ey = fx_ - xd, fy_ - yd
            if max(np.abs(ex).max(initial=0.0), np.abs(ey).max(initial=0.0)) < tol:
                break
            r2 = x * x + y * y
            radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
            dradial = 2.0 * (self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3))  # d radial / d(r²) * 2
            j11 = radial + x * x * dradial + 2.0 * self.p1 * y + 6.0 * self.p2 * x
            j12 = x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y
            j21 = x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y
            j22 = radial + y * y * dradial + 6.0 * self.p1 * y + 2.0 * self.p2 * x
            det = j11 * j22 - j12 * j21
            x = x - (j22 * ex - j12 * ey) / det
            y = y - (-j21 * ex + j11 * ey) / det
        return x, y

    def project_camera(self, xyz_cam: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (u, v) of camera-frame points, (N,) each; NaN for points at or behind the camera (z <= 0)."""
        p = np.asarray(xyz_cam, np.float64).reshape(-1, 3)
        z = p[:, 2]
        ahead = z > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(ahead, p[:, 0] / z, np.nan)
            y = np.where(ahead, p[:, 1] / z, np.nan)
        xd, yd = self.distort(x, y)
        return self.fx * xd + self.cx, self.fy * yd + self.cy

    def rays(self, u: npt.ArrayLike, v: npt.ArrayLike) -> np.ndarray:
        """Unit rays in the camera frame through pixels (u, v), (N, 3)."""
        xd = (np.asarray(u, np.float64).ravel() - self.cx) / self.fx
        yd = (np.asarray(v, np.float64).ravel() - self.cy) / self.fy
        x, y = self.undistort(xd, yd)
        d = np.column_stack([x, y, np.ones_like(x)])
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def inside(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """True for pixel coordinates inside the image."""
        return (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)


@dataclass(frozen=True)
class Pose:
    """A camera's centre in the world and its rotation from camera axes to world axes."""

    centre: np.ndarray  #: (3,), world (UTM) metres
    rotation: np.ndarray  #: (3, 3), camera -> world

    def to_camera(self, xyz_world: npt.ArrayLike) -> np.ndarray:
        """World points in the camera frame, (N, 3)."""
        p = np.asarray(xyz_world, np.float64).reshape(-1, 3)
        return (p - np.asarray(self.centre, np.float64)) @ np.asarray(self.rotation, np.float64)

    def to_world(self, xyz_cam: npt.ArrayLike) -> np.ndarray:
        p = np.asarray(xyz_cam, np.float64).reshape(-1, 3)
        return p @ np.asarray(self.rotation, np.float64).T + np.asarray(self.centre, np.float64)


@dataclass(frozen=True)
class Mount:
    """The camera on the platform: lever arm (platform frame, m), rotation camera -> platform, clock offset."""

    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    time_offset_s: float = 0.0  #: camera clock minus GNSS clock
    extra: dict[str, Any] = field(default_factory=dict)

    def pose(self, platform_centre: npt.ArrayLike, platform_rotation: npt.ArrayLike) -> Pose:
        """The camera's pose from the platform's (centre in the world, rotation platform -> world)."""
        rp = np.asarray(platform_rotation, np.float64)
        rc = rotation_rpy(*np.radians(self.rpy_deg))
        return Pose(np.asarray(platform_centre, np.float64) + rp @ np.asarray(self.lever_arm_m, np.float64), rp @ rc)


def poses_at(trajectory: Any, mount: Mount, camera_time_s: npt.ArrayLike) -> list[Pose]:
    """The camera's pose at each frame time (camera clock), from a georeferenced trajectory and the mount.

    ``trajectory`` is a :class:`mtls.georef.trajectory.Trajectory` (anything with ``position(t)`` and
    ``rpy(t)`` in radians on the GNSS clock): the frame at camera time t is taken at GNSS time
    t - ``time_offset_s``; the platform's rotation is Rz(yaw) Ry(pitch) Rx(roll), as the LiDAR's
    georeferencing uses (:mod:`mtls.georef.georeference`), and the camera's centre is the antenna's plus
    the rotated lever arm (camera minus antenna, platform frame).
    """
    t = np.atleast_1d(np.asarray(camera_time_s, np.float64)) - mount.time_offset_s
    pos = np.asarray(trajectory.position(t), np.float64).reshape(-1, 3)
    rpy = np.asarray(trajectory.rpy(t), np.float64).reshape(-1, 3)
    return [mount.pose(c, r) for c, r in zip(pos, rpy_matrices(rpy), strict=True)]


def camera_from_mapping(doc: Mapping[str, Any], *, path: str | os.PathLike[str] | None = None
                        ) -> tuple[Intrinsics, Mount]:
    """The intrinsics and the mount of a ``camera.toml`` document (parsed: ``[intrinsics]`` and ``[mount]``, see
    the module docstring); :func:`mtls.pipeline.rigfiles.load_camera_toml` reads the file, ``path`` names it.

    Raises
    ------
    ConfigError
        Naming the file and key: a missing table or key, an unknown key, a value of the wrong kind.
    """
    if "intrinsics" not in doc or not isinstance(doc["intrinsics"], dict):
        raise ConfigError("no [intrinsics] table (fx, fy, cx, cy, width, height and optionally k1, k2, p1, p2, k3)",
                          path=path, key="intrinsics")
    table = dict(doc["intrinsics"])
    known = {"fx", "fy", "cx", "cy", "width", "height", "k1", "k2", "p1", "p2", "k3"}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"[intrinsics] unknown key(s) {unknown}; known: {sorted(known)}", path=path, key=unknown[0])
    missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in table]
    if missing:
        raise ConfigError(f"[intrinsics] needs {missing}", path=path, key=missing[0])
    try:
        intr = Intrinsics(**table)
    except ConfigError as exc:
        raise ConfigError(exc.reason, path=path, key=exc.key) from None
    m = doc.get("mount", {})
    if not isinstance(m, dict):
        raise ConfigError("[mount] must be a table", path=path, key="mount")
    unknown = sorted(set(m) - {"lever_arm_m", "rpy_deg", "time_offset_s"})
    if unknown:
        raise ConfigError(f"[mount] unknown key(s) {unknown}", path=path, key=unknown[0])
    vecs: dict[str, tuple[float, float, float]] = {}
    for key in ("lever_arm_m", "rpy_deg"):
        v = m.get(key, [0.0, 0.0, 0.0])
        if not (isinstance(v, list) and len(v) == 3 and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                                            for c in v)):
            raise ConfigError(f"[mount] {key} must be three numbers; got {v!r}", path=path, key=key)
        vecs[key] = (float(v[0]), float(v[1]), float(v[2]))
    off = m.get("time_offset_s", 0.0)
    if isinstance(off, bool) or not isinstance(off, (int, float)) or not math.isfinite(off):
        raise ConfigError(f"[mount] time_offset_s must be a number of seconds; got {off!r}", path=path,
                          key="time_offset_s")
    return intr, Mount(vecs["lever_arm_m"], vecs["rpy_deg"], float(off))


def visible(points_world: npt.ArrayLike, pose: Pose, intr: Intrinsics, occluders_world: npt.ArrayLike, *,
            tolerance_m: float = 0.05, pixel_block: int = 1) -> np.ndarray:
    """Which points the camera sees: inside the image, ahead of it, and not behind the cloud.

    A z-buffer of the occluding cloud (each pixel the nearest depth along the optical axis of the
    points that fall in it, over blocks of ``pixel_block`` pixels, since a cloud is sparser than an
    image) is compared with each point's depth; a point within ``tolerance_m`` of the buffer (or in
    front of it, or in a pixel no occluder reaches) is visible. bool (N,).
    """
    q = pose.to_camera(points_world)
    u, v = intr.project_camera(q)
    ok = np.isfinite(u) & np.isfinite(v)
    ok[ok] = intr.inside(u[ok], v[ok])
    b = max(1, int(pixel_block))
    nbx, nby = -(-intr.width // b), -(-intr.height // b)
    zbuf = np.full(nbx * nby, np.inf)
    o = pose.to_camera(occluders_world)
    ou, ov = intr.project_camera(o)
    keep = np.isfinite(ou) & np.isfinite(ov)
    keep[keep] = intr.inside(ou[keep], ov[keep])
    cell = (np.floor(ov[keep]).astype(np.int64) // b) * nbx + np.floor(ou[keep]).astype(np.int64) // b
    np.minimum.at(zbuf, cell, o[keep, 2])
    out = np.zeros(q.shape[0], bool)
    pc = (np.floor(v[ok]).astype(np.int64) // b) * nbx + np.floor(u[ok]).astype(np.int64) // b
    out[ok] = q[ok, 2] <= zbuf[pc] + tolerance_m
    return out


def label_image(pose: Pose, intr: Intrinsics, points_world: npt.ArrayLike, labels: npt.ArrayLike, *,
                block_px: int = 4) -> np.ndarray:
    """The label of the nearest point in each block of ``block_px`` pixels: a cloud's labels (a tree id per
    point, say) projected into the frame as a mask, the front surface winning (a z-buffer); -1 where no point
    falls. int64 (ceil(H / block), ceil(W / block))."""
    b = max(1, int(block_px))
    nbx, nby = -(-intr.width // b), -(-intr.height // b)
    q = pose.to_camera(points_world)
    lab = np.asarray(labels).ravel()
    u, v = intr.project_camera(q)
    ok = np.isfinite(u) & np.isfinite(v)
    ok[ok] = intr.inside(u[ok], v[ok])
    idx = np.flatnonzero(ok)
    out = np.full(nbx * nby, -1, np.int64)
    if idx.size:
        cell = (np.floor(v[idx]).astype(np.int64) // b) * nbx + np.floor(u[idx]).astype(np.int64) // b
        order = np.lexsort((q[idx, 2], cell))  # by cell, nearest first
        cell, idx = cell[order], idx[order]
        first = np.r_[True, cell[1:] != cell[:-1]]
        out[cell[first]] = lab[idx[first]]
    return out.reshape(nby, nbx)


def labels_at(image: np.ndarray, uv: npt.ArrayLike, *, block_px: int = 4) -> np.ndarray:
    """The labels of :func:`label_image` at pixels ``uv`` (N, 2); -1 outside the image."""
    p = np.asarray(uv, np.float64).reshape(-1, 2)
    b = max(1, int(block_px))
    col, row = np.floor(p[:, 0] / b).astype(np.int64), np.floor(p[:, 1] / b).astype(np.int64)
    ok = (row >= 0) & (row < image.shape[0]) & (col >= 0) & (col < image.shape[1])
    out = np.full(p.shape[0], -1, np.int64)
    out[ok] = image[row[ok], col[ok]]
    return out
