"""Provenance: what every output carries (resolved parameters, software versions, input hashes)."""

from __future__ import annotations

import hashlib
import os
import platform
import threading
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["file_sha256", "hash_in_background", "software_versions", "provenance"]

_PACKAGES = ("mtls", "numpy", "scipy", "scikit-learn", "numba", "laspy", "lazrs", "pyproj", "pillow", "pycocotools")


#: hashes, done or under way, by file identity (resolved path, size, modification time in ns): a file is read
#: once per process however many outputs record it, and again as soon as it changes
_PENDING: dict[tuple[str, int, int], Future[str]] = {}
_LOCK = threading.Lock()


def _identity(path: str | os.PathLike[str]) -> tuple[str, int, int]:
    p = Path(path).resolve()
    st = p.stat()
    return str(p), st.st_size, st.st_mtime_ns


def hash_in_background(*paths: str | os.PathLike[str]) -> None:
    """Start hashing files on a thread of their own (hashlib releases the GIL), so that a later
    :func:`file_sha256` of an unchanged file waits for that result instead of reading the file again."""
    for path in paths:
        try:
            key = _identity(path)
        except OSError:
            continue  # the reader reports a missing file
        with _LOCK:
            if key not in _PENDING:
                pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mtls-sha256")
                _PENDING[key] = pool.submit(_sha256, key[0])
                pool.shutdown(wait=False)


def file_sha256(path: str | os.PathLike[str], *, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes, hex (computed once per process for a file as it is now, or by
    :func:`hash_in_background`)."""
    try:
        key = _identity(path)
    except OSError:
        key = None
    if key is None:
        return _sha256(path, chunk)
    with _LOCK:
        pending = _PENDING.get(key)
    if pending is None:
        pending = Future()
        pending.set_result(_sha256(path, chunk))
        with _LOCK:
            _PENDING[key] = pending
    return pending.result()


def _sha256(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """The file's SHA-256; of a folder (a rosbag2 bag), that of its files' names and hashes, in name order."""
    h = hashlib.sha256()
    if Path(path).is_dir():
        for f in sorted(q for q in Path(path).rglob("*") if q.is_file()):
            h.update(f"{f.relative_to(path).as_posix()}\0{_sha256(f, chunk)}\n".encode())
        return h.hexdigest()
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


def provenance(*, inputs: Mapping[str, str | os.PathLike[str]] | None = None, params: dict[str, Any] | None = None,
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
