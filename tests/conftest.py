"""Shared fixtures: the real-data folder, canonical small clouds, digital twins and a trained model built once per
test run, ``mtls`` run in this process; the markers of the test tiers."""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import pickle
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

# Threads that wait for work yield the core instead of spinning on it. libgomp's OpenMP threads spin for a while by
# default: with two pytest-xdist workers on two cores, the pools of scikit-learn, Open3D and numba in the processes
# the tests start (the warm-up, ``mtls train``, the first run) spun against the other worker, 4x the CPU of the same
# training (25 CPU s against 6 on the tiny twin, measured with the other core busy). NumPy's OpenBLAS pool does the
# same for every large matrix product (a camera frame's rays times its rotation: 0.87 CPU s a frame with two BLAS
# threads, 0.61 with one): each worker is one core's process, and gets one BLAS thread. Set before NumPy loads, here
# and in every process the tests start (they inherit the environment); the results are the same bits.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pytest

from mtls.cloud import PointCloud

ROOT = Path(__file__).resolve().parents[1]


def realdata_dir() -> Path:
    return Path(os.environ.get("MTLS_REALDATA", ROOT.parent / "shared" / "realdata")).resolve()


#: the environment variable naming the copy of the package taken when the test run started (pytest_configure)
_TREE_AT_START = "MTLS_TEST_TREE_AT_START"


def pytest_configure(config):
    """Once per test run, before any test (and before pytest-xdist starts its workers, which inherit the
    environment): a copy of the ``mtls`` package with its numba cache as the run found it, for the tests of the
    warm-up (:func:`tree_at_start`). In CI, a fresh clone, that cache is exactly what ``make setup`` warmed;
    the tests themselves then compile more signatures into the tree's cache, which the copy does not see."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        # a pytest-xdist worker: one thread for its kernels (numba) and its libraries' pools (OpenMP, BLAS), so
        # that N workers on N cores run N threads, not N x N (the processes the tests start keep the defaults)
        _one_thread_per_worker()
    if os.environ.get("PYTEST_XDIST_WORKER") or os.environ.get(_TREE_AT_START):
        return
    from mtls.pipeline import warm

    tmp = Path(tempfile.mkdtemp(prefix="mtls-tree-at-start-"))
    # copy2 keeps the sources' modification times, which numba's cache index checks
    shutil.copytree(ROOT / "mtls", tmp / "mtls", ignore=shutil.ignore_patterns("*.pyc"))
    (tmp / "warm").write_text("yes" if warm.kernels_cached() else "no")
    os.environ[_TREE_AT_START] = str(tmp)
    config.add_cleanup(lambda: (shutil.rmtree(tmp, ignore_errors=True), os.environ.pop(_TREE_AT_START, None)))


def _one_thread_per_worker() -> None:
    """This worker's kernels and pools on one thread. The OpenMP and BLAS libraries that scikit-learn, SciPy and
    Open3D bundle are loaded here, with ``OMP_NUM_THREADS=1`` and ``OPENBLAS_NUM_THREADS=1`` set while they load
    (their default for every thread), and ``threadpoolctl`` limits those loaded before: a pool loaded later on
    its own default (scikit-learn's libgomp: 2 threads a worker on 2 cores) spins its idle threads against the
    other worker's. The variables are put back for the processes the tests start."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    saved = {k: os.environ.get(k) for k in names}
    os.environ.update(dict.fromkeys(names, "1"))
    try:
        import numba
        import open3d  # noqa: F401 - its libgomp
        import scipy.linalg  # noqa: F401 - its OpenBLAS
        import sklearn.ensemble  # noqa: F401 - its libgomp (HistGradientBoosting, k-means)
        from threadpoolctl import threadpool_limits

        numba.set_num_threads(1)
        threadpool_limits(1)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def tree_at_start(tmp_path) -> tuple[Path, bool]:
    """(folder, warm): a copy of the package (``folder/mtls``) with its numba cache as the test run found it, and
    whether its kernels were warm then (:func:`mtls.pipeline.warm.kernels_cached`). A process run with
    ``PYTHONPATH=folder`` imports that copy and reads and writes that cache, not the tree's."""
    start = Path(os.environ[_TREE_AT_START])
    shutil.copytree(start / "mtls", tmp_path / "tree" / "mtls")
    return tmp_path / "tree", (start / "warm").read_text() == "yes"


@pytest.fixture(scope="session")
def realdata() -> Path:
    """``../shared/realdata`` (or ``$MTLS_REALDATA``); a missing folder fails, it never skips."""
    path = realdata_dir()
    if not (path / "README.md").is_file():
        pytest.fail(f"real data not found at {path}; set MTLS_REALDATA to the shared/realdata folder")
    return path


#: Debian's headless Chromium (the report and label tests render pages in it)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.fixture(scope="session")
def browser() -> str:
    """The Chromium executable; missing, the test fails in CI (``.ci/run`` installs it) and is skipped elsewhere."""
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing in CI: .ci/run installs Debian's chromium")
        pytest.skip("chromium is not installed (outside CI the browser tests are skipped; apt-get install chromium)")
    return CHROMIUM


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


@pytest.fixture(scope="session")
def built_once(tmp_path_factory) -> Callable[[str, Callable[[Path], Any]], Any]:
    """``get(name, make)``: ``make(folder)`` run once per test run, whatever the number of pytest-xdist workers.

    The first worker to ask builds into ``folder`` (a folder of its own under the test run's base, which all the
    workers share) holding a lock file; the others wait on the lock, then read what it built: the folder, and
    ``make``'s return value (pickled beside it). Within a worker the value is kept in memory. A build that raised
    leaves nothing: the next to ask builds again (and fails the same way).
    """
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # each worker's base is <run base>/popen-gwN
        root = root.parent
    root = root / "built_once"
    root.mkdir(exist_ok=True)
    memo: dict[str, Any] = {}

    def get(name: str, make: Callable[[Path], Any]) -> Any:
        if name not in memo:
            from filelock import FileLock

            slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", name)[:60] + "-" + hashlib.sha256(name.encode()).hexdigest()[:12]
            folder, value_file = root / slug, root / f"{slug}.pickle"
            with FileLock(root / f"{slug}.lock"):
                if value_file.is_file():
                    memo[name] = pickle.loads(value_file.read_bytes())
                else:
                    shutil.rmtree(folder, ignore_errors=True)
                    folder.mkdir()
                    value = make(folder)
                    value_file.with_suffix(".tmp").write_bytes(pickle.dumps(value))
                    value_file.with_suffix(".tmp").rename(value_file)
                    memo[name] = value
        return memo[name]

    return get


@pytest.fixture(scope="session")
def twin_factory(built_once):
    """``get(config, seed, georeference=False)``: :func:`mtls.sim.twin.simulate` of a preset's name or a
    ``TwinConfig``, once per test run for every module and every worker that asks (a twin takes from seconds to
    minutes).

    Returns the ``TwinResult`` (its ``out_dir`` the folder); with ``georeference``, every side is georeferenced
    too (``georef_side_<k>.las``, in a folder of its own). The folder is shared: a test must not write into it
    (it writes under its own ``tmp_path``, copying what it needs).
    """

    def get(config, seed: int, *, georeference: bool = False):
        from mtls.sim.config import preset

        cfg = preset(config) if isinstance(config, str) else config
        name = config if isinstance(config, str) else "custom"

        def make(folder: Path):
            from mtls.sim.twin import simulate

            res = simulate(cfg, seed, folder)
            if georeference:
                from mtls.pipeline.twincheck import georeference_twin

                georeference_twin(res.out_dir)
            return res

        return built_once(f"twin_{name}_{seed}{'_georef' if georeference else ''} {cfg!r}", make)

    return get


@pytest.fixture(scope="session")
def paper_twin(twin_factory):
    """``get(seed, name="paper")``: the folder of a preset's twin, simulated and georeferenced once per test run."""

    def get(seed: int, name: str = "paper") -> Path:
        return twin_factory(name, seed, georeference=True).out_dir

    return get


@pytest.fixture(scope="session")
def scene_model():
    """The detector trained on two synthetic trees (``apple_scene`` seeds 31 and 32) over a one-point grid, once."""
    from mtls.calibrate.learn import train
    from tests.cluster.scene import apple_scene

    trees = [apple_scene(seed=s, n_apples=20, pairs=5, leaves=10_000) for s in (31, 32)]
    return train([c for c, _ in trees], [b for _, b in trees], point_threshold_grid=(0.5,), eps_grid=(0.03,),
                 min_points_grid=(10,), sor_alpha_grid=(1.0,))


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


#: the fixtures that make a test slow (a paper-sized twin takes minutes to simulate and georeference)
SLOW_FIXTURES = frozenset({"paper_twin", "calibrated_model", "camera_twin", "scene_model"})
#: the session's longest builds (minutes each): the modules that use them run first
SESSION_BUILDS = frozenset({"paper_twin", "calibrated_model", "camera_twin"})


def pytest_collection_modifyitems(config, items):
    """The tiers' markers, by what a test uses: ``realdata`` (the ``realdata`` fixture), ``browser`` (the
    ``browser`` fixture: headless Chromium), ``fuzz`` (tests/fuzz), ``slow`` (a paper-sized twin, a trained model;
    other slow tests carry ``@pytest.mark.slow`` themselves). ``make test-fast`` leaves out all four."""
    fuzz_dir = ROOT / "tests" / "fuzz"
    for item in items:
        used = set(getattr(item, "fixturenames", ()))
        if "realdata" in used:
            item.add_marker(pytest.mark.realdata)
        if "browser" in used:
            item.add_marker(pytest.mark.browser)
        if fuzz_dir in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.fuzz)
        if used & SLOW_FIXTURES:
            item.add_marker(pytest.mark.slow)
    # the modules that build the session's twins and models first, then those with the most slow tests, each
    # module's tests together (its fixtures built once): with pytest-xdist the long work starts at once and the
    # short tests fill the workers at the end
    heavy: dict[str, int] = {}
    slow: dict[str, int] = {}
    for item in items:
        name = item.module.__name__
        heavy[name] = heavy.get(name, 0) + len(set(getattr(item, "fixturenames", ())) & SESSION_BUILDS)
        slow[name] = slow.get(name, 0) + (item.get_closest_marker("slow") is not None)
    first = {name: k for k, name in enumerate(dict.fromkeys(item.module.__name__ for item in items))}
    items.sort(key=lambda item: (-heavy[item.module.__name__], -slow[item.module.__name__],
                                 first[item.module.__name__]))


#: the environment variable naming a file that gets one line per test phase: its CPU seconds (this process and the
#: processes it waited for), its wall seconds, its node id, the pytest-xdist worker and the phase's start (Unix s),
#: tab-separated (where the suite's time goes, whatever else the machine runs: ``benchmarks/suite_time.py`` sums it
#: per test and module and draws each worker's timeline)
CPU_LOG = "MTLS_TEST_CPU_LOG"


#: the environment variable naming a file that gets one line per numba cache file a test phase wrote (a kernel
#: compiled for a signature the warm-up did not cache: in a fresh clone, each is seconds of the suite's time)
COMPILE_LOG = "MTLS_TEST_COMPILE_LOG"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item):
    with _cpu_logged(item, "setup"), _compiles_logged(item, "setup"):
        yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    with _cpu_logged(item, "call"), _compiles_logged(item, "call"):
        yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item):
    with _cpu_logged(item, "teardown"), _compiles_logged(item, "teardown"):
        yield


@contextlib.contextmanager
def _compiles_logged(item, phase: str):
    path = os.environ.get(COMPILE_LOG)
    if not path:
        yield
        return
    package = ROOT / "mtls"

    def machine_code() -> dict[str, int]:
        return {p.relative_to(package).as_posix(): p.stat().st_mtime_ns for p in package.rglob("*.nbc")}

    before = machine_code()
    try:
        yield
    finally:
        new = sorted(k for k, v in machine_code().items() if before.get(k) != v)
        if new:
            worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
            with open(path, "a") as fh:
                fh.write("".join(f"{phase}\t{item.nodeid}\t{worker}\t{k}\n" for k in new))


@contextlib.contextmanager
def _cpu_logged(item, phase: str):
    path = os.environ.get(CPU_LOG)
    if not path:
        yield
        return
    import resource
    import time

    def cpu() -> float:
        own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime

    c0, w0, start = cpu(), time.perf_counter(), time.time()
    try:
        yield
    finally:
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        line = (f"{cpu() - c0:.3f}\t{time.perf_counter() - w0:.3f}\t{phase}\t{item.nodeid}\t{worker}"
                f"\t{start:.3f}\n")
        with open(path, "a") as fh:  # one short append a line: the workers' lines do not interleave
            fh.write(line)
