"""The journal of mtls label: one fsynced JSON line per action; a kill loses at most the line being written."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from mtls.errors import DataFormatError, InputError
from mtls.label.journal import Journal, StaleRevision, read_journal
from mtls.label.state import Candidate, LabelState


def candidates(n=6):
    return [Candidate(i, (float(i), 0.0, 1.0), (i - 0.03, -0.03, 0.97, i + 0.03, 0.03, 1.03), 20) for i in range(n)]


def test_append_read_and_revisions(tmp_path):
    path = tmp_path / "journal.jsonl"
    with Journal.create(path, {"stem": "row"}) as j:
        assert j.revision == 0
        j.append({"op": "reject", "cand": 1}, seen=0)
        j.append({"op": "undo"}, seen=1)
        with pytest.raises(StaleRevision, match="revision 1, now 2"):
            j.append({"op": "reject", "cand": 2}, seen=1)  # another tab saw revision 1: refused, nothing written
    lines = path.read_text().splitlines()
    assert len(lines) == 3  # header + two actions: the refused one is not there
    assert json.loads(lines[0])["journal"] == "mtls-label" and json.loads(lines[0])["stem"] == "row"
    read = read_journal(path)
    assert [a["rev"] for a in read.actions] == [1, 2] and read.actions[0] == {"op": "reject", "cand": 1, "rev": 1}
    assert read.torn_bytes == 0 and read.good_bytes == path.stat().st_size


def test_a_torn_last_line_is_ignored_and_cut_before_the_next_append(tmp_path):
    path = tmp_path / "journal.jsonl"
    with Journal.create(path, {}) as j:
        j.append({"op": "reject", "cand": 0}, seen=0)
    whole = path.read_bytes()
    line = json.dumps({"op": "reject", "cand": 3, "rev": 2}).encode()
    path.write_bytes(whole + line[: len(line) // 2])  # what a kill in the middle of write() leaves
    read = read_journal(path)
    assert read.revision == 1 and read.torn_bytes == len(line) // 2
    with Journal.open(path) as j:
        assert path.read_bytes() == whole  # the torn tail is gone before anything is appended
        j.append({"op": "reject", "cand": 3}, seen=1)
    assert [a["cand"] for a in read_journal(path).actions] == [0, 3]


def test_a_damaged_line_before_the_last_names_its_line(tmp_path):
    path = tmp_path / "journal.jsonl"
    with Journal.create(path, {}) as j:
        for k in range(3):
            j.append({"op": "reject", "cand": k}, seen=k)
    lines = path.read_bytes().split(b"\n")
    lines[2] = b'{"op": "rej'
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(DataFormatError, match="line 3: not a JSON object"):
        read_journal(path)
    path.write_text('{"something": "else"}\n')
    with pytest.raises(DataFormatError, match="line 1: not an mtls label journal"):
        read_journal(path)
    path.write_text('{"journal": "mtls-label", "version": 1}\n{"op": "undo", "rev": 2}\n')
    with pytest.raises(DataFormatError, match="line 2: revision 2, expected 1"):
        read_journal(path)


def test_one_process_at_a_time(tmp_path):
    path = tmp_path / "journal.jsonl"
    with Journal.create(path, {}):
        with pytest.raises(InputError, match="another mtls label is using this labels folder"):
            Journal.open(path)
    Journal.open(path).close()  # released with the first


WRITER = r"""
import sys
from mtls.label.journal import Journal
j = Journal.open(sys.argv[1])
print("ready", flush=True)
k = j.revision
while True:  # reject candidate (k // 2) % 6, then undo it: every prefix of the journal replays
    action = {"op": "reject", "cand": (k // 2) % 6} if k % 2 == 0 else {"op": "undo"}
    j.append(dict(action, pad="x" * 20000), seen=k)
    k += 1
"""


def test_kill_mid_write_loses_at_most_the_last_action_and_resumes_to_the_same_state(tmp_path):
    """A process appending large lines as fast as it can is SIGKILLed: the journal reads, a torn tail (if the kill
    fell inside a write) is ignored, and resuming gives the state of the lines that were whole."""
    path = tmp_path / "journal.jsonl"
    Journal.create(path, {}).close()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, env=env)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    read = read_journal(path)
    n = read.revision
    assert n > 0
    assert read.good_bytes + read.torn_bytes == path.stat().st_size
    whole = path.read_bytes()[: read.good_bytes]
    assert whole.endswith(b"\n") and whole.count(b"\n") == n + 1
    assert [a["op"] for a in read.actions] == ["reject", "undo"] * (n // 2) + ["reject"] * (n % 2)
    with Journal.open(path) as j:  # resumed: the torn tail cut, the same actions
        assert j.revision == n
        resumed = LabelState.replay(candidates(), j.actions)
        j.append({"op": "undo"} if n % 2 else {"op": "reject", "cand": 5}, seen=n)  # and it goes on from there
    # by hand: after an odd count the last reject stands (candidate ((n - 1) // 2) % 6), after an even one none
    expected = dict.fromkeys(range(6), "pending")
    if n % 2:
        expected[((n - 1) // 2) % 6] = "rejected"
    assert resumed.status == expected
    assert read_journal(path).revision == n + 1


def test_replay_names_the_revision_of_an_action_that_does_not_apply(tmp_path):
    path = tmp_path / "journal.jsonl"
    with Journal.create(path, {}) as j:
        for k in range(7):
            j.append({"op": "reject", "cand": k % 6}, seen=k)
    from mtls.label.state import ActionError

    with pytest.raises(ActionError, match="journal revision 7: candidate 0 is already rejected"):
        LabelState.replay(candidates(), read_journal(path).actions)
