"""A labelling server as a process of its own (``python -m mtls.cli.main label ... --no-browser``) on 127.0.0.1."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.conftest import ROOT, run_mtls

URL = re.compile(r"open (http://127\.0\.0\.1:(\d+)/\?token=(\S+))")


@dataclass
class Server:
    proc: subprocess.Popen
    url: str
    port: int
    token: str

    def request(self, path: str, *, body: bytes | None = None, headers: dict | None = None, token: bool = True,
                method: str | None = None) -> tuple[int, dict]:
        """(status, JSON body) of a request to this server; the token in the header unless ``token=False``."""
        h = {"X-Mtls-Token": self.token} if token else {}
        if body is not None:
            h["Content-Type"] = "application/json"
        h.update(headers or {})
        req = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", data=body, headers=h, method=method)
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                raw = r.read()
                return r.status, json.loads(raw) if r.headers.get_content_type() == "application/json" else {"raw": raw}
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"{}")

    def act(self, **action) -> tuple[int, dict]:
        return self.request("/api/action", body=json.dumps(action).encode())

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(timeout=30)


def start_server(cloud: Path, detections: Path, out: Path, *extra: str) -> Server:
    """Start ``mtls label`` and wait for the address it prints (the process is stopped by the caller)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "mtls.cli.main", "label", str(cloud), "--detections",
                             str(detections), "-o", str(out), "--no-browser", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 120
    lines = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = URL.search(line)
        if m:
            return Server(proc, m.group(1), int(m.group(2)), m.group(3))
    proc.kill()
    raise AssertionError(f"mtls label printed no address: {''.join(lines)} {proc.stderr.read()}")


@pytest.fixture
def server_factory():
    """``start(cloud, detections, out, *options)``: servers stopped (SIGKILL if they must) whatever the test does."""
    started: list[Server] = []

    def start(*args, **kwargs) -> Server:
        s = start_server(*args, **kwargs)
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop(signal.SIGKILL)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A small synthetic row (tests.cluster.scene: 12 apples, 2 touching pairs, leaves) and mtls detect's output
    (read only: a test labels into a folder of its own)."""
    import mtls.io as mio
    from tests.cluster.scene import apple_scene

    tmp_path = tmp_path_factory.mktemp("scene")
    cloud, truth = apple_scene(seed=5, n_apples=12, pairs=2, leaves=8000)
    path = mio.write(cloud, tmp_path / "row.las")
    r = run_mtls("detect", path, "-o", tmp_path / "det")
    assert r.returncode == 0, r.stderr
    return path, tmp_path / "det", truth


#: the detector the twin tests review: looser than Table A1 (R_th 45 %, no false-positive filter), so that the
#: review meets every kind of candidate: fruit to accept, leaves to reject, touching apples to split
LOOSE_DETECT = "[detect]\nreflectance_min_pct = 45\n"


@pytest.fixture(scope="session")
def twin_review(twin_factory, built_once):
    """(cloud, detections folder, truth.las) of the tiny twin's first side, detected loosely once per test run."""
    twin = twin_factory("tiny", 3, georeference=True).out_dir

    def make(folder: Path) -> Path:
        cfg = folder / "loose.toml"
        cfg.write_text(LOOSE_DETECT)
        r = run_mtls("detect", twin / "georef_side_1.las", "-o", folder / "det", "--config", cfg, "--no-fp-filter")
        assert r.returncode == 0, r.stderr
        return folder / "det"

    det = built_once("label_twin_tiny_3_loose", make)
    return twin / "georef_side_1.las", det, twin / "truth.las"
