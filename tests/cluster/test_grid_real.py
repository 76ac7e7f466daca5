"""The grid searches on real scans: a VLP-16 recording (rings, the sensor's own density falloff) and an
airborne LAS tile, against kd-tree and scikit-learn answers."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

import mtls.io as mio
from mtls.cluster.dbscan import dbscan
from mtls.cluster.knn import mean_knn_distance
from mtls.io.velodyne import read_velodyne


@pytest.fixture(scope="module")
def clouds(realdata):
    grap = read_velodyne(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap").cloud
    frame = grap[grap["frame"] == 3].xyz
    orchard_bright = grap[(grap["frame"] <= 4) & (grap["reflectance"] >= 30)].xyz
    autzen = mio.read(realdata / "laspy" / "autzen_trim.laz").xyz
    return {"vlp16_frame": frame, "vlp16_bright": orchard_bright, "autzen": autzen}


@pytest.mark.parametrize("name", ["vlp16_frame", "vlp16_bright", "autzen"])
@pytest.mark.parametrize("k", [8, 20])
def test_mean_knn_distance_matches_a_kd_tree(clouds, name, k):
    pts = clouds[name]
    assert pts.shape[0] > 1000
    local = pts - pts.mean(axis=0)
    d, _ = cKDTree(local).query(local, k=k + 1)
    np.testing.assert_allclose(mean_knn_distance(pts, k), d[:, 1:].mean(axis=1), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name,eps,min_points", [("vlp16_frame", 0.1, 10), ("vlp16_bright", 0.05, 8),
                                                 ("autzen", 2.0, 6)])
def test_dbscan_matches_sklearn(clouds, name, eps, min_points):
    pts = clouds[name]
    labels, core = dbscan(pts, eps_m=eps, min_points=min_points)
    sk = DBSCAN(eps=eps, min_samples=min_points).fit(pts - pts.mean(axis=0))
    sk_core = np.zeros(len(pts), bool)
    sk_core[sk.core_sample_indices_] = True
    np.testing.assert_array_equal(core, sk_core)
    np.testing.assert_array_equal(labels[core], sk.labels_[core])
    assert labels.max() > 3  # a real partition, not one blob
