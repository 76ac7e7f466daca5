"""Exceptions raised by mtls.

Every error raised on purpose by the library derives from :class:`MtlsError`.
Errors about input data name the file, the position in it (line or byte
offset) and what was expected, so that a user can find and fix the problem.
"""

from __future__ import annotations

import os

__all__ = ["describe_error", "MtlsError", "InputError", "DataFormatError", "ConfigError", "UnsupportedFormatError",
           "UsageError", "MissingColumnError", "SourceCloudError", "OutputError", "decode_text"]


class MtlsError(Exception):
    """Root of every exception raised on purpose by mtls."""


class InputError(MtlsError, ValueError):
    """Input that mtls cannot use as given: clouds that cannot be combined, a cloud too large to grid untiled."""


class SourceCloudError(InputError):
    """A labels file's source cloud (the one its ``source_index`` points into) is missing or is another file
    than the one it was made from (its SHA-256 differs); the message names both files."""


class OutputError(MtlsError, OSError):
    """An output could not be written (a full disk, a folder without write permission, a background
    writer's failure); the message names the file and why."""

    def __str__(self) -> str:  # OSError would format its arguments as a tuple
        return str(self.args[0]) if self.args else ""


class UsageError(MtlsError, ValueError):
    """Command-line arguments that contradict each other or miss a required combination."""


class MissingColumnError(MtlsError, KeyError):
    """A per-point column that the operation needs is absent (the message lists the columns present)."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class DataFormatError(InputError):
    """Input data that does not match its format.

    Parameters
    ----------
    message
        What is wrong and what was expected.
    path
        The file concerned, if any.
    line
        1-based line number for text formats.
    offset
        0-based byte offset for binary formats.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | os.PathLike[str] | None = None,
        line: int | None = None,
        offset: int | None = None,
    ) -> None:
        self.path = None if path is None else os.fspath(path)
        self.line = line
        self.offset = offset
        self.reason = message
        where = []
        if self.path is not None:
            where.append(self.path)
        if line is not None:
            where.append(f"line {line}")
        if offset is not None:
            where.append(f"byte {offset}")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class UnsupportedFormatError(DataFormatError):
    """A file whose format (extension or explicit override) mtls cannot read or write."""


class ConfigError(MtlsError, ValueError):
    """A parameter or configuration value that is missing, unknown or out of range.

    Parameters
    ----------
    message
        What is wrong, naming the bound and the value received.
    key
        The parameter or configuration key concerned.
    path
        The configuration file, if the value came from one.
    """

    def __init__(self, message: str, *, key: str | None = None, path: str | os.PathLike[str] | None = None) -> None:
        self.key = key
        self.path = None if path is None else os.fspath(path)
        self.reason = message
        prefix = ""
        if self.path is not None:
            prefix += f"{self.path}: "
        if key is not None:
            prefix += f"'{key}': "
        super().__init__(prefix + message)


def describe_error(exc: BaseException) -> str:
    """One line for an input or file-system error (an OSError gets its file name and reason)."""
    if isinstance(exc, OSError) and not isinstance(exc, MtlsError) and exc.strerror:
        return f"{exc.filename}: {exc.strerror}" if exc.filename else exc.strerror
    return str(exc)


def decode_text(data: bytes, path: str | os.PathLike[str], *, encoding: str = "utf-8") -> str:
    """``data`` as text; bytes that are not ``encoding`` raise DataFormatError naming the file, line and byte."""
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise DataFormatError(f"not {encoding.upper()} text (byte 0x{data[exc.start]:02x}): {exc.reason}",
                              path=path, line=line, offset=exc.start) from None
