"""``main()`` called in a process that goes on (as the tests call it): it leaves that process as it found it."""

import logging
import signal

import mtls.io as mio
from mtls.cli.main import main
from mtls.io.strict import strict_text_enabled
from tests.conftest import make_cloud, run_mtls


def test_main_restores_the_logger_the_strict_flag_and_the_signal_handlers(tmp_path, capsys):
    logger = logging.getLogger("mtls")
    before = (logger.handlers[:], logger.level, logger.propagate, strict_text_enabled(),
              signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    src = mio.write(make_cloud(5), tmp_path / "a.npz")
    assert main(["-vv", "--strict", "convert", str(src), str(tmp_path / "b.las")]) == 0
    assert "wrote 5 points" in capsys.readouterr().err  # -vv reached the logger while main ran
    assert main(["--strict", "info", str(tmp_path / "missing.las")]) == 2  # an error return restores it too
    after = (logger.handlers[:], logger.level, logger.propagate, strict_text_enabled(),
             signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    assert after == before


def test_run_mtls_gives_what_a_process_gives(tmp_path):
    """The in-process runner's exit code, stdout and stderr, by hand from the command's documented behaviour."""
    src = mio.write(make_cloud(7), tmp_path / "a.npz")
    r = run_mtls("-v", "convert", src, tmp_path / "b.las")
    assert r.returncode == 0 and r.stdout == "" and "wrote 7 points" in r.stderr
    r = run_mtls("info", tmp_path / "missing.las")
    assert r.returncode == 2 and r.stderr.startswith("mtls: error: ") and r.stderr.count("\n") == 1
    r = run_mtls("info", src)
    assert r.returncode == 0 and "7" in r.stdout and r.stderr == ""
