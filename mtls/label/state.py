"""What a labelling session knows: the candidates in review order, their status, the fruit boxes, and the actions.

A *candidate* is one detection of ``mtls detect`` (its points, its box, its features and, with a calibrated model,
the model's probability that it is a fruit). The user reviews each: **accept** (one fruit, its box),
**reject** (not a fruit), **split** (2-4 fruit, boxes proposed by the splitter), **merge** with a neighbour (one
fruit over both). Fruit boxes are then **nudged** or **resized**; a missed fruit is **added** where the user
clicks; a fruit is **deleted**; **undo** takes back the last action not yet undone. Every action is one line of
the journal (:mod:`mtls.label.journal`) holding everything it needs (the boxes it creates, resolved by the
server), so replaying the journal on the same candidates gives the same state, fruit ids included.

Order (:func:`review_order`): with a model, the most uncertain candidate first (probability nearest 0.5, active
learning); without, along the row (the principal horizontal axis of the candidates), then bottom to top.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mtls.errors import InputError

__all__ = ["Candidate", "Fruit", "LabelState", "ActionError", "OPS", "review_order", "check_box", "STATUSES",
           "MAX_SPLIT", "MIN_SPLIT"]

#: every action, with the fields it must carry (besides ``op``; the server adds ``rev`` and ``t``)
OPS: dict[str, tuple[str, ...]] = {
    "accept": ("cand", "box"), "reject": ("cand",), "split": ("cand", "boxes"), "merge": ("cand", "with", "box"),
    "nudge": ("fruit", "delta_m"), "resize": ("fruit", "box"), "add": ("box",), "delete": ("fruit",), "undo": (),
}
#: a candidate's status: pending (not reviewed yet) or what the review made of it
STATUSES = ("pending", "accepted", "rejected", "split", "merged")
MIN_SPLIT, MAX_SPLIT = 2, 4  #: the fruit a split makes
#: the largest fruit box edge accepted, m (an apple is under 0.12 m; a box of a metre is a slip of the mouse)
MAX_BOX_EDGE_M = 0.5
MAX_NUDGE_M = 0.2  #: the largest single nudge, m


class ActionError(InputError):
    """An action that does not fit the state (an unknown candidate, one already reviewed, a bad box)."""


@dataclass(frozen=True)
class Candidate:
    """One detection to review."""

    id: int  #: the detection id (``detection_id`` in the labelled cloud, ``id`` in the detections CSV)
    centroid: tuple[float, ...]  #: x, y, z
    box: tuple[float, ...]  #: xmin, ymin, zmin, xmax, ymax, zmax of its points, padded (m, the cloud's CRS)
    n_points: int
    features: dict[str, float] = field(default_factory=dict)  #: the detections CSV's row
    probability: float | None = None  #: the model's P(fruit), with --model
    k_hint: int = 2  #: the fruit a split proposes first (the model's K, else the decision tree's, at least 2)


@dataclass(frozen=True)
class Fruit:
    """One labelled fruit: its box and where it came from."""

    id: int
    box: tuple[float, ...]  #: xmin, ymin, zmin, xmax, ymax, zmax
    source: str  #: "accept", "split", "merge" or "add"
    cand: int | None  #: the candidate it came from (None for an added fruit)


def check_box(value: Any, what: str = "box") -> tuple[float, ...]:
    """A box as 6 finite floats, min below max, no edge over :data:`MAX_BOX_EDGE_M`; else :class:`ActionError`."""
    if not isinstance(value, (list, tuple)) or len(value) != 6:
        raise ActionError(f"{what}: expected [xmin, ymin, zmin, xmax, ymax, zmax]; got {value!r}")
    try:
        box = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ActionError(f"{what}: expected 6 numbers; got {value!r}") from None
    if not all(np.isfinite(box)):
        raise ActionError(f"{what}: a corner is not finite ({value!r})")
    edges = [box[k + 3] - box[k] for k in range(3)]
    if min(edges) <= 0:
        raise ActionError(f"{what}: each max must exceed its min; got {value!r}")
    if max(edges) > MAX_BOX_EDGE_M:
        raise ActionError(f"{what}: an edge of {max(edges):.3f} m, above the {MAX_BOX_EDGE_M} m a fruit box may have")
    return box


def union_box(a: Iterable[float], b: Iterable[float]) -> tuple[float, ...]:
    """The smallest box holding boxes ``a`` and ``b``."""
    x, y = tuple(a), tuple(b)
    return tuple(min(x[k], y[k]) for k in range(3)) + tuple(max(x[k], y[k]) for k in range(3, 6))


def review_order(candidates: list[Candidate]) -> list[int]:
    """Candidate ids in the order to review (see the module notes); ties keep id order."""
    if not candidates:
        return []
    ids = np.array([c.id for c in candidates], np.int64)
    xyz = np.array([c.centroid for c in candidates], np.float64)
    along = np.zeros(len(candidates))
    if len(candidates) > 1:
        xy = xyz[:, :2] - xyz[:, :2].mean(axis=0)
        _, _, vt = np.linalg.svd(xy, full_matrices=False)
        axis = vt[0] if vt[0][np.argmax(np.abs(vt[0]))] > 0 else -vt[0]  # one sign for the same row
        along = np.round(xy @ axis, 2)  # centimetre bins along the row, then bottom to top
    probs = [c.probability for c in candidates]
    if all(p is not None for p in probs):
        doubt = np.round(np.abs(np.array(probs, np.float64) - 0.5), 6)
        order = np.lexsort((ids, xyz[:, 2], along, doubt))
    else:
        order = np.lexsort((ids, xyz[:, 2], along))
    return [int(i) for i in ids[order]]


@dataclass
class _Undo:
    """What one action changed: the previous value of each entry it touched (None: the entry did not exist)."""

    status: dict[int, str] = field(default_factory=dict)
    fruit: dict[int, Fruit | None] = field(default_factory=dict)
    next_fruit: int = 0


class LabelState:
    """The review state: candidates, their status, the fruit; built by applying the journal's actions in order."""

    def __init__(self, candidates: Iterable[Candidate]) -> None:
        self.candidates: dict[int, Candidate] = {c.id: c for c in candidates}
        self.order = review_order(list(self.candidates.values()))
        self.status: dict[int, str] = dict.fromkeys(self.order, "pending")
        self.fruit: dict[int, Fruit] = {}
        self.next_fruit = 1
        self.revision = 0
        self.counts: dict[str, int] = dict.fromkeys(OPS, 0)  #: actions applied, by kind (undone ones included)
        self._undo: list[_Undo] = []

    # -- queries ---------------------------------------------------------------------------------------------------

    @property
    def reviewed(self) -> int:
        """Candidates no longer pending."""
        return sum(s != "pending" for s in self.status.values())

    def fruit_of(self, cand: int) -> list[int]:
        """The fruit ids made from candidate ``cand``."""
        return [f.id for f in self.fruit.values() if f.cand == cand]

    def next_pending(self, after: int | None = None) -> int | None:
        """The first pending candidate in review order (after candidate ``after``, wrapping), or None."""
        start = self.order.index(after) + 1 if after in self.candidates else 0
        n = len(self.order)
        for k in range(n):
            c = self.order[(start + k) % n]
            if self.status[c] == "pending":
                return c
        return None

    def summary(self) -> dict[str, Any]:
        """The state as JSON-ready data (what the page draws)."""
        return {
            "revision": self.revision, "reviewed": self.reviewed, "total": len(self.order),
            "status": {str(c): s for c, s in self.status.items()},
            "fruit": [{"id": f.id, "box": list(f.box), "source": f.source, "cand": f.cand}
                      for f in sorted(self.fruit.values(), key=lambda f: f.id)],
            "can_undo": bool(self._undo), "next": self.next_pending(),
        }

    # -- actions ---------------------------------------------------------------------------------------------------

    def _cand(self, action: Mapping[str, Any], key: str = "cand", pending: bool = True) -> int:
        value = action.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or value not in self.candidates:
            raise ActionError(f"{key}: no candidate {value!r}")
        if pending and self.status[value] != "pending":
            raise ActionError(f"candidate {value} is already {self.status[value]} (undo first)")
        return value

    def _fruit_id(self, action: Mapping[str, Any]) -> int:
        value = action.get("fruit")
        if not isinstance(value, int) or isinstance(value, bool) or value not in self.fruit:
            raise ActionError(f"fruit: no fruit {value!r}")
        return value

    def _new_fruit(self, undo: _Undo, box: tuple[float, ...], source: str, cand: int | None) -> int:
        fid = self.next_fruit
        self.next_fruit += 1
        undo.fruit.setdefault(fid, None)
        self.fruit[fid] = Fruit(fid, box, source, cand)
        return fid

    def _set_status(self, undo: _Undo, cand: int, status: str) -> None:
        undo.status.setdefault(cand, self.status[cand])
        self.status[cand] = status

    def _set_fruit(self, undo: _Undo, fid: int, fruit: Fruit | None) -> None:
        undo.fruit.setdefault(fid, self.fruit.get(fid))
        if fruit is None:
            del self.fruit[fid]
        else:
            self.fruit[fid] = fruit

    def check(self, action: Mapping[str, Any]) -> None:
        """Raise :class:`ActionError` when ``action`` would not apply (the state is left as it is)."""
        self._apply(action, dry_run=True)

    def apply(self, action: Mapping[str, Any]) -> None:
        """Apply one action (a journal line); raises :class:`ActionError` and changes nothing when it does not fit."""
        self._apply(action, dry_run=False)

    def _apply(self, action: Mapping[str, Any], *, dry_run: bool) -> None:
        op = action.get("op")
        if op not in OPS:
            raise ActionError(f"op: expected one of {', '.join(OPS)}; got {op!r}")
        missing = [k for k in OPS[str(op)] if k not in action]
        if missing:
            raise ActionError(f"{op}: missing {', '.join(missing)}")
        undo = _Undo(next_fruit=self.next_fruit)
        if op == "undo":
            if not self._undo:
                raise ActionError("undo: nothing to undo")
            if not dry_run:
                self._revert(self._undo.pop())
                self._done(str(op))
            return
        changes = self._changes(str(op), action)
        if dry_run:
            return
        for kind, key, value in changes:
            if kind == "status":
                self._set_status(undo, key, value)
            elif kind == "fruit":
                self._set_fruit(undo, key, value)
            else:  # a new fruit: (box, source, cand)
                self._new_fruit(undo, *value)
        self._undo.append(undo)
        self._done(str(op))

    def _changes(self, op: str, a: Mapping[str, Any]) -> list[tuple[str, Any, Any]]:
        """The changes an action makes, checked before any is made: (status, cand, s) | (fruit, id, Fruit|None) |
        (new, None, (box, source, cand))."""
        if op == "accept":
            c = self._cand(a)
            return [("status", c, "accepted"), ("new", None, (check_box(a["box"]), "accept", c))]
        if op == "reject":
            return [("status", self._cand(a), "rejected")]
        if op == "split":
            c = self._cand(a)
            boxes = a["boxes"]
            if not isinstance(boxes, list) or not MIN_SPLIT <= len(boxes) <= MAX_SPLIT:
                raise ActionError(f"split: expected {MIN_SPLIT}-{MAX_SPLIT} boxes; got {boxes!r}")
            return [("status", c, "split")] + [("new", None, (check_box(b, f"boxes[{k}]"), "split", c))
                                                for k, b in enumerate(boxes)]
        if op == "merge":
            c = self._cand(a)
            other = self._cand(a, "with", pending=False)
            if other == c:
                raise ActionError("merge: a candidate cannot merge with itself")
            box = check_box(a["box"])
            if self.status[other] == "pending":
                return [("status", c, "merged"), ("status", other, "merged"), ("new", None, (box, "merge", c))]
            fruit = self.fruit_of(other)
            if self.status[other] != "accepted" or len(fruit) != 1:
                raise ActionError(f"merge: candidate {other} is {self.status[other]}; merge with a pending or an "
                                  "accepted neighbour")
            old = self.fruit[fruit[0]]
            return [("status", c, "merged"), ("fruit", old.id, Fruit(old.id, box, "merge", old.cand))]
        if op in ("nudge", "resize"):
            fid = self._fruit_id(a)
            old = self.fruit[fid]
            if op == "resize":
                box = check_box(a["box"])
            else:
                d = a["delta_m"]
                if (not isinstance(d, list) or len(d) != 3
                        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in d)
                        or not all(np.isfinite(d)) or max(abs(float(v)) for v in d) > MAX_NUDGE_M):
                    raise ActionError(f"nudge: delta_m must be 3 numbers of at most {MAX_NUDGE_M} m; got {d!r}")
                box = tuple(old.box[k] + float(d[k % 3]) for k in range(6))
            return [("fruit", fid, Fruit(fid, box, old.source, old.cand))]
        if op == "add":
            return [("new", None, (check_box(a["box"]), "add", None))]
        if op == "delete":
            fid = self._fruit_id(a)
            return [("fruit", fid, None)]
        raise AssertionError(op)  # pragma: no cover - OPS and this function list the same ops

    def _revert(self, undo: _Undo) -> None:
        for cand, status in undo.status.items():
            self.status[cand] = status
        for fid, fruit in undo.fruit.items():
            if fruit is None:
                self.fruit.pop(fid, None)
            else:
                self.fruit[fid] = fruit
        self.next_fruit = undo.next_fruit

    def _done(self, op: str) -> None:
        self.revision += 1
        self.counts[op] += 1

    @classmethod
    def replay(cls, candidates: Iterable[Candidate], actions: Iterable[Mapping[str, Any]]) -> LabelState:
        """The state after ``actions`` (the journal's, in order) on ``candidates``.

        Raises
        ------
        ActionError
            Naming the revision of an action that does not apply (a journal of other candidates).
        """
        state = cls(candidates)
        for action in actions:
            try:
                state.apply(action)
            except ActionError as exc:
                raise ActionError(f"journal revision {action.get('rev')}: {exc}") from None
        return state
