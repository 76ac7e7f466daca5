"""A self-contained HTML page: headings, text, tables and figures, every script, style and image inline.

Figures are drawn by plotly (its script, from the installed ``plotly`` package, is inlined once)
over a PNG of the same figure that shows when scripts do not run (and is hidden when the plot
is drawn). The page records what its scripts did on ``<body>``: ``data-plots`` (figures
expected), ``data-plots-drawn`` (figures plotly drew) and ``data-js-errors`` (errors caught, their
messages in ``<pre id="js-errors">``), so a headless browser can check it.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from mtls.report.figure import Figure, to_plotly, to_png

__all__ = ["HtmlPage", "plotly_script", "format_cell"]

_STYLE = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1300px;padding:0 24px 60px;
color:#222;background:#fff}
h1{font-size:1.7em;border-bottom:2px solid #2c7;padding-bottom:6px}h2{font-size:1.3em;margin-top:2em;color:#164}
h3{font-size:1.05em}table{border-collapse:collapse;margin:8px 0;font-size:0.9em}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}th{background:#eef5ee}td.l,th.l{text-align:left}
tr.failed td{background:#fdd}tr.best td{background:#dfd}.fig{position:relative;margin:12px 0;border:1px solid #eee}
.fig img.fallback{max-width:100%;display:block}.note{color:#666;font-size:0.9em}
details pre{background:#f6f6f6;padding:8px;overflow:auto;max-height:400px;font-size:0.8em}
.badge{display:inline-block;padding:1px 8px;border-radius:8px;background:#eee;margin-right:4px;font-size:0.85em}
.badge.failed{background:#f99}
tr.accepted td{background:#dfd}tr.rejected td{background:#fdd}tr.split td,tr.merged td{background:#eef}
"""

_BOOT = (
    "window.__mtlsErrors=[];"
    "window.addEventListener('error',function(e){window.__mtlsErrors.push(String(e.message||e));});\n"
    "window.addEventListener('unhandledrejection',"
    "function(e){window.__mtlsErrors.push('unhandled rejection: '+String(e.reason));});"
)

_DRAW = """(function(){var figs=document.querySelectorAll('div.plot');var drawn=0,pending=figs.length;
document.body.setAttribute('data-plots',String(figs.length));
function done(){pending-=1;if(pending<=0){finish();}}
function finish(){document.body.setAttribute('data-plots-drawn',String(drawn));
document.body.setAttribute('data-js-errors',String(window.__mtlsErrors.length));
var pre=document.getElementById('js-errors');if(pre){pre.textContent=window.__mtlsErrors.join('\\n');}
if(location.hash){var t=document.getElementById(location.hash.slice(1));if(t){t.scrollIntoView();}}}
if(typeof Plotly==='undefined'){window.__mtlsErrors.push('plotly is not loaded');finish();return;}
if(!figs.length){finish();return;}
figs.forEach(function(div){var spec=JSON.parse(document.getElementById(div.id+'-spec').textContent);
try{Plotly.newPlot(div,spec.data,spec.layout,{responsive:true,displaylogo:false}).then(function(){drawn+=1;
var img=document.getElementById(div.id+'-png');if(img){img.style.display='none';}done();},
function(err){window.__mtlsErrors.push(div.id+': '+String(err));done();});}
catch(err){window.__mtlsErrors.push(div.id+': '+String(err));done();}});})();"""


def plotly_script() -> str | None:
    """plotly.js from the installed plotly package (None when plotly is not installed)."""
    try:
        from plotly.offline import get_plotlyjs
    except ImportError:
        return None
    return get_plotlyjs()


def _script_safe(text: str) -> str:
    """Text that cannot close the <script> element holding it."""
    return text.replace("</", "<\\/")


@dataclass
class HtmlPage:
    """Build a page in order (:meth:`heading`, :meth:`text`, :meth:`table`, :meth:`figure`), then :meth:`render`."""

    title: str
    parts: list[str] = field(default_factory=list)
    n_figures: int = 0
    png_fallback: bool = True

    def heading(self, text: str, level: int = 2, anchor: str | None = None) -> None:
        ident = f' id="{html.escape(anchor)}"' if anchor else ""
        self.parts.append(f"<h{level}{ident}>{html.escape(text)}</h{level}>")

    def text(self, text: str, *, css: str = "") -> None:
        cls = f' class="{css}"' if css else ""
        self.parts.append(f"<p{cls}>{html.escape(text)}</p>")

    def badges(self, items: Sequence[tuple[str, bool]]) -> None:
        """Short labels (``True``: marked as failed)."""
        self.parts.append("<p>" + "".join(f'<span class="badge{" failed" if bad else ""}">{html.escape(t)}</span>'
                                           for t, bad in items) + "</p>")

    def table(self, columns: Sequence[str], rows: Sequence[Sequence[Any]], *, left: int = 1,
              row_classes: Sequence[str] | None = None, ident: str | None = None,
              row_ids: Sequence[str] | None = None) -> None:
        """A table; the first ``left`` columns align left; ``row_classes`` (``failed``, ``best``, a review status)
        mark rows; ``row_ids`` give each row an element id (a link target, ``#id``)."""
        tid = f' id="{html.escape(ident)}"' if ident else ""
        head = "".join(f'<th class="{"l" if i < left else ""}">{html.escape(str(c))}</th>'
                       for i, c in enumerate(columns))
        body = []
        for k, r in enumerate(rows):
            cls = f' class="{row_classes[k]}"' if row_classes and row_classes[k] else ""
            if row_ids:
                cls += f' id="{html.escape(row_ids[k])}"'
            cells = "".join(f'<td class="{"l" if i < left else ""}">{html.escape(format_cell(v))}</td>'
                            for i, v in enumerate(r))
            body.append(f"<tr{cls}>{cells}</tr>")
        self.parts.append(f"<table{tid}><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>")

    def details(self, summary: str, content: Any) -> None:
        """A folded block of JSON (provenance)."""
        text = content if isinstance(content, str) else json.dumps(content, indent=2, default=str)
        self.parts.append(f"<details><summary>{html.escape(summary)}</summary><pre>{html.escape(text)}</pre></details>")

    def figure(self, fig: Figure, ident: str | None = None) -> str:
        """Add a figure; returns its element id (``fig-N``)."""
        self.n_figures += 1
        fid = ident or f"fig-{self.n_figures}"
        spec = _script_safe(json.dumps(to_plotly(fig), separators=(",", ":"), allow_nan=False))
        png = ""
        if self.png_fallback:
            b64 = base64.b64encode(to_png(fig)).decode("ascii")
            png = (f'<img class="fallback" id="{fid}-png" alt="{html.escape(fig.title)}" '
                   f'src="data:image/png;base64,{b64}">')
        kind = "plot plot3d" if fig.is_3d else "plot"
        self.parts.append(f'<div class="fig" style="min-height:{fig.height_px}px" '
                          f'data-title="{html.escape(fig.title)}">'
                          f'<div class="{kind}" id="{fid}" style="height:{fig.height_px}px;position:absolute;left:0;'
                          f'top:0;width:100%"></div>'
                          f'{png}<script type="application/json" id="{fid}-spec">{spec}</script></div>')
        return fid

    def render(self) -> str:
        """The page as one string."""
        js = plotly_script()
        # the plot sits over its PNG; without scripts (or plotly) the PNG stays visible
        lib = f"<script>{_script_safe(js)}</script>" if js else ""
        return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
                f"<meta name=\"generator\" content=\"mtls\"><title>{html.escape(self.title)}</title>"
                f"<style>{_STYLE}</style><script>{_BOOT}</script>{lib}</head><body>"
                f"<h1>{html.escape(self.title)}</h1>{''.join(self.parts)}"
                "<pre id=\"js-errors\" class=\"note\"></pre>"
                f"<script>{_DRAW}</script></body></html>\n")


def format_cell(v: Any) -> str:
    """A table cell as text: floats to 4 significant digits, UTM-sized ones to the centimetre."""
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.2f}"  # UTM coordinates to the centimetre
    return "" if v is None else str(v)
