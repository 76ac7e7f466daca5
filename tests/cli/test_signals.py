"""SIGINT, SIGTERM and SIGKILL sent to a real `mtls` process while it writes: no partial output, ever."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import mtls.io as mio
from mtls.cloud import PointCloud

#: each test signals a process that works on a 2 M-point cloud (5-8 s of CPU; the fixture 6 s)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def big_cloud(tmp_path_factory):
    """2 M points with a few columns: a LAZ write of it takes about a second."""
    rng = np.random.default_rng(0)
    n = 2_000_000
    xyz = np.array([336297.0, 4623494.0, 312.0]) + rng.normal(scale=5.0, size=(n, 3))
    cloud = PointCloud(xyz, {"reflectance": rng.uniform(0, 100, n).astype(np.float32),
                             "time": np.sort(rng.uniform(1.2e9, 1.2e9 + 60, n))}, crs="EPSG:25831", frame="utm")
    return mio.write(cloud, tmp_path_factory.mktemp("big") / "big.npz")


def start(*args):
    return subprocess.Popen([sys.executable, "-m", "mtls.cli.main", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for_part(folder, name, proc, timeout_s=60.0):
    """Block until the writer's temporary file exists (the process is then mid-write)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if list(folder.glob(f".{name}.*.part")):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.005)
    pytest.fail("the writer never started")


@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_sigint_and_sigterm_mid_write_leave_nothing(big_cloud, tmp_path, sig, code, word):
    out = tmp_path / "out.laz"
    proc = start("convert", big_cloud, out)
    wait_for_part(tmp_path, out.name, proc)
    time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert err.strip().splitlines()[-1] == f"mtls: error: {word}" and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no output, no temporary file


def test_sigkill_leaves_no_output_and_the_next_run_cleans_up(big_cloud, tmp_path):
    out = tmp_path / "out.laz"
    proc = start("convert", big_cloud, out)
    wait_for_part(tmp_path, out.name, proc)
    time.sleep(0.05)
    proc.kill()
    proc.communicate(timeout=60)
    assert not out.exists()
    stale = list(tmp_path.glob(".out.laz.*.part"))
    assert len(stale) == 1 and str(proc.pid) in stale[0].name  # what SIGKILL leaves: the writer had no say
    again = subprocess.run([sys.executable, "-m", "mtls.cli.main", "convert", str(big_cloud), str(out)],
                           capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.laz"]
    assert mio.read(out).n_points == 2_000_000


def test_sigterm_during_detect_leaves_only_complete_outputs(tmp_path):
    from tests.cluster.scene import apple_scene

    inputs = []
    for k in range(6):
        cloud, _ = apple_scene(seed=k, n_apples=30, pairs=5, leaves=150_000)
        inputs.append(mio.write(cloud, tmp_path / f"tree{k}.las"))
    out = tmp_path / "out"
    proc = start("detect", *inputs, "-o", out)
    t0 = time.monotonic()
    while not (out / "tree1.labels.las").exists() and time.monotonic() - t0 < 120:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    names = [p.name for p in out.iterdir()]
    assert not [n for n in names if n.endswith(".part")]
    for k in range(6):  # each input has all four outputs or none (run.json is written last)
        have = [n for n in names if n.startswith(f"tree{k}.")]
        if f"tree{k}.run.json" not in have:
            assert not [n for n in have if n.endswith(".run.json")]
        for n in have:
            assert os.path.getsize(out / n) > 0
    from mtls.params import DetectionParams

    p = DetectionParams()
    for n in names:
        if n.endswith(".labels.las"):  # a complete file, readable: every candidate of its source (R > R_th)
            r = np.asarray(mio.read(tmp_path / n.replace(".labels.las", ".las"))["reflectance"])
            want = int((r > p.reflectance_min_pct if p.reflectance_rule == "greater"
                        else r >= p.reflectance_min_pct).sum())
            assert 0 < mio.read(out / n).n_points == want
