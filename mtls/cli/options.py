"""Options and behaviour shared by every command: logging levels, error reporting, progress."""

from __future__ import annotations

import argparse
import logging
import re
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

from mtls.errors import MtlsError, describe_error

__all__ = ["add_verbosity", "configure_logging", "progress", "fail", "plain", "add_reflectance_options",
           "add_batch_options", "add_input_options", "report_batch",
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
    from mtls.pipeline.inputs import map_reflectance

    return map_reflectance(cloud, column=getattr(args, "reflectance_from", None),
                           scale=getattr(args, "reflectance_scale", None),
                           max_pct=getattr(args, "reflectance_max", None), path=path)


def reflectance_options(args: argparse.Namespace) -> dict[str, Any]:
    """The reflectance options as a dict (for a batch job and its provenance)."""
    return {"from": getattr(args, "reflectance_from", None), "scale": getattr(args, "reflectance_scale", None),
            "max": getattr(args, "reflectance_max", None)}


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




def add_input_options(p: argparse.ArgumentParser) -> None:
    """``--recursive``: folders given as inputs are searched with their subfolders."""
    p.add_argument("--recursive", "-r", action="store_true",
                   help="search the folders given as inputs (and ** in patterns) through their subfolders")


def add_batch_options(p: argparse.ArgumentParser) -> None:
    """``--workers``, ``--scheduler`` and ``--force``: how a batch runs, and whether finished inputs are redone."""
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="run the inputs in N local processes (default: one input in this process, several in a "
                        "pool sized to the machine; 1: all in this process)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the inputs on an existing dask.distributed cluster, e.g. tcp://10.0.0.5:8786 (its "
                        "workers must see the same files)")
    p.add_argument("--force", action="store_true",
                   help="redo inputs whose outputs are already complete and current (default: skip them)")


def report_batch(report: Any, out_dir: Any, *, quiet: bool) -> int:
    """Print the summary table (and each failure on stderr); return the batch's exit code."""
    for item in report.failed:
        fail(f"{item.error} (traceback in {out_dir}/failed/)")
    if not quiet or report.failed:
        print(report.table(), flush=True)
    if report.failed and len(report.items) > 1:
        fail(f"{len(report.failed)} of {len(report.items)} input(s) failed: "
             + ", ".join(i.input for i in report.failed))
    return report.exit_code()
