"""First run = warm run: the kernel modules are found in the code, and after warming nothing compiles.

Issue 23 item 6 and issue 24 item 1. The list of modules with kernels is checked against the numba
dispatchers the modules define (imported, not read as text); the warm-up is checked on a copy of the package
with the numba cache that ``make setup`` warmed: georef, detect, train, simulate and size in a fresh process
must leave the cache's files exactly as they were (a kernel that compiles writes its machine code and
rewrites its module's index).
"""

import importlib
import json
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


#: georef, detect (every path: plain, m3 with sphere fits, a model), train, simulate and size, as the
#: README runs them, one after the other in one fresh process (``mtls.cli.main.main``)
_COMMANDS = r"""
import sys
from pathlib import Path

import mtls
from mtls.cli.main import main

assert Path(mtls.__file__).resolve().parents[1] == Path(sys.argv[1]).resolve(), mtls.__file__  # the copy
Path("twin.toml").write_text('preset = "tiny"\n[camera]\nenabled = true\n')
for args in (
    ["simulate", "--config", "twin.toml", "--seed", "3", "-o", "t"],
    ["georef", "--lidar", "t/side_1.pcap", "--gnss", "t/side_1.nmea", "--rig", "t/rig.toml",
     "--time-offset-s", "auto", "-o", "t/row.las"],
    ["detect", "t/row.las", "-o", "det"],
    ["detect", "t/row.las", "-o", "det3", "--split", "m3", "--sphere-fit"],
    ["train", "t/row.las", "t/row.las", "--truth", "t/truth_boxes.csv", "t/truth_boxes.csv", "-o", "m.skops"],
    ["detect", "t/row.las", "-o", "detm", "--model", "m.skops"],
    ["size", "--detections", "det/row.detections.csv", "--frames", "t/camera_1", "--gnss", "t/side_1.nmea",
     "--cloud", "det/row.labels.las", "--segment", "chromaticity", "-o", "sizes.csv"],
):
    assert main(["-q", *args]) == 0, args
"""


def _cache_files(tree: Path) -> dict[str, tuple[int, int]]:
    """The numba cache of a package copy: its index and machine-code files, with their sizes and times."""
    return {p.relative_to(tree).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in tree.rglob("*") if p.suffix in (".nbi", ".nbc")}


@pytest.mark.slow
def test_after_warming_a_fresh_process_compiles_nothing(tree_at_start, tmp_path):
    """The package's numba cache as the test run found it (``make setup`` warmed it, in CI a fresh clone) is
    copied; a fresh process importing the copy runs every command's path; not one cache file of the copy may
    change (a kernel that compiles writes its machine code and rewrites its module's index). Where the kernels
    were not warm when the run started, the copy is warmed first (``python -m mtls.pipeline.warm``, minutes)."""
    tree, was_warm = tree_at_start
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONWARNINGS="ignore:The TBB threading layer requires")
    env.pop("NUMBA_CACHE_DIR", None)
    work = tmp_path / "work"
    work.mkdir()

    def run(*args):
        r = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, env=env, cwd=work)
        assert r.returncode == 0, (args, r.stderr)
        return r

    if not was_warm:
        run("-m", "mtls.pipeline.warm", "-q")
    before = _cache_files(tree)
    modules = {Path(k).parent.parent.as_posix() + "/" + Path(k).name.split(".")[0] + ".py" for k in before}
    assert set(warm.KERNEL_MODULES) <= modules, set(warm.KERNEL_MODULES) - modules  # every module's kernels cached
    assert json.loads((tree / "mtls" / "pipeline" / "__pycache__" / "mtls-kernels-warm.json").read_text()) == \
        warm._fingerprint()  # and the warm-up's marker for these sources
    r = run("-c", _COMMANDS, tree)
    assert "compiling" not in r.stderr, r.stderr
    after = _cache_files(tree)
    assert {k: v for k, v in after.items() if before.get(k) != v} == {}  # no kernel compiled, no index rewritten
