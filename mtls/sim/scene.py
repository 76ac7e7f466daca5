"""The orchard scene of the digital twin: a tall-spindle apple row as triangles with labels.

A row of trees along the scene's +x axis (local frame: x along the row, y across it,
z up, ground at z = 0). Each tree is a central leader (trunk), short lateral
branches (cylinders), leaves (small oriented discs, ``leaf_area_density_m2_m3`` of
leaf area per m³ of canopy) and apples (spheres, diameters from a normal
distribution, a share of them in touching groups of 2 to 4). Optional neighbouring
rows add background. Every triangle carries its class (:data:`CLASS_CODES`) and object
id (apple id for apples, -1 elsewhere); apples keep their exact centre and radius so
the scanner computes smooth normals on them.

The classes are written in the LAS ``classification`` field of the twin's truth cloud:
2 ground, 5 leaf (high vegetation), 64 trunk/branch, 65 apple (64+ are user-definable
in LAS 1.4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mtls.sim.config import SceneConfig

__all__ = ["Scene", "build_scene", "CLASS_CODES", "CLASS_GROUND", "CLASS_LEAF", "CLASS_WOOD", "CLASS_APPLE"]

CLASS_GROUND, CLASS_LEAF, CLASS_WOOD, CLASS_APPLE = 2, 5, 64, 65
CLASS_CODES = {"ground": CLASS_GROUND, "leaf": CLASS_LEAF, "wood": CLASS_WOOD, "apple": CLASS_APPLE}


@dataclass
class Scene:
    """Triangles with labels, plus the apples' truth (local frame)."""

    vertices: np.ndarray  #: float32 (V, 3)
    triangles: np.ndarray  #: uint32 (T, 3)
    tri_class: np.ndarray  #: uint8 (T,)
    tri_object: np.ndarray  #: int32 (T,): apple id, or a leaf/branch object id (>= 0) for albedo
    apple_centre: np.ndarray  #: float64 (A, 3)
    apple_radius: np.ndarray  #: float64 (A,)
    apple_tree: np.ndarray  #: int32 (A,)
    apple_group: np.ndarray  #: int32 (A,): touching-group id (-1 alone)
    tree_x: np.ndarray  #: float64 (n_trees,): trunk positions along the row
    wood_axis: np.ndarray  #: float64 (W, 2, 3): cylinder end points, indexed by wood object id
    wood_radius: np.ndarray  #: float64 (W,)

    @property
    def n_apples(self) -> int:
        return int(self.apple_centre.shape[0])


def _icosphere(subdiv: int) -> tuple[np.ndarray, np.ndarray]:
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
                  [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(subdiv):
        verts = list(map(tuple, v))
        index = {p: i for i, p in enumerate(verts)}
        out = []

        def mid(a, b, verts=verts, index=index):
            m = (np.array(verts[a]) + np.array(verts[b])) / 2
            m = tuple(m / np.linalg.norm(m))
            if m not in index:
                index[m] = len(verts)
                verts.append(m)
            return index[m]

        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            out += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        v, f = np.array(verts), np.array(out)
    return v, f


_SPHERE = _icosphere(2)


def _cylinder(p0: np.ndarray, p1: np.ndarray, r: float, sides: int = 10) -> tuple[np.ndarray, np.ndarray]:
    axis = p1 - p0
    length = np.linalg.norm(axis)
    w = axis / length
    u = np.cross(w, [0, 0, 1.0]) if abs(w[2]) < 0.9 else np.cross(w, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v
    verts = np.concatenate([p0 + r * ring, p1 + r * ring, [p0, p1]])
    tris = []
    for k in range(sides):
        a, b = k, (k + 1) % sides
        tris += [[a, b, sides + a], [b, sides + b, sides + a], [2 * sides, b, a], [2 * sides + 1, sides + a, sides + b]]
    return verts, np.array(tris)


def _discs(centres: np.ndarray, normals: np.ndarray, radius: np.ndarray, sides: int = 6):
    """Flat polygons (fans) at each centre, facing ``normals``."""
    n = centres.shape[0]
    a = np.where(np.abs(normals[:, 2:3]) < 0.9, np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]]))
    u = np.cross(normals, a)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normals, u)
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = (np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * v[:, None, :])
    verts = np.concatenate([centres[:, None, :], centres[:, None, :] + radius[:, None, None] * ring], axis=1)
    base = (np.arange(n) * (sides + 1))[:, None, None]
    k = np.arange(sides)
    fan = np.stack([np.zeros(sides, int), 1 + k, 1 + (k + 1) % sides], axis=1)[None]
    return verts.reshape(-1, 3), (base + fan).reshape(-1, 3)


def _tree(rng: np.random.Generator, x0: float, cfg: SceneConfig, tree_index: int, apple_id0: int, wood_id0: int):
    """One tall-spindle tree: returns primitives and apple truth."""
    parts = []  # (verts, tris, class, object ids per tri)
    wood_axes, wood_r = [], []
    h = cfg.tree_height_m * rng.uniform(0.92, 1.05)
    lean = rng.normal(0, 0.02, 2)
    base = np.array([x0, 0.0, 0.0])
    top = np.array([x0 + lean[0], lean[1], h])
    v, t = _cylinder(base, top, cfg.trunk_radius_m)
    parts.append((v, t, CLASS_WOOD, np.full(len(t), wood_id0)))
    wood_axes.append((base, top))
    wood_r.append(cfg.trunk_radius_m)
    # lateral branches: shorter toward the top (the spindle's cone)
    n_br = cfg.branches_per_tree
    zs = np.sort(rng.uniform(cfg.canopy_bottom_m, h - 0.2, n_br))
    branch_tips = []
    for k, z in enumerate(zs):
        frac = (h - z) / (h - cfg.canopy_bottom_m)
        length = cfg.canopy_radius_m * (0.35 + 0.75 * frac) * rng.uniform(0.7, 1.1)
        ang = rng.uniform(0, 2 * np.pi)
        droop = rng.uniform(-0.25, 0.15)
        p0 = np.array([x0 + lean[0] * z / h, lean[1] * z / h, z])
        d = np.array([np.cos(ang), np.sin(ang) * cfg.canopy_depth_ratio, droop])
        p1 = p0 + length * d / np.linalg.norm(d)
        r = cfg.branch_radius_m * (0.6 + 0.6 * frac)
        v, tt = _cylinder(p0, p1, r, sides=8)
        parts.append((v, tt, CLASS_WOOD, np.full(len(tt), wood_id0 + 1 + k)))
        wood_axes.append((p0, p1))
        wood_r.append(r)
        branch_tips.append((p0, p1))
    # leaves: along branches and around the leader, inside the canopy envelope
    vol = np.pi * cfg.canopy_radius_m * cfg.canopy_radius_m * cfg.canopy_depth_ratio * (h - cfg.canopy_bottom_m) / 3
    leaf_area = np.pi * cfg.leaf_radius_m ** 2
    n_leaves = int(cfg.leaf_area_density_m2_m3 * vol / leaf_area)
    which = rng.integers(0, len(branch_tips), n_leaves)
    s = rng.uniform(0.1, 1.15, n_leaves)
    p0 = np.array([b[0] for b in branch_tips])[which]
    p1 = np.array([b[1] for b in branch_tips])[which]
    centres = p0 + s[:, None] * (p1 - p0) + rng.normal(0, cfg.leaf_spread_m, (n_leaves, 3))
    normals = rng.normal(size=(n_leaves, 3))
    normals[:, 2] += cfg.leaf_upward_bias
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    radius = cfg.leaf_radius_m * rng.uniform(0.8, 1.2, n_leaves)
    v, tt = _discs(centres, normals, radius)
    leaf_obj = 1_000_000 + tree_index * 100_000 + np.repeat(np.arange(n_leaves), 6)
    parts.append((v, tt, CLASS_LEAF, leaf_obj))
    # apples: hung near branches, inside the envelope; groups of 2-4 touching
    n_apples = max(0, int(round(rng.normal(cfg.apples_per_tree, cfg.apples_per_tree_sd))))
    centres_a: list[np.ndarray] = []
    radii: list[float] = []
    groups: list[int] = []
    group_id = 0
    tries = 0
    while len(centres_a) < n_apples and tries < n_apples * 200:
        tries += 1
        b = rng.integers(0, len(branch_tips))
        q0, q1 = branch_tips[b]
        # fruit hangs on the outer part of the scaffolds, where the canopy hides it from the other side
        c = q0 + rng.uniform(0.5, 1.05) * (q1 - q0) + np.array([0, 0, -rng.uniform(0.03, 0.08)])
        c += rng.normal(0, 0.05, 3)
        size = 1
        if rng.random() < cfg.cluster_share:
            size = int(rng.integers(2, 5))
        size = min(size, n_apples - len(centres_a))
        member_c: list[np.ndarray] = []
        member_r: list[float] = []
        ok = True
        for m in range(size):
            r = max(0.015, rng.normal(cfg.apple_diameter_m, cfg.apple_diameter_sd_m)) / 2
            if m == 0:
                cc = c
            else:  # touch a random earlier member
                j = int(rng.integers(0, m))
                d = rng.normal(size=3)
                d[2] *= 0.5
                d /= np.linalg.norm(d)
                cc = member_c[j] + d * (member_r[j] + r) * 1.001
            for q, rq in zip(member_c, member_r):  # within the group: touching, not overlapping
                if np.linalg.norm(cc - q) < (r + rq) * 0.999:
                    ok = False
                    break
            for q, rq in zip(centres_a, radii):  # other apples: keep a clearance
                if np.linalg.norm(cc - q) < r + rq + cfg.apple_gap_m:
                    ok = False
                    break
            if not ok or cc[2] - r < 0.3:
                ok = False
                break
            member_c.append(cc)
            member_r.append(r)
        if not ok:
            continue
        gid = group_id if size > 1 else -1
        group_id += size > 1
        centres_a += member_c
        radii += member_r
        groups += [gid] * size
    for k, (c, r) in enumerate(zip(centres_a, radii)):
        sv, st = _SPHERE
        parts.append((c + r * sv, st, CLASS_APPLE, np.full(len(st), apple_id0 + k)))
    return parts, np.array(centres_a).reshape(-1, 3), np.array(radii), np.array(groups, np.int32), wood_axes, wood_r


def build_scene(cfg: SceneConfig, seed: int) -> Scene:
    """Build the orchard row (and neighbouring rows) from a config and a seed."""
    rng = np.random.default_rng(seed)
    tree_x = (np.arange(cfg.n_trees) - (cfg.n_trees - 1) / 2) * cfg.tree_spacing_m
    parts = []
    ac, ar, at, ag = [], [], [], []
    wood_axes: list[tuple[np.ndarray, np.ndarray]] = []
    wood_r: list[float] = []
    apple_id = 0
    group_offset = 0
    for i, x in enumerate(tree_x):
        p, c, r, g, wa, wr = _tree(rng, float(x), cfg, i, apple_id, len(wood_axes))
        parts += p
        ac.append(c)
        ar.append(r)
        at.append(np.full(len(r), i, np.int32))
        ag.append(np.where(g >= 0, g + group_offset, -1))
        group_offset += int(g.max() + 1) if g.size and g.max() >= 0 else 0
        apple_id += len(r)
        wood_axes += wa
        wood_r += wr
    # neighbouring rows: trees without apples, for background (wood ids continue)
    for side in range(cfg.neighbour_rows):
        y = cfg.row_spacing_m * (1 if side % 2 == 0 else -1) * (1 + side // 2)
        for x in np.arange(-cfg.n_trees, cfg.n_trees + 1) * cfg.tree_spacing_m:
            sub = SceneConfig(**{**cfg.__dict__, "apples_per_tree": 0.0, "apples_per_tree_sd": 0.0})
            p, _, _, _, wa, wr = _tree(rng, float(x), sub, 50 + side * 20 + len(wood_axes) % 20, apple_id,
                                       len(wood_axes))
            for v, t, cls, obj in p:
                parts.append((v + [0, y, 0], t, cls, obj))
            wood_axes += [(a + [0, y, 0], b + [0, y, 0]) for a, b in wa]
            wood_r += wr
    half = cfg.n_trees * cfg.tree_spacing_m / 2 + cfg.ground_margin_m
    g = np.array([[-half, -cfg.ground_half_width_m, 0], [half, -cfg.ground_half_width_m, 0],
                  [half, cfg.ground_half_width_m, 0], [-half, cfg.ground_half_width_m, 0]])
    parts.append((g, np.array([[0, 1, 2], [0, 2, 3]]), CLASS_GROUND, np.array([-1, -1])))
    verts, tris, cls, obj = [], [], [], []
    off = 0
    for v, t, c, o in parts:
        verts.append(np.asarray(v, np.float64))
        tris.append(np.asarray(t) + off)
        cls.append(np.full(len(t), c, np.uint8))
        obj.append(np.asarray(o, np.int64))
        off += len(v)
    return Scene(
        np.concatenate(verts).astype(np.float32), np.concatenate(tris).astype(np.uint32), np.concatenate(cls),
        np.concatenate(obj).astype(np.int64), np.concatenate(ac), np.concatenate(ar), np.concatenate(at),
        np.concatenate(ag), tree_x, np.array([[a, b] for a, b in wood_axes]), np.array(wood_r),
    )
