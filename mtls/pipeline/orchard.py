"""``mtls orchard`` on files: a row's cloud and its detections to per-tree and per-fruit tables.

For a cloud ``<stem>.<ext>`` and its ``<stem>.detections.csv`` (from ``mtls detect``) the outputs are
``<stem>.trees.csv`` and ``<stem>.trees.geojson`` (one row / point per tree), ``<stem>.fruit.csv`` and
``<stem>.fruit.geojson`` (one per detection), ``<stem>.yield.csv`` (the fruit per 1 m UTM cell:
:func:`mtls.orchard.yieldmap.yield_grid`) and ``<stem>.orchard.json`` (provenance: inputs with
their SHA-256, the parameters, how the trees were found, counts), written as one set
(:func:`mtls.io.atomic.output_set`: together, the record last). See :mod:`mtls.orchard.tally` for
the columns. With ``trees_csv`` (columns ``x_m``, ``y_m``, UTM) the trunks are taken from it instead
of being found in the cloud. With ``truth`` (a boxes CSV: the labelled fruit) the trees table gains
``truth_fruit``, the labelled fruit per tree by the same assignment as the detections, so a report shows the
two counts of each tree from one table. Tree ids count from 0 along the row axis.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mtls.errors import InputError
from mtls.io.atomic import atomic_path, is_whole_set, output_set
from mtls.io.detections import read_table_csv, write_detections_csv, write_detections_geojson
from mtls.io.labels import labelled_cloud
from mtls.io.yieldmap import write_yield_csv
from mtls.orchard.tally import VOXEL_M, fruit_table, tree_table
from mtls.orchard.trees import find_trees, trees_from_positions
from mtls.orchard.yieldmap import CELL_M, yield_grid
from mtls.pipeline.batch import Job
from mtls.pipeline.inputs import output_stem
from mtls.provenance import provenance

__all__ = ["orchard_file", "read_table_csv", "DIAMETER_COLUMNS", "OrchardJob", "OUTPUTS",
           "check_detections", "write_block"]

#: the outputs of one row, by kind: ``<stem><suffix>``; the record (orchard.json) is renamed into place last
#: (:func:`mtls.io.atomic.output_set`): where it exists the five tables beside it are whole
OUTPUTS = {"trees_csv": ".trees.csv", "trees_geojson": ".trees.geojson", "fruit_csv": ".fruit.csv",
           "fruit_geojson": ".fruit.geojson", "yield_csv": ".yield.csv", "record": ".orchard.json"}

#: detection columns holding a fruit diameter, in order of preference
DIAMETER_COLUMNS = ("diameter_m", "sphere_diameter_m")  #: the detections' diameter columns, first found wins


def orchard_file(cloud_path: str | os.PathLike[str], detections_csv: str | os.PathLike[str],
                 out_dir: str | os.PathLike[str], *, trees_csv: str | os.PathLike[str] | None = None,
                 voxel_m: float = VOXEL_M, truth: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Write the tables of one row (see the module docstring); returns the outputs and the per-tree rows."""
    src, dets_path = Path(cloud_path), Path(detections_csv)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = output_stem(src)
    cloud = labelled_cloud(src, whole=True)  # the trees are found in every point: a labels file's source is read
    dets = read_table_csv(dets_path, ("id", "x_m", "y_m", "z_m"))
    fxyz = np.column_stack([dets["x_m"], dets["y_m"], dets["z_m"]])
    lo, hi = cloud.bounds
    outside = ~np.all((fxyz >= lo - 0.5) & (fxyz <= hi + 0.5), axis=1)
    if fxyz.shape[0] and outside.mean() > 0.5:
        raise InputError(f"{dets_path}: {int(outside.sum())} of {fxyz.shape[0]} detections lie outside the cloud "
                         f"{src.name} (bounds {np.round(lo, 1).tolist()} - {np.round(hi, 1).tolist()}): are they "
                         "this cloud's detections?")
    if trees_csv is not None:
        known = read_table_csv(trees_csv, ("x_m", "y_m"))
        rows = trees_from_positions(cloud.xyz, np.column_stack([known["x_m"], known["y_m"]]))
        how = {"trees": "given", "trees_csv": str(trees_csv)}
    else:
        rows = find_trees(cloud.xyz)
        how = {"trees": "found in the cloud"}
    size = next((dets[c] for c in DIAMETER_COLUMNS if c in dets), None)
    fruit = fruit_table(rows, dets["id"].astype(np.int64), fxyz, size)
    truth_xyz = None
    if truth is not None:
        from mtls.io.boxes import read_truth

        truth_xyz = read_truth(truth).centres
    trees = tree_table(rows, cloud.xyz, fruit, voxel_m=voxel_m, truth_xyz=truth_xyz)
    names = {k: f"{stem}{suffix}" for k, suffix in OUTPUTS.items()}
    paths = {k: out / name for k, name in names.items()}
    with output_set(out, names["record"], members=names.values()) as staged:  # the six appear together
        write_detections_csv(trees, staged.path(names["trees_csv"]))
        write_detections_geojson(trees, staged.path(names["trees_geojson"]), crs=cloud.crs, id_key="tree_id")
        write_detections_csv(fruit, staged.path(names["fruit_csv"]))
        write_detections_geojson(fruit, staged.path(names["fruit_geojson"]), crs=cloud.crs)
        write_yield_csv(staged.path(names["yield_csv"]), *yield_grid(fxyz, cell_m=CELL_M), CELL_M)
        inputs = ({"cloud": src, "detections": dets_path} | ({"trees": Path(trees_csv)} if trees_csv else {})
                  | ({"truth": Path(truth)} if truth is not None else {}))
        counts = {"trees": rows.n_trees, "fruit": len(fruit),
                  "fruit_outside_trees": sum(f["tree_id"] < 0 for f in fruit)}
        if truth_xyz is not None:
            counts |= {"truth_fruit": len(truth_xyz),
                       "truth_fruit_outside_trees": int(len(truth_xyz) - sum(t["truth_fruit"] for t in trees))}
        record = provenance(inputs=inputs, params={"voxel_m": voxel_m, "yield_cell_m": CELL_M}, command="orchard",
                            **how, counts=counts, outputs={k: str(v) for k, v in paths.items() if k != "record"})
        staged.path(names["record"]).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return {"paths": paths, "trees": trees, "stem": stem}


class OrchardJob(Job):
    """``mtls orchard`` on one row, for the batch runner (:func:`mtls.pipeline.batch.run_batch`): picklable."""

    name = "orchard"

    def __init__(self, out_dir: str, detections_dir: str, trees_csv: str | None = None,
                 voxel_m: float = VOXEL_M, truth: str | None = None) -> None:
        self.out_dir, self.detections_dir, self.trees_csv, self.voxel_m = out_dir, detections_dir, trees_csv, voxel_m
        self.truth = truth

    def detections_of(self, path: Path) -> Path:
        return Path(self.detections_dir) / f"{output_stem(path)}.detections.csv"

    def outputs(self, path: Path) -> list[Path]:
        """The six outputs of ``path``, the record last."""
        stem = output_stem(path)
        return [Path(self.out_dir) / f"{stem}{s}" for s in OUTPUTS.values()]

    def output_files(self, path: Path) -> list[Path]:
        return self.outputs(path)

    def is_done(self, path: Path) -> bool:
        """The six outputs exist and the record names the same cloud, detections and trunks (SHA-256), the
        same voxel size and the same mtls."""
        from mtls import __version__
        from mtls.provenance import file_sha256

        outs = self.outputs(path)
        if not is_whole_set(self.out_dir, outs[-1].name, [p.name for p in outs]):
            return False
        try:
            rec = json.loads(outs[-1].read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        want = {"cloud": path, "detections": self.detections_of(path)}
        if self.trees_csv:
            want["trees"] = Path(self.trees_csv)
        if self.truth:
            want["truth"] = Path(self.truth)
        got = rec.get("inputs", {})
        return (set(got) == set(want) and all(got[k].get("sha256") == file_sha256(v) for k, v in want.items())
                and rec.get("params", {}).get("voxel_m") == self.voxel_m
                and rec.get("software", {}).get("mtls") == __version__)

    def __call__(self, path: Path) -> dict[str, Any]:
        res = orchard_file(path, self.detections_of(path), self.out_dir, trees_csv=self.trees_csv,
                           voxel_m=self.voxel_m, truth=self.truth)
        return {"detections": int(sum(t["fruit"] for t in res["trees"]))}


def check_detections(inputs: list[Path], detections_dir: str | os.PathLike[str]) -> None:
    """Check that every input cloud has its ``<stem>.detections.csv`` in ``detections_dir``.

    Raises
    ------
    UsageError
        Naming every input without one.
    """
    from mtls.errors import UsageError

    det_dir = Path(detections_dir)
    missing = [p for p in inputs if not (det_dir / f"{output_stem(p)}.detections.csv").is_file()]
    if missing:
        raise UsageError(f"no detections for {', '.join(str(p) for p in missing)} in {det_dir} "
                         f"(expected <stem>.detections.csv: run mtls detect -o {det_dir} first)")


def write_block(out_dir: str | os.PathLike[str], stems: list[str], *, n_rows: int) -> Path | None:
    """Sum the rows' ``<stem>.trees.csv`` in ``out_dir`` into ``block.csv`` (one line per row, then the block).

    Parameters
    ----------
    out_dir
        The folder of the rows' tables.
    stems
        The rows done (in order).
    n_rows
        The rows asked for: fewer done gives ``block.partial.csv``, never a silent partial sum.

    Returns
    -------
    Path or None
        The file written; None without any row done.
    """
    from mtls.orchard.tally import block_summary

    out = Path(out_dir)
    tallies = {}
    for stem in stems:
        t = read_table_csv(out / f"{stem}.trees.csv", ("tree_id", "fruit"))
        tallies[stem] = [{"fruit": int(f)} for f in t["fruit"]]
    if not tallies:
        return None
    rows = block_summary(tallies)
    dst = out / ("block.csv" if len(tallies) == n_rows else "block.partial.csv")
    with atomic_path(dst) as tmp:
        tmp.write_text("row,trees,fruit,fruit_per_tree\n" + "".join(
            f"{r['row']},{r['trees']},{r['fruit']},{r['fruit_per_tree']!r}\n" for r in rows), encoding="utf-8")
    return dst
