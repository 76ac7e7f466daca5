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
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, redirect_stdout

from mtls.cli.options import INPUT_ERRORS, add_verbosity, configure_logging, fail, plain
from mtls.errors import describe_error

#: command name -> module in mtls.cli
COMMANDS = ("run", "info", "convert", "merge", "georef", "simulate", "detect", "evaluate", "steps", "reflectance",
            "sweep", "train", "orchard", "report", "size", "count-views", "label", "labels")

EXIT_OK, EXIT_PARTIAL, EXIT_USAGE, EXIT_INTERNAL, EXIT_PIPE = 0, 1, 2, 70, 141
#: commands that run numba kernels (every one reads or writes clouds: LAS columns, take, the detector...):
#: the first of them on a fresh install warms every kernel first, and says so (mtls.pipeline.warm)
_KERNEL_COMMANDS = COMMANDS


def _kernels_cached() -> bool:
    from mtls.pipeline.warm import kernels_cached

    return kernels_cached()


def _warm_first() -> None:
    """Compile every kernel before the command (``make setup`` does it once; an install without it, here)."""
    from mtls.pipeline.warm import WARM_SECONDS, can_mark, warm

    if not can_mark():  # a read-only install: it could never record the warm-up, so each command compiles its own
        print("mtls: compiling the numba kernels this command needs (a read-only install keeps no record of a "
              "warm-up; run 'python -m mtls.pipeline.warm' where the package is writable)", file=sys.stderr, flush=True)
        return
    print(f"mtls: compiling the numba kernels, once (about {WARM_SECONDS // 60} minutes on two cores; later runs "
          f"load them from the cache; 'make setup' does it ahead)", file=sys.stderr, flush=True)
    from mtls.cli.status import StageStatus

    with StageStatus("warm-up") as status:  # each step on the status line (a terminal only)
        seconds = warm(progress=status)
    print(f"mtls: kernels compiled in {seconds:.0f} s", file=sys.stderr, flush=True)


log = logging.getLogger("mtls.cli")


@contextmanager
def _user_warnings() -> Iterator[None]:
    """Third-party warnings that mean nothing to a user of the command line, ignored for the command's duration.

    numba's "The TBB threading layer requires TBB version 2021 update 6 or later ... The TBB threading layer is
    disabled": numba found an older TBB than it accepts (or none it can use), and runs its parallel kernels on
    the OpenMP or workqueue layer instead, with the same results (mtls.cluster.grid asks for OpenMP first).
    Nothing a user can act on; a library user (not the command line) still sees it. The command's worker
    processes (``--workers``) get the same filter through ``PYTHONWARNINGS`` (a message prefix), restored after.
    """
    message = "The TBB threading layer requires TBB"
    saved = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = ",".join(filter(None, [saved, f"ignore:{message}"]))
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=message, module=r"numba\.np\.ufunc\.parallel")
            yield
    finally:
        if saved is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = saved


@contextmanager
def _quiet_stdout(quiet: bool) -> Iterator[None]:
    """``-q``: only errors, so the command's report on stdout is dropped (errors go to stderr)."""
    if not quiet:
        yield
        return
    with open(os.devnull, "w", encoding="utf-8") as devnull, redirect_stdout(devnull):
        yield


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread by SIGINT or SIGTERM, so that every ``finally`` and clean-up runs."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextmanager
def _signals() -> Iterator[list[int]]:
    """SIGINT and SIGTERM raise :class:`Interrupted` for the duration (then the previous handlers return).

    Yields the list of the signals received in the block (this call's own, not a module global).
    """
    received: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        received.append(signum)
        raise Interrupted(signum)

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for s in old:
            signal.signal(s, on_signal)
    except ValueError:  # not the main thread (mtls called from a worker thread): leave the signals alone
        old = {}
    try:
        yield received
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextmanager
def _restored_state() -> Iterator[None]:
    """The ``mtls`` logger as it was: :func:`main` can run in a caller's process (``--strict`` is a context
    variable, scoped by :func:`mtls.io.strict.strict_text` already)."""
    logger = logging.getLogger("mtls")
    saved = logger.handlers[:], logger.level, logger.propagate
    try:
        yield
    finally:
        logger.handlers[:], logger.propagate = saved[0], saved[2]
        logger.setLevel(saved[1])  # setLevel, not .level: it also clears the loggers' cached levels


def _interrupted_code(received: list[int]) -> int:
    signum = received[-1] if received else signal.SIGINT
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
    with _signals() as received, _restored_state(), _user_warnings():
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
            for message in getattr(args, "_deprecated", ()):
                log.warning(message)
            from mtls.io.strict import strict_text

            if args.command in _KERNEL_COMMANDS and not _kernels_cached():
                _warm_first()
            # batch workers get --strict with their task (mtls.pipeline.batch.RunContext)
            with strict_text(args.strict), _quiet_stdout(args.quiet > 0):
                code = int(args._run(args) or 0)
            sys.stdout.flush()
            return code
        except KeyboardInterrupt:
            return _interrupted_code(received)
        except BrokenPipeError:
            return _quiet_pipe()
        except INPUT_ERRORS as exc:
            if received:  # a signal arrived inside a library (lazrs wraps the exception in its own)
                return _interrupted_code(received)
            fail(describe_error(exc))
            if verbose > 1:
                traceback.print_exc()
            return EXIT_USAGE
        except Exception as exc:
            if received:
                return _interrupted_code(received)
            fail(f"internal error (please report): {type(exc).__name__}: {exc}")
            if verbose:
                traceback.print_exc()
            else:
                print("mtls: run with -v to see the traceback", file=sys.stderr)
            return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
