"""Strict reading of text files: a file that ends in the middle of a line warns, or with ``mtls --strict`` fails."""

from __future__ import annotations

import logging
import os

from mtls.errors import DataFormatError

__all__ = ["set_strict", "report_if_cut"]

log = logging.getLogger(__name__)


_strict = [False]


def set_strict(on: bool) -> None:
    """Make a text file that ends in the middle of a line an error (``mtls --strict``) instead of a warning."""
    _strict[0] = bool(on)


def report_if_cut(path: str | os.PathLike[str], data: bytes | str) -> None:
    """Warn (or, in strict mode, raise) when a text file's last line has no line end: it may have been cut.

    A logger that was killed, a copy that stopped, a disk that filled: the last row is then a
    part of a row, which may still parse (``1.23`` cut from ``1.2345``), so the reader says so.
    """
    end = b"\n" if isinstance(data, bytes) else "\n"
    if not data or data.endswith(end) or not data.strip():
        return
    lines = data.count(end) + 1
    msg = (f"the file ends in the middle of line {lines} (no line end): that line may be cut; the last complete "
           f"line is {lines - 1}")
    if _strict[0]:
        raise DataFormatError(msg + " (--strict)", path=path, line=lines)
    log.warning("%s: %s", path, msg)
