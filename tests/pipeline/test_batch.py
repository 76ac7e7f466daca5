"""The batch runner: resume, failures, local workers and a real dask.distributed cluster, byte for byte."""

import contextlib
import hashlib
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import mtls
import mtls.io as mio
from mtls.pipeline.batch import run_batch
from mtls.pipeline.detect import DetectJob
from tests.cluster.scene import apple_scene
from tests.conftest import run_mtls, run_mtls_process


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("clouds")
    (d / "truth").mkdir()
    for k in range(3):
        cloud, boxes = apple_scene(seed=10 + k, n_apples=25, pairs=4, leaves=30_000)
        mio.write(cloud, d / f"tree{k}.las")
        mtls.write_boxes(boxes, d / "truth" / f"tree{k}.csv")
    return d


def digests(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir())
            if p.name.endswith((".detections.csv", ".detections.geojson", ".labels.las"))}


def cli(*args):
    return run_mtls(*args)


def test_resume_skips_current_outputs_and_force_redoes_them(folder, tmp_path):
    out = tmp_path / "out"
    job = DetectJob(out_dir=str(out))
    inputs = sorted(folder.glob("*.las"))
    first = run_batch(inputs, job, out_dir=out, workers=1)
    assert [i.status for i in first.items] == ["ok"] * 3 and all(i.detections > 20 for i in first.items)
    again = run_batch(inputs, job, out_dir=out, workers=1)
    assert [i.status for i in again.items] == ["skipped"] * 3
    other = DetectJob(out_dir=str(out), split="none")  # other parameters: the outputs are not current
    assert not other.is_done(inputs[0])
    (out / "tree1.detections.geojson").unlink()  # an output missing: that input is redone
    third = run_batch(inputs, job, out_dir=out, workers=1)
    assert [i.status for i in third.items] == ["skipped", "ok", "skipped"]
    forced = run_batch(inputs, job, out_dir=out, workers=1, force=True)
    assert [i.status for i in forced.items] == ["ok"] * 3
    doc = json.loads((out / "batch.json").read_text())
    assert doc["job"] == "detect" and [i["status"] for i in doc["items"]] == ["ok"] * 3


def test_failures_are_tabled_and_logged(folder, tmp_path):
    bad = tmp_path / "bad.las"
    bad.write_bytes(b"LASF" + b"\0" * 300)
    out = tmp_path / "out"
    r = cli("detect", folder / "tree0.las", bad, "-o", out)
    assert r.returncode == 1
    assert "bad.las" in r.stdout and "failed" in r.stdout and "tree0.las" in r.stdout and "ok" in r.stdout
    log = (out / "failed" / "bad.log").read_text()
    assert "bad.las" in log and "Traceback" in log
    items = json.loads((out / "batch.json").read_text())["items"]
    assert [(Path(i["input"]).name, i["status"]) for i in items] == [("tree0.las", "ok"), ("bad.las", "failed")]


def test_two_local_workers_give_the_same_bytes(folder, tmp_path):
    serial = run_batch(sorted(folder.glob("*.las")), DetectJob(out_dir=str(tmp_path / "a")), out_dir=tmp_path / "a",
                       workers=1)
    pooled = run_batch(sorted(folder.glob("*.las")), DetectJob(out_dir=str(tmp_path / "b")), out_dir=tmp_path / "b",
                       workers=2)
    assert pooled.where == "2 local worker processes" and serial.where == "in-process"
    assert digests(tmp_path / "a") == digests(tmp_path / "b") and len(digests(tmp_path / "a")) == 9


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def dask_cluster(tmp_path):
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1, stopped whatever happens."""
    bindir = Path(sys.executable).parent
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []
    try:
        procs.append(subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                       "--dashboard-address", ":0", "--no-show"], cwd=tmp_path,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for _ in range(2):
            procs.append(subprocess.Popen([str(bindir / "dask"), "worker", address, "--host", "127.0.0.1",
                                           "--nthreads", "1", "--nworkers", "1", "--no-dashboard"], cwd=tmp_path,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=90)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.mark.slow
def test_a_dask_cluster_gives_the_same_bytes_as_the_serial_run(folder, tmp_path):
    assert cli("detect", folder, "-o", tmp_path / "serial", "--workers", "1").returncode == 0
    sweep = ["sweep", folder, "--truth", folder / "truth", "--param", "detect.reflectance_min_pct=55,65", "--param",
             "split=m1,m2"]
    assert cli(*sweep, "-o", tmp_path / "sweep_serial", "--workers", "1").returncode == 0
    with dask_cluster(tmp_path) as address:
        r = run_mtls_process("detect", folder, "-o", tmp_path / "dask", "--scheduler", address)
        s = run_mtls_process(*sweep, "-o", tmp_path / "sweep_dask", "--scheduler", address)
    assert r.returncode == 0, r.stderr
    assert s.returncode == 0, s.stderr  # the sweep's tasks on the same cluster: the same results
    assert json.loads((tmp_path / "sweep_dask" / "sweep.json").read_text())["where"] == f"dask scheduler {address}"
    for name in ("results.csv", "best.toml"):
        assert (tmp_path / "sweep_serial" / name).read_bytes() == (tmp_path / "sweep_dask" / name).read_bytes()
    assert f"dask scheduler {address}" in json.loads((tmp_path / "dask" / "batch.json").read_text())["where"]
    assert digests(tmp_path / "serial") == digests(tmp_path / "dask") and len(digests(tmp_path / "dask")) == 9


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_killed_batch_resumes_with_the_inputs_not_done(folder, tmp_path, sig):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mtls.cli.main", "detect", str(folder), "-o", str(out),
                             "--workers", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while not (out / "tree0.run.json").exists() and time.monotonic() - t0 < 120:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.005)
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    names = [p.name for p in out.iterdir()] if out.exists() else []
    done_before = sorted(n[: -len(".run.json")] for n in names if n.endswith(".run.json"))
    assert "tree0" in done_before and len(done_before) < 3
    if sig == signal.SIGTERM:
        assert not [n for n in names if n.endswith(".part")]
    r = cli("detect", folder, "-o", out, "--workers", "1")
    assert r.returncode == 0, r.stderr
    items = json.loads((out / "batch.json").read_text())["items"]
    status = {Path(i["input"]).stem: i["status"] for i in items}
    assert all(status[s] == "skipped" for s in done_before)
    assert all(status[s] == "ok" for s in status if s not in done_before)
    assert not [p for p in out.iterdir() if p.name.endswith(".part")]  # a SIGKILL's temporary file is gone too
