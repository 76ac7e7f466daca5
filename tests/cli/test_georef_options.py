"""``mtls georef`` checks its options through the object a pipeline's ``[georef]`` table builds
(:class:`mtls.params.GeorefOptions`), and ``python -m mtls`` is the command line."""

import subprocess
import sys

import pytest

from tests.conftest import ROOT, run_mtls

RIG = ROOT / "examples" / "rig_grap.toml"


@pytest.mark.parametrize("option, value, key", [
    ("--time-offset-s", "abc", "time_offset_s"),  # neither "auto" nor seconds
    ("--time-offset-s", "nan", "time_offset_s"),  # not finite
    ("--max-gap-s", "-1", "max_gap_s"),  # a gap must be > 0 s
    ("--smooth-window", "0", "smooth_window"),  # at least one fix
])
def test_a_bad_georef_option_is_exit_2_naming_the_key_before_any_input_is_read(tmp_path, option, value, key):
    # the recordings do not exist: the options are refused before any file is opened
    r = run_mtls("georef", "--lidar", tmp_path / "missing.pcap", "--gnss", tmp_path / "missing.nmea", "--rig", RIG,
                 "-o", tmp_path / "out.las", option, value)
    assert r.returncode == 2, r.stderr
    assert f"The '{key}' parameter of GeorefOptions" in r.stderr and "internal error" not in r.stderr
    assert "missing.pcap" not in r.stderr
    assert not (tmp_path / "out.las").exists()


def test_python_dash_m_mtls_is_the_command_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mtls", "--version"], capture_output=True, text=True)
    q = run_mtls("--version")
    assert r.returncode == q.returncode == 0
    assert r.stdout == q.stdout and r.stdout.strip()
