"""The report's sections, one module per theme, each drawing into a :class:`~mtls.report.context.ReportContext`.

:data:`SECTIONS` is the page's order: the sweep, the scores and Table 2, the reviewed detections, the counts and
the block's yield map, fruit sizes, counts across camera views, georeferencing QC, reflectance, cluster features,
the 3D view, and the inputs with their provenance.
"""

from __future__ import annotations

from collections.abc import Callable

from mtls.report.context import ReportContext
from mtls.report.sections import clouds, counts, georef, labels, provenance, scores, sizes, sweep, views

__all__ = ["SECTIONS"]

SECTIONS: tuple[Callable[[ReportContext], None], ...] = (
    sweep.draw, scores.draw, labels.draw, counts.draw, counts.block_map, sizes.draw, views.draw, georef.draw,
    clouds.reflectance, clouds.features, clouds.view3d, provenance.draw,
)
