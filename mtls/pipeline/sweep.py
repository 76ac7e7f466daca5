"""``mtls sweep``'s files: combinations of a grid on labelled clouds, through the batch runner, to results.

The work is cut into tasks of one input and one setting of the first stage (threshold and
outlier removal): a task reads its cloud (once per process for consecutive tasks), runs its
combinations with every stage cached (:func:`mtls.evaluate.sweep.sweep_cloud`) and returns
their scores. Tasks run in this process, in local workers or on a Dask cluster
(:func:`mtls.pipeline.batch.map_tasks`); the results do not depend on where (tested).

Outputs in the sweep folder, one set (:func:`mtls.io.atomic.output_set`: written in a staging
folder and renamed together, ``sweep.json`` last; an interrupted sweep leaves the earlier set or
none, and an earlier sweep's ``best.toml`` and reports go when a new set replaces it):

- ``results.csv``: a row per combination and input, then the pooled row of each combination
  (``input = pooled``: the inputs' counts summed, the rates computed again); the swept keys,
  ``split``, ``fp_filter``, every Section 2.4 metric and the detection count, ``status``
  (``ok``, ``failed``; ``partial`` for a pooled row missing a failed input) and ``error``;
- ``best.toml``: the combination with the best pooled F1 (the first of equals), loadable by
  ``mtls detect --config``;
- ``sweep.json``: the grid, every combination's full settings, the inputs with their SHA-256,
  the versions, and each task's seconds (the only field that changes between equal runs);
- ``report.md`` and ``report.html``: the sweep's report (:mod:`mtls.report.sweep`), drawn from the
  staged files before the set is renamed into place.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import logging
import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mtls.errors import MtlsError, describe_error
from mtls.evaluate.sweep import SCORE_COLUMNS, Combination, pooled_scores, sweep_cloud
from mtls.io.atomic import atomic_path, output_set
from mtls.params import EvaluateOptions, params_to_dict
from mtls.pipeline.batch import map_tasks
from mtls.pipeline.inputs import output_stem
from mtls.report.collect import SWEEP_FORMAT

__all__ = ["SweepTask", "SweepResult", "run_sweep", "write_best_toml", "plan_combinations", "FIG7A_GRID"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SweepTask:
    """One input and the combinations that share its first stage (picklable: it crosses to workers)."""

    input: str
    truth: str
    combos: tuple[Combination, ...]
    reflectance: tuple[tuple[str, Any], ...] = ()
    min_points_in_box: int = 10
    assignment: str = "paper"

    def __post_init__(self) -> None:
        opts = EvaluateOptions(assignment=self.assignment, min_points_in_box=self.min_points_in_box)  # checks them
        object.__setattr__(self, "assignment", opts.assignment)


# the last cloud and truth this process read (a task's successor usually reads them again)
_LOADED: dict[tuple, Any] = {}


def _read_labelled(task: SweepTask):
    from mtls.io.boxes import read_truth
    from mtls.io.labels import labelled_cloud
    from mtls.pipeline.inputs import map_reflectance

    st = os.stat(task.input)
    key = (task.input, st.st_mtime_ns, st.st_size, task.reflectance, task.truth)
    if key not in _LOADED:
        _LOADED.clear()
        opts = dict(task.reflectance)
        lowest = min((c.params.reflectance_min_pct for c in task.combos), default=None)  # a labels file: its source
        cloud = map_reflectance(labelled_cloud(task.input, min_reflectance_pct=lowest),  # below its floor only
                                column=opts.get("from"), scale=opts.get("scale"), max_pct=opts.get("max"),
                                path=task.input)
        _LOADED[key] = (cloud, read_truth(task.truth))
    return _LOADED[key]


def run_sweep_task(task: SweepTask) -> dict[str, Any]:
    """Score the task's combinations; never raises: a failure comes back as the error of every combination."""
    t0 = time.perf_counter()
    try:
        cloud, truth = _read_labelled(task)
        rows = sweep_cloud(cloud, truth, task.combos, min_points_in_box=task.min_points_in_box,
                           assignment=task.assignment, errors="record")
        return {"rows": rows, "seconds": time.perf_counter() - t0}
    except (MtlsError, OSError) as exc:
        err, tb = describe_error(exc), traceback.format_exc()
    except Exception as exc:  # noqa: BLE001 - a bug of mtls: reported, the sweep goes on
        err, tb = f"internal error (please report): {type(exc).__name__}: {exc}", traceback.format_exc()
    return {"rows": [{"combination": c.index, "error": err} for c in task.combos], "seconds": time.perf_counter() - t0,
            "traceback": tb}


@dataclass
class SweepResult:
    """The rows of a sweep (per combination and input, then pooled), the best combination, where it ran."""

    combos: list[Combination]
    rows: list[dict[str, Any]]
    pooled: list[dict[str, Any]]
    best: Combination | None
    where: str
    task_seconds: list[dict[str, Any]] = field(default_factory=list)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] == "failed"]


#: the sweep without a grid: Fig. 7a's R_th from 40 to 80 % by 2.5, before FP removal
FIG7A_GRID: dict[str, Any] = {"detect": {"reflectance_min_pct": {"min": 40.0, "max": 80.0, "step": 2.5}}}


def plan_combinations(grid_path: str | os.PathLike[str] | None = None, params: Sequence[str] = (), *,
                      config: str | os.PathLike[str] | None = None, split: str | None = None,
                      fp_filter: bool | None = None, random: int | None = None,
                      seed: int | None = None) -> tuple[dict[str, Any], list[Combination]]:
    """The grid and its combinations: a grid TOML and ``KEY=SPEC`` keys, over a configuration's settings.

    Parameters
    ----------
    grid_path
        The grid TOML (lists, ranges or fixed values per key).
    params
        ``KEY=START:STOP:STEP`` or ``KEY=A,B,C`` keys added to it; without either, :data:`FIG7A_GRID`
        (the FP filter off).
    config
        Base settings: its [detect] table, and ``split`` / ``fp_filter`` at the top.
    split, fp_filter
        Where the grid does not sweep them: these, else the configuration's, else m2 and on.
    random, seed
        Draw ``random`` combinations with ``seed`` instead of the whole grid.
    """
    from mtls.evaluate.sweep import expand_grid, parse_grid, parse_param_shorthand
    from mtls.params import load_toml
    from mtls.pipeline.detect import detect_settings

    base, split, fp = detect_settings(config, split=split, fp_filter=fp_filter)
    doc = load_toml(grid_path) if grid_path else {}
    doc.update(parse_param_shorthand(list(params)))
    if not doc:
        doc, fp = copy.deepcopy(FIG7A_GRID), False
    grid = parse_grid(doc, path=grid_path)
    combos = expand_grid(grid, base=base, split=split, fp_filter=fp, random=random, seed=seed, path=grid_path)
    return grid, combos


def plan_tasks(inputs: Sequence[str | os.PathLike[str]], truths: Sequence[str | os.PathLike[str]],
               combos: Sequence[Combination], **opts: Any) -> list[SweepTask]:
    """One task per input and distinct first-stage setting, in input order then first appearance."""
    from mtls.cluster.detect import stage_key

    groups: dict[tuple, list[Combination]] = {}
    for c in combos:
        groups.setdefault(stage_key(c.params, "points"), []).append(c)
    return [SweepTask(str(inp), str(tr), tuple(g), **opts) for inp, tr in zip(inputs, truths) for g in groups.values()]


def run_sweep(inputs: Sequence[str | os.PathLike[str]], truths: Sequence[str | os.PathLike[str]],
              combos: Sequence[Combination], *, out_dir: str | os.PathLike[str], grid: dict[str, Any] | None = None,
              workers: int | None = None, scheduler: str | None = None,
              reflectance: dict[str, Any] | None = None, min_points_in_box: int = 10, assignment: str = "paper",
              progress: Callable[[int, int], None] | None = None, reports: bool = True) -> SweepResult:
    """Run every combination on every input and write ``results.csv``, ``best.toml``, ``sweep.json`` and, with
    ``reports``, ``report.md`` and ``report.html``, one set.

    ``progress`` is called with (runs done, runs in all) as tasks finish.
    """
    EvaluateOptions(assignment=assignment, min_points_in_box=min_points_in_box)  # a bad value: before any work
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    refl = tuple(sorted((k, v) for k, v in (reflectance or {}).items() if v is not None))
    tasks = plan_tasks(inputs, truths, combos, reflectance=refl, min_points_in_box=min_points_in_box,
                       assignment=assignment)
    total = len(combos) * len(inputs)
    where, results = map_tasks(run_sweep_task, tasks, workers=workers, scheduler=scheduler, name="sweep")
    by_key: dict[tuple[str, int], dict[str, Any]] = {}
    seconds, done = [], 0
    for k, res in results:
        task = tasks[k]
        for row in res["rows"]:
            by_key[(task.input, row["combination"])] = row
        seconds.append({"input": task.input, "combinations": [c.index for c in task.combos],
                        "seconds": round(res["seconds"], 3)})
        if "traceback" in res:
            with atomic_path(out / "failed" / f"{output_stem(task.input)}.log") as tmp:
                tmp.write_text(f"{task.input}\n{res['rows'][0]['error']}\n\n{res['traceback']}", encoding="utf-8")
        done += len(task.combos)
        if progress is not None:
            progress(done, total)
    rows, pooled = [], []
    for c in combos:
        per_input = []
        for inp in inputs:
            r = by_key[(str(inp), c.index)]
            status = "failed" if r.get("error") else "ok"
            per_input.append(dict(r, input=str(inp), status=status, error=r.get("error") or ""))
        rows += per_input
        ok = [r for r in per_input if r["status"] == "ok"]
        p = dict(pooled_scores(ok).as_dict(), combination=c.index, input="pooled") if ok else \
            dict(combination=c.index, input="pooled")
        p["status"] = "ok" if len(ok) == len(per_input) else ("partial" if ok else "failed")
        p["error"] = "; ".join(sorted({r["error"] for r in per_input if r["error"]}))
        pooled.append(p)
    complete = [(p, c) for p, c in zip(pooled, combos) if p["status"] == "ok"]
    best = max(complete, key=lambda pc: (pc[0]["f1"], -pc[1].index))[1] if complete else None
    result = SweepResult(list(combos), rows, pooled, best, where, sorted(seconds, key=lambda s: s["combinations"][0]))
    # one set: the results, best.toml and the two reports appear together, sweep.json last; an earlier sweep's
    # best.toml and reports go with it
    with output_set(out, "sweep.json", members=("results.csv", "best.toml", "report.md", "report.html")) as staged:
        _write_results_csv(result, staged.path("results.csv"))
        if best is not None:
            write_best_toml(best, pooled[best.index], staged.path("best.toml"), n_inputs=len(inputs))
        _write_sweep_json(result, grid or {}, inputs, truths, staged.path("sweep.json"))
        if reports:
            from mtls.report.sweep import write_sweep_reports

            write_sweep_reports(staged.stage, name=out.name)  # drawn from the staged files
    return result


def result_columns(combos: Sequence[Combination]) -> list[str]:
    """The columns of results.csv: the swept keys (in the grid's order), split, fp_filter, the scores."""
    keys: list[str] = []
    for c in combos:
        keys += [k for k, _ in c.values if k not in keys and k not in ("split", "fp_filter")]
    return ["combination", "input", "status", *keys, "split", "fp_filter", *SCORE_COLUMNS, "error"]


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return "" if v is None else str(v)


def _write_results_csv(result: SweepResult, path: Path) -> None:
    cols = result_columns(result.combos)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for row in result.rows + result.pooled:
        c = result.combos[row["combination"]]
        vals = dict(row, split=c.split, fp_filter=c.fp_filter)
        vals.update({k: v for k, v in c.values if k not in ("split", "fp_filter")})
        w.writerow([_cell(vals.get(k)) for k in cols])
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return json.dumps(str(v))


def write_best_toml(best: Combination, pooled: dict[str, Any], path: str | os.PathLike[str], *,
                    n_inputs: int) -> Path:
    """The best combination as a configuration ``mtls detect --config`` loads (``split`` and ``fp_filter``
    at the top, every ``[detect]`` key)."""
    lines = [(f"# the best combination of an mtls sweep by pooled F1 over {n_inputs} input(s): combination "
              f"{best.index} ({best.label()})"),
             f"# pooled F1 {pooled['f1']:.4f}, precision {pooled['precision']:.4f}, recall {pooled['recall']:.4f}",
             "# use: mtls detect INPUT... --config best.toml -o OUTDIR",
             f"split = {_toml_value(best.split)}", f"fp_filter = {_toml_value(best.fp_filter)}", "", "[detect]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in params_to_dict(best.params).items()]
    out = Path(path)
    with atomic_path(out) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out


def _write_sweep_json(result: SweepResult, grid: dict[str, Any], inputs, truths, path: Path) -> None:
    from mtls.evaluate.sweep import Range
    from mtls.provenance import provenance

    def plain(v: Any) -> Any:
        if isinstance(v, Range):
            return {"min": v.min, "max": v.max, **({} if v.step is None else {"step": v.step})}
        return v

    named = {f"input_{k}": p for k, p in enumerate(inputs)}
    named.update({f"truth_{k}": p for k, p in enumerate(truths) if Path(p).is_file()})
    doc = provenance(inputs=named, params={"grid": {k: plain(v) for k, v in grid.items()}},
                     format=SWEEP_FORMAT, where=result.where,
                     combinations=[dict(index=c.index, label=c.label(), values=dict(c.values), **c.settings())
                                   for c in result.combos],
                     best=None if result.best is None else result.best.index,
                     failed=sorted({(r["input"], r["combination"]) for r in result.failed}),
                     task_seconds=result.task_seconds)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")

