"""Model files load without running code: pickles are refused, skops files naming untrusted types too."""

import os
import pickle
import zipfile

import numpy as np
import pytest
from sklearn.ensemble import RandomForestClassifier

from mtls.calibrate.learn import load_model
from mtls.calibrate.modelfile import MODEL_FORMAT, read_model_file, write_model_file
from mtls.cli.main import main
from mtls.errors import DataFormatError


class Payload:
    """Unpickling this creates a file: the proof that a pickle ran code."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_malicious_pickle_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "model.pkl"
    evil.write_bytes(pickle.dumps({"mtls_model": 2, "model": Payload(str(marker))}))
    with pytest.raises(DataFormatError, match="pickle.*runs any code"):
        load_model(evil)
    assert not marker.exists()
    assert main(["-q", "detect", str(evil), "-o", str(tmp_path / "o"), "--model", str(evil)]) == 2
    assert not marker.exists()
    pickle.loads(evil.read_bytes())  # the file really is armed: a plain unpickle runs it
    assert marker.exists()


def test_a_skops_file_naming_an_untrusted_type_is_refused_before_it_is_built(tmp_path):
    import skops.io as sio

    marker = tmp_path / "pwned"
    path = tmp_path / "evil.skops"
    sio.dump({"mtls_model": MODEL_FORMAT, "x": Payload(str(marker))}, path)
    with pytest.raises(DataFormatError, match="does not trust.*Payload"):
        read_model_file(path)
    assert not marker.exists()


def test_round_trip_of_estimators_and_format_checks(tmp_path):
    x = np.random.default_rng(0).normal(size=(200, 3))
    y = (x[:, 0] > 0).astype(int)
    rf = RandomForestClassifier(n_estimators=5, random_state=0).fit(x, y)
    path = write_model_file({"m": rf, "note": "ok"}, tmp_path / "m.skops")
    back = read_model_file(path)
    np.testing.assert_array_equal(back["m"].predict_proba(x), rf.predict_proba(x))
    assert back["note"] == "ok" and not list(tmp_path.glob(".*part*"))
    with zipfile.ZipFile(path) as z:  # a zip of JSON and arrays, no pickle inside
        assert "schema.json" in z.namelist()
    old = write_model_file({}, tmp_path / "old.skops")
    import skops.io as sio

    sio.dump({"mtls_model": MODEL_FORMAT - 1}, old)
    with pytest.raises(DataFormatError, match=f"expected {MODEL_FORMAT}"):
        read_model_file(old)
    cut = tmp_path / "cut.skops"
    cut.write_bytes(path.read_bytes()[: os.path.getsize(path) // 2])
    with pytest.raises(DataFormatError, match="cut.skops"):
        read_model_file(cut)


@pytest.mark.slow
def test_convert_a_legacy_pickle_model(tmp_path, trained_model):
    import dataclasses

    legacy = tmp_path / "legacy.pkl"
    legacy.write_bytes(pickle.dumps({"mtls_model": 2, "model": dataclasses.replace(trained_model, format_version=2)}))
    new = tmp_path / "new.skops"
    assert main(["-q", "train", "--convert", str(legacy), "-o", str(new)]) == 0
    back = load_model(new)
    assert back.format_version == MODEL_FORMAT and back.params == trained_model.params


@pytest.fixture(scope="module")
def trained_model(scene_model):
    return scene_model  # trained once per test run (tests/conftest.py)
