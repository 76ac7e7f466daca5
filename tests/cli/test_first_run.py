"""The first command that compiles the kernels says so, once; make setup warms them (mtls.pipeline.warm)."""

import subprocess
import sys

import pytest

import mtls.io as mio
from mtls.pipeline import warm
from tests.cluster.scene import apple_scene


@pytest.mark.slow
def test_the_first_run_says_it_compiles_and_later_runs_do_not(tmp_path):
    src = mio.write(apple_scene(seed=1, n_apples=5, pairs=0, leaves=500)[0], tmp_path / "a.las")
    warm._MARKER.unlink(missing_ok=True)
    assert not warm.kernels_cached()
    cmd = [sys.executable, "-m", "mtls.cli.main", "detect", str(src), "-o", str(tmp_path / "o"), "--force"]
    first = subprocess.run(cmd, capture_output=True, text=True)
    assert first.returncode == 0 and "compiling the numba kernels, once" in first.stderr
    assert warm.kernels_cached()
    second = subprocess.run(cmd, capture_output=True, text=True)
    assert second.returncode == 0 and "compiling" not in second.stderr


def test_the_marker_follows_the_kernel_sources(monkeypatch):
    warm.mark_cached()
    assert warm.kernels_cached()
    monkeypatch.setattr(warm, "KERNEL_MODULES", warm.KERNEL_MODULES[:-1])  # other sources: not the cached ones
    assert not warm.kernels_cached()
