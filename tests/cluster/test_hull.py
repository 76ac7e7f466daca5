"""The batched convex-hull volumes equal Qhull's on random, spherical-cap and degenerate sets."""

import numpy as np
import pytest

from mtls.cluster.features import convex_hull_volume
from mtls.cluster.hull import _volumes, convex_hull_volumes


def _sets(seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(400):
        m = int(rng.integers(1, 300))
        kind = i % 6
        if kind == 0:
            q = rng.normal(size=(m, 3))
        elif kind == 1:  # an apple's cap as the scanner sees it: noisy points on one side of a 4 cm sphere
            v = rng.normal(size=(m, 3))
            q = v / np.linalg.norm(v, axis=1)[:, None] * 0.04 + rng.normal(scale=0.003, size=(m, 3))
            q = q[q[:, 0] > 0] if (q[:, 0] > 0).sum() else q
        elif kind == 2:  # a lattice: duplicates and many coplanar points
            q = rng.integers(0, 3, size=(m, 3)).astype(float) * 0.01
        elif kind == 3:  # exactly flat
            q = rng.normal(size=(m, 3))
            q[:, 2] = 0.0
        elif kind == 4:  # nearly flat
            q = rng.normal(size=(m, 3)) * [1.0, 1.0, 1e-6]
        else:  # collinear or one repeated point
            q = np.outer(rng.normal(size=m), [1.0, 2.0, 3.0]) if m % 2 else np.ones((m, 3))
        out.append(q + [431000.0, 4612000.0, 250.0] if kind == 0 else q + 10.0)
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_equal_to_qhull(seed):
    sets = _sets(seed)
    starts = np.concatenate([[0], np.cumsum([len(q) for q in sets])]).astype(np.int64)
    # local coordinates, as cluster_features passes them
    pts = np.concatenate([q - q.min(axis=0) for q in sets])
    ref = np.array([convex_hull_volume(pts[starts[i]:starts[i + 1]]) for i in range(len(sets))])
    vol = convex_hull_volumes(pts, starts)
    np.testing.assert_allclose(vol, ref, rtol=1e-9, atol=1e-15)
    _, ok = _volumes(pts, starts)
    assert ok.mean() > 0.95  # the compiled hull answers nearly every set itself (Qhull is only the fallback)


def test_known_volumes():
    cube = np.array([[x, y, z] for x in (0, 2) for y in (0, 2) for z in (0, 2)], float)
    inner = np.random.default_rng(0).uniform(0.1, 1.9, size=(50, 3))
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    pts = np.concatenate([np.concatenate([cube, inner]), tet, tet[:3]])
    starts = np.array([0, 58, 62, 65])
    np.testing.assert_allclose(convex_hull_volumes(pts, starts), [8.0, 1 / 6, 0.0], rtol=1e-12)
    assert convex_hull_volumes(np.zeros((0, 3)), np.array([0])).size == 0
