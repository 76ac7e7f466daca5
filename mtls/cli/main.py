"""Entry point of the ``mtls`` command.

Exit codes, the same for every command:

- 0: everything done;
- 1: some of several inputs failed (the others were processed and written; each failure printed);
- 2: a usage error, or an input error when there was one input (a bad file, a bad configuration);
- 70: an internal error, a bug in mtls ("internal error (please report)", the traceback with ``-v``);
- 130: interrupted (SIGINT, Ctrl-C); 143: terminated (SIGTERM). No partial output is left under an
  output's name, nor any temporary file;
- 141: the reader of the output went away (``mtls info ... | head``): mtls stops quietly.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import traceback
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

from mtls.cli.options import INPUT_ERRORS, add_verbosity, configure_logging, fail, plain
from mtls.errors import describe_error

#: command name -> module in mtls.cli
COMMANDS = ("run", "info", "convert", "merge", "georef", "simulate", "detect", "evaluate", "steps", "reflectance",
            "sweep", "train", "orchard", "report", "size", "count-views")

EXIT_OK, EXIT_PARTIAL, EXIT_USAGE, EXIT_INTERNAL, EXIT_PIPE = 0, 1, 2, 70, 141
#: commands whose first run compiles the detector's kernels
_KERNEL_COMMANDS = ("run", "detect", "steps", "sweep", "train", "georef", "convert", "info")


def _kernels_cached() -> bool:
    from mtls.pipeline.warm import kernels_cached

    return kernels_cached()


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread by SIGINT or SIGTERM, so that every ``finally`` and clean-up runs."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


_received: list[int] = []


def _on_signal(signum: int, frame: object) -> None:
    _received.append(signum)
    raise Interrupted(signum)


@contextmanager
def _signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` for the duration (then the previous handlers return)."""
    _received.clear()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for s in old:
            signal.signal(s, _on_signal)
    except ValueError:  # not the main thread (mtls called from a worker thread): leave the signals alone
        old = {}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextmanager
def _restored_state() -> Iterator[None]:
    """The ``mtls`` logger and the ``--strict`` flag as they were: :func:`main` can run in a caller's process."""
    from mtls.io import _files

    logger = logging.getLogger("mtls")
    saved = logger.handlers[:], logger.level, logger.propagate, _files._strict[0]
    try:
        yield
    finally:
        logger.handlers[:], logger.propagate = saved[0], saved[2]
        logger.setLevel(saved[1])  # setLevel, not .level: it also clears the loggers' cached levels
        _files.set_strict(saved[3])


def _interrupted_code() -> int:
    signum = _received[-1] if _received else signal.SIGINT
    fail("terminated" if signum == signal.SIGTERM else "interrupted")
    return 128 + int(signum)


def _quiet_pipe() -> int:
    """stdout's reader closed it: point stdout at /dev/null so the final flush does not fail too."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return EXIT_PIPE


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions as written: their paragraphs and lists are kept, not re-wrapped into one block."""


def build_parser() -> argparse.ArgumentParser:
    from mtls import __version__

    parser = argparse.ArgumentParser(
        prog="mtls", formatter_class=_Formatter,
        description="Fruit detection from mobile terrestrial laser scanning: georeference, detect, evaluate.",
        epilog="Exit codes: 0 done; 1 some of several inputs failed; 2 usage or input error; 70 internal error; "
               "130 interrupted; 143 terminated. Run 'mtls COMMAND --help' for a command's options.",
    )
    parser.add_argument("--version", action="version", version=f"mtls {__version__}")
    parser.add_argument("--strict", action="store_true",
                        help="a text input (cloud, NMEA, track, boxes) that ends in the middle of a line is an error, "
                             "not a warning")
    add_verbosity(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module(f"mtls.cli.{name.replace('-', '_')}")
        p = module.add_parser(sub)
        p.formatter_class = _Formatter
        p.description = plain(p.description)
        add_verbosity(p, subcommand=True)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (see the module docstring).

    The process is left as it was found (signal handlers, the ``mtls`` logger, ``--strict``), so that
    ``main`` can be called more than once in one process (the tests do).
    """
    verbose = 0
    with _signals(), _restored_state():
        try:
            parser = build_parser()
            try:
                args = parser.parse_args(argv)
            except SystemExit as exc:  # --help, --version (0) and argparse's usage errors (2)
                return int(exc.code or 0) if isinstance(exc.code, int) or exc.code is None else EXIT_USAGE
            if args.command is None:
                parser.print_help()
                return EXIT_USAGE
            verbose = args.verbose
            configure_logging(args.verbose, args.quiet)
            from mtls.io._files import set_strict

            set_strict(args.strict)
            compiling = args.command in _KERNEL_COMMANDS and not _kernels_cached()
            if compiling:
                print("mtls: compiling the numba kernels, once (about a minute; later runs load them from the cache)",
                      file=sys.stderr, flush=True)
            code = int(args._run(args) or 0)
            if compiling and code == 0:
                from mtls.pipeline.warm import mark_cached

                mark_cached()
            sys.stdout.flush()
            return code
        except KeyboardInterrupt:
            return _interrupted_code()
        except BrokenPipeError:
            return _quiet_pipe()
        except INPUT_ERRORS as exc:
            if _received:  # a signal arrived inside a library (lazrs wraps the exception in its own)
                return _interrupted_code()
            fail(describe_error(exc))
            if verbose > 1:
                traceback.print_exc()
            return EXIT_USAGE
        except Exception as exc:
            if _received:
                return _interrupted_code()
            fail(f"internal error (please report): {type(exc).__name__}: {exc}")
            if verbose:
                traceback.print_exc()
            else:
                print("mtls: run with -v to see the traceback", file=sys.stderr)
            return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
