"""Parameter sweeps of the detector against truth boxes, each stage run once per distinct setting.

A sweep is a list of :class:`Combination` (detector parameters, split method, FP filter on or
off), built from a grid by :func:`expand_grid`: lists of values (every combination, in the
grid's key order, the last key fastest), ranges ``{min, max, step}``, or ranges and lists drawn
at random (``random=N`` with an explicit ``seed``). Keys are ``detect.<field>`` for any field of
:class:`~mtls.params.DetectionParams`, ``split`` (``none``, ``m1``, ``m2``, ``m3``) and
``fp_filter`` (``true``/``false``); a scalar fixes a key.

:func:`sweep_cloud` runs the combinations on one cloud through the detector's four stages
(:func:`~mtls.cluster.detect.detector_points` ... :func:`~mtls.cluster.detect.detector_result`):
the threshold and outlier removal run once per distinct value of their parameters, DBSCAN once
per distinct value of its own and those, the splitter once per distinct split setting on those
clusters, and the FP filter on the split clusters. Each result equals that of
:func:`~mtls.cluster.detect.detect` with the same settings (tested).

Fig. 7a of Gené-Mola et al. (2019) is the sweep of R_th with FP removal off:
:func:`threshold_sweep`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mtls.cloud import Boxes, PointCloud
from mtls.cluster.detect import (
    detector_points,
    detector_result,
    detector_segments,
    detector_split,
    stage_key,
)
from mtls.enums import SplitMethod
from mtls.errors import ConfigError, MtlsError
from mtls.evaluate.metrics import Scores, evaluate_points, score_counts
from mtls.params import DetectionParams, EvaluateOptions, check_fp_filter, check_split, params_from_mapping

__all__ = ["Combination", "Range", "parse_grid", "expand_grid", "sweep_cloud", "pooled_scores", "threshold_sweep",
           "SCORE_COLUMNS", "SPLITS", "parse_param_shorthand", "format_value"]

SPLITS = SplitMethod.choices()
#: the Section 2.4 metrics every sweep row carries, in this order
SCORE_COLUMNS = ("gt", "n_detections", "tp_l", "fp_l", "tp_id", "fp_id", "multi_detections", "success_l", "fdr_l",
                 "success_id", "fdr_id", "precision", "recall", "f1")
_DETECT_FIELDS = {f.name: f for f in dataclasses.fields(DetectionParams)}


@dataclass(frozen=True)
class Range:
    """A range of a swept key: ``min`` to ``max`` inclusive, by ``step`` (a grid) or drawn (``--random``)."""

    min: float
    max: float
    step: float | None = None
    integer: bool = False

    def values(self) -> list[float]:
        """The grid of the range: min, min + step, ... up to max (within 1e-9 of a step)."""
        if self.step is None:
            raise ValueError("a range without a step has no grid")
        n = int(math.floor((self.max - self.min) / self.step + 1e-9)) + 1
        vals = [self.min + i * self.step for i in range(n)]
        return [int(round(v)) if self.integer else round(v, 12) for v in vals]

    def draw(self, rng: np.random.Generator) -> float | int:
        if self.integer:
            return int(rng.integers(int(self.min), int(self.max) + 1))
        return float(rng.uniform(self.min, self.max))


@dataclass(frozen=True)
class Combination:
    """One setting of a sweep: the detector's parameters, the split method and the FP filter."""

    index: int
    params: DetectionParams
    split: str
    fp_filter: bool
    values: tuple[tuple[str, Any], ...]  #: the swept keys and their values, in the grid's order

    def __post_init__(self) -> None:
        if not isinstance(self.params, DetectionParams):
            raise ConfigError(f"The 'params' parameter of Combination must be an instance of 'DetectionParams'. "
                              f"Got {self.params!r} instead.", key="params")
        object.__setattr__(self, "split", check_split(self.split, owner="Combination"))
        check_fp_filter(self.fp_filter, owner="Combination")

    def label(self) -> str:
        """``detect.reflectance_min_pct=60, split=m2`` (the swept values only)."""
        return ", ".join(f"{k}={format_value(v)}" for k, v in self.values) or "defaults"

    def settings(self) -> dict[str, Any]:
        """Every setting (the resolved ``[detect]`` table, ``split``, ``fp_filter``), JSON-ready."""
        return {"detect": dataclasses.asdict(self.params), "split": self.split, "fp_filter": self.fp_filter}


def format_value(v: Any) -> str:
    """A swept value as a sweep file writes it: ``true``/``false``, floats by ``:g``, the rest as text."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _check_key(key: str, path: Any) -> None:
    if key in ("split", "fp_filter"):
        return
    if key.startswith("detect.") and key[len("detect."):] in _DETECT_FIELDS:
        return
    known = ["split", "fp_filter"] + [f"detect.{k}" for k in _DETECT_FIELDS]
    raise ConfigError(f"unknown sweep key {key!r}; known keys: {', '.join(known)}", key=key, path=path)


def _flatten(doc: dict[str, Any], prefix: str = "", *, path: Any = None) -> dict[str, Any]:
    """The grid's keys as ``detect.<field>``, ``split`` and ``fp_filter`` (``detect.split`` and
    ``detect.fp_filter``, or ``split`` in a ``[detect]`` table, are the same keys)."""
    out: dict[str, Any] = {}
    for k, v in doc.items():
        name = f"{prefix}{k}"
        inner = _flatten(v, prefix="detect.", path=path) if isinstance(v, dict) and not ({"min", "max"} & set(v)) \
            and name == "detect" else {name: v}
        for key, value in inner.items():
            key = key[len("detect."):] if key in ("detect.split", "detect.fp_filter") else key
            if key in out:
                raise ConfigError(f"{key!r} is given twice (at the top and in [detect]): give it once", key=key,
                                  path=path)
            out[key] = value
    return out


def parse_grid(doc: dict[str, Any], *, path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """The grid of a sweep file: key -> list of values, :class:`Range` or a fixed value.

    Raises
    ------
    ConfigError
        Naming the file and key, for an unknown key, an empty list, a range without ``min`` and
        ``max``, a range whose ``min`` exceeds its ``max`` or whose ``step`` is not positive, or a
        value the key does not accept.
    """
    grid: dict[str, Any] = {}
    for key, value in _flatten(doc, path=path).items():
        _check_key(key, path)
        field = _DETECT_FIELDS.get(key[len("detect."):]) if key.startswith("detect.") else None
        if isinstance(value, dict):
            extra = sorted(set(value) - {"min", "max", "step"})
            if extra or not {"min", "max"} <= set(value):
                raise ConfigError(f"a range is {{min = A, max = B}} (and optionally step = S); got {value!r}",
                                  key=key, path=path)
            lo, hi, step = value["min"], value["max"], value.get("step")
            if field is None or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                        for x in (lo, hi) + (() if step is None else (step,))):
                raise ConfigError(f"a range needs a numeric detector key and numbers; got {value!r}", key=key,
                                  path=path)
            if lo > hi:
                raise ConfigError(f"empty range: min {lo} > max {hi}", key=key, path=path)
            if step is not None and not step > 0:
                raise ConfigError(f"a range's step must be > 0; got {step}", key=key, path=path)
            grid[key] = Range(float(lo), float(hi), None if step is None else float(step),
                              integer=isinstance(field.default, int) and not isinstance(field.default, bool))
        elif isinstance(value, list):
            if not value:
                raise ConfigError("empty list of values", key=key, path=path)
            grid[key] = list(value)
        else:
            grid[key] = value
        for v in _candidates(grid[key]):
            _validate(key, v, path)
    return grid


def _candidates(spec: Any) -> list[Any]:
    if isinstance(spec, Range):
        return [spec.min, spec.max]
    return spec if isinstance(spec, list) else [spec]


def _validate(key: str, value: Any, path: Any) -> None:
    try:
        if key == "split":
            check_split(value, owner="the sweep grid")
        elif key == "fp_filter":
            check_fp_filter(value, owner="the sweep grid")
        else:
            params_from_mapping(DetectionParams, {key[len("detect."):]: value}, table="detect")
    except ConfigError as exc:
        raise ConfigError(exc.reason, key=exc.key, path=path) from None


def parse_param_shorthand(items: Sequence[str]) -> dict[str, Any]:
    """``--param KEY=START:STOP:STEP`` (inclusive) or ``KEY=A,B,C`` into grid entries (strings kept as given)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not text:
            raise ConfigError(f"--param takes KEY=START:STOP:STEP or KEY=A,B,C; got {item!r}", key=key or item)
        if ":" in text:
            parts = text.split(":")
            try:
                lo, hi, step = (float(x) for x in parts)
            except ValueError:
                raise ConfigError(f"--param {key}: START:STOP:STEP must be three numbers; got {text!r}",
                                  key=key) from None
            out[key] = {"min": lo, "max": hi, "step": step}
        else:
            out[key] = [_literal(x) for x in text.split(",")]
    return out


def _literal(text: str) -> Any:
    t = text.strip()
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    for cast in (int, float):
        try:
            return cast(t)
        except ValueError:
            pass
    return t


def expand_grid(grid: dict[str, Any], *, base: DetectionParams | None = None, split: str = "m2",
                fp_filter: bool = True, random: int | None = None, seed: int | None = None,
                path: str | os.PathLike[str] | None = None) -> list[Combination]:
    """Every combination of a grid (:func:`parse_grid`), or ``random`` combinations drawn with ``seed``.

    The full grid runs the keys in their order, the last fastest; a range needs a ``step``. Drawn
    combinations take each key independently: uniform over a range (integers for integer keys),
    uniform over a list; repeated draws are kept once. Fixed values and the ``base`` parameters,
    ``split`` and ``fp_filter`` give every other setting.
    """
    base = base or DetectionParams()
    swept = {k: v for k, v in grid.items() if isinstance(v, (list, Range))}
    fixed = {k: v for k, v in grid.items() if k not in swept}
    if random is not None:
        if random < 1:
            raise ConfigError(f"--random must be >= 1; got {random}", key="random", path=path)
        if seed is None:
            raise ConfigError("--random needs an explicit --seed", key="seed", path=path)
        rng = np.random.default_rng(seed)
        rows, seen = [], set()
        for _ in range(random):
            row = tuple((k, v.draw(rng) if isinstance(v, Range) else v[int(rng.integers(len(v)))])
                        for k, v in swept.items())
            if row not in seen:
                seen.add(row)
                rows.append(row)
    else:
        lists = {}
        for k, v in swept.items():
            if isinstance(v, Range) and v.step is None:
                raise ConfigError("a range without a step needs --random N --seed S (or add step = ...)", key=k,
                                  path=path)
            lists[k] = v.values() if isinstance(v, Range) else v
        rows = [tuple(zip(lists, combo)) for combo in itertools.product(*lists.values())]
    combos = []
    for i, row in enumerate(rows):
        settings = {**fixed, **dict(row)}
        detect = {k[len("detect."):]: v for k, v in settings.items() if k.startswith("detect.")}
        params = params_from_mapping(DetectionParams, {**dataclasses.asdict(base), **detect}, path=path,
                                     table="detect")
        try:  # the combination checks split and fp_filter
            combos.append(Combination(i, params, settings.get("split", split), settings.get("fp_filter", fp_filter),
                                      row))
        except ConfigError as exc:
            raise ConfigError(exc.reason, key=exc.key, path=path) from None
    return combos


def sweep_cloud(cloud: PointCloud, truth: Boxes, combos: Sequence[Combination], *,
                min_points_in_box: int = 10, assignment: str = "paper", errors: str = "raise",
                progress: Callable[[Combination], None] | None = None) -> list[dict[str, Any]]:
    """Score every combination on one cloud, running each detector stage once per distinct setting.

    Returns one row per combination, in the order given: ``combination`` (its index), the scores of
    :data:`SCORE_COLUMNS`, ``seconds`` (the stages this combination ran for the first time, and its
    evaluation) and ``stages_run`` (those stages' names). With ``errors="record"`` a combination that
    fails with an input error (:class:`~mtls.errors.MtlsError`, ``ValueError``, ``MemoryError``) gets a row
    holding ``combination`` and ``error`` only, and the others go on.
    """
    EvaluateOptions(assignment=assignment, min_points_in_box=min_points_in_box)  # checked before any work
    cache_points: dict[tuple, Any] = {}
    cache_segments: dict[tuple, Any] = {}
    cache_split: dict[tuple, Any] = {}
    memo: dict = {}  # M1's K per cluster of the same points, across combinations
    order = sorted(range(len(combos)), key=lambda i: (_sort_key(combos[i]), i))
    rows: dict[int, dict[str, Any]] = {}
    for i in order:
        c = combos[i]
        try:
            rows[i] = _run_one(cloud, truth, c, cache_points, cache_segments, cache_split, memo,
                               min_points_in_box=min_points_in_box, assignment=assignment)
        except (MtlsError, ValueError, MemoryError) as exc:
            if errors != "record":
                raise
            rows[i] = {"combination": c.index, "error": f"{type(exc).__name__}: {exc}"}
        if progress is not None:
            progress(c)
    return [rows[i] for i in range(len(combos))]


def _run_one(cloud, truth, c: Combination, cache_points, cache_segments, cache_split, memo, *,
             min_points_in_box: int, assignment: str) -> dict[str, Any]:
    t0 = time.perf_counter()
    ran = []
    kp = stage_key(c.params, "points")
    if kp not in cache_points:
        cache_points.clear()  # the points of one setting stay while its combinations run (sorted)
        cache_segments.clear()
        cache_split.clear()
        pts = detector_points(cloud, c.params)
        cache_points[kp] = (pts, truth.point_pairs(pts.xyz))  # the inliers' boxes, for every labelling of them
        ran.append("points")
    pts, pairs = cache_points[kp]
    ks = stage_key(c.params, "segments")
    if ks not in cache_segments:
        cache_segments[ks] = detector_segments(pts, c.params)
        ran.append("segments")
    seg = cache_segments[ks]
    kk = (stage_key(c.params, "split"), c.split)
    if kk not in cache_split:
        cache_split[kk] = detector_split(pts, seg, c.params, c.split, memo=memo)
        ran.append("split")
    res = detector_result(pts, seg, cache_split[kk], c.params, fp_filter=c.fp_filter)
    # the inliers alone: the points no detection holds play no part in the scores (the same counts, exactly)
    s = evaluate_points(pts.xyz, res.inlier_labels, truth, min_points_in_box=min_points_in_box, assignment=assignment,
                        pairs=pairs)
    return dict({k: getattr(s, k) for k in SCORE_COLUMNS}, combination=c.index, seconds=time.perf_counter() - t0,
                stages_run=ran + ["fp_filter", "evaluate"])


def _sort_key(c: Combination) -> tuple:
    """Combinations sharing upstream stages run next to each other (each value made comparable)."""
    return tuple(repr(v) for v in stage_key(c.params, "split")) + (c.split, c.fp_filter)


def pooled_scores(rows: Sequence[dict[str, Any]]) -> Scores:
    """The scores of several inputs pooled: their counts summed, the rates computed again (Section 2.4)."""
    total = {k: sum(int(r[k]) for r in rows) for k in ("gt", "tp_l", "fp_l", "tp_id", "fp_id", "multi_detections",
                                                        "n_detections")}
    return score_counts(**total)


def threshold_sweep(cloud: PointCloud, truth: Boxes, thresholds_pct, *, params: DetectionParams | None = None,
                    split: str = "m2") -> list[dict]:
    """Scores of segmentation + ``split`` (no FP removal, as Fig. 7a) for each threshold."""
    grid = {"detect.reflectance_min_pct": [float(t) for t in thresholds_pct]}
    combos = expand_grid(grid, base=params, split=split, fp_filter=False)
    rows = sweep_cloud(cloud, truth, combos)
    return [{"reflectance_min_pct": c.params.reflectance_min_pct, "precision": r["precision"], "recall": r["recall"],
             "f1": r["f1"], "success_l": r["success_l"], "detections": r["n_detections"]} for c, r in zip(combos, rows)]
