"""The paper's twin with the ``paper-camera`` camera on both sides and a camera clock 0.11 s late (the mango
seed's 0.111 s), georeferenced and detected twice: each side on its own (``det/``, for sizing, as the first
side alone was sized before the second existed) and both sides merged into one cloud (``detm/``, as the paper
counts the fruit of a row). Its trunks in ``trunks.csv`` (UTM, from the twin's layout). Built once per session:
about two and a half minutes on two cores."""

import dataclasses
import json

import numpy as np
import pytest

from tests.conftest import run_mtls


def cli(*args):
    return run_mtls(*args)


#: the camera clock minus the GNSS clock that the twin simulates
CAMERA_OFFSET_S = 0.11


@pytest.fixture(scope="session")
def camera_twin(built_once):
    return built_once("camera_twin", _build_camera_twin)


def _build_camera_twin(d):
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import PAPER_CAMERA, preset
    from mtls.sim.twin import simulate

    cfg = preset("paper")
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, **PAPER_CAMERA,
                                                              time_offset_s=CAMERA_OFFSET_S))
    simulate(cfg, 2, d)
    georeference_twin(d)
    for side in (1, 2):
        r = cli("-q", "detect", d / f"georef_side_{side}.las", "-o", d / "det", "--sphere-fit")
        assert r.returncode == 0, r.stderr
    assert cli("-q", "merge", d / "georef_side_1.las", d / "georef_side_2.las", "-o", d / "merged.las").returncode == 0
    assert cli("-q", "detect", d / "merged.las", "-o", d / "detm").returncode == 0
    write_trunks(d)
    return d


def write_trunks(d):
    """``d/trunks.csv``: the twin's trunks (x_m, y_m in UTM) from its layout in ``twin.json``."""
    meta = json.loads((d / "twin.json").read_text())
    rot, trans = np.array(meta["local_to_utm"]["rotation"]), np.array(meta["local_to_utm"]["translation"])
    tx = np.array(meta["tree_x_local_m"])
    trunks = np.column_stack([tx, np.zeros_like(tx), np.zeros_like(tx)]) @ rot.T + trans
    (d / "trunks.csv").write_text("x_m,y_m\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in trunks[:, :2]))
    return d / "trunks.csv"
