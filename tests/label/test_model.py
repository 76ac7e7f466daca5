"""``mtls label --model``: the calibrated model's probability per detection, and the most uncertain first."""

import numpy as np

from mtls.calibrate.learn import cluster_table, save_model
from mtls.io import read
from mtls.io.labels import labelled_cloud
from mtls.label.session import Session


def test_with_a_model_the_most_uncertain_detection_comes_first(scene, scene_model, tmp_path):
    cloud, det, _ = scene
    model_path = save_model(scene_model, tmp_path / "model.skops")
    s = Session(cloud, det, tmp_path / "labels", model=model_path)
    try:
        cands = s.state.candidates
        # the model's own answer, computed here from the labelled cloud: P(fruit) of each detection's features
        pc, lab = read(cloud), labelled_cloud(det / "row.labels.las", whole=True)  # the ids of every point
        sel = np.asarray(lab["detection_id"]) >= 0
        ids, x, _ = cluster_table(pc.xyz[sel], np.asarray(pc["reflectance"], np.float64)[sel],
                                  np.asarray(lab["detection_id"])[sel], scene_model.params)
        classes = list(scene_model.fp_model.classes_)
        want = scene_model.fp_model.predict_proba(x)[:, classes.index(True)]
        assert np.allclose([cands[int(i)].probability for i in ids], want)
        doubt = [abs(cands[c].probability - 0.5) for c in s.state.order]
        assert doubt == sorted(doubt)  # most uncertain first
        assert all(2 <= cands[c].k_hint <= 4 for c in cands)
        s.act({"op": "reject", "cand": s.state.order[0], "rev": 0})
    finally:
        s.close()
    rows = (tmp_path / "labels" / "reviewed.csv").read_text().splitlines()[1:]
    probs = [float(r.split(",")[7]) for r in rows]
    assert len(probs) == len(cands) and all(0.0 <= p <= 1.0 for p in probs)
    again = Session(cloud, det, tmp_path / "labels", model=model_path)  # resumed: the same order, one reviewed
    try:
        assert again.state.order == s.state.order and again.state.reviewed == 1
    finally:
        again.journal.close()
