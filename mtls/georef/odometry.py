"""LiDAR odometry: the relative motion of the VLP-16 between consecutive rotations, by ICP.

Each rotation (the decoder's ``frame``) is cropped as for georeferencing, motion-compensated
(*deskewed*) to its mid-time with the VLP-16's per-firing times and the last estimated
motion, voxel-downsampled and given normals (the map's copy); its returns, every k-th, are then
registered by point-to-plane ICP (Chen & Medioni 1992, as implemented in Open3D; several
correspondence distances run coarse to fine) onto a local map of the last few rotations
expressed in rotation k's frame, starting from the
previous relative motion (the constant-velocity model and local map of KISS-ICP, Vizzo et
al. 2023, which also deskews with that motion).

Every registration reports its fitness (share of source points with a correspondence), its
point-to-plane residual and an information matrix: the point-to-plane normal equations
H = Σ JᵢᵀJᵢ, Jᵢ = [(pᵢ × nᵢ)ᵀ, nᵢᵀ], divided by σ² · ``decorrelation`` (σ the residual's RMS;
neighbouring returns' errors are not independent, so ``decorrelation`` returns count as
one observation), with the motion out of the scan plane given extra variance
(:func:`out_of_plane`: ``axial_sigma_m`` and ``out_of_plane_sigma_deg`` as a guard, the much smaller
``trusted_*`` values where :func:`mtls.georef.fusion.axial_check` finds the registrations' axial motion
in agreement with the GNSS; the unguarded information is kept as ``icp_information``).
A registration fails, and is reported with its reason, when a rotation
has fewer than ``min_points`` cropped returns, when the fitness is below ``min_fitness``,
or when the scene constrains the translation in only one or two directions (a wall, the
open ground: the smallest eigenvalue of H's translation block under ``min_conditioning``
times the largest).

Conventions: a relative motion T (4 × 4) maps points of rotation k+1's LiDAR frame into
rotation k's (``x_k = T · x_{k+1}``); the information matrix is for a perturbation
T = exp(δ) · T̂, δ = (ω, v) in rotation k's frame (rad, m).

References
----------
Chen, Y., Medioni, G. (1992). Object modelling by registration of multiple range images.
Image and Vision Computing 10(3), 145-155.
Vizzo, I. et al. (2023). KISS-ICP: In defense of point-to-point ICP. IEEE RA-L 8(2), 1029-1036.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mtls.params import check_range

__all__ = ["OdometryParams", "Registration", "Rotation", "split_rotations", "register_rotations", "deskew",
           "rotvec_to_matrix", "matrix_to_rotvec", "out_of_plane"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class OdometryParams:
    """Registration and fusion settings of ``--odometry icp`` (lengths in m, angles in degrees)."""

    voxel_m: float = 0.06  #: voxel size of the downsampled rotation
    normal_neighbours: int = 10  #: neighbours a normal is fitted to
    source_points_per_voxel: float = 1.0  #: returns registered per map voxel (every k-th return)
    max_correspondence_m: tuple[float, ...] = (0.1, 0.03)  #: ICP stages (coarse to fine when several)
    max_iterations: int = 10  #: per ICP stage
    convergence: float = 1e-5  #: ICP stops when fitness and residual change less than this (relative)
    min_points: int = 300  #: cropped returns a rotation needs to be registered
    min_fitness: float = 0.5  #: least share of source points with a correspondence
    min_conditioning: float = 1e-3  #: least eigenvalue ratio of the translation normal equations
    decorrelation: float = 100.0  #: returns counted as one independent observation
    deskew: bool = True  #: motion-compensate each rotation with the last estimated motion
    estimation: str = "point_to_plane"  #: or "point_to_point"
    axial_sigma_m: float = 1.0  #: added uncertainty of the motion along the LiDAR's axis, per rotation (guard)
    out_of_plane_sigma_deg: float = 10.0  #: added uncertainty of rotations tilting the scan plane (guard)
    #: where the odometry's motion along the axis agrees with the GNSS's (:mod:`mtls.georef.fusion`), the smaller
    #: added uncertainties and the looser smoothness below replace the guard and the smoothness above
    trusted_axial_sigma_m: float = 0.002
    trusted_out_of_plane_sigma_deg: float = 0.02
    trusted_smooth_sigma_m: float = 0.03
    trusted_smooth_sigma_deg: float = 1.0
    axial_check_window: int = 10  #: registrations each side summed for the axial check
    axial_check_sigmas: float = 3.0  #: agreement needed, in σ of the GNSS's displacement (0: never trusted)
    map_rotations: int = 3  #: rotations in the local map a rotation is registered onto (1: scan-to-scan)
    # fusion (mtls.georef.fusion)
    tilt_sigma_deg: float = 0.5  #: prior on roll and pitch (level ground on average)
    yaw_sigma_deg: float = 1.0  #: prior on the yaw: the GNSS course (carried across standstills)
    imu_sigma_deg: float = 0.2  #: prior on roll, pitch and yaw when an IMU gives them
    smooth_sigma_m: float = 0.002  #: second difference of the platform origin between rotations
    smooth_sigma_deg: float = 0.1  #: second difference of the attitude between rotations
    max_disagreement_m: float = 0.3  #: fused antenna farther than this from the GNSS: GNSS alone
    min_rotations: int = 3  #: registered pairs needed to use odometry at all
    max_failed_share: float = 0.5  #: more failed registrations than this share: GNSS alone

    def __post_init__(self) -> None:
        if self.estimation not in ("point_to_point", "point_to_plane"):
            from mtls.errors import ConfigError

            raise ConfigError("The 'estimation' parameter must be 'point_to_point' or 'point_to_plane'; got "
                              f"{self.estimation!r}", key="estimation")
        for name in ("axial_sigma_m", "out_of_plane_sigma_deg", "trusted_axial_sigma_m",
                     "trusted_out_of_plane_sigma_deg", "axial_check_sigmas"):
            check_range(self, name, low=0.0)
        check_range(self, "axial_check_window", low=0, integer=True)
        for name in ("voxel_m", "source_points_per_voxel", "decorrelation", "tilt_sigma_deg", "yaw_sigma_deg",
                     "imu_sigma_deg", "smooth_sigma_m", "smooth_sigma_deg", "trusted_smooth_sigma_m",
                     "trusted_smooth_sigma_deg", "max_disagreement_m"):
            check_range(self, name, low=0.0, low_open=True)
        check_range(self, "min_fitness", low=0.0, high=1.0)
        check_range(self, "max_failed_share", low=0.0, high=1.0)
        check_range(self, "min_conditioning", low=0.0, high=1.0)
        for name in ("max_iterations", "min_points", "min_rotations", "map_rotations", "normal_neighbours"):
            check_range(self, name, low=1, integer=True)
        if not self.max_correspondence_m or min(self.max_correspondence_m) <= 0:
            from mtls.errors import ConfigError

            raise ConfigError("The 'max_correspondence_m' parameter must be one or more positive distances; got "
                              f"{self.max_correspondence_m!r}", key="max_correspondence_m")


@dataclass
class Rotation:
    """The cropped returns of one VLP-16 rotation (LiDAR frame) and their times (GNSS clock, s)."""

    frame: int
    xyz: np.ndarray  #: (n, 3) LiDAR frame
    time_s: np.ndarray  #: (n,)
    mid_time_s: float
    #: the motion per ``period_s`` it was deskewed with (x_before = T · x_after); identity: none
    deskew_motion: np.ndarray = field(default_factory=lambda: np.eye(4), repr=False)
    period_s: float = 0.1

    @property
    def n_points(self) -> int:
        return int(self.time_s.size)


@dataclass
class Registration:
    """Rotation ``frame`` registered onto the rotation before it."""

    frame: int
    transform: np.ndarray  #: (4, 4) x_prev = T · x_this
    fitness: float
    rmse_m: float  #: point-to-plane RMS residual of the correspondences
    n_correspondences: int
    information: np.ndarray = field(repr=False)  #: (6, 6), δ = (ω rad, v m), with the out-of-plane guard
    ok: bool = True
    reason: str | None = None
    #: (6, 6) the normal equations' information before any added variance (None: ``information``)
    icp_information: np.ndarray | None = field(default=None, repr=False)

    @property
    def translation_m(self) -> float:
        return float(np.linalg.norm(self.transform[:3, 3]))

    @property
    def rotation_deg(self) -> float:
        return float(np.rad2deg(np.linalg.norm(matrix_to_rotvec(self.transform[:3, :3]))))


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors (..., 3) -> matrices (..., 3, 3)."""
    w = np.asarray(w, np.float64)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    k = np.zeros(w.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    small = th < 1e-8
    a = np.where(small, 1.0 - th ** 2 / 6, np.sin(th) / np.where(small, 1.0, th))
    b = np.where(small, 0.5 - th ** 2 / 24, (1 - np.cos(th)) / np.where(small, 1.0, th) ** 2)
    return np.eye(3) + a * k + b * (k @ k)


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> rotation vectors (..., 3), for angles below π."""
    r = np.asarray(r, np.float64)
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(cos)
    v = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1) / 2
    s = np.sin(th)
    scale = np.where(th < 1e-6, 1.0 + th ** 2 / 6, th / np.where(th < 1e-6, 1.0, s))
    return v * scale[..., None]


def split_rotations(xyz_lidar: np.ndarray, time_s: np.ndarray, frame: np.ndarray) -> list[Rotation]:
    """The cropped returns grouped by rotation (``frame``: the decoder's rotation index), in time order."""
    if frame.size == 0:
        return []
    order = np.lexsort((time_s, frame))
    cuts = np.flatnonzero(np.diff(frame[order])) + 1
    out = []
    for part in np.split(order, cuts):
        t = time_s[part]
        out.append(Rotation(int(frame[part[0]]), xyz_lidar[part], t, float(0.5 * (t[0] + t[-1]))))
    out.sort(key=lambda r: r.mid_time_s)
    return out


def deskew(xyz: np.ndarray, time_s: np.ndarray, mid_time_s: float, motion: np.ndarray, period_s: float) -> np.ndarray:
    """Points of one rotation expressed in the LiDAR frame at ``mid_time_s``.

    ``motion`` (4 × 4) is the motion over ``period_s`` seconds (x_before = T · x_after, as
    :class:`Registration`); a return taken s = (t - mid) / period periods after the mid-time is
    moved by the fraction s of it (constant velocity: rotation vector and translation scaled
    by s).
    """
    s = (time_s - mid_time_s) / period_s
    w = matrix_to_rotvec(motion[:3, :3])
    angle = float(np.linalg.norm(w))
    out = xyz + s[:, None] * motion[:3, 3]
    if angle > 0:  # Rodrigues about the fixed axis k, by the angle s·|w| of each return
        k = w / angle
        th = s * angle
        kxp = np.cross(k, xyz)
        out += (np.sin(th)[:, None] * kxp + (1 - np.cos(th))[:, None] * np.cross(k, kxp))
    return out


def _prepare(xyz: np.ndarray, p: OdometryParams):
    """(map cloud: voxel centroids with normals, points to register: every k-th return).

    The registered points are returns, not voxel centroids: centroids of two scans on one voxel grid
    fixed to the sensor coincide when the sensor has not moved, and ICP then sticks to no motion (on the
    GRAP sample a known 12 mm shift came back as 10.6 mm from centroids, 11.8-12 mm from returns).
    """
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(xyz, np.float64)))
    down = pc.voxel_down_sample(p.voxel_m)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(p.normal_neighbours))
    every = max(1, int(round(len(pc.points) / max(p.source_points_per_voxel * len(down.points), 1))))
    return down, pc.uniform_down_sample(every) if every > 1 else pc


def _normal_equations(source, target, transform: np.ndarray, corr: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(point-to-point H, point-to-plane H, RMS point-to-point residual per axis) of the correspondences."""
    src = np.asarray(source.points)[corr[:, 0]] @ transform[:3, :3].T + transform[:3, 3]
    dst = np.asarray(target.points)[corr[:, 1]]
    nrm = np.asarray(target.normals)[corr[:, 1]]
    # point-to-point: r = p' - q, J = [-[p]x, I]; summed in closed form
    n = src.shape[0]
    sx = src.sum(axis=0)
    sxx = src.T @ src
    h_pt = np.zeros((6, 6))
    h_pt[:3, :3] = np.trace(sxx) * np.eye(3) - sxx
    skew = np.array([[0.0, -sx[2], sx[1]], [sx[2], 0.0, -sx[0]], [-sx[1], sx[0], 0.0]])
    h_pt[:3, 3:] = skew
    h_pt[3:, :3] = skew.T
    h_pt[3:, 3:] = n * np.eye(3)
    jac = np.hstack([np.cross(src, nrm), nrm])
    rms = float(np.sqrt(np.mean((src - dst) ** 2))) if n else float("nan")
    return h_pt, jac.T @ jac, rms


def _register(source, target, guess: np.ndarray, p: OdometryParams, frame: int) -> Registration:
    import open3d as o3d

    reg = o3d.pipelines.registration
    est = (reg.TransformationEstimationPointToPoint() if p.estimation == "point_to_point"
           else reg.TransformationEstimationPointToPlane())
    criteria = reg.ICPConvergenceCriteria(p.convergence, p.convergence, p.max_iterations)
    # one or more stages (OdometryParams checks), each starting from the last one's transformation
    result = reg.registration_icp(source, target, p.max_correspondence_m[0], guess, est, criteria)
    for dist in p.max_correspondence_m[1:]:
        result = reg.registration_icp(source, target, dist, np.array(result.transformation), est, criteria)
    t = np.array(result.transformation)
    corr = np.asarray(result.correspondence_set)
    if corr.size:
        h_pt, h_pl, rms = _normal_equations(source, target, t, corr)
    else:
        h_pt = h_pl = np.zeros((6, 6))
        rms = float("nan")
    if p.estimation == "point_to_point":
        h = h_pt
    else:
        h = h_pl
        rms = float(np.sqrt(np.mean(np.einsum("ij,ij->i", np.asarray(source.points)[corr[:, 0]] @ t[:3, :3].T + t[:3, 3]
                                              - np.asarray(target.points)[corr[:, 1]],
                                              np.asarray(target.normals)[corr[:, 1]]) ** 2))) if corr.size else rms
    raw = h / (max(rms, 1e-4) ** 2 * p.decorrelation)
    info = out_of_plane(raw, p.axial_sigma_m, np.deg2rad(p.out_of_plane_sigma_deg))
    out = Registration(frame, t, float(result.fitness), rms, int(corr.shape[0]), info, icp_information=raw)
    if out.fitness < p.min_fitness:
        out.ok, out.reason = False, f"low fitness ({out.fitness:.2f} < {p.min_fitness})"
    else:
        ev = np.linalg.eigvalsh(h_pl[3:, 3:])
        if ev[-1] <= 0 or ev[0] < p.min_conditioning * ev[-1]:
            ratio = ev[0] / max(ev[-1], 1e-300)
            out.ok, out.reason = False, f"degenerate scene (translation eigenvalue ratio {ratio:.1e})"
    return out


def out_of_plane(info: np.ndarray, axial_sigma_m: float, tilt_sigma_rad: float) -> np.ndarray:
    """The information once the motions out of the scan plane have more standard deviation: the translation
    along the LiDAR's rotation axis (its Z, ``axial_sigma_m``) and the rotations about its X and Y, which tilt
    the scan plane (``tilt_sigma_rad``).

    A VLP-16 samples the direction of its axis with only 16 rings 2° apart, and foliage looks alike from
    one rotation to the next: scan matching sees the in-plane motion (on the rocking twin, the rotation about
    the axis, the platform's roll, comes back with slope 0.995 and 0.045° scatter per rotation) but not the
    out-of-plane one (about X, the pitch: slope 0.68 and 0.08° scatter; about Y, the yaw: 0.6° scatter).
    The GNSS, through the lever arm, and the smooth motion of the platform carry it.
    """
    if not np.any(info) or (axial_sigma_m <= 0 and tilt_sigma_rad <= 0):
        return info
    cov = np.linalg.inv(info + 1e-12 * max(np.trace(info), 1.0) * np.eye(6))
    cov[0, 0] += tilt_sigma_rad ** 2
    cov[1, 1] += tilt_sigma_rad ** 2
    cov[5, 5] += axial_sigma_m ** 2
    out = np.linalg.inv(cov)
    return 0.5 * (out + out.T)


def register_rotations(rotations: list[Rotation], params: OdometryParams = OdometryParams(), *,
                       progress: Callable[[int, int], None] | None = None) -> list[Registration]:
    """Register each rotation onto the ones before it (``len(rotations) - 1`` results, in order).

    The target is a local map: the last ``map_rotations`` registered rotations, placed by the
    odometry so far and expressed in the previous rotation's frame, so each result is still the
    motion from the previous rotation (``map_rotations = 1``: scan-to-scan). A rotation that
    cannot be registered (too few points, low fitness, a degenerate scene) gives a result with
    ``ok`` False and the reason; it joins the map where the constant-velocity model puts it, and that
    model restarts from no motion.
    Each rotation's ``deskew_motion`` and ``period_s`` are set to what it was deskewed with.
    """
    p = params
    out: list[Registration] = []
    if len(rotations) < 2:
        return out
    period = float(np.median(np.diff([r.mid_time_s for r in rotations])))
    velocity = np.eye(4)  # last motion per rotation period (x_before = T · x_after)

    def prepared(rot: Rotation):
        rot.period_s = period
        if rot.n_points < p.min_points:
            return None
        if p.deskew:
            rot.deskew_motion = velocity.copy()
            return _prepare(deskew(rot.xyz, rot.time_s, rot.mid_time_s, velocity, period), p)
        return _prepare(rot.xyz, p)

    first = prepared(rotations[0])
    local_map = [] if first is None else [(np.eye(4), first[0])]  # (pose in the odometry frame, cloud)
    pose_prev = np.eye(4)
    for k in range(1, len(rotations)):
        rot = rotations[k]
        clouds = prepared(rot)  # (map cloud with normals, points to register)
        dt = rot.mid_time_s - rotations[k - 1].mid_time_s
        guess = _scaled(velocity, dt / period)
        if clouds is None or not local_map:
            n = rot.n_points if clouds is None else rotations[k - 1].n_points
            reg = Registration(rot.frame, guess, 0.0, float("nan"), 0, np.zeros((6, 6)), False,
                               f"too few points ({n} < {p.min_points})")
        else:
            reg = _register(clouds[1], _map_in(local_map, pose_prev), guess, p, rot.frame)
        out.append(reg)
        pose = pose_prev @ reg.transform
        if reg.ok:
            velocity = _scaled(reg.transform, period / dt) if dt > 0 else np.eye(4)
            local_map = (local_map + [(pose, clouds[0])])[-p.map_rotations:]
        else:  # keep the map; the rotation joins it where the constant-velocity model puts it
            velocity = np.eye(4)
            if clouds is not None:
                local_map = (local_map + [(pose, clouds[0])])[-p.map_rotations:]
        pose_prev = pose
        if progress is not None:
            progress(k, len(rotations) - 1)
    return out


def _map_in(local_map: list, pose_ref: np.ndarray):
    """The map's clouds (with normals) in the frame of ``pose_ref``, as one cloud."""
    import copy

    inv = np.linalg.inv(pose_ref)
    merged = None
    for pose, cloud in local_map:
        c = copy.deepcopy(cloud).transform(inv @ pose)
        merged = c if merged is None else merged + c
    return merged


def _scaled(t: np.ndarray, s: float) -> np.ndarray:
    """The constant-velocity motion over ``s`` times the period of ``t``."""
    out = np.eye(4)
    out[:3, :3] = rotvec_to_matrix(s * matrix_to_rotvec(t[:3, :3]))
    out[:3, 3] = s * t[:3, 3]
    return out
