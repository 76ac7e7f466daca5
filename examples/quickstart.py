"""Quick start: raw recordings to scored detections with the Python API, on a small digital twin (~15 s).

Run: ``.venv/bin/python examples/quickstart.py [OUTDIR]`` (default ``quickstart_out``), or ``python ...`` with
``.venv`` activated: mtls is installed there, not in the system Python. It simulates one tree
scanned from one side (a pcap, an NMEA log, the rig and the truth), runs the pipeline (georef ->
detect), labels the apples on the georeferenced cloud as a person would, and runs the pipeline
again with those labels: georef and detect are cached, evaluate and the report run.
"""

from __future__ import annotations

import sys
from pathlib import Path

import mtls
from mtls.io.boxes import write_boxes_csv
from mtls.sim.compare import label_boxes
from mtls.sim.config import preset
from mtls.sim.twin import simulate


def main(out: Path) -> int:
    twin = simulate(preset("tiny"), seed=7, out_dir=out / "twin").out_dir  # side_1.pcap, side_1.nmea, rig.toml, ...

    pipe = mtls.Pipeline(out=out, lidar=[twin / "side_1.pcap"], gnss=[twin / "side_1.nmea"], rig=twin / "rig.toml",
                         georef={"time_offset_s": "auto"}, detect={"split": "m2", "fp_filter": True})
    first = pipe.run(progress=print)
    print(f"{first.detections} apples detected in {first.outputs['georef']['cloud']}")

    cloud = mtls.read(first.outputs["georef"]["cloud"])
    write_boxes_csv(label_boxes(cloud, mtls.read(twin / "truth.las")), out / "labels.csv")
    pipe.truth = out / "labels.csv"
    res = pipe.run(progress=print)  # georef and detect: unchanged, not redone
    s = res.scores
    print(f"F1 {s['f1']:.3f}, Success_L {100 * s['success_l']:.1f} %, FDR_L {100 * s['fdr_l']:.1f} %; "
          f"report: {res.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("quickstart_out")))
