"""Options and behaviour shared by every command: logging levels, error reporting, progress."""

from __future__ import annotations

import argparse
import logging
import re
import sys
from collections.abc import Iterable, Iterator
from typing import Any, Callable, TypeVar

from mtls.errors import MtlsError, UsageError

__all__ = ["add_verbosity", "configure_logging", "progress", "fail", "plain", "add_reflectance_options",
           "apply_reflectance_options", "read_cloud", "run_inputs", "INPUT_ERRORS"]

T = TypeVar("T")
log = logging.getLogger("mtls.cli")


def add_verbosity(parser: argparse.ArgumentParser, *, subcommand: bool = False) -> None:
    """``-v`` (repeatable) and ``-q`` options, accepted before or after the command name."""
    default = argparse.SUPPRESS if subcommand else 0  # a subcommand must not reset the top-level count
    parser.add_argument("-v", "--verbose", action="count", default=default, help="more log output (-vv for debug)")
    parser.add_argument("-q", "--quiet", action="count", default=default, help="only errors")


def configure_logging(verbose: int, quiet: int) -> None:
    """Map -v/-q to the level of the ``mtls`` logger (warnings by default)."""
    level = logging.WARNING - 10 * verbose + 10 * quiet
    level = min(max(level, logging.DEBUG), logging.CRITICAL + 10)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("mtls")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def progress(items: Iterable[T], *, total: int | None = None, desc: str = "", quiet: bool = False) -> Iterator[T]:
    """Iterate with a progress bar on an interactive terminal, silently otherwise."""
    if quiet or not sys.stderr.isatty():
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, total=total, desc=desc, unit="file", file=sys.stderr)


def fail(message: str) -> None:
    """Print one clear error line on stderr."""
    print(f"mtls: error: {message}", file=sys.stderr)


#: exceptions that mean "this input (or the file system) is at fault", not a bug: reported in one line
INPUT_ERRORS = (MtlsError, OSError)


def plain(doc: str | None) -> str:
    """A module docstring as plain text for ``--help``: reST roles and literals reduced to their text."""
    text = doc or ""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", lambda m: m.group(1).rsplit(".", 1)[-1], text)
    return text.replace("``", "")


def add_reflectance_options(p: argparse.ArgumentParser) -> None:
    """``--reflectance-from``, ``--reflectance-scale`` and ``--reflectance-max`` (commands that read reflectance)."""
    p.add_argument("--reflectance-from", metavar="COLUMN", default=None,
                   help="column to take the reflectance from, e.g. intensity (default: the 'reflectance' column)")
    p.add_argument("--reflectance-scale", metavar="S", type=float, default=None,
                   help="percent per unit of that column: 100/255 = 0.392 for 8-bit intensity, 1 for VLP-16 "
                        "reflectivity (default 1)")
    p.add_argument("--reflectance-max", metavar="PCT", type=float, default=None,
                   help="accept values up to PCT %% (the VLP-16 reports retro-reflectors as 101-255): they are "
                        "clipped to 100 %% with a warning (default: more than 1 %% of values above 100 is an error)")


def apply_reflectance_options(cloud: Any, args: argparse.Namespace, path: Any = None) -> Any:
    """The cloud with its ``reflectance`` column mapped as the options say (unchanged without them)."""
    import numpy as np

    from mtls.errors import DataFormatError

    src = getattr(args, "reflectance_from", None)
    scale = getattr(args, "reflectance_scale", None)
    top = getattr(args, "reflectance_max", None)
    if src is None and scale is None and top is None:
        return cloud
    column = src or "reflectance"
    if column not in cloud:
        raise DataFormatError(f"--reflectance-from {column}: no such column (columns: {cloud.column_names})", path=path)
    r = np.asarray(cloud[column], np.float64) * (1.0 if scale is None else scale)
    if top is not None:
        if top < 100:
            raise UsageError(f"--reflectance-max must be at least 100 %; got {top:g}")
        over = r > 100
        beyond = r > top
        if beyond.any():
            raise DataFormatError(f"{int(beyond.sum())} reflectance value(s) above --reflectance-max {top:g} % "
                                  f"(largest {r.max():g})", path=path)
        if over.any():
            log.warning("%s: %d reflectance value(s) in (100, %g] %% (retro-reflectors) clipped to 100 %%",
                        path or "cloud", int(over.sum()), top)
            r = np.minimum(r, 100.0)
    return cloud.with_columns(reflectance=r.astype(np.float32))


def read_cloud(path: Any, args: argparse.Namespace, **kwargs: Any) -> Any:
    """Read a cloud and apply the reflectance options."""
    from mtls.io import read

    return apply_reflectance_options(read(path, **kwargs), args, path)


def run_inputs(inputs: list[Any], work: Callable[[Any], Any], *, desc: str, quiet: bool) -> int:
    """Run ``work`` on each input; report each failure in one line and go on with the others.

    Returns the exit code of the convention: 0 all done, 2 the only input failed, 1 some of several failed.
    A failure is an input or file-system error (:data:`INPUT_ERRORS`); anything else is a bug and propagates.
    """
    failures = []
    for item in progress(inputs, total=len(inputs), desc=desc, quiet=quiet):
        try:
            work(item)
        except BrokenPipeError:  # the reader of stdout went away: stop the batch (main exits quietly)
            raise
        except INPUT_ERRORS as exc:
            failures.append(str(item))
            fail(describe_error(exc))
    if not failures:
        return 0
    if len(inputs) == 1:
        return 2
    fail(f"{len(failures)} of {len(inputs)} input(s) failed: {', '.join(failures)}")
    return 1


def describe_error(exc: BaseException) -> str:
    """One line for an input or file-system error (OSError gets its file name and reason)."""
    if isinstance(exc, OSError) and not isinstance(exc, MtlsError) and exc.strerror:
        name = f"{exc.filename}: " if exc.filename else ""
        return f"{name}{exc.strerror}"
    return str(exc)
