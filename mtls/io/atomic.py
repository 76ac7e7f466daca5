"""Atomic output: every file mtls writes appears whole under its name or not at all, and every set of files
one command writes for one input appears whole or not at all.

:func:`atomic_path` yields a temporary name in the output's folder and renames it when the block
succeeds. :func:`output_set` does the same for a set of outputs (``mtls detect``'s four files of an
input, a twin's folder): they are written into a hidden staging folder and renamed together at the
end, the set's *marker* (its record, ``<stem>.run.json``, ``twin.json``) last; the marker exists only
beside a whole set, so a resume check that requires it never takes a half set for done
(:func:`is_whole_set`). Any layer that writes files (io, sim, calibrate, report, pipeline, cli)
imports them from here.
"""

from __future__ import annotations

import contextlib
import glob
import logging
import os
import shutil
import signal
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "output_set", "OutputSet", "is_whole_set"]

log = logging.getLogger(__name__)


def _remove_stale_parts(final: Path) -> None:
    """Remove temporary files of ``final`` left by a writer that was killed (SIGKILL, power loss).

    A temporary name holds its writer's PID (``.NAME.PID.XXXX.part``, a file or, for
    :func:`output_set`, a staging folder); one whose process no longer runs on this machine is
    stale. Another live writer's file is left alone.
    """
    for part in final.parent.glob(f".{glob.escape(final.name)}.*.part"):
        pid_text = part.name[len(final.name) + 2:].split(".", 1)[0]
        if not pid_text.isdigit() or int(pid_text) == os.getpid():
            continue
        try:
            os.kill(int(pid_text), 0)
        except ProcessLookupError:
            _remove(part)
            log.info("removed %s, left by a writer that was killed", part)
        except PermissionError:  # a live process of another user
            continue


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` when the block succeeds.

    The temporary file lives in the same folder (so the rename is atomic on one
    file system) and is removed if the block raises, SIGINT and SIGTERM included
    (the command line turns them into exceptions): a reader never sees a
    half-written output, and an existing file at ``path`` survives a failure.
    A temporary file left by a killed writer (SIGKILL) is removed by the next
    write of the same output.
    """
    final = Path(path)
    folder = final.parent if str(final.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    _remove_stale_parts(folder / final.name)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.{os.getpid()}.", suffix=".part", dir=folder)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; outputs get the usual permissions
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _remove(path: Path) -> None:
    """Remove a file, a link or a folder with its contents; nothing there is fine."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM that arrive in the block (a few renames) are handled when it ends, as they would have been.

    Their handlers are swapped for one that notes the signal, then restored, and each noted signal is raised
    again. (Blocking the signals would not do: a signal sent to the process goes to any thread that does not
    block it, and Python then runs its handler in the main thread all the same.) Outside the main thread no
    handler runs in this thread, so there is nothing to hold.
    """
    held: list[int] = []
    old: dict[signal.Signals, Any] = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, lambda signum, frame: held.append(signum))
    except ValueError:  # not the main thread
        pass
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        for signum in dict.fromkeys(held):
            signal.raise_signal(signum)


def is_whole_set(folder: str | os.PathLike[str], marker: str, members: Iterable[str] = ()) -> bool:
    """Whether ``folder`` holds a whole set: its ``marker`` and every one of ``members`` (names in ``folder``).

    The marker is renamed into place last and removed first by :func:`output_set`: where it exists, the set
    beside it is whole; a set without it (left by SIGKILL or an older mtls) is half and must be redone.
    """
    d = Path(folder)
    return (d / marker).is_file() and all((d / m).exists() for m in members)


@dataclass
class OutputSet:
    """The set being written by :func:`output_set`: write every output into :attr:`stage` under its own name."""

    folder: Path  #: where the set goes
    marker: str  #: the name of the set's record, renamed into place last
    stage: Path  #: the hidden staging folder, inside ``folder``: write ``stage / NAME`` for ``folder / NAME``
    members: tuple[str, ...] = ()  #: names an earlier set may hold: removed when this set lacks them

    def path(self, name: str) -> Path:
        """Where to write the output ``folder / name`` (a name, or a path relative to ``folder``)."""
        return self.stage / name

    def final(self, path: str | os.PathLike[str]) -> Path:
        """The name a staged path will have once the set is committed."""
        return self.folder / Path(path).relative_to(self.stage)

    def _commit(self) -> None:
        marker = self.stage / self.marker
        if not marker.is_file():
            raise RuntimeError(f"the output set of {self.folder / self.marker} wrote no {self.marker}")
        staged = sorted(p.name for p in self.stage.iterdir() if p.name != self.marker and not p.name.startswith("."))
        with _signals_held():
            _remove(self.folder / self.marker)  # from now on the folder holds no whole set until the last rename
            for name in staged:
                dst = self.folder / name
                if dst.is_dir() and not dst.is_symlink():  # a folder of the old set: into the stage, removed with it
                    os.replace(dst, self.stage / f".old.{name}")
                elif dst.exists() and self.stage.joinpath(name).is_dir():
                    dst.unlink()
                os.replace(self.stage / name, dst)
            for name in self.members:
                if name not in staged and name != self.marker:
                    _remove(self.folder / name)
            os.replace(marker, self.folder / self.marker)
            _remove(self.stage)


@contextlib.contextmanager
def output_set(folder: str | os.PathLike[str], marker: str, *, members: Iterable[str] = ()) -> Iterator[OutputSet]:
    """Write a set of outputs into ``folder`` whole or not at all; its record ``marker`` comes last.

    Yields an :class:`OutputSet`: the block writes ``set.path(NAME)`` for every output ``folder / NAME``
    (files or folders, under their own names, so a writer still picks its format from the extension),
    the marker among them. When the block succeeds, the set is committed: the old marker is removed,
    every staged output replaces its namesake, a name of ``members`` this set lacks is removed (what
    was left of an earlier, larger set), and the marker is renamed last. SIGINT and SIGTERM wait for
    these renames to end. When the block raises (SIGINT and SIGTERM included: the command line turns
    them into exceptions), the staging folder is removed and ``folder`` is as it was: the previous
    set, whole, or nothing. A staging folder left by a killed writer is removed by the next write of
    the same set.
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    _remove_stale_parts(out / marker)
    stage = Path(tempfile.mkdtemp(prefix=f".{marker}.{os.getpid()}.", suffix=".part", dir=out))
    s = OutputSet(out, marker, stage, tuple(members))
    try:
        yield s
        s._commit()
    except BaseException:
        with _signals_held():
            _remove(stage)
        raise
