"""The calibrated detector of the twin tests, trained once per test run (``paper_twin`` is in tests/conftest.py)."""

import pytest

from mtls.sim.config import preset


@pytest.fixture(scope="session")
def calibrated_model(paper_twin):
    """``get(name="paper")``: the detector trained on the first two trees of the preset's seed-1 twin, once per
    orchard per test run (the calibration and per-tree count tests train the same model)."""
    cache = {}

    def get(name: str = "paper"):
        if name not in cache:
            from mtls.calibrate.learn import train
            from mtls.pipeline.twincheck import twin_trees

            train_trees = twin_trees(paper_twin(1, name), preset(name).scene.tree_spacing_m)[:2]
            cache[name] = train([t for t, _ in train_trees], [b for _, b in train_trees])
        return cache[name]

    return get
