"""mtls: fruit detection from mobile terrestrial laser scanning (MTLS) in orchards.

The public API, imported lazily (``import mtls`` does no work and loads no heavy
dependency):

- :class:`PointCloud`, :class:`Boxes`: the core data types (:mod:`mtls.cloud`)
- :func:`read`, :func:`write`: point-cloud I/O chosen by extension (:mod:`mtls.io`)
- :func:`read_boxes`, :func:`write_boxes`: the ground-truth box CSV contract
- :func:`describe`: the summary ``mtls info`` prints
- :func:`detect`, :class:`DetectionParams`, :class:`SplitMethod`: the apple detector (:mod:`mtls.cluster`)
- :func:`score`: localisation and identification metrics of a detection (:mod:`mtls.evaluate`)
- :class:`Pipeline`: raw recordings to results, each stage cached (:mod:`mtls.pipeline.pipeline`)
- :mod:`mtls.errors`: ``MtlsError`` and its subclasses
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "PointCloud",
    "Boxes",
    "Frame",
    "TimeReference",
    "read",
    "write",
    "read_boxes",
    "write_boxes",
    "describe",
    "detect",
    "score",
    "DetectionParams",
    "SplitMethod",
    "Pipeline",
    "MtlsError",
    "DataFormatError",
    "ConfigError",
]

_LAZY = {
    "PointCloud": ("mtls.cloud", "PointCloud"),
    "Boxes": ("mtls.cloud", "Boxes"),
    "Frame": ("mtls.cloud", "Frame"),
    "TimeReference": ("mtls.cloud", "TimeReference"),
    "read": ("mtls.io", "read"),
    "write": ("mtls.io", "write"),
    "read_boxes": ("mtls.io.boxes", "read_boxes_csv"),
    "write_boxes": ("mtls.io.boxes", "write_boxes_csv"),
    "describe": ("mtls.describe", "describe"),
    "detect": ("mtls.cluster.detect", "detect"),
    "score": ("mtls.evaluate.score", "score"),
    "DetectionParams": ("mtls.params", "DetectionParams"),
    "SplitMethod": ("mtls.cluster.split", "SplitMethod"),
    "Pipeline": ("mtls.pipeline.pipeline", "Pipeline"),
    "MtlsError": ("mtls.errors", "MtlsError"),
    "DataFormatError": ("mtls.errors", "DataFormatError"),
    "ConfigError": ("mtls.errors", "ConfigError"),
}


def __getattr__(name: str) -> Any:
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'mtls' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
