"""A scripted labeller who knows the twin's truth: what a careful person decides for each candidate, and the checks.

The truth is the twin's: each return of the georeferenced cloud matched to its true return (same laser, same time,
:func:`mtls.sim.compare.match_to_truth`) and so to its apple. An apple is *visible*, and is labelled, when the
cloud holds at least :data:`MIN_VISIBLE` of its returns (fewer cannot be hit by a box: the paper's 10 points).

The decisions, per candidate: its points' apples with at least :data:`MIN_VISIBLE` returns in it are the apples it
shows; none -> reject (not a fruit); two or more that no earlier fruit holds -> split into that many (at most 4);
only apples an earlier fruit holds -> merge with the candidate that made it; else accept. A fruit box *covers* an
apple when it holds at least half of the apple's returns and at least :data:`MIN_VISIBLE` of them (a detection over
the apple's returns then has IoD >= 0.5 and hits the box). Boxes that do not cover their apple are set to the apple's
returns' box (one resize each); apples no box covers at the end are added where they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mtls.io import read
from mtls.label.boxes import in_box, points_box
from mtls.sim.compare import match_to_truth

MIN_VISIBLE = 10


@dataclass
class Truth:
    """Per return of the cloud, its apple (-1: none); the visible apples and their returns."""

    xyz: np.ndarray
    apple: np.ndarray
    members: dict[int, np.ndarray]  #: visible apple id -> indices of its returns

    @classmethod
    def of(cls, cloud_path: Path, truth_las: Path) -> Truth:
        cloud = read(cloud_path)
        idx, ok = match_to_truth(cloud, read(truth_las))
        truth = read(truth_las)
        apple = np.full(cloud.n_points, -1, np.int64)
        apple[ok] = truth["apple_id"][idx[ok]]
        ids, inv, counts = np.unique(apple, return_inverse=True, return_counts=True)
        order = np.argsort(inv, kind="stable")
        starts = np.r_[0, np.cumsum(counts)]
        members = {int(a): order[starts[k]:starts[k + 1]] for k, a in enumerate(ids)
                   if a >= 0 and counts[k] >= MIN_VISIBLE}
        visible = np.isin(apple, list(members))
        return cls(cloud.xyz, np.where(visible, apple, -1), members)

    def apples_in(self, points: np.ndarray) -> list[int]:
        """The visible apples with at least MIN_VISIBLE of these returns, most returns first."""
        a = self.apple[points]
        ids, counts = np.unique(a[a >= 0], return_counts=True)
        keep = counts >= MIN_VISIBLE
        return [int(i) for i in ids[keep][np.argsort(-counts[keep], kind="stable")]]

    def covers(self, box, apple: int) -> bool:
        inside = int(in_box(self.xyz[self.members[apple]], box).sum())
        return inside >= MIN_VISIBLE and inside >= 0.5 * self.members[apple].size

    def box_of(self, apple: int) -> list[float]:
        """The box a person draws around the apple's returns."""
        return list(points_box(self.xyz[self.members[apple]]))

    def centre_point(self, apple: int) -> np.ndarray:
        """The apple's return nearest to its returns' mean (where a person clicks)."""
        p = self.xyz[self.members[apple]]
        return p[np.argmin(np.linalg.norm(p - p.mean(axis=0), axis=1))]

    def labelled_cloud(self, cloud_path: Path, out: Path) -> Path:
        """The cloud with ``detection_id`` = the visible apple of each return: a perfect detector's labels."""
        from mtls.io import write

        return write(read(cloud_path).with_columns(detection_id=self.apple.astype(np.int32)), out)


def decide(truth: Truth, points: np.ndarray, claimed: dict[int, int]) -> tuple[str, int | None]:
    """("accept"|"reject", None), ("split", k) or ("merge", candidate) for a candidate's returns."""
    apples = truth.apples_in(points)
    if not apples:
        return "reject", None
    new = [a for a in apples if a not in claimed]  # an apple an earlier fruit holds gets no second box
    if len(new) >= 2:
        return "split", min(len(new), 4)
    if not new:
        return "merge", claimed[apples[0]]
    return "accept", None


def uncovered(truth: Truth, fruit: list[dict]) -> list[int]:
    """The visible apples left without a box of their own: a maximum matching of apples to the boxes that cover
    them (one box covering two apples counts for one), and the apples it leaves out."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import maximum_bipartite_matching

    apples = list(truth.members)
    if not fruit:
        return apples
    cover = np.array([[truth.covers(f["box"], a) for f in fruit] for a in apples], np.int8).reshape(len(apples), -1)
    match = maximum_bipartite_matching(csr_matrix(cover), perm_type="column")
    return [a for a, m in zip(apples, match) if m < 0]


def fixes(truth: Truth, fruit: list[dict], apples: list[int]) -> list[tuple[int, list[float]]]:
    """(fruit id, box) resizes that make each of ``apples`` covered by one of ``fruit`` (matched by shared returns)."""
    out = []
    free = list(fruit)
    for a in apples:
        if any(truth.covers(f["box"], a) for f in free):
            f = next(f for f in free if truth.covers(f["box"], a))
        else:
            shared = [int(in_box(truth.xyz[truth.members[a]], f["box"]).sum()) for f in free]
            if not free:
                break
            f = free[int(np.argmax(shared))]
            out.append((f["id"], truth.box_of(a)))
        free.remove(f)
    return out


def label_by_api(session, truth: Truth) -> dict[str, int]:
    """Label a whole session through :meth:`Session.act` as the scripted labeller; returns the actions by kind."""
    claimed: dict[int, int] = {}
    counts: dict[str, int] = {}

    def act(**a):
        a["rev"] = session.state.revision
        session.act(a)
        counts[a["op"]] = counts.get(a["op"], 0) + 1

    for cand in list(session.state.order):
        if session.state.status[cand] != "pending":
            continue
        op, arg = decide(truth, session.points_of(cand), claimed)
        if op == "merge" and session.state.status[arg] != "accepted":
            op = "reject"  # a fragment of an apple that a split already boxed: not a fruit of its own
        if op == "merge":
            act(op="merge", cand=cand, **{"with": arg})
            continue
        if op == "split":
            act(op="split", cand=cand, k=arg)
        else:
            act(op=op, cand=cand)
        if op == "reject":
            continue
        apples = [a for a in truth.apples_in(session.points_of(cand)) if a not in claimed]
        made = [f for f in session.summary()["fruit"] if f["cand"] == cand]
        for fid, box in fixes(truth, made, apples):
            act(op="resize", fruit=fid, box=box)
        for a in apples:
            claimed.setdefault(a, cand)
    for a in uncovered(truth, session.summary()["fruit"]):
        act(op="add", at=[float(v) for v in truth.centre_point(a)])
        new = max(session.state.fruit)
        if not truth.covers(session.state.fruit[new].box, a):
            act(op="resize", fruit=new, box=truth.box_of(a))
    return counts
