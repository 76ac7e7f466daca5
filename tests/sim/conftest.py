"""The calibrated detector of the twin tests, trained once per test run (``paper_twin`` is in tests/conftest.py)."""

import pytest

from mtls.sim.config import preset


@pytest.fixture(scope="session")
def calibrated_model(paper_twin, built_once):
    """``get(name="paper")``: the detector trained on the first two trees of the preset's seed-1 twin, once per
    orchard per test run, whatever the number of workers (the calibration and per-tree count tests train the
    same model)."""

    def get(name: str = "paper"):
        def make(_folder):
            from mtls.calibrate.learn import train
            from mtls.pipeline.twincheck import twin_trees

            train_trees = twin_trees(paper_twin(1, name), preset(name).scene.tree_spacing_m)[:2]
            return train([t for t, _ in train_trees], [b for _, b in train_trees])

        return built_once(f"calibrated_model_{name}", make)

    return get
