"""One figure description, two renderings: a plotly figure (interactive) and a matplotlib PNG (the fallback).

A :class:`Figure` holds :class:`Trace` objects of five kinds (``line``, ``scatter``, ``bar``,
``histogram``, ``scatter3d``); :func:`to_plotly` gives the ``{"data", "layout"}`` that
``Plotly.newPlot`` takes, :func:`to_png` the same picture drawn by matplotlib (Agg), so a page
shows its plots without JavaScript too.

A map (``metre_ticks``) labels its axes in full metres: UTM eastings and northings as plain integers
(``336296``, ``4623497``: no SI suffix, no offset), one tick every :func:`metre_step` metres (1, 2 or 5
times a power of ten, at least 1 m); ``x_range`` and ``y_range`` fix what the axes show (the cloud's
extent: :func:`map_ranges`).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Trace", "Figure", "to_plotly", "to_png", "to_matplotlib", "metre_step", "map_ranges", "clip_to"]

#: plotly's default colour cycle (also used for the PNGs, so both renderings look alike)
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")


@dataclass
class Trace:
    """One series: ``x``/``y`` (and ``z`` for 3D); ``colour`` a colour name or one number per point."""

    kind: str
    x: Sequence[Any]
    y: Sequence[Any] = ()
    z: Sequence[Any] = ()
    name: str = ""
    colour: Any = None
    colour_label: str = ""
    dash: str = "solid"  #: line style: solid, dash, dot, dashdot
    size: float = 6.0
    text: Sequence[str] | None = None
    opacity: float = 1.0
    bins: int | None = None
    symbol: str = "circle"  #: marker: circle or square


@dataclass
class Figure:
    """A titled plot with axis labels; ``equal_axes`` keeps metres square (maps)."""

    title: str
    x_label: str = ""
    y_label: str = ""
    z_label: str = ""
    traces: list[Trace] = field(default_factory=list)
    height_px: int = 420
    equal_axes: bool = False
    bar_mode: str = "group"
    vlines: list[tuple[float, str]] = field(default_factory=list)  #: (x, label) marker lines
    x_range: tuple[float, float] | None = None  #: what the x axis shows (None: the data's extent)
    y_range: tuple[float, float] | None = None  #: what the y axis shows
    metre_ticks: bool = False  #: a map: ticks in full metres (see the module notes)

    @property
    def is_3d(self) -> bool:
        return any(t.kind == "scatter3d" for t in self.traces)


def metre_step(span_m: float, ticks: int = 6) -> float:
    """The tick spacing of a map axis spanning ``span_m`` metres: 1, 2 or 5 times a power of ten, at least 1 m,
    giving at most about ``ticks`` ticks."""
    raw = max(float(span_m) / max(ticks, 1), 1.0) if np.isfinite(span_m) else 1.0
    p = 10.0 ** np.floor(np.log10(raw))
    return float(next(m * p for m in (1.0, 2.0, 5.0, 10.0) if m * p >= raw))


def map_ranges(x: Sequence[float], y: Sequence[float], *, margin_m: float = 1.0
               ) -> tuple[tuple[float, float], tuple[float, float]]:
    """The x and y ranges of a map showing the points (``x``, ``y``) with ``margin_m`` around them."""
    xs, ys = np.asarray(x, np.float64), np.asarray(y, np.float64)
    return ((float(xs.min()) - margin_m, float(xs.max()) + margin_m),
            (float(ys.min()) - margin_m, float(ys.max()) + margin_m))


def clip_to(x: Sequence[float], y: Sequence[float], x_range: tuple[float, float], y_range: tuple[float, float]
            ) -> tuple[list[float | None], list[float | None]]:
    """The points (``x``, ``y``) inside the ranges, in their order: a track clipped to the map, with a gap (None)
    where it leaves the map, so that a line does not join the two ends."""
    xs, ys = np.asarray(x, np.float64), np.asarray(y, np.float64)
    inside = (xs >= x_range[0]) & (xs <= x_range[1]) & (ys >= y_range[0]) & (ys <= y_range[1])
    out_x: list[float | None] = []
    out_y: list[float | None] = []
    for k in np.flatnonzero(inside).tolist():
        if out_x and not inside[k - 1]:
            out_x.append(None)
            out_y.append(None)
        out_x.append(float(xs[k]))
        out_y.append(float(ys[k]))
    return out_x, out_y


def _span(fig: Figure, axis: int) -> float:
    """The metres an axis of ``fig`` spans: its range, else its traces' extent."""
    rng = fig.x_range if axis == 0 else fig.y_range
    if rng is not None:
        return float(rng[1] - rng[0])
    vals = [float(v) for t in fig.traces for v in (t.x if axis == 0 else t.y)
            if v is not None and not isinstance(v, str)]
    return float(max(vals) - min(vals)) if vals else 1.0


def _axis(fig: Figure, axis: int, label: str) -> dict[str, Any]:
    out: dict[str, Any] = {"title": {"text": label}}
    rng = fig.x_range if axis == 0 else fig.y_range
    if rng is not None:
        out["range"] = [float(rng[0]), float(rng[1])]
    if fig.metre_ticks:  # full metres: "4623497", never "4.623497M"
        out.update(tickformat="d", tickmode="linear", tick0=0, dtick=metre_step(_span(fig, axis)),
                   exponentformat="none", separatethousands=False)
    return out


def _num(values: Sequence[Any]) -> list[Any]:
    """JSON-ready numbers (NaN as None, NumPy scalars as Python)."""
    out: list[Any] = []
    for v in values:
        if isinstance(v, (str, bool)) or v is None:
            out.append(v)
        else:
            f = float(v)
            out.append(None if not np.isfinite(f) else (int(f) if isinstance(v, (int, np.integer)) else f))
    return out


def _marker(t: Trace, k: int) -> dict[str, Any]:
    if t.colour is None or isinstance(t.colour, str):
        return {"color": t.colour or COLOURS[k % len(COLOURS)], "size": t.size, "opacity": t.opacity,
                "symbol": t.symbol}
    return {"color": _num(t.colour), "size": t.size, "opacity": t.opacity, "colorscale": "Viridis",
            "showscale": True, "colorbar": {"title": {"text": t.colour_label}}, "symbol": t.symbol}


def to_plotly(fig: Figure) -> dict[str, Any]:
    """The figure as plotly's ``{"data": [...], "layout": {...}}`` (JSON-ready)."""
    data = []
    for k, t in enumerate(fig.traces):
        d: dict[str, Any] = {"name": t.name, "showlegend": bool(t.name)}
        if t.kind in ("line", "scatter"):
            d.update(type="scatter", x=_num(t.x), y=_num(t.y), mode="lines+markers" if t.kind == "line" else "markers",
                     marker=_marker(t, k))
            if t.kind == "line":
                d["line"] = {"dash": t.dash, "color": d["marker"]["color"] if isinstance(t.colour, (str, type(None)))
                             else None}
        elif t.kind == "bar":
            d.update(type="bar", x=_num(t.x), y=_num(t.y), marker={"color": t.colour or COLOURS[k % len(COLOURS)]})
        elif t.kind == "histogram":
            d.update(type="histogram", x=_num(t.x), opacity=t.opacity, histnorm="probability density",
                     marker={"color": t.colour or COLOURS[k % len(COLOURS)]})
            if t.bins:
                d["nbinsx"] = t.bins
        elif t.kind == "scatter3d":
            d.update(type="scatter3d", x=_num(t.x), y=_num(t.y), z=_num(t.z), mode="markers",
                     marker=dict(_marker(t, k), size=t.size))
        else:
            raise ValueError(f"unknown trace kind {t.kind!r}")
        if t.text is not None:
            d["text"] = list(t.text)
        data.append(d)
    layout: dict[str, Any] = {"title": {"text": fig.title}, "height": fig.height_px, "margin": {"t": 50, "r": 20},
                              "legend": {"orientation": "h", "y": -0.2}}
    if fig.is_3d:
        layout["scene"] = {"xaxis": {"title": {"text": fig.x_label}}, "yaxis": {"title": {"text": fig.y_label}},
                           "zaxis": {"title": {"text": fig.z_label}}, "aspectmode": "data"}
    else:
        layout["xaxis"] = _axis(fig, 0, fig.x_label)
        layout["yaxis"] = _axis(fig, 1, fig.y_label)
        if fig.equal_axes:
            layout["yaxis"].update(scaleanchor="x", scaleratio=1)
        if any(t.kind == "histogram" for t in fig.traces):
            layout["barmode"] = "overlay"
        elif any(t.kind == "bar" for t in fig.traces):
            layout["barmode"] = fig.bar_mode
        if fig.vlines:
            layout["shapes"] = [{"type": "line", "x0": x, "x1": x, "yref": "paper", "y0": 0, "y1": 1,
                                 "line": {"dash": "dashdot", "width": 1, "color": "black"}} for x, _ in fig.vlines]
            layout["annotations"] = [{"x": x, "yref": "paper", "y": 1.02, "text": label, "showarrow": False}
                                     for x, label in fig.vlines]
    return {"data": data, "layout": layout}


_DASH = {"solid": "-", "dash": "--", "dot": ":", "dashdot": "-."}


def to_png(fig: Figure, *, dpi: int = 80) -> bytes:
    """The figure drawn by matplotlib, as PNG bytes."""
    import matplotlib.pyplot as plt

    mfig = to_matplotlib(fig, dpi=dpi)
    try:
        buf = io.BytesIO()
        mfig.savefig(buf, format="png", metadata={"Software": None})
        return buf.getvalue()
    finally:
        plt.close(mfig)


def to_matplotlib(fig: Figure, *, dpi: int = 80) -> Any:
    """The figure drawn by matplotlib (Agg): a ``matplotlib.figure.Figure`` the caller closes
    (``matplotlib.pyplot.close``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MultipleLocator, ScalarFormatter

    mfig = plt.figure(figsize=(8.0, fig.height_px / 80.0), dpi=dpi)
    try:
        ax: Any = mfig.add_subplot(projection="3d") if fig.is_3d else mfig.add_subplot()  # Axes or Axes3D
        for k, t in enumerate(fig.traces):
            c = t.colour if isinstance(t.colour, str) else COLOURS[k % len(COLOURS)]
            x = np.asarray(_num(t.x), dtype=object)
            if t.kind in ("line", "scatter"):
                xs = np.array([np.nan if v is None else v for v in x], dtype=float) if x.size and \
                    not isinstance(x[0], str) else np.arange(x.size)
                ys = np.array([np.nan if v is None else v for v in _num(t.y)], dtype=float)
                if t.kind == "line":
                    ax.plot(xs, ys, _DASH.get(t.dash, "-"), color=c, marker="o", ms=3, label=t.name or None)
                else:
                    cc = c if isinstance(t.colour, (str, type(None))) else np.asarray(_num(t.colour), float)
                    sc = ax.scatter(xs, ys, c=cc, s=t.size ** 2 / 2, alpha=t.opacity, label=t.name or None,
                                    marker="s" if t.symbol == "square" else "o")
                    if not isinstance(t.colour, (str, type(None))):
                        mfig.colorbar(sc, ax=ax, label=t.colour_label)
            elif t.kind == "bar":
                labels = [str(v) for v in t.x]
                ax.bar(np.arange(len(labels)) + 0.8 * k / max(1, len(fig.traces)), _num(t.y),
                       width=0.8 / max(1, len(fig.traces)), color=c, label=t.name or None)
                ax.set_xticks(np.arange(len(labels)))
                ax.set_xticklabels(labels, rotation=45 if len(labels) > 8 else 0, fontsize=7)
            elif t.kind == "histogram":
                vals = np.asarray([v for v in _num(t.x) if v is not None], float)
                if vals.size:
                    ax.hist(vals, bins=t.bins or 40, density=True, alpha=t.opacity, color=c, label=t.name or None)
            elif t.kind == "scatter3d":
                cc = c if isinstance(t.colour, (str, type(None))) else np.asarray(_num(t.colour), float)
                ax.scatter(np.asarray(t.x, float), np.asarray(t.y, float), np.asarray(t.z, float), c=cc,
                           s=max(0.5, t.size / 3), alpha=t.opacity, label=t.name or None)
        for x_line, label in fig.vlines:
            ax.axvline(x_line, color="k", ls="-.", lw=1, label=label)
        ax.set_title(fig.title, fontsize=10)
        ax.set_xlabel(fig.x_label)
        ax.set_ylabel(fig.y_label)
        if fig.is_3d:
            ax.set_zlabel(fig.z_label)
        else:
            if fig.x_range is not None:
                ax.set_xlim(*fig.x_range)
            if fig.y_range is not None:
                ax.set_ylim(*fig.y_range)
            if fig.equal_axes:  # with both ranges fixed the axes' box takes the shape, else the limits do
                fixed = fig.x_range is not None and fig.y_range is not None
                ax.set_aspect("equal", adjustable="box" if fixed else "datalim")
            if fig.metre_ticks:  # full metres, without matplotlib's offset ("+4.6235e6") or scientific notation
                for k, axis in enumerate((ax.xaxis, ax.yaxis)):
                    fmt = ScalarFormatter(useOffset=False)
                    fmt.set_scientific(False)
                    axis.set_major_formatter(fmt)
                    axis.set_major_locator(MultipleLocator(metre_step(_span(fig, k))))
        if any(t.name for t in fig.traces) or fig.vlines:
            ax.legend(fontsize=7)
        mfig.tight_layout()
        return mfig
    except BaseException:
        plt.close(mfig)
        raise
