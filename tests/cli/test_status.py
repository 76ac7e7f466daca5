"""No long command is silent: a live status line on a terminal, log lines otherwise (mtls.cli.status)."""

import io
import os
import pty
import select
import subprocess
import sys
import time

import mtls.io as mio
from mtls.cli.status import StageStatus
from tests.cluster.scene import apple_scene


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_the_status_line_is_redrawn_while_a_stage_runs():
    term = Terminal()
    with StageStatus("detect", stream=term, refresh_s=0.1) as status:
        status("tree.las: dbscan")
        before = len(term.getvalue())
        time.sleep(0.6)  # a long stage: the thread redraws the line with the elapsed time
        during = term.getvalue()[before:]
    assert "mtls detect: tree.las: dbscan" in term.getvalue()
    assert during.count("\r") >= 3 and "[00:00]" in during


def test_not_a_terminal_gives_log_lines_and_quiet_gives_nothing(caplog):
    plain = io.StringIO()
    with caplog.at_level("INFO", logger="mtls.progress"), StageStatus("georef", stream=plain) as status:
        status("decoding side_1.pcap")
        status("writing row.las")
    assert plain.getvalue() == ""
    assert [r.getMessage().split(" (")[0] for r in caplog.records] == ["georef: decoding side_1.pcap",
                                                                       "georef: writing row.las"]
    term = Terminal()
    with StageStatus("georef", stream=term, quiet=True) as status:
        status("decoding")
    assert term.getvalue() == ""


def test_mtls_detect_on_a_terminal_shows_each_stage(tmp_path):
    src = mio.write(apple_scene(seed=3, n_apples=20, pairs=3, leaves=20_000)[0], tmp_path / "tree.las")
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "mtls.cli.main", "detect", str(src), "-o", str(tmp_path / "o")],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    try:
        while True:
            ready, _, _ = select.select([master], [], [], 60)
            if not ready:
                break
            try:
                data = os.read(master, 65536)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
    finally:
        proc.wait(timeout=120)
        os.close(master)
    text = b"".join(chunks).decode("utf-8", "replace")
    assert proc.returncode == 0, text
    for stage in ("reading", "threshold", "outliers", "dbscan", "split", "fp_filter", "writing the outputs"):
        assert f"mtls detect: tree.las: {stage}" in text, stage
