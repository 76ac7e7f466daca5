"""Paper-sized twins, simulated and georeferenced once per test session."""

import pytest

from mtls.sim.config import preset


@pytest.fixture(scope="session")
def paper_twin(tmp_path_factory):
    cache = {}

    def get(seed: int, name: str = "paper"):
        key = (name, seed)
        if key not in cache:
            from mtls.pipeline.twincheck import georeference_twin
            from mtls.sim.twin import simulate

            out = tmp_path_factory.mktemp(f"{name}_{seed}")
            simulate(preset(name), seed, out)
            georeference_twin(out)
            cache[key] = out
        return cache[key]

    return get
