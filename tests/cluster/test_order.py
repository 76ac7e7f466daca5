"""The detector's answer does not depend on the order of its input points (tiles and workers rely on it)."""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mtls.calibrate.learn import detect_with_model
from mtls.cluster.detect import detect
from mtls.cluster.order import canonical_order
from tests.cluster.scene import apple_scene


@pytest.fixture(scope="module")
def scene():
    return apple_scene(seed=5, n_apples=40, pairs=10, leaves=20_000)


def test_canonical_order_is_lexicographic_and_ignores_the_input_order():
    rng = np.random.default_rng(1)
    xyz = np.round(rng.uniform(0, 1, (5000, 3)), 2)  # many ties in x, in (x, y), and exact duplicates
    r = rng.integers(0, 3, 5000).astype(float)
    o = canonical_order(xyz, r)
    ref = np.lexsort((r, xyz[:, 2], xyz[:, 1], xyz[:, 0]))
    np.testing.assert_array_equal(xyz[o], xyz[ref])
    np.testing.assert_array_equal(r[o], r[ref])
    perm = rng.permutation(5000)
    o2 = canonical_order(xyz[perm], r[perm])
    np.testing.assert_array_equal(xyz[perm][o2], xyz[o])


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), split=st.sampled_from(["m2", "m3", "none"]))
def test_permuted_input_gives_the_same_detections(scene, seed, split):
    cloud, _ = scene
    perm = np.random.default_rng(seed).permutation(cloud.n_points)
    a = detect(cloud, split=split)
    b = detect(cloud[perm], split=split)
    assert a.n_detections >= 25  # 40 apples, 10 of them in touching pairs: 30 clusters before splitting
    np.testing.assert_array_equal(b.labels, a.labels[perm])  # the same id on the same point
    for name in ("ids", "centroid", "n_points", "volume_m3", "mean_reflectance_pct", "psi"):
        np.testing.assert_array_equal(getattr(b.detections, name), getattr(a.detections, name))


@pytest.fixture(scope="module")
def model(scene_model):
    return scene_model  # trained once per test run (tests/conftest.py)


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1))
def test_permuted_input_gives_the_same_calibrated_detections(scene, model, seed):
    cloud, _ = scene
    perm = np.random.default_rng(seed).permutation(cloud.n_points)
    a = detect_with_model(cloud, model)
    b = detect_with_model(cloud[perm], model)
    assert len(np.unique(a[a >= 0])) > 30
    np.testing.assert_array_equal(b, a[perm])


def test_ablated_models_detected_together_give_what_each_gives_alone(scene, model):
    """The ablation study's three detectors share their point and segmentation stages (``detect_with_models``):
    each one's labels are those of its own run, and switching a stage off changes them."""
    from mtls.calibrate.learn import ablate, detect_with_models

    cloud, _ = scene
    variants = [model, ablate(model, "split"), ablate(model, "fp")]
    together = detect_with_models(cloud, variants)
    alone = [detect_with_model(cloud, m) for m in variants]
    for a, b in zip(together, alone):
        np.testing.assert_array_equal(a, b)
    counts = [len(np.unique(lab[lab >= 0])) for lab in together]
    assert counts[1] < counts[0] <= counts[2], counts  # no split: fewer detections; no FP model: more
    with pytest.raises(ValueError, match="share their point model"):
        detect_with_models(cloud, [model, dataclasses.replace(model, point_threshold=model.point_threshold + 0.1)])
