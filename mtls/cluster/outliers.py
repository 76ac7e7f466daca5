"""Sparse (statistical) outlier removal, exactly as Gené-Mola et al. (2019) define it.

For each point, d̄ is the mean distance to its ``k`` nearest neighbours (the point
itself excluded, as PCL's StatisticalOutlierRemoval and MATLAB's ``pcdenoise``
do; computed exactly by :func:`mtls.cluster.knn.mean_knn_distance`). With μ and σ the mean and standard
deviation of d̄ over the whole cloud (σ with n - 1 in the denominator, as both tools), a point is an outlier when
d̄ > μ + α·σ. α = 0 is allowed (Table A1 uses it; Open3D refuses it).

References
----------
Rusu, R. B., Marton, Z. C., Blodow, N., Dolha, M., Beetz, M. (2008). Towards 3D point
cloud based object maps for household environments. Robotics and Autonomous Systems 56.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from mtls.cluster.knn import mean_knn_distance
from mtls.cluster.tiles import TilePlan, tiled_mean_knn_distance

__all__ = ["mean_knn_distance", "sparse_outlier_mask"]


def sparse_outlier_mask(xyz: npt.ArrayLike, *, k: int, alpha: float, tiles: TilePlan | None = None) -> np.ndarray:
    """Inlier mask of the sparse outlier removal: True where d̄ <= μ + α·σ.

    Parameters
    ----------
    xyz
        Points, shape (N, 3).
    k
        Neighbours per point (``sor_k``).
    alpha
        Tuning parameter α (``sor_alpha``); any real value, 0 allowed.
    tiles
        Compute d̄ tile by tile (:func:`mtls.cluster.tiles.tiled_mean_knn_distance`): the same bits;
        μ and σ are then taken over every point, in the cloud's order.

    Returns
    -------
    numpy.ndarray
        bool (N,), True for inliers.
    """
    d = mean_knn_distance(xyz, k) if tiles is None else tiled_mean_knn_distance(xyz, k, tiles)
    if d.size < 2:
        return np.ones(d.size, bool)
    mu = d.mean()
    sigma = d.std(ddof=1)
    return d <= mu + alpha * sigma
