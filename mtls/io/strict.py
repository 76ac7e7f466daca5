"""Strict reading of text files: a file that ends in the middle of a line warns, or with ``mtls --strict`` fails.

The setting is a context variable, scoped by :func:`strict_text` to a ``with`` block and its thread;
the batch runner carries it to its workers with each task (:class:`mtls.pipeline.batch.RunContext`).
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import os
from collections.abc import Iterator

from mtls.errors import DataFormatError

__all__ = ["strict_text", "strict_text_enabled", "report_if_cut"]

log = logging.getLogger(__name__)

#: whether a text file that ends in the middle of a line is an error (see :func:`strict_text`)
_STRICT: contextvars.ContextVar[bool] = contextvars.ContextVar("mtls_strict_text", default=False)


@contextlib.contextmanager
def strict_text(on: bool = True) -> Iterator[None]:
    """Within the block, a text file that ends in the middle of a line is an error (``mtls --strict``),
    not a warning.

    The setting holds for this thread (and the tasks it starts with its context) until the block
    ends. The batch runner captures it with the job (:class:`mtls.pipeline.batch.RunContext`), so
    workers in other processes and on Dask read inputs as strictly as this process would.
    """
    token = _STRICT.set(bool(on))
    try:
        yield
    finally:
        _STRICT.reset(token)


def strict_text_enabled() -> bool:
    """True inside :func:`strict_text` (``mtls --strict``)."""
    return _STRICT.get()


def report_if_cut(path: str | os.PathLike[str], data: bytes | str) -> None:
    """Warn (or, in strict mode, raise) when a text file's last line has no line end: it may have been cut.

    A logger that was killed, a copy that stopped, a disk that filled: the last row is then a
    part of a row, which may still parse (``1.23`` cut from ``1.2345``), so the reader says so.
    """
    if isinstance(data, bytes):
        cut = bool(data) and not data.endswith(b"\n") and bool(data.strip())
        lines = data.count(b"\n") + 1
    else:
        cut = bool(data) and not data.endswith("\n") and bool(data.strip())
        lines = data.count("\n") + 1
    if not cut:
        return
    msg = (f"the file ends in the middle of line {lines} (no line end): that line may be cut; the last complete "
           f"line is {lines - 1}")
    if _STRICT.get():
        raise DataFormatError(msg + " (--strict)", path=path, line=lines)
    log.warning("%s: %s", path, msg)
