"""Georeferencing QC: per recording the LiDAR clock's offset (the one applied and the one measured, two
columns), PPS, dropped counts and heading source, the antenna track over a top view of the cloud (the map shows the
cloud's extent, the track clipped to it), and with LiDAR odometry its summary and per rotation the motion, the
disagreement with the GNSS and the fused roll and pitch."""

from __future__ import annotations

import numpy as np

from mtls.report.context import MAX_VIEW_POINTS, ReportContext, cloud_beside, every_kth, output_of
from mtls.report.figure import Figure, Trace, clip_to, map_ranges

__all__ = ["draw", "odometry", "offsets", "alignment", "OFFSET_NOTE", "MAP_MARGIN_M"]

MAP_MARGIN_M = 2.0  #: metres of the map around the cloud

#: what the two offset columns mean
OFFSET_NOTE = ("Time offset applied: the LiDAR clock minus the GNSS clock, taken from the LiDAR's times (mtls "
               "georef --time-offset; 'auto' applies the measured one). Time offset measured: the offset through the "
               "logging computer's clock (pcap host times against the GNSS log's PC clock, assuming one computer "
               "logged both), or 'not measurable' without that common clock.")


def offsets(q: dict) -> tuple[str, str]:
    """A recording's QC as (offset applied, offset measured), seconds with four decimals; the measured one is
    'not measurable' without a common logging clock."""
    co = q.get("clock_offset")
    measured = f"{co['offset_s']:+.4f}" if isinstance(co, dict) and "offset_s" in co else "not measurable"
    return f"{float(q.get('time_offset_s', 0.0)):+.4f}", measured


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
            rows.append([k + 1, *offsets(q), ", ".join(f"{a} {b}" for a, b in t.get("pps_status", {}).items()),
                         c.get("decoded_points", ""), c.get("output_points", ""), c.get("dropped_range", ""),
                         c.get("dropped_outside_track", ""), c.get("dropped_gnss_gap", ""),
                         d.get("dropped_packets", ""), q.get("heading_source", "")])
        ctx.subheading(path.name)
        ctx.table(["recording", "time offset applied s", "time offset measured s", "PPS", "decoded", "written",
                   "dropped range", "dropped outside track", "dropped GNSS gap", "dropped packets", "heading"], rows,
                  ident="qc-table")
        ctx.note(OFFSET_NOTE)
        if doc["qc"].get("alignment"):
            alignment(ctx, doc["qc"]["alignment"])
        _track_map(ctx, path, doc, recs)
        for k, q in enumerate(recs):
            if q.get("odometry"):
                odometry(ctx, q["odometry"], f"{path.name}, recording {k + 1}" if len(recs) > 1 else path.name)


def _cm(v: object) -> str:
    return f"{v * 100:.2f}" if isinstance(v, (int, float)) else ""


def alignment(ctx: ReportContext, report: dict) -> None:
    """The pass-to-pass alignment: per pass its correction, the residual before and after, the overlap used,
    or why it was left as the GNSS placed it."""
    status = report.get("status", "")
    if status == "off":
        ctx.note("Pass alignment: off (--no-align-passes): each pass as its GNSS placed it.")
        return
    if status == "one pass":
        ctx.note("Pass alignment: one pass, nothing to align onto.")
        return
    rows = []
    for e in report.get("passes", []):
        mean = e.get("correction_mean_m")
        big = e.get("correction_max_m") or {}
        rows.append([e["pass"], "yes" if e["applied"] else "no",
                     " ".join(f"{v * 100:+.2f}" for v in mean) if mean else "",
                     _cm(big.get("horizontal")), _cm(big.get("vertical")), _cm(e.get("residual_before_m")),
                     _cm(e.get("residual_after_m")) if e["applied"] else "", f"{e.get('overlap_points', 0):,}",
                     f"{e['fruit_pairs']:,}" if "fruit_pairs" in e else "", e.get("reason") or ""])
    ctx.subheading(f"Pass alignment: {status}")
    ctx.table(["pass", "corrected", "mean correction x y z cm", "largest horizontal cm", "largest vertical cm",
               "residual before cm", "residual after cm", "overlap points", "fruit pairs", "why not"], rows,
              ident="align-table")
    if (report.get("params") or {}).get("method") == "spheres":
        ctx.note("Each pass after the first is registered onto the first on the fruit both see: one sphere through "
                 "the cap each pass sees of an apple, the second pass's translation solved with it, smoothed along "
                 "the row; the residual is the median length of the fruit pairs' offsets left (the components "
                 "applied). A pass with too few fruit pairs, too little overlap, or a correction beyond the GNSS's "
                 "stated accuracy, is left as the GNSS placed it.")
    else:
        ctx.note("Each pass after the first is registered onto the first on what both see (point-to-plane ICP, "
                 "Tukey kernel, in windows along the row); the residual is the median point-to-plane distance of "
                 "its overlap to the first pass. A pass with too little overlap, or a correction beyond the GNSS's "
                 "stated accuracy, is left as the GNSS placed it.")


def _track_map(ctx: ReportContext, path, doc: dict, recs: list[dict]) -> None:
    """The antenna tracks over the cloud's top view: the map shows the cloud with a margin, the tracks clipped
    to it (a track alone, without its cloud, is shown whole), and in red the antenna while the LiDAR recorded."""
    traces = []
    ranges = None
    cloud_path = output_of(path, doc, "cloud") or cloud_beside(path)
    if cloud_path is not None:
        pc = ctx.cloud(cloud_path)
        if pc.n_points:
            lo, hi = pc.bounds
            ranges = map_ranges([lo[0], hi[0]], [lo[1], hi[1]], margin_m=MAP_MARGIN_M)
        idx = every_kth(pc.n_points, MAX_VIEW_POINTS)
        traces.append(Trace("scatter", pc.xyz[idx, 0].tolist(), pc.xyz[idx, 1].tolist(), name="cloud (top view)",
                            colour="#9a9", size=2, opacity=0.5))
    clipped = 0
    for k, q in enumerate(recs):
        tr = q.get("antenna_track")
        if not tr:
            continue
        x, y = (tr["x_m"], tr["y_m"]) if ranges is None else clip_to(tr["x_m"], tr["y_m"], *ranges)
        clipped += len(tr["x_m"]) - sum(v is not None for v in x)
        if x:
            traces.append(Trace("line", x, y, name=f"antenna track {k + 1}", size=2))
        during = _during(q)
        if during is not None:
            traces.append(Trace("line", *during[:2], name=f"antenna during recording {k + 1} ({during[2]:.1f} s)",
                                colour="#d62728", size=6))
    if not traces:
        return
    if ranges is None:
        xs = [v for t in traces for v in t.x if v is not None]
        ys = [v for t in traces for v in t.y if v is not None]
        if not xs:
            return
        ranges = map_ranges(xs, ys, margin_m=MAP_MARGIN_M)
    if clipped:
        ctx.note(f"The map shows the cloud with {MAP_MARGIN_M:g} m around it; {clipped} fixes of the antenna track "
                 "outside it are not drawn.")
    ctx.page.figure(Figure(f"Trajectory over the cloud: {path.name}", "E [m]", "N [m]", traces=traces,
                           equal_axes=True, height_px=480, x_range=ranges[0] if ranges else None,
                           y_range=ranges[1] if ranges else None, metre_ticks=True))


def _during(q: dict) -> tuple[list[float], list[float], float] | None:
    """The antenna's path while the LiDAR recorded (the QC's first and last LiDAR time, GPS s): the track
    interpolated at both ends and its fixes between; None where the QC lacks the times."""
    tr, t = q.get("antenna_track") or {}, q.get("time", {})
    t0, t1 = t.get("start_gps_s"), t.get("end_gps_s")
    ts = tr.get("time_gps_s")
    if t0 is None or t1 is None or not ts or len(ts) != len(tr.get("x_m", ())):
        return None
    tt, xx, yy = (np.asarray(v, np.float64) for v in (ts, tr["x_m"], tr["y_m"]))
    if t1 < tt[0] or t0 > tt[-1]:
        return None
    keep = (tt > t0) & (tt < t1)
    at = np.concatenate([[t0], tt[keep], [t1]])
    return (np.interp(at, tt, xx).round(3).tolist(), np.interp(at, tt, yy).round(3).tolist(), float(t1 - t0))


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
