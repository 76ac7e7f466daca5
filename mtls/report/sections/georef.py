"""Georeferencing QC: per recording the time offset, PPS, dropped counts and heading source, the antenna track over
a top view of the cloud, and with LiDAR odometry its summary and per rotation the motion, the disagreement with
the GNSS and the fused roll and pitch."""

from __future__ import annotations

import numpy as np

from mtls.report.context import MAX_VIEW_POINTS, ReportContext, cloud_beside, every_kth, output_of
from mtls.report.figure import Figure, Trace

__all__ = ["draw", "odometry"]


def draw(ctx: ReportContext) -> None:
    """One subsection per georef QC file."""
    if not ctx.res.qc:
        return
    ctx.section("Georeferencing QC", "georef")
    for path, doc in ctx.res.qc:
        recs = doc["qc"].get("recordings") or [doc["qc"]]
        rows = []
        for k, q in enumerate(recs):
            t, c, d = q.get("time", {}), q.get("counts", {}), q.get("decoder", {})
            rows.append([k + 1, f"{q.get('time_offset_s', 0.0):+.4f}", ", ".join(f"{a} {b}" for a, b in
                                                                                t.get("pps_status", {}).items()),
                         c.get("decoded_points", ""), c.get("output_points", ""), c.get("dropped_range", ""),
                         c.get("dropped_outside_track", ""), c.get("dropped_gnss_gap", ""),
                         d.get("dropped_packets", ""), q.get("heading_source", "")])
        ctx.subheading(path.name)
        ctx.table(["recording", "time offset s", "PPS", "decoded", "written", "dropped range",
                   "dropped outside track", "dropped GNSS gap", "dropped packets", "heading"], rows,
                  ident="qc-table")
        traces = []
        cloud_path = output_of(path, doc, "cloud") or cloud_beside(path)
        if cloud_path is not None:
            pc = ctx.cloud(cloud_path)
            idx = every_kth(pc.n_points, MAX_VIEW_POINTS)
            traces.append(Trace("scatter", pc.xyz[idx, 0].tolist(), pc.xyz[idx, 1].tolist(), name="cloud (top view)",
                                colour="#9a9", size=2, opacity=0.5))
        for k, q in enumerate(recs):
            tr = q.get("antenna_track")
            if tr:
                traces.append(Trace("line", tr["x_m"], tr["y_m"], name=f"antenna track {k + 1}", size=2))
        if traces:
            ctx.page.figure(Figure(f"Trajectory over the cloud: {path.name}", "E [m]", "N [m]", traces=traces,
                                   equal_axes=True, height_px=480))
        for k, q in enumerate(recs):
            if q.get("odometry"):
                odometry(ctx, q["odometry"], f"{path.name}, recording {k + 1}" if len(recs) > 1 else path.name)


def odometry(ctx: ReportContext, o: dict, name: str) -> None:
    """LiDAR odometry QC: the summary line, and per rotation the motion, the disagreement with the GNSS
    and the fused roll and pitch."""
    from mtls.georef.fusion import odometry_summary

    line = odometry_summary(o)
    ctx.page.text(line, css="note")
    ctx.md.append(f"\n{line}\n")
    per = o.get("per_rotation", [])
    reg = [e for e in per if "motion_m" in e]
    if not reg:
        return
    t0 = per[0]["time_gps_s"]
    tt = [round(e["time_gps_s"] - t0, 4) for e in reg]
    traces = [Trace("line", tt, [round(float(np.linalg.norm(e["motion_m"])) * 1e3, 3) for e in reg],
                    name="motion per rotation (registration)", size=2)]
    fused = [e for e in per if "gnss_disagreement_m" in e]
    if fused:
        traces.append(Trace("line", [round(e["time_gps_s"] - t0, 4) for e in fused],
                            [round(e["gnss_disagreement_m"] * 1e3, 3) for e in fused],
                            name="fused antenna - GNSS only", size=2))
    failed = [e for e in reg if not e.get("registered")]
    if failed:
        traces.append(Trace("scatter", [round(e["time_gps_s"] - t0, 4) for e in failed], [0.0] * len(failed),
                            name="registration failed (GNSS alone)", colour="#c33", size=7))
    ctx.page.figure(Figure(f"Odometry per rotation: {name}", "time from the first rotation [s]", "mm",
                           traces=traces))
    if fused:
        tf = [round(e["time_gps_s"] - t0, 4) for e in fused]
        ctx.page.figure(Figure(f"Fused roll and pitch: {name}", "time from the first rotation [s]", "degrees",
                               traces=[Trace("line", tf, [e["rpy_deg"][0] for e in fused], name="roll", size=2),
                                       Trace("line", tf, [e["rpy_deg"][1] for e in fused], name="pitch", size=2)]))
