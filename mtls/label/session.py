"""One labelling session on files: the cloud, its detections, the journal and the state, and what the page asks.

:class:`Session` reads ``CLOUD`` and ``DIR/<stem>.labels.las`` (``mtls detect``'s labels: the candidates with their
``source_index`` into ``CLOUD``, whose SHA-256 they record, or a full copy: the same points
with ``detection_id``), makes one :class:`~mtls.label.state.Candidate` per detection (with ``model``: the
calibrated model's probability that it is a fruit, and its K), opens ``LABELS_DIR/journal.jsonl`` (a new one
naming the inputs and their SHA-256, or the existing one, which must name the same inputs) and replays it.
:meth:`Session.act` resolves an action from the page (the boxes a split, an add or a merge makes), checks it,
appends it to the journal, applies it and writes the labels set (:mod:`mtls.label.export`).
"""

from __future__ import annotations

import base64
import json
import logging
import os
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mtls.errors import InputError, SourceCloudError, UsageError
from mtls.label.boxes import CloudIndex, candidate_box, miss_sites, split_boxes
from mtls.label.export import write_labels
from mtls.label.journal import JOURNAL_NAME, Journal
from mtls.label.state import MAX_SPLIT, MIN_SPLIT, OPS, ActionError, Candidate, LabelState, union_box

__all__ = ["Session", "find_labels", "CROP_HALF_M", "MAX_CROP_POINTS", "validate_action"]

log = logging.getLogger(__name__)

CROP_HALF_M = 0.25  #: the crop around a candidate: a cube of 0.5 m
MAX_CROP_POINTS = 60_000  #: a crop holding more is thinned (every k-th point; the candidate's points all kept)
AUTOSAVE_S = 1.0  #: the server writes the labels set this long after the last action (and when anything reads it)
CROP_UNIT_M = 1e-5  #: a crop's coordinates travel as int16 in this unit about its centre (10 µm; +-0.33 m)
OVERVIEW_POINTS = 40_000  #: points of the row's top view (every k-th)
DEFAULT_FLOOR_PCT = 60.0  #: fruit-like reflectance when the detections do not record theirs (Table A1's R_th)
#: the fruit are near the detections: misses are looked for, and the top view drawn, within this of their boxes' span
#: (not on the ground or the next row the cloud also holds)
CANOPY_MARGIN_M = 0.5


def find_labels(cloud: str | os.PathLike[str], detections: str | os.PathLike[str]) -> Path:
    """The labelled cloud of ``cloud`` in ``detections`` (a folder: ``<stem>.labels.las``; or that file)."""
    from mtls.pipeline.inputs import output_stem

    d = Path(detections)
    if d.is_file():
        return d
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: no such folder (--detections is mtls detect's output folder)")
    for suffix in (".labels.las", ".labels.laz"):
        p = d / f"{output_stem(cloud)}{suffix}"
        if p.is_file():
            return p
    raise UsageError(f"{d}: no {output_stem(cloud)}.labels.las (run mtls detect {cloud} -o {d} first)")


def _floor_pct(labels_path: Path) -> float:
    """The reflectance threshold the detections were made with (their run.json), else Table A1's."""
    from mtls.pipeline.inputs import output_stem

    run = labels_path.with_name(f"{output_stem(labels_path)}.run.json")
    try:
        return float(json.loads(run.read_text(encoding="utf-8"))["params"]["reflectance_min_pct"])
    except (OSError, ValueError, KeyError, TypeError):
        return DEFAULT_FLOOR_PCT


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a, np.float32).tobytes()).decode("ascii")


def _b64_crop(offset_m: np.ndarray, reflectance_pct: np.ndarray, flag: np.ndarray) -> str:
    """A crop's points as 8 bytes each (base64): x, y, z as int16 in :data:`CROP_UNIT_M` about the centre, then
    one int16 holding round(R) (0-255) in its low byte and the flag in its high byte; little-endian."""
    q = np.empty((offset_m.shape[0], 4), "<i2")
    q[:, :3] = np.clip(np.round(offset_m / CROP_UNIT_M), -32767, 32767)
    q[:, 3] = np.clip(np.round(reflectance_pct), 0, 255).astype(np.int16) | (flag.astype(np.int16) << 8)
    return base64.b64encode(q.tobytes()).decode("ascii")


class Session:
    """A labelling session (see the module notes).

    Parameters
    ----------
    cloud
        The cloud to label (the one ``mtls detect`` read).
    detections
        ``mtls detect``'s output folder for it, or its ``.labels.las``.
    out
        ``LABELS_DIR`` (created).
    model
        A calibrated model file (``mtls train``): probabilities, K, and the most uncertain first.
    """

    def __init__(self, cloud: str | os.PathLike[str], detections: str | os.PathLike[str],
                 out: str | os.PathLike[str], *, model: str | os.PathLike[str] | None = None) -> None:
        from mtls.io import read
        from mtls.io.labels import read_labels
        from mtls.pipeline.inputs import output_stem
        from mtls.provenance import file_sha256

        self.cloud_path = Path(cloud)
        self.labels_path = find_labels(cloud, detections)
        self.out = Path(out)
        self.stem = output_stem(self.cloud_path)
        pc = read(self.cloud_path)
        if "reflectance" not in pc:
            raise InputError(f"{self.cloud_path}: no reflectance column (mtls label colours and fits by it)")
        labels = read_labels(self.labels_path)
        lab = labels.points
        if "detection_id" not in lab:
            raise InputError(f"{self.labels_path}: no detection_id column; give mtls detect's .labels.las")
        if labels.source is not None and labels.source_index is not None:  # the candidates: their ids onto CLOUD
            if file_sha256(self.cloud_path) != labels.source.sha256 or pc.n_points != labels.source.n_points:
                raise SourceCloudError(f"{self.labels_path} holds the detections of {labels.source.path} (SHA-256 "
                                       f"{labels.source.sha256[:16]}...), not of {self.cloud_path}: give that cloud")
            detection_id = np.full(pc.n_points, -1, np.int64)
            detection_id[labels.source_index] = np.asarray(lab["detection_id"], np.int64)
        elif lab.n_points != pc.n_points or not np.array_equal(lab.xyz, pc.xyz):
            raise InputError(f"{self.labels_path} holds other points than {self.cloud_path} ({lab.n_points} and "
                             f"{pc.n_points}): are these the detections of this cloud?")
        else:
            detection_id = np.asarray(lab["detection_id"], np.int64)
        self.crs = pc.crs
        self.xyz = pc.xyz
        self.reflectance = np.asarray(pc["reflectance"], np.float32)
        self.detection_id = detection_id
        self.floor_pct = _floor_pct(self.labels_path)
        self.index = CloudIndex(self.xyz, self.reflectance, self.floor_pct)
        self.model_path = Path(model) if model is not None else None
        self._order_pts = np.argsort(self.detection_id, kind="stable")
        ids, starts = np.unique(self.detection_id[self._order_pts], return_index=True)
        ends = [*starts[1:], len(self._order_pts)]
        self._groups = {int(i): self._order_pts[s:e] for i, s, e in zip(ids, starts, ends) if i >= 0}
        self.candidates = self._make_candidates()
        self._cand_ids = [c.id for c in self.candidates]
        self._cand_boxes = np.array([c.box for c in self.candidates], np.float64).reshape(-1, 6)
        self.inputs = {"cloud": {"path": str(self.cloud_path), "sha256": file_sha256(self.cloud_path)},
                       "detections": {"path": str(self.labels_path), "sha256": file_sha256(self.labels_path)}}
        if self.model_path is not None:
            self.inputs["model"] = {"path": str(self.model_path), "sha256": file_sha256(self.model_path)}
        self.out.mkdir(parents=True, exist_ok=True)
        self.journal = self._open_journal()
        try:
            self.state = LabelState.replay(self.candidates, self.journal.actions)
        except BaseException:
            self.journal.close()
            raise
        self.lock = threading.Lock()
        self._unsaved = False  #: an action is journalled whose labels set is not written yet
        self._timer: threading.Timer | None = None  #: the pending write of :meth:`save_soon`
        self.canopy = self._canopy()
        sites = miss_sites(self.index, self.detection_id >= 0, [])
        lo, hi = self.canopy
        self._miss_base = [m for m in sites if np.all((np.asarray(m) >= lo) & (np.asarray(m) <= hi))]

    # -- setting up ------------------------------------------------------------------------------------------------

    def points_of(self, cand: int) -> np.ndarray:
        """Indices of the points of detection ``cand``."""
        return self._groups[int(cand)]

    def _canopy(self) -> tuple[np.ndarray, np.ndarray]:
        """The span of the detections' boxes, widened by :data:`CANOPY_MARGIN_M` (the cloud's bounds without any)."""
        if not self.candidates:
            return self.xyz.min(axis=0), self.xyz.max(axis=0)
        b = np.array([c.box for c in self.candidates])
        return b[:, :3].min(axis=0) - CANOPY_MARGIN_M, b[:, 3:].max(axis=0) + CANOPY_MARGIN_M

    def _make_candidates(self) -> list[Candidate]:
        from mtls.cluster.features import cluster_features
        from mtls.cluster.split import predict_k_tree
        from mtls.params import DetectionParams

        sel = self.detection_id >= 0
        feats = cluster_features(self.xyz[sel], self.reflectance[sel], self.detection_id[sel])
        k = np.clip(predict_k_tree(feats, DetectionParams()), MIN_SPLIT, MAX_SPLIT)
        prob: np.ndarray | None = None
        if self.model_path is not None:
            prob, k = self._model_scores(sel, feats.ids)
        out = []
        for i, cid in enumerate(feats.ids.tolist()):
            f = {"n_points": int(feats.n_points[i]), "volume_m3": float(feats.volume_m3[i]),
                 "mean_reflectance_pct": float(feats.mean_reflectance_pct[i]), "psi": float(feats.psi[i])}
            out.append(Candidate(int(cid), tuple(float(v) for v in feats.centroid[i]),
                                 candidate_box(self.xyz[self.points_of(cid)], self.index), int(feats.n_points[i]), f,
                                 None if prob is None else float(prob[i]), int(k[i])))
        return out

    def _model_scores(self, sel: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P(fruit), K clipped to 2-4) per detection from the calibrated model's cluster models."""
        from mtls.calibrate.learn import cluster_table, load_model

        assert self.model_path is not None
        model = load_model(self.model_path)
        got, x, _ = cluster_table(self.xyz[sel], self.reflectance[sel].astype(np.float64), self.detection_id[sel],
                                  model.params)
        if not np.array_equal(got, ids):  # pragma: no cover - both are the ascending detection ids
            raise AssertionError("cluster ids differ")
        if len(got) == 0:
            return np.zeros(0), np.zeros(0, np.int64)
        classes = list(model.fp_model.classes_)
        prob = model.fp_model.predict_proba(x)[:, classes.index(True) if True in classes else -1]
        k = np.clip(np.asarray(model.k_model.predict(x), np.int64), MIN_SPLIT, MAX_SPLIT)
        return prob, k

    def _open_journal(self) -> Journal:
        path = self.out / JOURNAL_NAME
        if not path.exists():
            return Journal.create(path, {"inputs": self.inputs, "stem": self.stem, "candidates": len(self.candidates)})
        journal = Journal.open(path)
        want = {k: v["sha256"] for k, v in self.inputs.items()}
        have = {k: v.get("sha256") for k, v in journal.header.get("inputs", {}).items()}
        if want != have:
            journal.close()
            changed = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
            raise UsageError(f"{path} labels other inputs ({', '.join(changed)} differ from its header): give the "
                             "same cloud, detections and model, or another labels folder")
        return journal

    def close(self) -> None:
        """Write the labels and release the journal."""
        try:
            with self.lock:
                if self._timer is not None:
                    self._timer.cancel()
                self.save()
                self._unsaved = False
        finally:
            self.journal.close()

    # -- actions ---------------------------------------------------------------------------------------------------

    def save(self) -> dict[str, Path]:
        """Write the labels set (:func:`~mtls.label.export.write_labels`)."""
        return write_labels(self.state, self.out, self.stem, crs=self.crs,
                            record={"inputs": self.inputs, "floor_pct": self.floor_pct})

    def neighbour(self, cand: int) -> int | None:
        """The nearest other candidate that is pending or accepted (by centroid), or None."""
        ids = np.array([o for o, st in self.state.status.items() if o != cand and st in ("pending", "accepted")],
                       np.int64)
        if ids.size == 0:
            return None
        xyz = np.array([self.state.candidates[int(o)].centroid for o in ids])
        d = np.linalg.norm(xyz - np.asarray(self.state.candidates[cand].centroid), axis=1)
        return int(ids[np.lexsort((ids, d))[0]])

    def _median_edge(self) -> float:
        from mtls.label.boxes import DEFAULT_EDGE_M

        if not self.state.fruit:
            return DEFAULT_EDGE_M
        b = np.array([f.box for f in self.state.fruit.values()])
        return float(np.median(b[:, 3:] - b[:, :3]))

    def resolve(self, body: Mapping[str, Any]) -> dict[str, Any]:
        """The journal line of a page's action: the boxes it creates filled in (``body`` is validated)."""
        op = body["op"]
        a: dict[str, Any] = {k: body[k] for k in ("op", *OPS[op]) if k in body}
        st = self.state
        if op in ("accept", "split", "merge") and body["cand"] not in st.candidates:
            raise ActionError(f"cand: no candidate {body['cand']!r}")
        if op == "accept" and "box" not in a:
            a["box"] = list(st.candidates[body["cand"]].box)
        elif op == "split" and "boxes" not in a:
            cand = body["cand"]
            k = int(body.get("k", st.candidates[cand].k_hint))
            pts = self.xyz[self.points_of(cand)]
            if pts.shape[0] < k:
                raise ActionError(f"split: candidate {cand} has {pts.shape[0]} points, fewer than {k} fruit")
            a["boxes"] = [list(b) for b in split_boxes(pts, k)]
            a["k"] = k
        elif op == "merge":
            other = body.get("with", self.neighbour(body["cand"]))
            if other is None or other not in st.candidates:
                raise ActionError("merge: no neighbour to merge with")
            a["with"] = other
            fruit = st.fruit_of(other) if st.status[other] == "accepted" else []
            theirs = st.fruit[fruit[0]].box if len(fruit) == 1 else st.candidates[other].box
            a.setdefault("box", list(union_box(st.candidates[body["cand"]].box, theirs)))
        elif op == "add" and "box" not in a:
            at = body.get("at")
            if at is None:
                raise ActionError("add: give a box or the point clicked (at)")
            if len(at) == 2:  # a click in the top view: the fruit-like return nearest to it
                found = self.index.nearest_fruit_like(at)
                if found is None:
                    raise ActionError(f"add: no fruit-like return within 0.1 m of {at} in the top view")
                at = found.tolist()
            a["at"] = [float(v) for v in at]
            a["box"] = list(self.index.fit_box(at, default_edge_m=self._median_edge()))
        return a

    def act(self, body: Mapping[str, Any], *, save: bool = True) -> dict[str, Any]:
        """Validate, resolve, journal and apply one action of the page; returns the new summary.

        ``save=False`` leaves writing the labels set to the caller (the server writes it once the user pauses,
        :meth:`save_soon`); the journal line is written and fsynced before this returns either way.

        Raises
        ------
        ActionError
            When the action does not fit the state; StaleRevision when another tab wrote first.
        """
        validate_action(body)
        with self.lock:
            line = self.resolve(body)
            self.state.check(line)
            line["t"] = round(time.time(), 3)
            self.journal.append(line, seen=int(body["rev"]))
            self.state.apply(line)
            if save:
                self.save()
            else:
                self._unsaved = True
            return self.summary()

    def save_soon(self, delay_s: float = AUTOSAVE_S) -> None:
        """Write the labels set ``delay_s`` after the last call (each call restarts the wait): while the user acts
        faster than that, the answers do not share the machine with the writing; a pause writes it."""
        with self.lock:
            if self._timer is not None:
                self._timer.cancel()
            self._timer = threading.Timer(delay_s, self.save_now)
            self._timer.daemon = True
            self._timer.start()

    def save_now(self, *, force: bool = False) -> None:
        """Write the labels set if an action answered with ``save=False`` has not been written yet (or ``force``),
        under the session's lock: the pause of :meth:`save_soon`, the page's save, whatever reads the set."""
        with self.lock:
            if self._unsaved or force:
                self.save()
                self._unsaved = False

    def summary(self) -> dict[str, Any]:
        """The state, with the candidates' positions and review order (the page's model)."""
        s = self.state.summary()
        s["order"] = self.state.order
        return s

    # -- views -----------------------------------------------------------------------------------------------------

    def candidate_info(self, cand: int) -> dict[str, Any]:
        """A candidate's box, features, probability and K, its status and neighbour."""
        c = self.state.candidates[cand]
        return {"id": c.id, "centroid": list(c.centroid), "box": list(c.box), "n_points": c.n_points,
                "features": c.features, "probability": c.probability, "k_hint": c.k_hint,
                "status": self.state.status[cand], "neighbour": self.neighbour(cand)}

    def crop(self, centre: Any, cand: int | None = None) -> dict[str, Any]:
        """The points of the 0.5 m cube around ``centre`` (relative to it, 8 bytes each in base64: see
        :func:`_b64_crop`; flag 1 for ``cand``'s points, 2 for another candidate's, 0 else), and the candidates and
        fruit in it."""
        c = np.asarray(centre, np.float64).reshape(3)
        idx = self.index.crop(c, CROP_HALF_M)
        det = self.detection_id[idx]
        flag = np.where(det < 0, 0, np.where(det == (cand if cand is not None else -2), 1, 2)).astype(np.float32)
        if idx.size > MAX_CROP_POINTS:
            step = -(-idx.size // MAX_CROP_POINTS)
            keep = (np.arange(idx.size) % step == 0) | (flag == 1)
            idx, flag, det = idx[keep], flag[keep], det[keep]
        pts = _b64_crop(self.xyz[idx] - c, self.reflectance[idx], flag)
        lo, hi = c - CROP_HALF_M, c + CROP_HALF_M

        def meeting(boxes: np.ndarray) -> np.ndarray:
            b = boxes.reshape(-1, 6)
            return np.flatnonzero(np.all((b[:, 3:] >= lo) & (b[:, :3] <= hi), axis=1))

        near = [self._cand_ids[k] for k in meeting(self._cand_boxes)]
        fr = list(self.state.fruit.values())
        fruit = [fr[k].id for k in meeting(np.array([f.box for f in fr], np.float64))] if fr else []
        return {"centre": c.tolist(), "n": int(idx.size), "points": pts, "unit_m": CROP_UNIT_M, "cand": cand,
                "candidates": [{"id": k, "box": list(self.state.candidates[k].box), "status": self.state.status[k]}
                               for k in near],
                "fruit": fruit}

    def overview(self) -> dict[str, Any]:
        """The top view of the canopy (the detections' span, :data:`CANOPY_MARGIN_M` around it): every k-th point
        (x, y relative to the origin, R) and each candidate's position."""
        lo, hi = self.canopy
        inside = np.flatnonzero(np.all((self.xyz[:, :2] >= lo[:2]) & (self.xyz[:, :2] <= hi[:2]), axis=1))
        step = max(1, -(-inside.size // OVERVIEW_POINTS))
        sel = inside[::step]
        origin = np.maximum(lo, self.xyz.min(axis=0)) if self.xyz.size else np.zeros(3)
        top = np.minimum(hi, self.xyz.max(axis=0)) if self.xyz.size else np.zeros(3)
        pts = np.column_stack([self.xyz[sel, :2] - origin[:2], self.reflectance[sel]])
        return {"origin": origin.tolist(), "extent": (top - origin).tolist(), "n": int(sel.size), "points": _b64(pts),
                "candidates": {str(c.id): list(c.centroid) for c in self.state.candidates.values()}}

    def misses(self) -> list[list[float]]:
        """Places with fruit-like returns that no detection holds and no fruit box covers, largest first."""
        from mtls.label.boxes import in_box

        boxes = [f.box for f in self.state.fruit.values()]
        out = []
        for site in self._miss_base:
            p = np.asarray(site)[None, :]
            if not any(in_box(p, b)[0] for b in boxes):
                out.append(list(site))
        return out


def validate_action(body: Any) -> None:
    """Check a page's action body: its fields and their types (an :class:`ActionError` naming the field)."""
    if not isinstance(body, dict):
        raise ActionError(f"expected a JSON object; got {type(body).__name__}")
    op = body.get("op")
    if op not in OPS:
        raise ActionError(f"op: expected one of {', '.join(OPS)}; got {op!r}")
    allowed = {"op", "rev", "k", "at", *OPS[op]}
    extra = sorted(set(body) - allowed)
    if extra:
        raise ActionError(f"{op}: unknown field(s) {', '.join(extra)}")
    if not _is_int(body.get("rev")):
        raise ActionError(f"rev: expected the revision the page saw (an integer); got {body.get('rev')!r}")
    for key in ("cand", "fruit", "with"):
        if key in body and not _is_int(body[key]):
            raise ActionError(f"{key}: expected an integer id; got {body[key]!r}")
    required = {"accept": ("cand",), "reject": ("cand",), "split": ("cand",), "merge": ("cand",),
                "nudge": ("fruit", "delta_m"), "resize": ("fruit", "box"), "delete": ("fruit",)}.get(op, ())
    missing = [k for k in required if k not in body]
    if missing:
        raise ActionError(f"{op}: missing {', '.join(missing)}")
    if "k" in body and (not _is_int(body["k"]) or not MIN_SPLIT <= body["k"] <= MAX_SPLIT):
        raise ActionError(f"k: expected {MIN_SPLIT}-{MAX_SPLIT} fruit; got {body['k']!r}")
    if "at" in body and (not isinstance(body["at"], list) or len(body["at"]) not in (2, 3)
                         or not all(_is_number(v) for v in body["at"])):
        raise ActionError(f"at: expected [x, y, z] (or [x, y] in the top view); got {body['at']!r}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v))
