"""Atomic output: every file mtls writes appears whole under its name or not at all.

:func:`atomic_path` yields a temporary name in the output's folder and renames it when the block
succeeds. Any layer that writes files (io, sim, calibrate, report, pipeline, cli) imports it from here.
"""

from __future__ import annotations

import contextlib
import glob
import logging
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path"]

log = logging.getLogger(__name__)


def _remove_stale_parts(final: Path) -> None:
    """Remove temporary files of ``final`` left by a writer that was killed (SIGKILL, power loss).

    A temporary name holds its writer's PID (``.NAME.PID.XXXX.part``); one whose process no longer
    runs on this machine is stale. Another live writer's file is left alone.
    """
    for part in final.parent.glob(f".{glob.escape(final.name)}.*.part"):
        pid_text = part.name[len(final.name) + 2:].split(".", 1)[0]
        if not pid_text.isdigit() or int(pid_text) == os.getpid():
            continue
        try:
            os.kill(int(pid_text), 0)
        except ProcessLookupError:
            with contextlib.suppress(FileNotFoundError):
                part.unlink()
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
