import numpy as np
import pytest

from mtls.cluster.falsepos import false_positive_mask
from mtls.cluster.features import ClusterFeatures, alpha_shape_volume, cluster_features, convex_hull_volume
from mtls.cluster.split import gaussian_kernel, predict_k_projections, predict_k_tree, split_clusters
from mtls.params import DetectionParams

P = DetectionParams()


def sphere(n, r=0.04, centre=(0, 0, 0), seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return np.asarray(centre) + r * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_volume_of_a_cube_and_degenerate_sets():
    cube = np.array([[x, y, z] for x in (0, 0.1) for y in (0, 0.1) for z in (0, 0.1)], float)
    assert convex_hull_volume(cube) == pytest.approx(1e-3)
    assert convex_hull_volume(cube[:3]) == 0.0
    flat = np.c_[np.random.default_rng(1).random((20, 2)), np.zeros(20)]  # 20 points of the plane z = 0
    assert convex_hull_volume(flat) == 0.0
    full = np.random.default_rng(0).uniform(0, 1, (2000, 3))
    assert alpha_shape_volume(full, 0.0) == pytest.approx(convex_hull_volume(full), rel=1e-6)
    assert alpha_shape_volume(full, 1.0) <= convex_hull_volume(full)


def test_psi_sphere_plane_line():
    rng = np.random.default_rng(2)
    pts = np.concatenate([sphere(2000), np.c_[rng.random((500, 2)), np.zeros(500)] + 5,  # a plane
                          np.c_[rng.random(500), np.zeros((500, 2))] + 10])  # a line
    labels = np.repeat([0, 1, 2], [2000, 500, 500])
    for basis in ("singular_values", "eigenvalues"):
        f = cluster_features(pts, np.full(len(pts), 70.0), labels, psi_basis=basis)
        assert f.psi[0] == pytest.approx(1.0, abs=0.02)
        assert f.psi[1] < 1e-6 and f.psi[2] < 1e-6
    f = cluster_features(pts, np.full(len(pts), 70.0), labels)
    assert f.n_points.tolist() == [2000, 500, 500]
    assert f.volume_m3[0] == pytest.approx(4 / 3 * np.pi * 0.04**3, rel=0.03)
    np.testing.assert_allclose(f.centroid[0], 0, atol=3e-3)


def test_psi_bases_differ_as_documented():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(3000, 3)) * [0.04, 0.02, 0.01]
    sv = cluster_features(pts, np.ones(3000), np.zeros(3000, int)).psi[0]
    ev = cluster_features(pts, np.ones(3000), np.zeros(3000, int), psi_basis="eigenvalues").psi[0]
    # singular values 4:2:1 -> 27*8/343 ; eigenvalues 16:4:1 -> 27*64/9261
    assert sv == pytest.approx(27 * 8 / 343, rel=0.05) and ev == pytest.approx(27 * 64 / 9261, rel=0.1)


def feats(v, p, r, psi):
    n = len(v)
    return ClusterFeatures(np.arange(n), np.asarray(p), np.zeros((n, 3)), np.zeros((n, 3)), np.asarray(v, float),
                           np.asarray(r, float), np.asarray(psi, float))


def test_decision_tree_cases():
    f = feats(
        v=[1e-4, 2e-4, 2e-4, 1.3e-3, 2e-4, 1.7e-3, 1.3e-3, 2e-4],
        p=[300, 300, 500, 300, 500, 300, 90, 80],
        r=[70, 70, 70, 70, 70, 70, 70, 70],
        psi=[0.5, 0.5, 0.5, 0.5, 0.7, 0.5, 0.7, 0.5],
    )
    #  0: V <= V_k1 -> 1 ; 1: multi, neither -> 2 ; 2: P>400 & Ψ<0.6 -> 3 ; 3: V>V_k2 -> 3 ;
    #  4: P>400 but Ψ>=0.6 -> 2 ; 5: V>V_k3 -> 4 ; 6: V > V_k2, Ψ 0.7 < 0.8 -> 3 ; 7: P <= 85 -> 1
    assert predict_k_tree(f, P).tolist() == [1, 2, 3, 3, 2, 4, 3, 1]
    low_r = feats([2e-4], [300], [60], [0.5])
    assert predict_k_tree(low_r, P).tolist() == [1]


def test_false_positive_filter():
    f = feats(v=[5e-4, 5e-4, 5e-4, 2e-3], p=[50] * 4, r=[70, 60, 70, 70], psi=[0.7, 0.7, 0.3, 0.7])
    assert false_positive_mask(f, P).tolist() == [False, True, True, True]


def test_gaussian_kernel_like_fspecial():
    k = gaussian_kernel(20, 3.5)
    assert k.shape == (20, 20) and k.sum() == pytest.approx(1.0)
    assert np.allclose(k, k[::-1, ::-1]) and k[9, 9] == k[10, 10] == k.max()


def test_projections_count_two_touching_apples():
    # densely sampled (the paper's scans are sparser; M1 over-splits them, Table 2: FDR_ID 26 %)
    pts = np.concatenate([sphere(6000, centre=(0, 0, 0), seed=1), sphere(6000, centre=(0.085, 0, 0), seed=2)])
    pts = pts[pts[:, 1] < 0.01]  # the half facing the scanner
    labels = np.zeros(len(pts), int)
    f = cluster_features(pts, np.full(len(pts), 70.0), labels)
    assert predict_k_projections(pts, np.full(len(pts), 70.0), labels, f, P).tolist() == [2]
    one = sphere(6000, seed=3)
    one = one[one[:, 1] < 0.01]
    f1 = cluster_features(one, np.full(len(one), 70.0), np.zeros(len(one), int))
    assert predict_k_projections(one, np.full(len(one), 70.0), np.zeros(len(one), int), f1, P).tolist() == [1]


def test_split_is_seeded_and_keeps_ids():
    pts = np.concatenate([sphere(300, centre=(0, 0, 0)), sphere(300, centre=(0.2, 0, 0)),
                          sphere(100, centre=(5, 0, 0))])
    labels = np.repeat([0, 0, 1], [300, 300, 100])
    out = split_clusters(pts, labels, np.array([0, 1]), np.array([2, 1]), seed=0)
    assert set(out[:600]) == {0, 2} and set(out[600:]) == {1}
    assert out[0] == 0 and len(set(out[:300])) == 1
    assert np.array_equal(out, split_clusters(pts, labels, np.array([0, 1]), np.array([2, 1]), seed=0))


def test_sparse_convolve_equals_scipy_bit_for_bit():
    """M1's smoothing from the nonzero pixels: SciPy's ndimage.convolve (constant mode) to the last bit, for the
    Table A1 kernel, kernels with weights below DBL_EPSILON (which SciPy leaves out), even and odd sizes, and
    nonzero pixels at the image's edge."""
    from scipy import ndimage

    from mtls.cluster.split import gaussian_kernel, sparse_convolve

    rng = np.random.default_rng(5)
    for trial in range(400):
        size = int(rng.choice([20, 4, 5, 7]))
        k = gaussian_kernel(size, 3.5 if trial % 2 else float(rng.uniform(0.8, 6.0)))
        shape = (int(rng.integers(size, 80)), int(rng.integers(size, 80)))
        img = np.zeros(shape)
        m = rng.random(shape) < rng.uniform(0.01, 0.4)
        img[m] = rng.uniform(0, 100, m.sum())
        assert np.array_equal(sparse_convolve(img, k), ndimage.convolve(img, k, mode="constant", cval=0.0)), trial
    assert (gaussian_kernel(20, 1.0) <= np.finfo(float).eps).any()  # the case SciPy's footprint leaves out is tested


def test_m1_maxima_count_equals_the_numpy_scipy_definition():
    """The compiled count of regional maxima per projection against the NumPy/SciPy reference, on apples, pairs
    and triples of apples, leaf-like blobs and degenerate clusters (a line, a single pixel)."""
    from mtls.cluster.split import _count_maxima, _count_maxima_reference

    rng = np.random.default_rng(9)
    p = DetectionParams()
    kernels = [gaussian_kernel(p.m1_kernel_px, p.m1_sigma_px), gaussian_kernel(20, 1.2), gaussian_kernel(7, 2.0)]
    counts = set()
    for trial in range(300):
        n_apples = int(rng.integers(1, 4))
        centres = rng.normal(scale=0.05, size=(n_apples, 3))
        pts = np.concatenate([c + rng.normal(scale=0.02, size=(int(rng.integers(20, 200)), 3)) for c in centres])
        if trial % 25 == 0:
            pts = np.column_stack([np.linspace(0, 0.1, 30), np.zeros(30), np.zeros(30)])
        if trial % 50 == 1:
            pts = np.zeros((5, 3))
        r = rng.uniform(40, 100, len(pts))
        k = kernels[trial % 3]
        params = p if trial % 3 == 0 else DetectionParams(m1_kernel_px=k.shape[0])
        for u, v in ((pts[:, 0], pts[:, 2]), (pts[:, 1], pts[:, 2]), (pts[:, 0], pts[:, 1])):
            a = _count_maxima(u, v, r, params, k)
            assert a == _count_maxima_reference(u, v, r, params, k), trial
            counts.add(a)
    assert {1, 2, 3} <= counts  # single and multiple maxima both exercised
