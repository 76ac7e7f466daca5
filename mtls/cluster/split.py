"""Splitting clusters that hold several apples (Gené-Mola et al. 2019, Section 2.3.2).

First the number of apples K of each cluster is predicted, then the cluster is
split by K-means with that K:

- **M1** (:func:`predict_k_projections`): the cluster's reflectance is projected on
  four planes (front x-z, side y-z, top x-y, and the plane of its first two principal
  axes) at 4 mm per pixel, each pixel holding the mean reflectance of its points; the
  image is convolved with a 20 × 20 Gaussian (σ = 3.5 px, MATLAB's
  ``fspecial('gaussian', 20, 3.5)``) and its regional maxima counted; K is the
  maximum over the four planes.
- **M2** (:func:`predict_k_tree`): the decision tree of Fig. 5 on V, P, R̄ and Ψ.
  Step 3 gives K = 4 to a multiple cluster with V > V_k3, as the public code
  (``Split_predict.m``) does.
- **M3** (:func:`predict_k_combined`): step 1 of M2 decides single or multiple, M1
  gives K for the multiple ones.

K-means (:func:`split_clusters`) is :func:`mtls.cluster.kmeans.kmeans_runs` (k-means++ seeding,
Lloyd iterations, best of ``n_init``) seeded with ``seed + cluster id``; the first sub-cluster keeps the
cluster's id and the others take the next free ids, in cluster order (as ``CC_split.m``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit, prange

from mtls.cluster.features import ClusterFeatures, group_slices
from mtls.cluster.kmeans import kmeans_runs
from mtls.enums import SplitMethod  # defined with the other string options; re-exported here
from mtls.params import DetectionParams

__all__ = ["SplitMethod", "predict_k_tree", "predict_k_projections", "predict_k_combined", "split_clusters",
           "is_multiple", "gaussian_kernel", "sparse_convolve"]


def is_multiple(f: ClusterFeatures, params: DetectionParams) -> np.ndarray:
    """Step 1 of the tree: V > V_k1 and P > P_k1 and R̄ > R̄_k1 and Ψ < Ψ_k1."""
    return ((f.volume_m3 > params.v_k1_m3) & (f.n_points > params.p_k1)
            & (f.mean_reflectance_pct > params.r_k1_pct) & (f.psi < params.psi_k1))


def predict_k_tree(f: ClusterFeatures, params: DetectionParams) -> np.ndarray:
    """K per cluster from the decision tree (M2), int64 (C,).

    The paper's text (Section 2.3.2.2): step 1 gives K = 2; step 2 gives K = 3 when
    (P > P_k2 and Ψ < Ψ_k2) or V > V_k2; step 3 gives K = 4 when both earlier conditions hold
    and V > V_k3. The public ``Split_predict.m`` threshold branch (``Split_technique == 3``)
    cannot run as written: it adds to ``CCwmtoa_K`` only where ``CCwmtoa_K > 0``, and K starts
    at zeros with no step 1 to set it, so every K stays 0. Its comments describe the same
    cumulative rule as the text (+1 for three apples, +1 more for V > 0.0016), which this follows.
    """
    multi = is_multiple(f, params)
    more_than_two = ((f.n_points > params.p_k2) & (f.psi < params.psi_k2)) | (f.volume_m3 > params.v_k2_m3)
    k = np.ones(len(f), np.int64)
    k[multi] = 2
    k[multi & more_than_two] = 3
    k[multi & more_than_two & (f.volume_m3 > params.v_k3_m3)] = 4
    return k


def gaussian_kernel(size: int, sigma: float) -> np.ndarray:
    """MATLAB ``fspecial('gaussian', size, sigma)``: centred on the array (between pixels for even sizes)."""
    half = (size - 1) / 2.0
    ax = np.arange(size) - half
    g = np.exp(-(ax[:, None] ** 2 + ax[None, :] ** 2) / (2.0 * sigma**2))
    return g / g.sum()


@njit(cache=True)
def sparse_convolve(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``scipy.ndimage.convolve(img, kernel, mode="constant", cval=0)``, bit for bit, from the nonzero pixels.

    A projection image is mostly empty: each nonzero pixel adds its value times the kernel around
    it. The terms of every output pixel are added in SciPy's order (the flipped kernel's elements
    in C order, those with a weight of at most DBL_EPSILON left out, as ``NI_Correlate`` does), and
    the empty pixels' terms, +0.0, change no sum, so the result equals SciPy's exactly (tested).
    """
    s0, s1 = kernel.shape
    c0 = s0 // 2 - (1 if s0 % 2 == 0 else 0)  # convolve's origin shift for even sizes
    c1 = s1 // 2 - (1 if s1 % 2 == 0 else 0)
    n0, n1 = img.shape
    m = 0
    for a in range(n0):
        for b in range(n1):
            if img[a, b] != 0.0:
                m += 1
    nz0 = np.empty(m, np.int64)
    nz1 = np.empty(m, np.int64)
    val = np.empty(m)
    t = 0
    for a in range(n0):
        for b in range(n1):
            if img[a, b] != 0.0:
                nz0[t] = a
                nz1[t] = b
                val[t] = img[a, b]
                t += 1
    out = np.zeros((n0, n1))
    inside = m > 0 and nz0.min() >= s0 and nz0.max() < n0 - s0 and nz1.min() >= s1 and nz1.max() < n1 - s1
    if inside:  # every term lands in the image: flat indices, no bounds checks (the same sums in the same order)
        flat = out.ravel()
        base = nz0 * n1 + nz1
        for j0 in range(s0):
            for j1 in range(s1):
                w = kernel[s0 - 1 - j0, s1 - 1 - j1]
                if abs(w) <= 2.220446049250313e-16:
                    continue
                off = (c0 - j0) * n1 + (c1 - j1)
                for t in range(m):
                    flat[base[t] + off] += w * val[t]
        return out
    for j0 in range(s0):
        for j1 in range(s1):
            w = kernel[s0 - 1 - j0, s1 - 1 - j1]
            if abs(w) <= 2.220446049250313e-16:
                continue
            for t in range(m):
                o0 = nz0[t] - j0 + c0
                o1 = nz1[t] - j1 + c1
                if 0 <= o0 < n0 and 0 <= o1 < n1:
                    out[o0, o1] += w * val[t]
    return out


@njit(cache=True)
def _count_maxima_kernel(u: np.ndarray, v: np.ndarray, r: np.ndarray, pix: float, margin: int,
                         kernel: np.ndarray) -> int:
    """Regional maxima of one projection, as :func:`_count_maxima_reference` computes them, in one compiled pass."""
    n = u.size
    umin = u.min()
    vmin = v.min()
    iu = np.empty(n, np.int64)
    iv = np.empty(n, np.int64)
    for t in range(n):
        iu[t] = np.int64(np.floor((u[t] - umin) / pix)) + margin
        iv[t] = np.int64(np.floor((v[t] - vmin) / pix)) + margin
    n0 = iu.max() + margin + 1
    n1 = iv.max() + margin + 1
    total = np.zeros((n0, n1))
    count = np.zeros((n0, n1), np.int64)
    for t in range(n):  # np.bincount's order: the points in turn
        total[iu[t], iv[t]] += r[t]
        count[iu[t], iv[t]] += 1
    img = np.zeros((n0, n1))
    for a in range(n0):
        for b in range(n1):
            if count[a, b] > 0:
                img[a, b] = total[a, b] / count[a, b]
    smooth = sparse_convolve(img, kernel)
    top = smooth.max()
    if top <= 0:
        return 1
    tol = 1e-7 * top
    floor_value = 1e-3 * top
    peak = np.zeros((n0, n1), np.bool_)
    for a in range(n0):
        for b in range(n1):
            if not smooth[a, b] > floor_value:
                continue
            m = 0.0  # maximum_filter(size=3, mode="constant", cval=0.0)
            for da in range(-1, 2):
                for db in range(-1, 2):
                    x, y = a + da, b + db
                    if 0 <= x < n0 and 0 <= y < n1 and smooth[x, y] > m:
                        m = smooth[x, y]
            peak[a, b] = smooth[a, b] >= m - tol
    # connected components of the peaks, 8-connected (ndimage.label with a 3 x 3 structure)
    seen = np.zeros((n0, n1), np.bool_)
    stack = np.empty(n0 * n1 * 2, np.int64)
    k = 0
    for a in range(n0):
        for b in range(n1):
            if peak[a, b] and not seen[a, b]:
                k += 1
                seen[a, b] = True
                stack[0] = a
                stack[1] = b
                top_i = 2
                while top_i:
                    y = stack[top_i - 1]
                    x = stack[top_i - 2]
                    top_i -= 2
                    for da in range(-1, 2):
                        for db in range(-1, 2):
                            xx, yy = x + da, y + db
                            if 0 <= xx < n0 and 0 <= yy < n1 and peak[xx, yy] and not seen[xx, yy]:
                                seen[xx, yy] = True
                                stack[top_i] = xx
                                stack[top_i + 1] = yy
                                top_i += 2
    return max(k, 1)


def _count_maxima(u: np.ndarray, v: np.ndarray, r: np.ndarray, params: DetectionParams, kernel: np.ndarray) -> int:
    """Regional maxima of the Gaussian-smoothed mean-reflectance image of one projection (at least 1)."""
    return int(_count_maxima_kernel(np.ascontiguousarray(u, dtype=np.float64),
                                    np.ascontiguousarray(v, dtype=np.float64),
                                    np.ascontiguousarray(r, dtype=np.float64), float(params.m1_pixel_m),
                                    int(params.m1_kernel_px), kernel))


def _count_maxima_reference(u: np.ndarray, v: np.ndarray, r: np.ndarray, params: DetectionParams,
                            kernel: np.ndarray) -> int:
    """M1's maxima count with NumPy and SciPy (the definition :func:`_count_maxima` is tested against)."""
    from scipy import ndimage

    pix = params.m1_pixel_m
    margin = params.m1_kernel_px
    iu = np.floor((u - u.min()) / pix).astype(np.int64) + margin
    iv = np.floor((v - v.min()) / pix).astype(np.int64) + margin
    shape = (int(iu.max()) + margin + 1, int(iv.max()) + margin + 1)
    flat = iu * shape[1] + iv
    total = np.bincount(flat, weights=r, minlength=shape[0] * shape[1])
    count = np.bincount(flat, minlength=shape[0] * shape[1])
    img = np.where(count > 0, total / np.maximum(count, 1), 0.0).reshape(shape)
    smooth = ndimage.convolve(img, kernel, mode="constant", cval=0.0)
    top = smooth.max()
    if top <= 0:
        return 1
    # regional maxima; a tolerance keeps the rounding noise of a flat top from making several
    tol = 1e-7 * top
    peaks = (smooth >= ndimage.maximum_filter(smooth, size=3, mode="constant", cval=0.0) - tol) & (smooth > 1e-3 * top)
    _, n = ndimage.label(peaks, structure=np.ones((3, 3)))
    return max(int(n), 1)


def predict_k_projections(
    xyz: npt.ArrayLike, reflectance_pct: npt.ArrayLike, labels: npt.ArrayLike, f: ClusterFeatures,
    params: DetectionParams, *, only: np.ndarray | None = None, memo: dict | None = None,
    point_ids: np.ndarray | None = None,
) -> np.ndarray:
    """K per cluster from Gaussian-smoothed projections (M1), int64 (C,).

    ``only`` (bool (C,)) restricts the work to some clusters; the others get K = 1. With ``memo`` (a
    dict kept by the caller) and ``point_ids`` (an id per point, e.g. its index in the input cloud),
    a cluster made of the same points as one seen before takes that cluster's K: K depends on the
    points and the M1 parameters only, and the points come in their canonical order
    (:mod:`mtls.cluster.order`), so the answer is the one computed again (a sweep's saving).
    """
    p = np.asarray(xyz, dtype=np.float64)
    r = np.asarray(reflectance_pct, dtype=np.float64)
    order, ids, starts = group_slices(np.asarray(labels, np.int64))
    pos = {int(c): i for i, c in enumerate(ids)}
    kernel = gaussian_kernel(params.m1_kernel_px, params.m1_sigma_px)
    k = np.ones(len(f), np.int64)
    rows, keys, us, vs, rs = [], [], [], [], []
    for row, cid in enumerate(f.ids):
        if only is not None and not only[row]:
            continue
        i = pos[int(cid)]
        idx = order[starts[i]:starts[i + 1]]
        if idx.size < 3:
            continue
        key = None
        if memo is not None and point_ids is not None:
            key = (params.m1_pixel_m, params.m1_kernel_px, params.m1_sigma_px, np.sort(point_ids[idx]).tobytes())
            if key in memo:
                k[row] = memo[key]
                continue
        q = p[idx] - p[idx].mean(axis=0)
        _, _, vt = np.linalg.svd(q, full_matrices=False)
        pc = q @ vt[:2].T
        rows.append(row)
        keys.append(key)
        us += [q[:, 0], q[:, 1], q[:, 0], pc[:, 0]]  # front x-z, side y-z, top x-y, the principal plane
        vs += [q[:, 2], q[:, 2], q[:, 1], pc[:, 1]]
        rs += [r[idx]] * 4
    if rows:  # every projection of every cluster in one parallel pass; K is the most maxima over the four
        bounds = np.zeros(len(us) + 1, np.int64)
        np.cumsum([u.size for u in us], out=bounds[1:])
        n = _count_maxima_batch(np.concatenate(us), np.concatenate(vs), np.concatenate(rs), bounds,
                                float(params.m1_pixel_m), int(params.m1_kernel_px), kernel)
        best = n.reshape(-1, 4).max(axis=1)
        for row, key, kk in zip(rows, keys, best):
            k[row] = kk
            if memo is not None and key is not None:
                memo[key] = int(kk)
    return k


@njit(cache=True, parallel=True)
def _count_maxima_batch(u: np.ndarray, v: np.ndarray, r: np.ndarray, bounds: np.ndarray, pix: float, margin: int,
                        kernel: np.ndarray) -> np.ndarray:
    out = np.empty(bounds.size - 1, np.int64)
    for j in prange(bounds.size - 1):
        a, b = bounds[j], bounds[j + 1]
        out[j] = _count_maxima_kernel(u[a:b], v[a:b], r[a:b], pix, margin, kernel)
    return out


def predict_k_combined(xyz: npt.ArrayLike, reflectance_pct: npt.ArrayLike, labels: npt.ArrayLike, f: ClusterFeatures,
                       params: DetectionParams, *,
                       memo: dict | None = None, point_ids: np.ndarray | None = None) -> np.ndarray:
    """K per cluster from M3: step 1 of the tree, then M1 for the multiple clusters (``memo``: as M1)."""
    multi = is_multiple(f, params)
    return predict_k_projections(xyz, reflectance_pct, labels, f, params, only=multi, memo=memo, point_ids=point_ids)


@njit(cache=True, parallel=True)
def _split_all(p: np.ndarray, order: np.ndarray, starts: np.ndarray, groups: np.ndarray, ks: np.ndarray,
               cids: np.ndarray, first_new_ids: np.ndarray, uniforms: np.ndarray, max_iter: int,
               out: np.ndarray) -> None:
    """K-means on each job (a group of points and its K), in parallel; writes the new labels into ``out``."""
    for j in prange(groups.shape[0]):
        a = starts[groups[j]]
        b = starts[groups[j] + 1]
        n = b - a
        kk = ks[j]
        q = np.empty((n, 3))
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for t in range(n):
            i = order[a + t]
            q[t, 0] = p[i, 0]
            q[t, 1] = p[i, 1]
            q[t, 2] = p[i, 2]
            s0 += p[i, 0]
            s1 += p[i, 1]
            s2 += p[i, 2]
        m0 = s0 / n  # a sequential sum, as NumPy's mean over axis 0 of an (n, 3) array
        m1 = s1 / n
        m2 = s2 / n
        for t in range(n):
            q[t, 0] -= m0
            q[t, 1] -= m1
            q[t, 2] -= m2
        if n <= kk:
            sub = np.arange(n)
        else:
            sub = kmeans_runs(q, kk, np.ascontiguousarray(uniforms[j, :, :kk]), max_iter)
        # renumber sub-clusters by their first point so the result does not depend on K-means' own order
        rank = np.full(kk, -1, np.int64)
        next_rank = 0
        for t in range(n):
            if rank[sub[t]] < 0:
                rank[sub[t]] = next_rank
                next_rank += 1
        for t in range(n):
            r = rank[sub[t]]
            out[order[a + t]] = cids[j] if r == 0 else first_new_ids[j] + r - 1


def split_clusters(xyz: npt.ArrayLike, labels: npt.ArrayLike, ids: np.ndarray, k: np.ndarray, *, seed: int,
                   n_init: int = 10, max_iter: int = 100, memo: dict | None = None,
                   point_ids: np.ndarray | None = None) -> np.ndarray:
    """Split each cluster ``ids[i]`` into ``k[i]`` sub-clusters with seeded K-means.

    Returns new per-point labels (a copy); clusters with K = 1 are unchanged. The clusters are
    split in parallel; each draws its random numbers from ``numpy.random.default_rng(seed + id)``,
    so the result does not depend on the order or the thread count. With ``memo`` and ``point_ids``
    (as :func:`predict_k_projections`), a cluster of the same points, id and K as one split before
    takes that split's sub-clusters (K-means' answer depends on nothing else).
    """
    p = np.ascontiguousarray(xyz, dtype=np.float64).reshape(-1, 3)
    out = np.array(labels, dtype=np.int64, copy=True)
    order, gids, starts = group_slices(out)
    pos = {int(c): i for i, c in enumerate(gids)}
    next_id = int(out.max()) + 1 if out.size and out.max() >= 0 else 0
    jobs = []
    for cid, kk in zip(ids, k):
        if kk <= 1 or int(cid) not in pos:
            continue
        i = pos[int(cid)]
        kk = int(min(kk, starts[i + 1] - starts[i]))
        if kk > 1:
            jobs.append((i, kk, int(cid)))
    if not jobs:
        return out
    groups = np.array([j[0] for j in jobs], np.int64)
    ks = np.array([j[1] for j in jobs], np.int64)
    cids = np.array([j[2] for j in jobs], np.int64)
    first_new = next_id + np.concatenate([[0], np.cumsum(ks - 1)[:-1]]).astype(np.int64)  # in cluster order
    keys: list = [None] * len(jobs)
    todo = np.ones(len(jobs), bool)
    if memo is not None and point_ids is not None:
        for j, (i, kk, cid) in enumerate(jobs):
            idx = order[starts[i]:starts[i + 1]]
            keys[j] = ("kmeans", seed + cid, kk, n_init, max_iter, point_ids[idx].tobytes())
            rank = memo.get(keys[j])
            if rank is not None:  # the sub-cluster rank of each point, in the cluster's order
                out[idx] = np.where(rank == 0, cid, first_new[j] + rank - 1)
                todo[j] = False
    if todo.any():
        sel = np.flatnonzero(todo)
        uniforms = np.zeros((sel.size, n_init, int(ks[sel].max())))
        for t, j in enumerate(sel.tolist()):
            kk, cid = jobs[j][1], jobs[j][2]
            uniforms[t, :, :kk] = np.random.default_rng(seed + cid).random((n_init, kk))
        _split_all(p, order, starts, groups[sel], ks[sel], cids[sel], first_new[sel], uniforms, int(max_iter), out)
        if memo is not None and point_ids is not None:
            for j in sel.tolist():
                idx = order[starts[jobs[j][0]]:starts[jobs[j][0] + 1]]
                lab = out[idx]
                memo[keys[j]] = np.where(lab == jobs[j][2], 0, lab - first_new[j] + 1)
    return out
