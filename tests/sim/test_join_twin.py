"""The join of the views of one fruit on the paper twin (issue 25, item 4): fewer second detections, a higher F1.

Measured by benchmarks/join_spread.py over the paper twin's seeds 1-6 (both sides as the GNSS placed them, each
tree's points with their side's point_source_id, against the labeller's boxes; the three trees' counts pooled),
S+M2+FPr without -> with the join: FDR_ID 24.1 -> 9.8, 18.4 -> 7.1, 9.3 -> 6.4, 26.1 -> 10.8, 11.8 -> 8.2,
22.4 -> 12.7 %; row-mean F1 +0.053, +0.037, +0.009, +0.054, +0.008, +0.026; Success_ID 0.3-3.1 points lower (the
joins of two apples, and duplicates that had identified a neighbour). The gate keeps a margin below each.
"""

from __future__ import annotations

import numpy as np
import pytest

from mtls.cluster.detect import detect
from mtls.evaluate.metrics import evaluate_points
from mtls.evaluate.sweep import pooled_scores
from mtls.params import DetectionParams
from mtls.pipeline.twincheck import twin_trees
from mtls.sim.config import preset


@pytest.mark.slow
def test_the_join_removes_second_detections_on_the_paper_twin(paper_twin):
    trees = twin_trees(paper_twin(2), preset("paper").scene.tree_spacing_m)
    rows = {}
    for join in ("none", "passes"):
        per = [evaluate_points(t.xyz, detect(t, DetectionParams(join=join)).labels, b) for t, b in trees]
        rows[join] = (pooled_scores([s.as_dict() for s in per]), float(np.mean([s.f1 for s in per])))
    (paper, f1_paper), (joined, f1_joined) = rows["none"], rows["passes"]
    print(f"\nseed 2: FDR_ID {100 * paper.fdr_id:.1f} -> {100 * joined.fdr_id:.1f} %, Success_ID "
          f"{100 * paper.success_id:.1f} -> {100 * joined.success_id:.1f} %, F1 {f1_paper:.3f} -> {f1_joined:.3f}")
    assert joined.fdr_id <= 0.13 and joined.fdr_id <= paper.fdr_id - 0.02
    assert f1_joined >= f1_paper + 0.005
    assert joined.success_id >= paper.success_id - 0.04
