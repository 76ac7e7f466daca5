"""Shared fixtures: the real-data folder, canonical small clouds, ``mtls`` run in this process."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mtls.cloud import PointCloud

ROOT = Path(__file__).resolve().parents[1]


def realdata_dir() -> Path:
    return Path(os.environ.get("MTLS_REALDATA", ROOT.parent / "shared" / "realdata")).resolve()


@pytest.fixture(scope="session")
def realdata() -> Path:
    """``../shared/realdata`` (or ``$MTLS_REALDATA``); a missing folder fails, it never skips."""
    path = realdata_dir()
    if not (path / "README.md").is_file():
        pytest.fail(f"real data not found at {path}; set MTLS_REALDATA to the shared/realdata folder")
    return path


def make_cloud(n: int = 500, seed: int = 0, *, utm: bool = True) -> PointCloud:
    """A cloud with the columns mtls cares about, at realistic UTM coordinates."""
    rng = np.random.default_rng(seed)
    base = np.array([336297.0, 4623494.0, 312.0]) if utm else np.zeros(3)
    xyz = base + rng.normal(scale=2.0, size=(n, 3))
    cols = {
        "reflectance": rng.uniform(0, 100, n).astype(np.float32),
        "intensity": rng.integers(0, 65536, n).astype(np.uint16),
        "ring": rng.integers(0, 16, n).astype(np.uint8),
        "time": rng.uniform(1.2e9, 1.3e9, n),
        "detection_id": rng.integers(-1, 50, n).astype(np.int32),
    }
    return PointCloud(xyz, cols, crs="EPSG:25831" if utm else None, frame="utm" if utm else "local",
                      time_reference="gps")


@pytest.fixture
def cloud() -> PointCloud:
    return make_cloud()


def run_mtls(*args: object, cwd: str | os.PathLike[str] | None = None) -> subprocess.CompletedProcess:
    """``mtls ARGS`` run in this process: what ``subprocess.run(..., capture_output=True, text=True)`` gives.

    :func:`mtls.cli.main.main` returns the exit code and leaves the process as it found it; its stdout and
    stderr are captured here. A test that needs a process of its own (signals, a closed pipe, a terminal,
    the first run's compilation, determinism across interpreters) runs ``python -m mtls.cli.main`` instead.
    """
    from mtls.cli.main import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.ExitStack() as stack:
        if cwd is not None:
            stack.enter_context(contextlib.chdir(cwd))
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        code = main(argv)
    return subprocess.CompletedProcess(["mtls", *argv], code, out.getvalue(), err.getvalue())


def run_mtls_process(*args: object) -> subprocess.CompletedProcess:
    """``python -m mtls.cli.main ARGS`` in a process of its own (2 s to start): for the tests that need one."""
    return subprocess.run([sys.executable, "-m", "mtls.cli.main", *map(str, args)], capture_output=True, text=True)
