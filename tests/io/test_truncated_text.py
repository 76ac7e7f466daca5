"""Text inputs cut in the middle of a line: a warning naming the file and the last complete line, or --strict."""

import logging

import pytest

import mtls.io as mio
from mtls.errors import DataFormatError
from mtls.io.strict import strict_text
from tests.conftest import run_mtls
from tests.fuzz.seeds import small_cloud as make_cloud  # its last column is a float time: a cut row parses


@pytest.fixture
def strict():
    with strict_text(True):
        yield


def cut_copy(src, dst, drop=3):
    dst.write_bytes(src.read_bytes()[:-drop])  # the last row loses its line end and a few characters
    return dst


@pytest.mark.parametrize("ext", [".csv", ".xyz", ".txt"])
def test_a_cut_text_cloud_is_reported(tmp_path, caplog, ext):
    full = mio.write(make_cloud(30), tmp_path / f"full{ext}")
    cut = cut_copy(full, tmp_path / f"cut{ext}")
    n_lines = full.read_text().count("\n")
    with caplog.at_level(logging.WARNING, logger="mtls"):
        cloud = mio.read(cut)
    assert cloud.n_points == 30  # the half row still parses: exactly what the warning is for
    msg = caplog.text
    assert "cut" + ext in msg and f"middle of line {n_lines}" in msg and f"last complete line is {n_lines - 1}" in msg
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="mtls"):
        mio.read(full)
    assert caplog.text == ""  # a whole file says nothing


def test_strict_makes_it_an_error(tmp_path, strict):
    cut = cut_copy(mio.write(make_cloud(10), tmp_path / "a.csv"), tmp_path / "b.csv")
    with pytest.raises(DataFormatError, match=r"b\.csv, line 11: .*--strict"):
        mio.read(cut)


def test_cut_nmea_track_and_boxes_are_reported(tmp_path, caplog, realdata):
    import datetime as dt

    from mtls.io.boxes import read_boxes_csv, write_boxes_csv
    from mtls.io.gnss import read_grap_track
    from tests.fuzz.seeds import make_seeds

    seeds = make_seeds(tmp_path / "s", realdata)
    track = cut_copy(seeds["grap_track"][0], tmp_path / "track.txt", drop=4)
    nmea = cut_copy(seeds["nmea"][0], tmp_path / "log.nmea", drop=5)
    boxes = cut_copy(write_boxes_csv(read_boxes_csv(seeds["boxes_csv"][0]), tmp_path / "b0.csv"), tmp_path / "b.csv")
    with caplog.at_level(logging.WARNING, logger="mtls"):
        read_grap_track(track, date=dt.date(2018, 8, 1))
        seeds["nmea"][1](nmea)
        read_boxes_csv(boxes)
    for name in ("track.txt", "log.nmea", "b.csv"):
        assert f"{name}: the file ends in the middle of line" in caplog.text, name


def test_strict_on_the_command_line(tmp_path):
    cut = cut_copy(mio.write(make_cloud(10), tmp_path / "a.csv"), tmp_path / "b.csv")
    loose = run_mtls("info", cut)
    assert loose.returncode == 0 and "middle of line 11" in loose.stderr
    tight = run_mtls("--strict", "info", cut)
    assert tight.returncode == 2 and "--strict" in tight.stderr
