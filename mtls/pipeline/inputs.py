"""The inputs of a batch: files, folders and glob patterns, in a stable sorted order; truth matched by stem.

``expand_inputs(["rows/", "extra/*.laz", "tree9.pcd"])`` gives every cloud file of ``rows/``
(``recursive=True``: of its subfolders too), the files the pattern matches, and ``tree9.pcd``:
each item's files sorted by path, the items in the order given, duplicates dropped. A file
named directly is kept whatever its extension (the reader then says what it is); a folder
contributes the files with a cloud extension that are not mtls outputs and not hidden. A folder or
pattern that yields nothing is a usage error.

**mtls never reads its own outputs from a folder.** :data:`MTLS_OUTPUTS` lists every kind of file a
command writes (``*.labels.las``, ``*.detections.csv``, ``block.csv``, ``results.csv``, a twin's
``truth.las``, ...): a folder's file that matches one is not an input, so an output folder inside
the input tree (``mtls detect rows/ -r -o rows/out``, run again to resume) is never read back. The
one exception is the cloud of ``mtls georef`` (a name the user gives): it is the input of ``mtls
detect``. :func:`check_batch_inputs` refuses, before any work, two inputs that would write the same
output (``a/x.laz`` and ``b/x.laz`` both write ``x.*``) and an input that is an output of the run's
own destination (``mtls detect out/x.labels.las -o out``).
"""

from __future__ import annotations

import fnmatch
import glob
import logging
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from mtls.errors import DataFormatError, UsageError
from mtls.io.reflectance import map_reflectance

__all__ = ["CLOUD_EXTENSIONS", "DETECT_OUTPUTS", "MTLS_OUTPUTS", "OUTPUT_SUFFIXES", "is_mtls_output",
           "check_batch_inputs", "expand_inputs", "output_stem", "match_truth", "map_reflectance", "read_manifest"]

log = logging.getLogger(__name__)

#: extensions a folder is searched for (the readable point-cloud formats)
CLOUD_EXTENSIONS = (".las", ".laz", ".pcd", ".ply", ".txt", ".xyz", ".csv", ".npz")
#: the outputs of one input of ``mtls detect``, by kind: ``<stem><suffix>``; run.json is the set's record
DETECT_OUTPUTS = {"csv": ".detections.csv", "geojson": ".detections.geojson", "labels": ".labels.las",
                  "run": ".run.json"}
#: every kind of file mtls writes, by command: name patterns (``*`` the input's stem, ``<k>`` a side's
#: number; ``folder/name`` a file in a subfolder of the output); never taken as inputs from a folder
MTLS_OUTPUTS: dict[str, tuple[str, ...]] = {
    "detect": tuple(f"*{s}" for s in DETECT_OUTPUTS.values()) + ("*.labels.laz",),  # .laz: a labelled cloud converted
    "georef": ("*.qc.json",),  # the cloud beside it is an input (of mtls detect), never skipped
    "orchard": ("*.trees.csv", "*.trees.geojson", "*.fruit.csv", "*.fruit.geojson", "*.yield.csv", "*.orchard.json",
                "block.csv", "block.partial.csv"),
    "simulate": ("side_*.pcap", "side_*.json", "side_*.nmea", "side_*.imu.csv", "rig.toml", "truth_boxes.csv",
                 "truth_apples.csv", "truth.las", "twin.json", "checks.json", "labelled_boxes.csv",
                 "camera_*/frame_*.png", "camera_*/frame_*.npz", "camera_*/camera.toml"),
    "sweep": ("results.csv", "best.toml", "sweep.json", "report.md", "report.html"),
    "size": ("sizes.csv", "sizes.json"),
    "count-views": ("tracks.csv", "tracks.json", "*.tree_counts.csv"),
    "reflectance": ("reflectance.csv", "reflectance.png"),
    "evaluate": ("scores.json", "*.scores.json"),
    "steps": ("steps.json",),
    "run": ("stage.json", "report.md", "report.html"),
    "batch": ("batch.json", "failed/*.log"),
    "label": ("journal.jsonl", "boxes.csv", "reviewed.csv", "label.json", "*/fruit_*.txt"),  # */: ground_truth/<stem>/
}
#: the name endings of the per-input outputs (``<stem><ending>``), all commands together
OUTPUT_SUFFIXES = tuple(p[1:] for pats in MTLS_OUTPUTS.values() for p in pats if p.startswith("*."))


def is_mtls_output(path: str | os.PathLike[str], commands: Sequence[str] | None = None) -> bool:
    """Whether ``path`` (a file's name, or its path: the last two parts count) is a kind of :data:`MTLS_OUTPUTS`.

    ``commands`` limits the kinds to those commands' outputs (default: every command's).
    """
    parts = Path(path).parts
    name, both = parts[-1], "/".join(parts[-2:])
    for command in commands if commands is not None else MTLS_OUTPUTS:
        for pat in MTLS_OUTPUTS[command]:
            if fnmatch.fnmatchcase(both if "/" in pat else name, pat):
                return True
    return False


def output_stem(path: str | os.PathLike[str]) -> str:
    """``tree3.laz`` -> ``tree3``; ``a.b.pcd`` -> ``a.b``; ``tree3.labels.las`` -> ``tree3``."""
    name = Path(path).name
    for suffix in (".labels.las", ".labels.laz"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name.rsplit(".", 1)[0] if "." in name else name


def _is_pattern(item: str) -> bool:
    return any(ch in item for ch in "*?[")


def _from_folder(folder: Path, recursive: bool, extensions: Sequence[str], suffix: str | None) -> list[Path]:
    walk = folder.rglob("*") if recursive else folder.glob("*")
    out = []
    for p in walk:
        name = p.name
        if not p.is_file() or name.startswith(".") or any(part.startswith(".") for part in p.relative_to(folder).parts):
            continue
        if suffix is not None:
            if name.endswith(suffix):
                out.append(p)
            continue
        if p.suffix.lower() in extensions and not is_mtls_output(p.relative_to(folder)):
            out.append(p)
    return sorted(out)


def expand_inputs(items: Iterable[str | os.PathLike[str]], *, recursive: bool = False,
                  extensions: Sequence[str] = CLOUD_EXTENSIONS, suffix: str | None = None) -> list[Path]:
    """Files from files, folders and glob patterns (see the module docstring).

    Parameters
    ----------
    items
        Paths of files or folders, or glob patterns (``*``, ``?``, ``[...]``; ``**`` with ``recursive``).
    recursive
        Search folders' subfolders too, and let ``**`` in a pattern cross folders.
    extensions
        What a folder contributes (lower-case extensions with the dot).
    suffix
        Instead of ``extensions``: the name ending a folder's files must have (``".labels.las"``).

    Raises
    ------
    UsageError
        For a folder without a matching file, or a pattern that matches nothing.
    """
    seen: set[Path] = set()
    out: list[Path] = []
    for item in items:
        text = os.fspath(item)
        p = Path(text)
        if p.is_dir():
            found = _from_folder(p, recursive, extensions, suffix)
            if not found:
                what = f"*{suffix}" if suffix else "cloud file (" + " ".join(extensions) + ")"
                raise UsageError(f"{p}: no {what} in this folder{'' if recursive else ' (--recursive for subfolders)'}")
        elif _is_pattern(text) and not p.exists():
            found = sorted(Path(m) for m in glob.glob(text, recursive=recursive) if Path(m).is_file())
            if not found:
                raise UsageError(f"{text}: the pattern matches no file")
        elif not p.exists():  # refused before any input runs: no failed/<stem>.log, no traceback
            raise UsageError(f"{p}: no such file or folder")
        else:
            found = [p]
        for f in found:
            key = f.resolve()
            if key not in seen:
                seen.add(key)
                out.append(f)
    return out


def check_batch_inputs(inputs: Sequence[str | os.PathLike[str]], out_dir: str | os.PathLike[str],
                       outputs: Any, *, command: str) -> None:
    """Refuse, before any work, a batch that would overwrite an output or read one it writes.

    Parameters
    ----------
    inputs
        The batch's input files.
    out_dir
        The run's destination.
    outputs
        ``outputs(path)``: the files the run writes for the input ``path``.
    command
        The command (a key of :data:`MTLS_OUTPUTS`), for the messages and the kinds of its outputs.

    Raises
    ------
    UsageError
        Naming both inputs when two would write the same output (``a/x.laz`` and ``b/x.laz`` both write
        ``x.run.json``); naming the input when it is one of the run's outputs, or lies in ``out_dir`` and is a
        kind of output the command writes there (``mtls detect out/x.labels.las -o out``).
    """
    dest = Path(out_dir).resolve()
    writer: dict[Path, str] = {}
    for inp in inputs:
        for o in outputs(Path(inp)):
            key = Path(o).resolve()
            other = writer.setdefault(key, str(inp))
            if other != str(inp):
                raise UsageError(f"{other} and {inp} would both write {key.name} in {key.parent}: each would "
                                 f"overwrite the other's outputs; rename one, or run them with different -o folders")
    for inp in inputs:
        src = Path(inp).resolve()
        own_kind = command in MTLS_OUTPUTS and src.parent == dest and is_mtls_output(src.name, [command])
        if src in writer or own_kind:
            raise UsageError(f"{inp} is an output of mtls {command} in {out_dir}: the run would read what it "
                             f"overwrites; give the cloud it was made from, or another output folder")


def match_truth(inputs: Sequence[Path], truth: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """The truth for each input: one file per input (same order), one file for all, or a folder matched by stem.

    In a folder, the truth of ``tree3.laz`` (or ``tree3.labels.las``) is the first of ``tree3.csv``,
    ``tree3_truth.csv``, ``tree3.boxes.csv``, ``tree3_boxes.csv`` or an LFuji-air folder ``tree3/``.

    Raises
    ------
    UsageError
        Naming every input without a match, or when the counts of inputs and truth files differ.
    """
    paths = [Path(t) for t in truth]
    if len(paths) == 1 and paths[0].is_dir():
        folder = paths[0]
        out: list[Path] = []
        missing: list[str] = []
        for inp in inputs:
            stem = output_stem(inp)
            candidates = [folder / f"{stem}{s}" for s in (".csv", "_truth.csv", ".boxes.csv", "_boxes.csv")]
            candidates.append(folder / stem)
            hit = next((c for c in candidates if c.exists()), None)
            if hit is None:
                missing.append(str(inp))
            else:
                out.append(hit)
        if missing and len(inputs) == 1 and any(folder.glob("*.txt")):
            return [folder]  # one input and an LFuji-air ground-truth folder (one box file per apple)
        if missing:
            raise UsageError(f"no truth in {folder} for {', '.join(missing)} (looked for <stem>.csv, "
                             f"<stem>_truth.csv, <stem>.boxes.csv, <stem>_boxes.csv or a folder <stem>/)")
        return out
    if len(paths) == 1:
        return paths * len(inputs)
    if len(paths) != len(inputs):
        raise UsageError(f"{len(inputs)} input(s) but {len(paths)} truth file(s): give one per input, one for all, "
                         f"or a folder matched by stem")
    return paths


def read_manifest(path: str | os.PathLike[str]) -> tuple[list[Path], list[Path]]:
    """(recordings, GNSS logs) of a manifest CSV with columns ``lidar,gnss`` (a row per recording; further
    columns ignored), paths relative to the manifest's folder.

    Raises
    ------
    DataFormatError
        Naming the file and line of a missing column or an empty cell.
    """
    import csv

    from mtls.errors import decode_text

    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: no such manifest")
    rows = list(csv.reader(decode_text(p.read_bytes(), p).splitlines()))
    if not rows or not {"lidar", "gnss"} <= {c.strip() for c in rows[0]}:
        raise DataFormatError(f"expected a header with columns lidar,gnss; got {rows[0] if rows else 'nothing'}",
                              path=p, line=1)
    head = [c.strip() for c in rows[0]]
    li, gi = head.index("lidar"), head.index("gnss")
    lidar, gnss = [], []
    for n, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) <= max(li, gi) or not row[li].strip() or not row[gi].strip():
            raise DataFormatError("a row without a lidar or gnss path", path=p, line=n)
        lidar.append(p.parent / row[li].strip())
        gnss.append(p.parent / row[gi].strip())
    if not lidar:
        raise DataFormatError("the manifest lists no recording", path=p)
    return lidar, gnss
