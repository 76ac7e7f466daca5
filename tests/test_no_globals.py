"""No process-global state: a batch in worker processes behaves as the serial run in every option.

One test per global that was removed: ``--strict`` (was ``mtls.io._files.set_strict``), the log
level of ``-v``/``-q`` (workers never received it), the model cache of ``DetectJob`` (was a
per-process dict keyed by path), the stage reporter of ``mtls.pipeline.files`` (was a module-level
cell) and the signals received by ``mtls.cli.main`` (was a module-level list). A last test scans
``mtls/`` so that none comes back.
"""

import ast
import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import mtls.io as mio
from tests.cluster.scene import apple_scene

ROOT = Path(__file__).resolve().parents[1]


def cli(*args):
    return subprocess.run([sys.executable, "-m", "mtls.cli.main", *map(str, args)], capture_output=True, text=True)


@pytest.fixture(scope="module")
def clouds(tmp_path_factory):
    """Two small text clouds, the second cut in the middle of its last line (it still parses)."""
    d = tmp_path_factory.mktemp("texts")
    whole = mio.write(apple_scene(seed=3, n_apples=6, pairs=0, leaves=800)[0], d / "whole.csv")
    full = mio.write(apple_scene(seed=4, n_apples=6, pairs=0, leaves=800)[0], d / "full.csv")
    cut = d / "cut.csv"
    cut.write_bytes(full.read_bytes()[:-3])
    assert not cut.read_bytes().endswith(b"\n")
    return whole, cut


def test_strict_reaches_the_workers(clouds, tmp_path):
    """The defect of issue 23 (c): with --workers 2 the cut cloud was read loosely and the exit code was 0."""
    whole, cut = clouds
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        res = cli("--strict", "detect", whole, cut, "-o", out, "--workers", workers)
        assert res.returncode == 1, (workers, res.stderr)  # one of two inputs failed: exit 1 (mtls.cli.main)
        items = {Path(i["input"]).name: i for i in json.loads((out / "batch.json").read_text())["items"]}
        assert items["whole.csv"]["status"] == "ok" and items["cut.csv"]["status"] == "failed", workers
        assert "--strict" in items["cut.csv"]["error"] and "middle of line" in items["cut.csv"]["error"]
        assert ("local worker processes" in json.loads((out / "batch.json").read_text())["where"]) == (workers == 2)
    loose = cli("detect", whole, cut, "-o", tmp_path / "loose", "--workers", 2)
    assert loose.returncode == 0 and "middle of line" in loose.stderr


def _log_lines(stderr: str) -> list[str]:
    """The log records of the inputs (the cut line's warning, the memory estimate), without timings."""
    return sorted(line for line in stderr.splitlines() if "middle of line" in line or "untiled run needs" in line)


@pytest.mark.parametrize("flag", ["-q", "-v"])
def test_the_log_level_reaches_the_workers(clouds, tmp_path, flag):
    """-q hid the cut line's warning in this process only; -v showed the INFO records of this process only."""
    whole, cut = clouds
    serial = cli(flag, "detect", whole, cut, "-o", tmp_path / "w1", "--workers", 1)
    pooled = cli(flag, "detect", whole, cut, "-o", tmp_path / "w2", "--workers", 2)
    assert serial.returncode == pooled.returncode == 0
    assert _log_lines(pooled.stderr) == _log_lines(serial.stderr)
    if flag == "-q":
        assert _log_lines(serial.stderr) == []  # -q: only errors
    else:  # -v: the estimate of each input (INFO) and the cut line (WARNING), in the command line's format
        lines = _log_lines(serial.stderr)
        assert len(lines) == 3 and lines[-1].startswith("WARNING mtls.io.strict: ")
        assert sum(line.startswith("INFO mtls.pipeline.files: ") for line in lines) == 2


def test_a_changed_model_file_is_read_again(tmp_path, scene_model):
    """The model cache was per process and keyed by path: a model retrained under the same name was not
    read again (a long-lived Dask worker, a notebook); the run recorded the old model's hash."""
    import dataclasses

    from mtls.calibrate.learn import save_model
    from mtls.pipeline.batch import run_batch
    from mtls.pipeline.detect import DetectJob

    model = scene_model  # trained once per test run (tests/conftest.py)
    src = mio.write(apple_scene(seed=21, n_apples=12, pairs=2, leaves=4000)[0], tmp_path / "tree.las")
    path = tmp_path / "m.mtlsmodel"
    for threshold in (0.5, 0.9):
        save_model(dataclasses.replace(model, point_threshold=threshold), path)
        want = hashlib.sha256(path.read_bytes()).hexdigest()
        job = DetectJob(out_dir=str(tmp_path / "o"), model_path=str(path))
        report = run_batch([src], job, out_dir=tmp_path / "o", workers=1, force=True)
        assert report.exit_code() == 0
        run = json.loads((tmp_path / "o" / "tree.run.json").read_text())
        assert run["model_sha256"] == want, threshold
    import pickle

    assert pickle.loads(pickle.dumps(job))._model is None  # a worker reads the file itself


def test_the_stage_reporter_is_the_callers_own(tmp_path):
    """The stage reporter was a module-level cell: a detection in another thread reported to this one's."""
    from mtls.pipeline.files import detect_file, stage_reporter

    a = mio.write(apple_scene(seed=5, n_apples=5, pairs=0, leaves=500)[0], tmp_path / "a.las")
    b = mio.write(apple_scene(seed=6, n_apples=5, pairs=0, leaves=500)[0], tmp_path / "b.las")
    mine, theirs = [], []

    def other() -> None:  # a detection in another thread, with no reporter of its own
        detect_file(b, tmp_path / "ob")
        with stage_reporter(theirs.append):
            detect_file(b, tmp_path / "ob2")

    with stage_reporter(mine.append):
        t = threading.Thread(target=other)
        t.start()
        t.join()
        detect_file(a, tmp_path / "oa")
    assert mine and all(m.startswith("a.las: ") for m in mine), mine
    assert theirs and all(m.startswith("b.las: ") for m in theirs), theirs
    assert [m[len("a.las: "):] for m in mine] == [m[len("b.las: "):] for m in theirs]  # the same stages


def test_the_signals_received_are_the_calls_own():
    """The received signals were a module-level list: each ``main`` call now has its own."""
    from mtls.cli.main import Interrupted, _signals

    with _signals() as first:
        with pytest.raises(Interrupted):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(2)  # the handler raises here
    assert first == [signal.SIGTERM]
    with _signals() as second:
        assert second == [] and second is not first
    assert first == [signal.SIGTERM]


#: module-level containers that stay, each with why it cannot change a result (the key is the file's identity)
ALLOWED = {
    ("mtls/provenance.py", "_PENDING"): "SHA-256 of files by (path, size, mtime): a memo of a pure function",
    ("mtls/pipeline/sweep.py", "_LOADED"): "the last cloud read, by (path, mtime, size, options): a memo",
}
_MUTATORS = {"append", "extend", "insert", "pop", "popitem", "clear", "update", "setdefault", "add", "discard",
             "remove"}


def _mutated_globals(path: Path) -> set[str]:
    """Module-level names bound to a list/dict/set literal (or call) that a function mutates."""
    tree = ast.parse(path.read_text())
    names = set()
    for node in tree.body:
        target = node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 else \
            node.target if isinstance(node, ast.AnnAssign) else None
        value = getattr(node, "value", None)
        if isinstance(target, ast.Name) and isinstance(value, (ast.List, ast.Dict, ast.Set, ast.Call)):
            if not isinstance(value, ast.Call) or getattr(value.func, "id", "") in ("list", "dict", "set",
                                                                                    "defaultdict", "OrderedDict"):
                names.add(target.id)
    found = set()
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Global):
                found.update(node.names)
            elif isinstance(node, (ast.Assign, ast.AugAssign, ast.Delete)):
                for t in getattr(node, "targets", None) or [node.target]:
                    if isinstance(t, ast.Subscript) and isinstance(t.value, ast.Name) and t.value.id in names:
                        found.add(t.value.id)
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                  and node.func.attr in _MUTATORS and isinstance(node.func.value, ast.Name)
                  and node.func.value.id in names):
                found.add(node.func.value.id)
    return found


def test_no_module_level_state_is_mutated_at_run_time():
    found = set()
    for path in sorted((ROOT / "mtls").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        found |= {(rel, name) for name in _mutated_globals(path)}
    assert found - set(ALLOWED) == set()
    setters = [f"{p.relative_to(ROOT)}:{m.group(1)}" for p in (ROOT / "mtls").rglob("*.py")
               for m in re.finditer(r"^def (set_\w+)\(", p.read_text(), re.M)]
    assert setters == []


def test_the_scan_finds_what_it_looks_for(tmp_path):
    """The scan above, on the patterns that were removed (an independent check that it can fail)."""
    src = tmp_path / "m.py"
    src.write_text("_strict = [False]\n_M: dict = {}\nK = {1: 2}\n\ndef set_strict(on):\n    _strict[0] = on\n\n"
                   "def load(p):\n    _M.setdefault(p, 1)\n    return K[1]\n")
    assert _mutated_globals(src) == {"_strict", "_M"}
