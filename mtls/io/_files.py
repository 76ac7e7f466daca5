"""File helpers shared by the readers and writers: atomic output, input checks."""

from __future__ import annotations

import contextlib
import contextvars
import glob
import logging
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from mtls.errors import DataFormatError, decode_text

__all__ = ["atomic_path", "check_readable", "decode_text", "ensure_finite_xyz", "keep_rows", "strict_text",
           "strict_text_enabled", "report_if_cut"]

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


#: whether a text file that ends in the middle of a line is an error (see :func:`strict_text`); a context
#: variable, so it is scoped to the ``with`` block and its thread, and crosses to batch workers only in their
#: job's context (:class:`mtls.pipeline.batch.RunContext`)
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
    end = b"\n" if isinstance(data, bytes) else "\n"
    if not data or data.endswith(end) or not data.strip():
        return
    lines = data.count(end) + 1
    msg = (f"the file ends in the middle of line {lines} (no line end): that line may be cut; the last complete "
           f"line is {lines - 1}")
    if _STRICT.get():
        raise DataFormatError(msg + " (--strict)", path=path, line=lines)
    log.warning("%s: %s", path, msg)


def check_readable(path: str | os.PathLike[str]) -> Path:
    """Return ``path`` as a Path after checking that it is a non-empty regular file.

    Raises
    ------
    FileNotFoundError
        If nothing exists at ``path``.
    DataFormatError
        If ``path`` is a folder or an empty file.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file")
    if p.is_dir():
        raise DataFormatError("is a folder, expected a file", path=p)
    if p.stat().st_size == 0:
        raise DataFormatError("file is empty", path=p, offset=0)
    return p


def ensure_finite_xyz(xyz, path: str | os.PathLike[str], *, nonfinite: str = "error", base_line: int | None = None):
    """Check that coordinates are finite; return a keep-mask (None when all are finite).

    Parameters
    ----------
    xyz
        Coordinates, shape (N, 3).
    path
        File they came from, for the error message.
    nonfinite
        ``"error"`` (default) raises; ``"drop"`` returns a mask of the finite points
        (organised PCD files from depth cameras mark invalid pixels with NaN).
    base_line
        For text formats: the file line of point 0, so the error names the line.
    """
    import numpy as np

    if nonfinite not in ("error", "drop"):
        raise ValueError(f"nonfinite must be 'error' or 'drop'; got {nonfinite!r}")
    if np.isfinite(xyz).all():
        return None
    finite = np.isfinite(xyz).all(axis=1)
    if nonfinite == "drop":
        return finite
    first = int(np.flatnonzero(~finite)[0])
    line = None if base_line is None else base_line + first
    raise DataFormatError(
        f"{int((~finite).sum())} point(s) with non-finite coordinates, the first is point {first} "
        f"({xyz[first].tolist()}); expected finite x, y, z (pass nonfinite='drop' to skip them)",
        path=path,
        line=line,
    )


def keep_rows(xyz, columns: dict, keep) -> tuple:
    """Apply a keep-mask from :func:`ensure_finite_xyz` (None keeps everything)."""
    if keep is None:
        return xyz, columns
    return xyz[keep], {k: v[keep] for k, v in columns.items()}
