"""Pass-to-pass alignment: each pass of a row registered onto the first on what both see.

Two passes of one row (the two sides, or the same side twice) carry different RTK errors: a
few centimetres that change slowly over a pass (the GNSS error's correlation time is tens of
seconds). One fruit seen from both sides then lands as two half-shells a centimetre or two
apart. :func:`align_passes` measures the offset of each pass to the first where both passes
see the same surfaces and removes it:

1. Both passes are thinned on a voxel grid (``voxel_m``, Open3D) and kept where the other pass has
   a point within ``overlap_radius_m``: the ground, trunks, posts, wires, the canopy's outline and
   the leaves seen through the row: what both see.
2. The overlap is cut along the row (its principal horizontal axis) into windows of ``window_m``,
   each half over the next. In each window the pass is registered onto the first with Open3D's
   point-to-plane ICP and a Tukey kernel, coarse to fine (``kernels_m``; the last lets only surfaces
   that lie on each other pull, not the two faces of a trunk or an apple). A window's
   correction is the translation of its points' centroid.
3. Each point of the pass is moved by the corrections interpolated linearly along the row at its
   position (held at the ends): a smooth correction along the pass, as the RTK error is. A window whose
   surfaces do not fix an axis (the ground alone says nothing of x and y, ``min_constraint_share``)
   gives no correction along it; an axis no window fixes is not corrected (QC: ``axes_corrected``).
   Across the row the correction is dropped unless ``correct_across_row``: there the two passes see
   opposite faces of trunks, fruit and leaf clusters, and registration pulls those together (a bias of
   about 0.7 cm on the paper twin with perfect positions).

With ``method="spheres"`` steps 1-2 are replaced by the fruit both passes see (:mod:`mtls.georef.spheres`): one
sphere fitted through the cap each pass sees of an apple, with the second pass's translation, smoothed along the
row into knots that step 3 interpolates; no bias of its own along the row and in height (on the twin with perfect
positions), and fewer than ``min_fruit_pairs`` paired fruit is "too few fruit" and no correction.

A correction is applied only when it is believable: a pass with fewer than ``min_overlap_points``
overlap points or no window with ``min_window_points`` is left as it is ("too little overlap"), so is
a pass that shares only the ground with the first (fewer than ``min_structure_points`` overlap points
``structure_height_m`` above it: passes of different rows), and
so is a pass whose correction anywhere exceeds the bound: ``bound_sigmas`` × √2 × the GNSS's stated
1-σ accuracy (horizontal and vertical, from the track's GST sentences, or given), the spread of the
difference of two independent fixes. Either case is a warning and a QC entry, never a silent change.

No file is read or written here: the pipeline (:mod:`mtls.pipeline.georef`) passes clouds in and
writes the QC.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mtls.cloud import PointCloud
from mtls.enums import AlignMethod
from mtls.errors import ConfigError
from mtls.georef.spheres import SphereSettings, sphere_offsets
from mtls.params import check_choice, check_range

__all__ = ["AlignParams", "align_passes", "alignment_summary"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class AlignParams:
    """Settings of :func:`align_passes` (lengths in metres)."""

    #: what a pass is registered on: ``"icp"`` the surfaces both passes see (the steps above), ``"spheres"`` the fruit
    #: both see, one sphere through the two caps of each (:mod:`mtls.georef.spheres`; needs ``reflectance``)
    method: str = "icp"
    voxel_m: float = 0.02  #: thinning grid
    overlap_radius_m: float = 0.04  #: a point is in the overlap when the other pass has a point this near
    window_m: float = 1.0  #: windows along the row (half-overlapping)
    #: Tukey kernel widths of the registrations run one after another, coarse to fine (correspondences within 2×
    #: the width): the last lets only surfaces that lie on each other pull, not the two faces of a trunk or an apple
    kernels_m: tuple[float, ...] = (0.02, 0.007)
    max_iterations: int = 40  #: ICP iterations per registration
    min_overlap_points: int = 2000  #: thinned overlap points a pass needs to be aligned
    min_window_points: int = 200  #: thinned points of each pass a window needs to count
    #: overlap points more than ``structure_height_m`` above the overlap's ground a pass needs: passes of one row
    #: share trunks and canopy, passes of different rows at most the ground between them
    min_structure_points: int = 300
    structure_height_m: float = 0.25
    #: a window fixes a horizontal axis when its weakest horizontal direction holds this share of its surfaces'
    #: normal weight (and z likewise); an axis no window fixes is not corrected
    min_constraint_share: float = 0.02
    #: correct across the row too: off by default, as there the two passes see opposite faces of trunks, fruit and
    #: leaf clusters, which point-to-plane registration pulls together (on the twin with perfect positions it moves
    #: the second side 0.74 cm across the row, where no offset is)
    correct_across_row: bool = False
    #: ``"spheres"``: fruit seen from both passes a pass needs to be aligned, and the knots along the row (every
    #: ``spheres.knot_m``) kept where the pairs near them weigh at least ``min_knot_support``
    min_fruit_pairs: int = 20
    min_knot_support: float = 1.0
    spheres: SphereSettings = dataclasses.field(default_factory=SphereSettings)
    bound_sigmas: float = 3.0  #: the bound, in σ of the difference of two fixes
    sigma_h_m: float | None = None  #: the GNSS's horizontal 1-σ per axis (None: from the track's GST)
    sigma_v_m: float | None = None  #: and vertical
    default_sigma_h_m: float = 0.02  #: used when neither is known (RTK fixed: about 2 cm)
    default_sigma_v_m: float = 0.03

    def __post_init__(self) -> None:
        check_choice(self, "method", AlignMethod)
        check_range(self, "min_knot_support", low=0.0)
        check_range(self, "min_fruit_pairs", low=1, integer=True)
        for name in ("voxel_m", "overlap_radius_m", "window_m", "bound_sigmas", "default_sigma_h_m",
                     "default_sigma_v_m"):
            check_range(self, name, low=0.0, low_open=True)
        if not self.kernels_m or not all(isinstance(k, (int, float)) and k > 0 for k in self.kernels_m):
            raise ConfigError(f"The 'kernels_m' parameter of AlignParams must be a non-empty tuple of floats in the "
                              f"range (0.0, inf). Got {self.kernels_m!r} instead.", key="kernels_m")
        for name in ("sigma_h_m", "sigma_v_m"):
            check_range(self, name, low=0.0, low_open=True, optional=True)
        check_range(self, "structure_height_m", low=0.0)
        check_range(self, "min_constraint_share", low=0.0, high=1.0 / 3.0)
        for name in ("max_iterations", "min_overlap_points", "min_window_points", "min_structure_points"):
            check_range(self, name, low=1, integer=True)


def _o3d_cloud(xyz: np.ndarray) -> Any:
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.ascontiguousarray(xyz, np.float64))
    return pc


def _overlap(ref: np.ndarray, mov: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the points of each thinned pass that have a point of the other within ``radius_m``."""
    from scipy.spatial import cKDTree

    in_ref = np.isfinite(cKDTree(mov).query(ref, distance_upper_bound=radius_m)[0])
    in_mov = np.isfinite(cKDTree(ref).query(mov, distance_upper_bound=radius_m)[0])
    return in_ref, in_mov


def _residual(ref: Any, mov_xyz: np.ndarray, radius_m: float) -> float:
    """Median |point-to-plane distance| of ``mov_xyz`` to the thinned reference (with normals), m."""
    from scipy.spatial import cKDTree

    pts = np.asarray(ref.points)
    nrm = np.asarray(ref.normals)
    d, j = cKDTree(pts).query(mov_xyz, distance_upper_bound=radius_m)
    ok = np.isfinite(d)
    if not ok.any():
        return float("nan")
    return float(np.median(np.abs(np.einsum("ij,ij->i", nrm[j[ok]], mov_xyz[ok] - pts[j[ok]]))))


def _constrained(normals: np.ndarray, share: float) -> np.ndarray:
    """Which of x, y, z a window's surfaces fix: (3,) bool. Point-to-plane ICP moves freely along a direction no
    surface faces (ground alone: sideways); a horizontal axis counts when the weakest horizontal direction holds
    ``share`` of the normals' weight (Σ n nᵀ), the vertical when z does."""
    h = normals.T @ normals
    tr = float(np.trace(h)) or 1.0
    weakest_h = float(np.linalg.eigvalsh(h[:2, :2])[0])
    ok_h = weakest_h >= share * tr
    return np.array([ok_h, ok_h, h[2, 2] >= share * tr])


def _register_windows(ref: Any, mov: Any, s_ref: np.ndarray, s_mov: np.ndarray,
                      p: AlignParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(window centres along the row, (W, 3) translations of the moving pass's window centroids, (W, 3) whether
    each axis of each window is fixed by its surfaces)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    crit = reg.ICPConvergenceCriteria(max_iteration=p.max_iterations)
    mov_xyz = np.asarray(mov.points)
    lo, hi = max(s_ref.min(), s_mov.min()), min(s_ref.max(), s_mov.max())
    ref_normals = np.asarray(ref.normals)
    centres, shifts, fixed = [], [], []
    for c in np.arange(lo + p.window_m / 2, hi - p.window_m / 4 + 1e-9, p.window_m / 2):
        ia = np.flatnonzero(np.abs(s_ref - c) <= p.window_m / 2)
        ib = np.flatnonzero(np.abs(s_mov - c) <= p.window_m / 2)
        if ia.size < p.min_window_points or ib.size < p.min_window_points:
            continue
        a, b = ref.select_by_index(ia), mov.select_by_index(ib)
        t = np.eye(4)
        for k in p.kernels_m:
            est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=k))
            t = reg.registration_icp(b, a, 2 * k, t, est, crit).transformation
        centroid = mov_xyz[ib].mean(axis=0)
        centres.append(c)
        shifts.append(t[:3, :3] @ centroid + t[:3, 3] - centroid)
        fixed.append(_constrained(ref_normals[ia], p.min_constraint_share))
    return np.asarray(centres), np.asarray(shifts).reshape(-1, 3), np.asarray(fixed, bool).reshape(-1, 3)


def _row_axis(xy: np.ndarray) -> np.ndarray:
    """The row's direction (unit, horizontal): the principal axis of the overlap's x, y (x for fewer than 3)."""
    return np.linalg.eigh(np.cov(xy.T))[1][:, -1] if len(xy) > 2 else np.array([1.0, 0.0])


Windows = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Callable[[Callable[[np.ndarray], np.ndarray]], float]]


def _icp_windows(ref: Any, mov: Any, in_ref: np.ndarray, in_mov: np.ndarray, search: Any, origin: np.ndarray,
                 p: AlignParams, entry: dict[str, Any]) -> Windows | str:
    """The ``"icp"`` method: (window centres, registrations, fixed axes, row axis, residual of a correction), or
    why not."""
    a = ref.select_by_index(np.flatnonzero(in_ref))
    b = mov.select_by_index(np.flatnonzero(in_mov))
    a.estimate_normals(search)
    b.estimate_normals(search)
    axy = np.asarray(a.points)[:, :2]
    axis = _row_axis(axy)
    centres, shifts, fixed = _register_windows(a, b, axy @ axis, np.asarray(b.points)[:, :2] @ axis, p)
    _window_qc(entry, centres, shifts, fixed, axis)
    bx = np.asarray(b.points)

    def residual(shift_at: Callable[[np.ndarray], np.ndarray]) -> float:
        return _residual(a, bx + shift_at(bx + origin), p.overlap_radius_m)

    entry["residual_before_m"] = _residual(a, bx, p.overlap_radius_m)
    if centres.size == 0:
        return (f"too little overlap with pass 1: no {p.window_m:g} m window along the row with "
                f"{p.min_window_points} thinned points of both")
    return centres, shifts, fixed, axis, residual


def _window_qc(entry: dict[str, Any], centres: np.ndarray, shifts: np.ndarray, fixed: np.ndarray,
               axis: np.ndarray) -> None:
    entry["windows"] = [{"centre_m": float(c), "correction_m": [float(v) for v in s],
                         "fixed": [bool(f) for f in fx]} for c, s, fx in zip(centres, shifts, fixed)]
    entry["axes_corrected"] = ["xyz"[i] for i in range(3) if fixed[:, i].any()] if centres.size else []
    entry["row_axis"] = [float(v) for v in axis]


def _fruit_windows(ref: PointCloud, mov: PointCloud, origin: np.ndarray, overlap_xyz: np.ndarray, p: AlignParams,
                   entry: dict[str, Any]) -> Windows | str:
    """The ``"spheres"`` method (:func:`mtls.georef.spheres.sphere_offsets`): the knots along the row as windows,
    the residual the median length of the fruit pairs' offsets left by a correction (its applied components)."""
    if "reflectance" not in ref.columns or "reflectance" not in mov.columns:
        return "no reflectance column: the spheres method finds fruit by their reflectance"
    axis = _row_axis(overlap_xyz[:, :2])
    fo = sphere_offsets(ref.xyz - origin, ref["reflectance"], mov.xyz - origin, mov["reflectance"], axis,
                        p.spheres)
    used = int((fo.weight > 0).sum()) if fo is not None else 0
    entry["fruit_pairs_found"] = int(len(fo.s_m)) if fo is not None else 0
    entry["fruit_pairs"] = used
    if fo is None or used < p.min_fruit_pairs:
        return (f"too few fruit seen from both passes: {used} pairs of caps on one sphere, {p.min_fruit_pairs} "
                f"needed (passes of different rows, not overlapping, or no fruit?)")
    keep = fo.knot_support >= p.min_knot_support
    centres, shifts = fo.knots_m[keep], fo.knot_offset_m[keep]
    fixed = np.ones((len(centres), 3), bool)
    _window_qc(entry, centres, shifts, fixed, axis)
    for w, sup in zip(entry["windows"], fo.knot_support[keep]):
        w["support"] = float(sup)
    ok = fo.weight > 0
    pair_xyz = origin + fo.s_m[ok, None] * np.array([axis[0], axis[1], 0.0])
    pair_off = fo.offset_m[ok]
    across = np.array([-axis[1], axis[0], 0.0])
    keep_axes = np.eye(3) if p.correct_across_row else np.eye(3) - np.outer(across, across)

    def residual(shift_at: Callable[[np.ndarray], np.ndarray]) -> float:
        return float(np.median(np.linalg.norm((pair_off - shift_at(pair_xyz)) @ keep_axes, axis=1)))

    entry["residual_before_m"] = float(np.median(np.linalg.norm(pair_off @ keep_axes, axis=1)))
    return centres, shifts, fixed, axis, residual


def align_passes(clouds: Sequence[PointCloud], *, sigmas_m: Sequence[tuple[float, float] | None] | None = None,
                 params: AlignParams | None = None) -> tuple[list[PointCloud], dict[str, Any]]:
    """Register every pass after the first onto the first (see the module notes).

    Parameters
    ----------
    clouds
        The passes, georeferenced in one CRS (the first is the reference and is not moved).
    sigmas_m
        Per pass, the GNSS's stated 1-σ accuracy (horizontal per axis, vertical), m, or None where
        unknown; ``params.sigma_h_m`` / ``sigma_v_m`` override them.
    params
        :class:`AlignParams`.

    Returns
    -------
    (the passes, each corrected or as it was; the QC report)
        The report holds ``status`` (``"aligned"``, ``"partly aligned"``, ``"not aligned"`` or ``"one pass"``),
        the settings, and per pass after the first: ``applied``, ``reason`` (why not), ``overlap_points``,
        ``windows`` (centre along the row and correction, m), the mean and largest correction, the bound,
        and the median point-to-plane residual to the first pass before and after (m).
    """
    p = params or AlignParams()
    clouds = list(clouds)
    report: dict[str, Any] = {"params": dataclasses.asdict(p), "passes": []}
    if len(clouds) < 2:
        report["status"] = "one pass"
        log.warning("pass alignment: %d pass given, nothing to align onto", len(clouds))
        return clouds, report
    origin = clouds[0].xyz.mean(axis=0) if clouds[0].n_points else np.zeros(3)
    ref = _o3d_cloud(clouds[0].xyz - origin).voxel_down_sample(p.voxel_m)
    out = [clouds[0]]
    import open3d as o3d

    search = o3d.geometry.KDTreeSearchParamHybrid(radius=3 * p.voxel_m, max_nn=20)
    for k, cloud in enumerate(clouds[1:], start=2):
        entry: dict[str, Any] = {"pass": k, "applied": False, "reason": None}
        report["passes"].append(entry)
        sigma = (sigmas_m[k - 1] if sigmas_m is not None and len(sigmas_m) >= k else None)
        sh = p.sigma_h_m or (sigma[0] if sigma else None) or p.default_sigma_h_m
        sv = p.sigma_v_m or (sigma[1] if sigma else None) or p.default_sigma_v_m
        bound_h, bound_v = p.bound_sigmas * np.sqrt(2) * sh, p.bound_sigmas * np.sqrt(2) * sv
        entry["bound_m"] = {"horizontal": float(bound_h), "vertical": float(bound_v),
                            "sigma_source": "params" if p.sigma_h_m else ("gnss" if sigma else "default")}
        mov = _o3d_cloud(cloud.xyz - origin).voxel_down_sample(p.voxel_m)
        ref_xyz, mov_xyz = np.asarray(ref.points), np.asarray(mov.points)
        in_ref, in_mov = (_overlap(ref_xyz, mov_xyz, p.overlap_radius_m) if len(ref_xyz) and len(mov_xyz)
                          else (np.zeros(len(ref_xyz), bool), np.zeros(len(mov_xyz), bool)))
        entry["overlap_points"] = int(min(in_ref.sum(), in_mov.sum()))
        entry["overlap_share"] = float(in_mov.mean()) if in_mov.size else 0.0
        out.append(cloud)
        if entry["overlap_points"] < p.min_overlap_points:
            entry["reason"] = (f"too little overlap with pass 1: {entry['overlap_points']:,} thinned points within "
                               f"{p.overlap_radius_m * 100:g} cm, {p.min_overlap_points:,} needed (passes of "
                               f"different rows, or not overlapping?)")
            log.warning("pass %d: %s: left unaligned", k, entry["reason"])
            continue
        zb = mov_xyz[in_mov, 2]
        entry["structure_points"] = int((zb > np.percentile(zb, 2) + p.structure_height_m).sum())
        if entry["structure_points"] < p.min_structure_points:
            entry["reason"] = (f"the passes share only the ground: {entry['structure_points']:,} overlap points more "
                               f"than {p.structure_height_m:g} m above it, {p.min_structure_points:,} needed (passes "
                               f"of different rows?)")
            log.warning("pass %d: %s: left unaligned", k, entry["reason"])
            continue
        if p.method == AlignMethod.SPHERES.value:
            got = _fruit_windows(clouds[0], cloud, origin, ref_xyz[in_ref], p, entry)
        else:
            got = _icp_windows(ref, mov, in_ref, in_mov, search, origin, p, entry)
        if isinstance(got, str):
            entry["reason"] = got
            log.warning("pass %d: %s: left unaligned", k, entry["reason"])
            continue
        centres, shifts, fixed, axis, residual = got
        shifts = np.where(fixed, shifts, 0.0)  # an axis a window's surfaces do not fix: from the others, or 0
        if not p.correct_across_row:  # along the row and in height only
            across = np.array([-axis[1], axis[0]])
            shifts[:, :2] -= np.outer(shifts[:, :2] @ across, across)
        for w, applied in zip(entry["windows"], shifts):  # the registration's and the one to apply
            w["registered_m"], w["correction_m"] = w["correction_m"], [float(v) for v in applied]
        horiz, vert = np.linalg.norm(shifts[:, :2], axis=1), np.abs(shifts[:, 2])
        entry["correction_mean_m"] = [float(v) for v in shifts.mean(axis=0)]
        entry["correction_max_m"] = {"horizontal": float(horiz.max()), "vertical": float(vert.max())}
        if horiz.max() > bound_h or vert.max() > bound_v:
            entry["reason"] = (f"correction beyond the GNSS bound: {horiz.max() * 100:.1f} cm horizontally "
                               f"(bound {bound_h * 100:.1f} cm), {vert.max() * 100:.1f} cm vertically "
                               f"(bound {bound_v * 100:.1f} cm)")
            log.warning("pass %d: %s: left unaligned", k, entry["reason"])
            continue

        def shift_at(xyz: np.ndarray, centres: np.ndarray = centres, shifts: np.ndarray = shifts,
                     fixed: np.ndarray = fixed, axis: np.ndarray = axis) -> np.ndarray:
            s = (xyz[:, :2] - origin[:2]) @ axis
            return np.column_stack([np.interp(s, centres[fixed[:, i]], shifts[fixed[:, i], i]) if fixed[:, i].any()
                                    else np.zeros(len(s)) for i in range(3)])

        entry["residual_after_m"] = residual(shift_at)
        entry["applied"] = True
        out[-1] = cloud.with_xyz(cloud.xyz + shift_at(cloud.xyz))
        log.info("pass %d aligned onto pass 1 (%s): mean correction %s cm over %d windows, residual %.2f -> %.2f cm",
                 k, p.method,
                 np.round(shifts.mean(axis=0) * 100, 2).tolist(), centres.size, entry["residual_before_m"] * 100,
                 entry["residual_after_m"] * 100)
    applied = [e["applied"] for e in report["passes"]]
    report["status"] = "aligned" if all(applied) else ("partly aligned" if any(applied) else "not aligned")
    return out, report


def alignment_summary(report: dict[str, Any]) -> str:
    """The alignment QC as a few lines of text."""
    if report.get("status") == "one pass":
        return "pass alignment: one pass, nothing to align"
    lines = [f"pass alignment: {report['status']} (each pass onto pass 1)"]
    for e in report["passes"]:
        if e["applied"]:
            m = np.asarray(e["correction_mean_m"]) * 100
            lines.append(f"  pass {e['pass']}: corrected by {m[0]:+.2f} {m[1]:+.2f} {m[2]:+.2f} cm on average "
                         f"(largest {e['correction_max_m']['horizontal'] * 100:.1f} cm horizontally, "
                         f"{e['correction_max_m']['vertical'] * 100:.1f} cm vertically; {len(e['windows'])} windows), "
                         f"residual {e['residual_before_m'] * 100:.2f} -> {e['residual_after_m'] * 100:.2f} cm, "
                         f"overlap {e['overlap_points']:,} points"
                         + (f", {e['fruit_pairs']} fruit pairs" if "fruit_pairs" in e else ""))
        else:
            lines.append(f"  pass {e['pass']}: not corrected: {e['reason']}")
    return "\n".join(lines)
