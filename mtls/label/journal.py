"""The labelling journal: an append-only file of JSON lines, one per action, each fsynced before it counts.

``LABELS_DIR/journal.jsonl`` starts with a header line (``{"journal": "mtls-label", "version": 1, ...}``: the
cloud and detections it labels, with their SHA-256) and then holds one line per action, each carrying its
revision ``rev`` (1, 2, 3, ... in file order). An action is appended, flushed and fsynced before the server
answers, so a server killed at any moment loses at most the action it was writing: a last line cut by the kill
(no final newline, or not JSON) is ignored when the journal is read, and cut off before the next append.
A damaged line before the last is an error naming the file and the line: that is not what a kill leaves.

The revision is the guard of two writers: :meth:`Journal.append` takes the revision the caller saw and refuses
(:class:`StaleRevision`) when another action was appended since, so two browser tabs on one labels folder
cannot interleave their edits; one wins and the other is told to reload. Two processes cannot hold the same
journal: :meth:`Journal.open` takes an exclusive lock on it (``fcntl.flock``) for as long as it is open.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mtls.errors import DataFormatError, InputError

__all__ = ["Journal", "JournalRead", "StaleRevision", "read_journal", "JOURNAL_NAME", "JOURNAL_VERSION"]

JOURNAL_NAME = "journal.jsonl"
JOURNAL_VERSION = 1


class StaleRevision(InputError):
    """An action made against an older revision than the journal's (another tab wrote first)."""

    def __init__(self, seen: int, current: int) -> None:
        super().__init__(f"the labels changed since this page loaded (revision {seen}, now {current}): "
                         "another tab or window is labelling this folder; reload to go on")
        self.seen = seen
        self.current = current


@dataclass(frozen=True)
class JournalRead:
    """What a journal holds: its header, its actions in order, and where its last whole line ends."""

    header: dict[str, Any]
    actions: list[dict[str, Any]] = field(default_factory=list)
    good_bytes: int = 0  #: bytes up to the end of the last whole line (a torn tail after it is ignored)
    torn_bytes: int = 0  #: bytes of a torn last line (0: the file ends with a whole line)

    @property
    def revision(self) -> int:
        """The revision of the last action (0 before any)."""
        return len(self.actions)


def _parse_line(raw: bytes, path: Path, line_no: int) -> dict[str, Any] | None:
    try:
        value = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return value if isinstance(value, dict) else None


def read_journal(path: str | os.PathLike[str]) -> JournalRead:
    """Read a journal; a torn last line is left out (see the module notes).

    Raises
    ------
    DataFormatError
        Naming the line: a header that is not this journal's, a damaged line before the last, or an action
        whose ``rev`` is not the next revision.
    """
    p = Path(path)
    data = p.read_bytes()
    lines = data.split(b"\n")
    whole, tail = lines[:-1], lines[-1]  # the part after the last newline is a torn line (or empty)
    header: dict[str, Any] | None = None
    actions: list[dict[str, Any]] = []
    good = 0
    torn = len(tail)
    for k, raw in enumerate(whole, start=1):
        value = _parse_line(raw, p, k)
        if value is None:
            if k == len(whole) and not tail:  # the last line, cut inside a multi-byte write: a torn line too
                torn = len(raw) + 1
                break
            raise DataFormatError("not a JSON object: the journal is damaged before its last line", path=p, line=k)
        if k == 1:
            if value.get("journal") != "mtls-label":
                raise DataFormatError("not an mtls label journal (its first line has no \"journal\": "
                                      "\"mtls-label\")", path=p, line=1)
            if value.get("version") != JOURNAL_VERSION:
                raise DataFormatError(f"journal version {value.get('version')!r}; this mtls reads version "
                                      f"{JOURNAL_VERSION}", path=p, line=1)
            header = value
        else:
            if value.get("rev") != len(actions) + 1:
                raise DataFormatError(f"revision {value.get('rev')!r}, expected {len(actions) + 1}", path=p, line=k)
            actions.append(value)
        good += len(raw) + 1
    if header is None:
        raise DataFormatError("no header line (an empty or cut journal)", path=p, line=1)
    return JournalRead(header, actions, good, torn)


class Journal:
    """An open journal, locked for this process, appending one fsynced line per action.

    Use :meth:`open` (an existing journal, resumed) or :meth:`create` (a new one with its header).
    """

    def __init__(self, path: Path, fh: IO[bytes], read: JournalRead) -> None:
        self.path = path
        self._fh = fh
        self.header = read.header
        self.actions = list(read.actions)

    @property
    def revision(self) -> int:
        """The revision of the last action (0 before any)."""
        return len(self.actions)

    @classmethod
    def create(cls, path: str | os.PathLike[str], header: Mapping[str, Any]) -> Journal:
        """A new journal at ``path`` (which must not exist) with ``header`` (``journal`` and ``version`` added)."""
        p = Path(path)
        head = {"journal": "mtls-label", "version": JOURNAL_VERSION, **header}
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        with os.fdopen(fd, "wb") as fh:
            fh.write(json.dumps(head, sort_keys=True).encode() + b"\n")
            fh.flush()
            os.fsync(fh.fileno())
        _fsync_dir(p.parent)
        return cls.open(p)

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> Journal:
        """Open an existing journal for appending: locked, its torn last line (if any) cut off.

        Raises
        ------
        InputError
            When another process holds the journal (another ``mtls label`` on the same folder).
        """
        p = Path(path)
        fh = open(p, "r+b")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            raise InputError(f"{p}: another mtls label is using this labels folder (its journal is locked)") from None
        try:
            read = read_journal(p)
            if read.torn_bytes:
                fh.truncate(read.good_bytes)
                os.fsync(fh.fileno())
            fh.seek(read.good_bytes)
        except BaseException:
            fh.close()
            raise
        return cls(p, fh, read)

    def append(self, action: Mapping[str, Any], *, seen: int) -> dict[str, Any]:
        """Append ``action`` as revision ``seen + 1``, fsynced; returns the line as written.

        Raises
        ------
        StaleRevision
            When ``seen`` is not the journal's revision (another action came first).
        """
        if seen != self.revision:
            raise StaleRevision(seen, self.revision)
        line = dict(action, rev=self.revision + 1)
        self._fh.write(json.dumps(line, sort_keys=True).encode() + b"\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.actions.append(line)
        return line

    def close(self) -> None:
        """Release the lock and close the file."""
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _fsync_dir(folder: Path) -> None:
    """Make a new file's name durable (its folder's entry)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - a platform without directory handles
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
