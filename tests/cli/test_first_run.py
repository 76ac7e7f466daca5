"""The first command that compiles the kernels says so, once; make setup warms them (mtls.pipeline.warm).

Run on a copy of the package (``tree_at_start``), so that the tree's own marker stays as it is for the
commands the other tests run meanwhile (pytest-xdist runs them beside this one).
"""

import json
import os
import subprocess
import sys

import pytest

import mtls.io as mio
from mtls.pipeline import warm
from tests.cluster.scene import apple_scene


@pytest.mark.slow
def test_the_first_run_says_it_compiles_and_later_runs_do_not(tree_at_start, tmp_path):
    tree, _ = tree_at_start
    src = mio.write(apple_scene(seed=1, n_apples=5, pairs=0, leaves=500)[0], tmp_path / "a.las")
    marker = tree / "mtls" / "pipeline" / "__pycache__" / "mtls-kernels-warm.json"
    marker.unlink(missing_ok=True)
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "mtls.cli.main", "detect", str(src), "-o", str(tmp_path / "o"), "--force"]
    first = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert first.returncode == 0 and "compiling the numba kernels, once" in first.stderr, first.stderr
    assert json.loads(marker.read_text()) == warm._fingerprint()  # the copy's kernels now marked warm
    second = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert second.returncode == 0 and "compiling" not in second.stderr, second.stderr


def test_the_marker_follows_the_kernel_sources(monkeypatch, tmp_path):
    monkeypatch.setattr(warm, "_MARKER", tmp_path / "marker.json")  # not the tree's, which other tests read
    warm.mark_cached()
    assert warm.kernels_cached()
    monkeypatch.setattr(warm, "KERNEL_MODULES", warm.KERNEL_MODULES[:-1])  # other sources: not the cached ones
    assert not warm.kernels_cached()
