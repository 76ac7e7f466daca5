"""First run = warm run: the kernel modules are found in the code, and after warming nothing compiles.

Issue 23 item 6 and issue 24 item 1. The list of modules with kernels is checked against the numba
dispatchers the modules define (imported, not read as text); the warm-up is checked by running it into
an empty numba cache (``NUMBA_CACHE_DIR``), then georef, detect, train, simulate and size in fresh
processes: the cache's files must be left exactly as they were (a kernel that compiles writes its
machine code and rewrites its module's index).
"""

import importlib
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import mtls
from mtls.pipeline import warm

ROOT = Path(mtls.__file__).resolve().parents[1]


def _dispatchers() -> dict[str, list]:
    """Every numba dispatcher defined in mtls, by the module file that defines it."""
    from numba.core.dispatcher import Dispatcher

    found: dict[str, list] = {}
    for info in pkgutil.walk_packages(mtls.__path__, "mtls."):
        module = importlib.import_module(info.name)
        for obj in vars(module).values():
            if isinstance(obj, Dispatcher) and obj.py_func.__module__ == info.name:
                found.setdefault(Path(module.__file__).resolve().relative_to(ROOT).as_posix(), []).append(obj)
    return found


def test_the_kernel_modules_are_those_that_define_dispatchers():
    found = _dispatchers()
    assert tuple(sorted(found)) == warm.KERNEL_MODULES
    assert len(warm.KERNEL_MODULES) == 18  # 11 were listed by hand before issue 23
    for rel, kernels in found.items():
        for k in kernels:  # every kernel caches its machine code (else warming could not help)
            assert type(k._cache).__name__ != "NullCache", f"{rel}: {k.py_func.__name__} has no cache=True"


def test_the_scan_reads_decorators_not_comments(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x\n")
    method = "class C:\n    @njit\n    def g(x):\n        return x\n"
    (pkg / "sub" / "b.py").write_text("from numba import njit\n\n" + method)
    (pkg / "c.py").write_text("# @njit(cache=True) was here\ns = '@njit'\n")
    (pkg / "d.py").write_text("from numba import jit\n\n@jit(nopython=True, cache=True)\ndef h(x):\n    return x\n")
    assert warm.kernel_modules(pkg) == ("pkg/a.py", "pkg/d.py", "pkg/sub/b.py")


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {p.relative_to(folder).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file()}


@pytest.mark.slow
def test_after_warming_a_fresh_process_compiles_nothing(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))

    def run(*args):
        r = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, env=env, cwd=tmp_path)
        assert r.returncode == 0, (args, r.stderr)
        return r

    run("-m", "mtls.pipeline.warm")
    before = _snapshot(tmp_path / "numba")
    assert sum(p.endswith(".nbi") for p in before) >= len(warm.KERNEL_MODULES)  # every module's kernels cached
    assert warm.kernels_cached()
    cfg = tmp_path / "twin.toml"
    cfg.write_text('preset = "tiny"\n[camera]\nenabled = true\n')
    mtls_ = ("-m", "mtls.cli.main", "-q")
    stderr = [run(*mtls_, "simulate", "--config", cfg, "--seed", "3", "-o", "t").stderr,
              run(*mtls_, "georef", "--lidar", "t/side_1.pcap", "--gnss", "t/side_1.nmea", "--rig", "t/rig.toml",
                  "--time-offset-s", "auto", "-o", "t/row.las").stderr,
              run(*mtls_, "detect", "t/row.las", "-o", "det").stderr,
              run(*mtls_, "detect", "t/row.las", "-o", "det3", "--split", "m3", "--sphere-fit").stderr,
              run(*mtls_, "train", "t/row.las", "t/row.las", "--truth", "t/truth_boxes.csv", "t/truth_boxes.csv",
                  "-o", "m.skops").stderr,
              run(*mtls_, "detect", "t/row.las", "-o", "detm", "--model", "m.skops").stderr,
              run(*mtls_, "size", "--detections", "det/row.detections.csv", "--frames", "t/camera_1", "--gnss",
                  "t/side_1.nmea", "--cloud", "det/row.labels.las", "--segment", "chromaticity",
                  "-o", "sizes.csv").stderr]
    assert not any("compiling" in e for e in stderr), stderr
    after = _snapshot(tmp_path / "numba")
    assert {k: v for k, v in after.items() if before.get(k) != v} == {}  # no kernel compiled, no index rewritten
