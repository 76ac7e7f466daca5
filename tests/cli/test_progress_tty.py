"""Every long command draws its progress on a terminal, and only there: ``-q`` and a stderr that is not a
terminal (a pipe, a log file) get nothing but errors.

Each command runs in a child process whose stderr is the slave side of a real pseudo-terminal
(:func:`os.openpty`, sized 100 x 24 as a terminal window is), on the smallest inputs: the ``tiny`` twin
with its camera, georeferenced and detected once for the module. Progress is "drawn" when the terminal
received a carriage return (tqdm redraws its line in place with ``\\r``) and the command's own line
(``mtls <command>`` of :class:`mtls.cli.status.StageStatus`, or the name of its tqdm bar).
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="pseudo-terminals are POSIX")


#: the children's environment: numba's warning that this machine's TBB is too old (numba's, about the machine,
#: not a message of mtls) is left out, so that "nothing on stderr" tests mtls alone
ENV = dict(os.environ, PYTHONWARNINGS="ignore:The TBB threading layer requires")


def _terminal_run(args: list, cwd: Path, *, stop_after_s: float | None = None,
                  until: str | None = None) -> tuple[int | None, str, str]:
    """Run ``python -m mtls ARGS`` with stderr on a pseudo-terminal: (exit code, what the terminal got, stdout).

    With ``stop_after_s``, the child is killed (SIGKILL: it says nothing more) after that many seconds and the
    exit code is None: what a long command drew in its first seconds; with ``until`` too, as soon as the terminal
    got that text and a carriage return after it (the line drawn, then redrawn in place).
    """
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    deadline = time.monotonic() + (stop_after_s if stop_after_s is not None else 600)
    stopped = False
    with open(cwd / ".stdout", "w+b") as out:
        proc = subprocess.Popen([sys.executable, "-m", "mtls", *map(str, args)], stdin=subprocess.DEVNULL,
                                stdout=out, stderr=slave, cwd=cwd, env=ENV)
        os.close(slave)
        chunks = []
        try:
            while True:
                ready, _, _ = select.select([master], [], [], max(deadline - time.monotonic(), 0))
                if not ready:
                    stopped = proc.poll() is None
                    break
                try:
                    data = os.read(master, 65536)
                except OSError:  # EIO: the child closed the terminal
                    break
                if not data:
                    break
                chunks.append(data)
                got = b"".join(chunks).decode("utf-8", "replace")
                if stop_after_s is not None and until is not None and until in got and "\r" in got[got.index(until):]:
                    stopped = proc.poll() is None
                    break
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=60)
            os.close(master)
        out.seek(0)
        stdout = out.read().decode("utf-8", "replace")
    return None if stopped else proc.returncode, b"".join(chunks).decode("utf-8", "replace"), stdout


def _piped_run(args: list, cwd: Path, *, stop_after_s: float | None = None) -> tuple[int | None, str]:
    """Run ``python -m mtls ARGS`` with stderr on a pipe (not a terminal): (exit code, stderr); ``stop_after_s``
    as :func:`_terminal_run`'s."""
    proc = subprocess.Popen([sys.executable, "-m", "mtls", *map(str, args)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd, env=ENV)
    try:
        _, err = proc.communicate(timeout=stop_after_s if stop_after_s is not None else 600)
        return proc.returncode, err
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        return None, err


@pytest.fixture(scope="module")
def row(tmp_path_factory) -> Path:
    """The tiny twin with a small camera, georeferenced (``georef_side_1.las``) and detected (``det/``)."""
    from mtls.pipeline.files import detect_file
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, enabled=True, width_px=320, height_px=240))
    d = tmp_path_factory.mktemp("progress_row")
    simulate(cfg, 0, d)
    georeference_twin(d)
    detect_file(d / "georef_side_1.las", d / "det")
    return d


def _commands(d: Path, w: Path) -> dict[str, tuple[list, str]]:
    """Each long command's arguments (writing under ``w``) and the text its progress line starts with."""
    las, truth = d / "georef_side_1.las", d / "truth_boxes.csv"
    return {
        "simulate": (["simulate", "--preset", "tiny", "--seed", "2", "-o", w / "twin"],
                     "mtls simulate: side 1: writing"),
        "georef": (["georef", "--lidar", d / "side_1.pcap", "--gnss", d / "side_1.nmea", "--rig", d / "rig.toml",
                    "--time-offset-s", "auto", "-o", w / "row.las"], "mtls georef: decoding side_1.pcap"),
        "detect": (["detect", las, "-o", w / "det"], "mtls detect: georef_side_1.las: dbscan"),
        "steps": (["steps", las, "--truth", truth], "mtls steps: "),
        "train": (["train", las, las, "--truth", truth, truth, "-o", w / "m.skops"],
                  "mtls train: reading clouds: 0 / 2"),
        "sweep": (["sweep", las, "--truth", truth, "--param", "detect.dbscan_eps_m=0.02,0.03", "--workers", "1",
                   "-o", w / "sweep"], "sweep"),
        "orchard": (["orchard", las, "--detections", d / "det", "-o", w / "orchard"], "orchard"),
        "size": (["size", "--detections", d / "det" / "georef_side_1.detections.csv", "--frames", d / "camera_1",
                  "--gnss", d / "side_1.nmea", "-o", w / "sizes.csv"], "mtls size: reading folder 1 / 1: masks: 0 / "),
        "count-views": (["count-views", "--frames", d / "camera_1", "--gnss", d / "side_1.nmea", "--detections",
                         d / "det", "-o", w / "tracks.csv"], "mtls count-views: reading folder 1 / 1: masks: 0 / "),
        "report": (["report", d / "det", "-o", w / "report.html"], "mtls report: building the report"),
    }


COMMANDS = ["simulate", "georef", "detect", "steps", "train", "sweep", "orchard", "size", "count-views", "report"]


#: commands that run for minutes even on the smallest inputs: what they draw in their first seconds (train's
#: first line, reading the clouds, comes 3-5 s after the start on two busy cores; the terminal run stops once it is
#: drawn and redrawn)
STOP_AFTER_S = {"train": 12.0}


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_progress_is_drawn_on_a_terminal_and_silenced_by_q_and_off_a_terminal(command, row, tmp_path):
    stop = STOP_AFTER_S.get(command)
    ok = (0, None) if stop else (0,)
    args, line = _commands(row, tmp_path / "tty")[command]
    (tmp_path / "tty").mkdir()
    start = time.monotonic()
    rc, tty, stdout = _terminal_run(args, tmp_path, stop_after_s=stop, until=line)
    if stop:  # the quiet and piped runs below are watched for as long as this one took to draw, and 3 s more
        stop = min(stop, time.monotonic() - start + 3.0)
    assert rc in ok, tty + stdout
    assert line in tty, tty
    assert "\r" in tty, tty  # redrawn in place
    assert "Traceback" not in tty and "mtls: error" not in tty and "ERROR " not in tty, tty

    args, _ = _commands(row, tmp_path / "quiet")[command]
    (tmp_path / "quiet").mkdir()
    rc, tty, stdout = _terminal_run(["-q", *args], tmp_path, stop_after_s=stop)
    assert rc in ok, tty + stdout
    assert tty == "", tty  # -q: nothing but errors, even on a terminal

    args, _ = _commands(row, tmp_path / "pipe")[command]
    (tmp_path / "pipe").mkdir()
    rc, err = _piped_run(args, tmp_path, stop_after_s=stop)
    assert rc in ok, err
    assert "\r" not in err, err  # not a terminal: no status line
    assert all(ln.startswith(("WARNING ", "mtls: error")) for ln in err.splitlines()), err  # log lines at most


def test_counted_stages_get_an_eta():
    """A stage holding ``done / total`` gets the time left from its rate: 10 of 40 in 1 s -> 3 s more."""
    import io

    from mtls.cli.status import StageStatus

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    term = Terminal()
    with StageStatus("simulate", stream=term, refresh_s=10) as status:
        status._left("side 1: 0 / 40 rays", 100.0)  # the first count of the stage: no rate yet
        assert status._left("side 1: 10 / 40 rays", 101.0) == " ETA 0:03"
        assert status._left("side 2: 1,000 / 4,000 rays", 102.0) == ""  # another stage: its own rate
        assert status._left("side 2: 2,000 / 4,000 rays", 112.0) == " ETA 0:20"
        assert status._left("writing", 113.0) == ""
        status("grid points: 0 / 2 scored")
    assert "mtls simulate: grid points: 0 / 2 scored" in term.getvalue()


@pytest.mark.slow
def test_the_warm_up_prints_a_line_per_step_with_its_time(tree_at_start, tmp_path):
    tree, _ = tree_at_start  # a copy of the package: the tree's marker stays as the other tests read it
    r = subprocess.run([sys.executable, "-m", "mtls.pipeline.warm"], capture_output=True, text=True, cwd=tmp_path,
                       timeout=600, env=dict(ENV, PYTHONPATH=str(tree)))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    steps = [ln for ln in lines if ln.startswith("mtls warm: ")]
    names = [ln[len("mtls warm: "):].rsplit(": ", 1)[0] for ln in steps]
    from mtls.cluster.split import SplitMethod

    n = len({m.value for m in SplitMethod})  # both detector variants with every split
    assert names == [f"detector kernels ({2 * n} variants)",
                     "k-NN, VLP-16 decoding, PCD compression, another tool's LAS",
                     "simulate (tiny twin with its camera)", "georef", f"detect ({n} splits, sphere fits, tiled)",
                     "train", "detect with a model", "size"], lines
    assert all(ln.endswith(" s") and float(ln.rsplit(": ", 1)[1][:-2]) >= 0 for ln in steps), steps
    assert lines[-1].startswith("mtls: numba kernels compiled and cached in "), lines


def test_the_warm_up_is_silent_with_q(monkeypatch, capsys):
    """``python -m mtls.pipeline.warm -q`` prints nothing; without it a line per finished step (the steps told
    to the callback here, so that the expensive warm-up itself runs once, in the test above)."""
    from mtls.pipeline import warm

    def steps(progress=None):
        for name in ("georef", "size"):
            if progress is not None:
                progress(name)
        return 1.0

    monkeypatch.setattr(warm, "warm", steps)
    assert warm.main(["-q"]) == 0
    assert capsys.readouterr().out == ""
    assert warm.main([]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.rsplit(": ", 1)[0] for ln in lines[:2]] == ["mtls warm: georef", "mtls warm: size"], lines
    assert lines[2] == "mtls: numba kernels compiled and cached in 1 s", lines
