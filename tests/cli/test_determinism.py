"""The same detection in separate processes, on 1 and on 2 threads, writes the same bytes."""

import hashlib
import os
import subprocess
import sys

import pytest

import mtls.io as mio
from tests.cluster.scene import apple_scene

OUTPUTS = ("detections.csv", "detections.geojson", "labels.las")


def detect_in_a_process(src, out, threads: int, *extra: str) -> dict[str, str]:
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    r = subprocess.run([sys.executable, "-m", "mtls.cli.main", "-q", "detect", str(src), "-o", str(out), *extra],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    return {name: hashlib.sha256((out / f"scene.{name}").read_bytes()).hexdigest() for name in OUTPUTS}


@pytest.mark.slow
@pytest.mark.parametrize("extra", [("--split", "m2"), ("--split", "m3", "--sphere-fit")])
def test_detection_bytes_do_not_depend_on_the_process_or_the_thread_count(tmp_path, extra):
    cloud, _ = apple_scene(seed=3, n_apples=60, pairs=12)
    src = mio.write(cloud, tmp_path / "scene.las")
    runs = [detect_in_a_process(src, tmp_path / f"run{i}", threads, *extra) for i, threads in enumerate((1, 2, 1, 2))]
    assert all(r == runs[0] for r in runs[1:]), runs
    n = sum(1 for _ in (tmp_path / "run0" / "scene.detections.csv").open()) - 1
    assert 50 <= n <= 80  # the scene holds 60 apples: the compared outputs are real detections, not empty files
