"""The counts of ``mtls count-views``: the camera clock's offset, the tracks, and the fruit per tree of the LiDAR,
the camera and the two fused."""

from __future__ import annotations

from mtls.report.context import ReportContext
from mtls.report.figure import Figure, Trace

__all__ = ["draw"]


def draw(ctx: ReportContext) -> None:
    """One subsection per count-views record: the summary line, the offset's error curve, the per-tree table."""
    if not ctx.res.views:
        return
    ctx.section("Counts across camera views", "views")
    for csv_path, doc, trees in ctx.res.views:
        s = doc.get("summary", {})
        ctx.subheading(csv_path.name)
        off = s.get("time_offset_s")
        off_txt = f"{off:.4f} s" if isinstance(off, (int, float)) else str(off)
        line = (f"{s.get('tracks', 0)} tracks from {s.get('detections', 0)} detections in {s.get('frames', 0)} "
                f"frames; camera clock offset {off_txt} ({s.get('time_offset_source', '')}); fruit: LiDAR "
                f"{s.get('lidar', 0)}, camera {s.get('camera', 0)}, fused {s.get('fused', 0)}.")
        curve = s.get("time_offset_curve")
        if curve:
            line += (f" Mean {curve.get('error')} association error {curve.get('at_estimate_px', 0):.2f} px at "
                     f"the estimate, {curve.get('at_zero_px', 0):.2f} px at 0.")
        ctx.note(line)
        if curve:
            ctx.page.figure(Figure(f"Mean association error against the time offset: {csv_path.name}",
                                   "time offset [s]", "mean error [px]",
                                   traces=[Trace("line", curve["offset_s"], curve["mean_error_px"],
                                                 name=str(curve.get("error")))]))
        if trees:
            rows = [[r["tree_id"], r["lidar"], r["camera"], r["fused"]] for r in trees]
            ctx.table(["tree", "LiDAR", "camera", "fused"], rows, ident="views-table")
