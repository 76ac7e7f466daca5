"""What an output folder holds: the results files of detect, evaluate, steps, sweep, georef, orchard, size,
count-views and the pipeline.

:func:`collect` looks in the folder and its immediate subfolders (a pipeline's ``georef/``,
``detect/``, ``evaluate/``, ``steps/``) and checks each file it will use: a folder with none, or a
file without a key the report needs (written by an older mtls, or not by mtls), is a
:class:`~mtls.errors.ConfigError` naming the file and the key.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mtls.errors import ConfigError

__all__ = ["Results", "collect", "SWEEP_FORMAT", "read_csv_rows", "resolve"]

SWEEP_FORMAT = "mtls-sweep-1"  #: the format of sweep.json this report reads

#: the keys each kind of file must hold
_REQUIRED = {
    "run": ("inputs", "params", "software", "counts", "outputs"),
    "qc": ("inputs", "params", "software", "qc"),
    "scores": ("gt", "tp_l", "fp_l", "tp_id", "fp_id", "success_l", "fdr_l", "success_id", "fdr_id", "f1"),
    "step": ("step", "gt", "success_l", "fdr_l", "success_id", "fdr_id", "f1", "n_detections"),
    "sweep": ("format", "combinations", "inputs", "software"),
    "label": ("inputs", "revision", "fruit", "candidates", "reviewed", "status"),
}


@dataclass
class Results:
    """The results files found in a folder, parsed."""

    folder: Path
    runs: list[tuple[Path, dict[str, Any]]] = field(default_factory=list)  #: detect's <stem>.run.json
    qc: list[tuple[Path, dict[str, Any]]] = field(default_factory=list)  #: georef's <stem>.qc.json
    scores: list[tuple[Path, dict[str, Any]]] = field(default_factory=list)  #: evaluate's scores.json
    steps: list[tuple[Path, list[dict[str, Any]]]] = field(default_factory=list)  #: steps.json (Table 2)
    sweep: tuple[Path, dict[str, Any]] | None = None  #: sweep.json
    sweep_rows: list[dict[str, str]] = field(default_factory=list)  #: results.csv
    trees: list[tuple[Path, list[dict[str, str]]]] = field(default_factory=list)  #: orchard's <stem>.trees.csv
    fruit: dict[Path, list[dict[str, str]]] = field(default_factory=dict)  #: <stem>.fruit.csv by its trees.csv
    orchard_records: dict[Path, dict[str, Any]] = field(default_factory=dict)  #: <stem>.orchard.json by trees.csv
    yields: dict[Path, dict[str, Any]] = field(default_factory=dict)  #: <stem>.yield.csv's columns by trees.csv
    stages: dict[str, dict[str, Any]] = field(default_factory=dict)  #: a pipeline's stage.json by stage
    sizes: list[tuple[Path, dict[str, Any], list[dict[str, str]]]] = field(default_factory=list)  #: mtls size
    views: list[tuple[Path, dict[str, Any], list[dict[str, str]]]] = field(default_factory=list)  #: count-views
    #: mtls label's label.json with the rows of its reviewed.csv
    labels: list[tuple[Path, dict[str, Any], list[dict[str, str]]]] = field(default_factory=list)

    @property
    def kinds(self) -> list[str]:
        out = [k for k, v in (("sweep", self.sweep), ("georef", self.qc), ("detect", self.runs),
                              ("evaluate", self.scores), ("steps", self.steps), ("orchard", self.trees),
                              ("size", self.sizes), ("count-views", self.views), ("label", self.labels)) if v]
        return (["pipeline"] if self.stages else []) + out

    def truth_path(self) -> Path | None:
        """The truth boxes the results were scored against, when a file names them."""
        cands = []
        st = self.stages.get("evaluate")
        if st and st.get("inputs", {}).get("truth"):
            cands.append(st["inputs"]["truth"])
        if self.sweep:
            cands += [v["path"] for k, v in self.sweep[1]["inputs"].items() if k.startswith("truth_")]
        for c in cands:
            p = resolve(c, self.folder)
            if p is not None and p.is_file():
                return p
        return None


def resolve(path: str | os.PathLike[str], folder: Path) -> Path | None:
    """A path as a results file wrote it (relative to where the command ran): as is, else under the folder."""
    p = Path(path)
    if p.exists():
        return p
    for base in (folder, folder.parent):
        tails: list[str | Path] = [p.name, *(Path(*p.parts[i:]) for i in range(1, len(p.parts)))]
        for tail in tails:
            q = base / tail
            if q.exists():
                return q
    return None


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ConfigError(f"not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}", path=path) from None
    except UnicodeDecodeError:
        raise ConfigError("not UTF-8 text", path=path) from None


def _check(doc: Any, kind: str, path: Path) -> None:
    if not isinstance(doc, dict):
        raise ConfigError(f"expected a JSON object ({kind} results), got {type(doc).__name__}", path=path)
    missing = [k for k in _REQUIRED[kind] if k not in doc]
    if missing:
        raise ConfigError(f"no {missing[0]!r} key: not {kind} results of this mtls version (written by an older "
                          f"mtls? run the command again)", path=path, key=missing[0])


def read_csv_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file with a header, as dictionaries of text."""
    import csv

    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def collect(folder: str | os.PathLike[str]) -> Results:
    """Every results file in ``folder`` and its immediate subfolders.

    Raises
    ------
    ConfigError
        For a folder that does not exist or holds no results, and for a results file of another
        format (naming the file and the key).
    """
    root = Path(folder)
    if not root.is_dir():
        raise ConfigError("no such folder (give an output folder of mtls detect, evaluate, steps, sweep, georef, "
                          "orchard or run)", path=root)
    res = Results(root)
    dirs = [root] + sorted(d for d in root.iterdir() if d.is_dir() and not d.name.startswith("."))
    for d in dirs:
        st = d / "stage.json"
        if st.is_file():
            doc = _load_json(st)
            if isinstance(doc, dict) and "stage" in doc:
                res.stages[str(doc["stage"])] = doc
        for p in sorted(d.glob("*.run.json")):
            doc = _load_json(p)
            _check(doc, "run", p)
            res.runs.append((p, doc))
        for p in sorted(d.glob("*.qc.json")):
            doc = _load_json(p)
            _check(doc, "qc", p)
            res.qc.append((p, doc))
        p = d / "scores.json"
        if p.is_file():
            doc = _load_json(p)
            if isinstance(doc, dict) and doc and all(isinstance(v, dict) for v in doc.values()) and "gt" not in doc:
                for v in doc.values():  # mtls evaluate -o with several inputs: an object by input
                    _check(v, "scores", p)
                res.scores += [(Path(k), v) for k, v in doc.items()]
            else:
                _check(doc, "scores", p)
                res.scores.append((p, doc))
        p = d / "steps.json"
        if p.is_file():
            doc = _load_json(p)
            if not isinstance(doc, list) or not doc:
                raise ConfigError("expected a list of steps (Table 2 rows)", path=p)
            for row in doc:
                _check(row, "step", p)
            res.steps.append((p, doc))
        p = d / "sweep.json"
        if p.is_file() and res.sweep is None:
            doc = _load_json(p)
            _check(doc, "sweep", p)
            if doc["format"] != SWEEP_FORMAT:
                raise ConfigError(f"sweep results of format {doc['format']!r}; this mtls reads {SWEEP_FORMAT!r} (run "
                                  f"the sweep again)", path=p, key="format")
            csv_path = d / "results.csv"
            if not csv_path.is_file():
                raise ConfigError("sweep.json without its results.csv", path=csv_path)
            rows = read_csv_rows(csv_path)
            need = ("combination", "input", "status", "f1", "precision", "recall")
            if rows and any(k not in rows[0] for k in need):
                key = next(k for k in need if k not in rows[0])
                raise ConfigError(f"no {key!r} column: not the results of this mtls version", path=csv_path, key=key)
            res.sweep, res.sweep_rows = (p, doc), rows
        for p in sorted(d.glob("*.json")):  # mtls size: <out>.json beside <out>.csv
            if p.name.endswith((".run.json", ".qc.json", ".orchard.json")) or p.name in (
                    "scores.json", "steps.json", "sweep.json", "stage.json", "batch.json", "label.json") or \
                    not p.with_suffix(".csv").is_file():
                continue
            doc = _load_json(p)
            if isinstance(doc, dict) and doc.get("command") == "size":
                csv_path = p.with_name(str(doc.get("outputs", {}).get("csv", p.with_suffix(".csv").name)))
                if not csv_path.is_file():
                    raise ConfigError("mtls size's record without its CSV", path=csv_path)
                res.sizes.append((csv_path, doc, read_csv_rows(csv_path)))
            elif isinstance(doc, dict) and doc.get("command") == "count-views":
                trees_name = doc.get("outputs", {}).get("trees")
                trees_path = p.with_name(str(trees_name)) if trees_name else None
                res.views.append((p.with_suffix(".csv"), doc,
                                  read_csv_rows(trees_path) if trees_path and trees_path.is_file() else []))
        p = d / "label.json"
        if p.is_file():
            doc = _load_json(p)
            _check(doc, "label", p)
            reviewed = d / "reviewed.csv"
            if not reviewed.is_file():
                raise ConfigError("mtls label's record without its reviewed.csv", path=reviewed)
            res.labels.append((p, doc, read_csv_rows(reviewed)))
        for p in sorted(d.glob("*trees.csv")):
            rows = read_csv_rows(p)
            if rows and not {"tree_id", "fruit"} <= set(rows[0]):
                raise ConfigError("no 'tree_id' and 'fruit' columns: not mtls orchard's trees.csv", path=p,
                                  key="tree_id")
            res.trees.append((p, rows))
            stem = p.name[: -len("trees.csv")]
            if (d / f"{stem}fruit.csv").is_file():
                res.fruit[p] = read_csv_rows(d / f"{stem}fruit.csv")
            if (d / f"{stem}orchard.json").is_file():
                res.orchard_records[p] = _load_json(d / f"{stem}orchard.json")
            if (d / f"{stem}yield.csv").is_file():
                from mtls.io.yieldmap import read_yield_csv

                res.yields[p] = read_yield_csv(d / f"{stem}yield.csv")
    if not res.kinds:
        raise ConfigError("no mtls results here (looked for <stem>.run.json, <stem>.qc.json, scores.json, steps.json, "
                          "sweep.json, trees.csv, label.json and a pipeline's stage.json, in the folder and its "
                          "subfolders)",
                          path=root)
    return res
