"""Provenance: what every output carries (resolved parameters, software versions, input hashes)."""

from __future__ import annotations

import hashlib
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["file_sha256", "software_versions", "provenance"]

_PACKAGES = ("mtls", "numpy", "scipy", "scikit-learn", "numba", "laspy", "lazrs", "pyproj", "pillow", "pycocotools")


def file_sha256(path: str | os.PathLike[str], *, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes, hex."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def software_versions() -> dict[str, str]:
    """Versions of Python and the packages that shape the results."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def provenance(*, inputs: dict[str, str | os.PathLike[str]] | None = None, params: dict[str, Any] | None = None,
               **extra: Any) -> dict[str, Any]:
    """A JSON-ready provenance record: inputs with their SHA-256, parameters, versions, extra fields.

    Holds no clock time, so that the same inputs and parameters give the same record.
    """
    rec: dict[str, Any] = {
        "inputs": {k: {"path": str(v), "sha256": file_sha256(v)} for k, v in (inputs or {}).items()},
        "params": params or {},
        "software": software_versions(),
    }
    rec.update(extra)
    return rec
