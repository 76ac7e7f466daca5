"""The labelling server refuses what it must (no token, another origin or host, a path out of the labels folder,
a body that is not the expected JSON), serves the rest, and keeps two tabs from corrupting the journal."""

import http.client
import json
import signal

import pytest

from mtls.io.boxes import read_boxes_csv
from mtls.label.journal import read_journal
from tests.conftest import run_mtls


@pytest.fixture(scope="module")
def shared(scene, tmp_path_factory):
    """One server for the tests of what it refuses (each checks that the journal did not change)."""
    from tests.label.conftest import start_server

    cloud, det, _ = scene
    s = start_server(cloud, det, tmp_path_factory.mktemp("labels") / "labels")
    try:
        yield s
    finally:
        s.stop(signal.SIGKILL)


@pytest.fixture
def server(scene, server_factory, tmp_path):
    """A server of the test's own, labelling into tmp_path / "labels"."""
    cloud, det, _ = scene
    return server_factory(cloud, det, tmp_path / "labels")


def revision(server):
    return read_journal(server_journal(server)).revision


def raw_get(server, path, headers=None):
    """A GET sent as written (no client-side normalisation of the path)."""
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    try:
        conn.request("GET", path, headers={"X-Mtls-Token": server.token, **(headers or {})})
        r = conn.getresponse()
        return r.status, r.read()
    finally:
        conn.close()


def test_the_page_and_the_api_need_the_token(shared):
    server = shared
    status, _ = server.request("/", token=False)
    assert status == 403
    status, body = server.request("/api/state", token=False)
    assert status == 403 and "token" in body["error"]
    status, _ = server.request("/api/state", headers={"X-Mtls-Token": server.token[:-1] + "x"})
    assert status == 403
    status, body = server.request(f"/?token={server.token}", token=False)
    assert status == 200 and b"<canvas id=\"view\"" in body["raw"]
    assert b"<script src=" not in body["raw"] and b"http://" not in body["raw"] and b"https://" not in body["raw"]
    status, state = server.request("/api/state")
    assert status == 200 and state["total"] >= 1 and state["revision"] == revision(server)


def test_another_origin_or_host_is_refused(shared):
    server = shared
    before = revision(server)
    for headers in ({"Origin": "http://evil.example"}, {"Origin": f"http://127.0.0.1:{server.port + 1}"},
                    {"Host": f"evil.example:{server.port}"}, {"Host": "127.0.0.1"}):
        status, body = server.request("/api/state", headers=headers)
        assert status == 403, (headers, body)
        status, _ = server.request("/api/action", body=json.dumps({"op": "undo", "rev": 0}).encode(), headers=headers)
        assert status == 403, headers
    status, body = server.request("/api/action", body=json.dumps({"op": "undo", "rev": 0}).encode(),
                                  headers={"Origin": "http://evil.example"})
    assert status == 403 and "evil.example" in body["error"]
    assert revision(server) == before  # nothing got through
    status, _ = server.request("/api/state", headers={"Origin": f"http://127.0.0.1:{server.port}"})
    assert status == 200  # the page's own origin
    status, _ = server.request("/api/state", headers={"Origin": f"http://localhost:{server.port}",
                                                      "Host": f"localhost:{server.port}"})
    assert status == 200


def server_journal(server):
    argv = server.proc.args
    return argv[argv.index("-o") + 1] + "/journal.jsonl"


def test_paths_outside_the_labels_folder_are_refused(server, tmp_path):
    status, _ = server.act(op="reject", cand=first_candidate(server), rev=0)
    assert status == 200  # the labels set is written
    status, body = raw_get(server, "/files/boxes.csv")
    assert status == 200 and body.startswith(b"id,xmin,ymin,zmin,xmax,ymax,zmax")
    (tmp_path / "secret.txt").write_text("outside the labels folder")
    (tmp_path / "labels" / "out.txt").symlink_to(tmp_path / "secret.txt")
    for path in ("/files/../secret.txt", "/files/%2e%2e/secret.txt", "/files//etc/passwd",
                 "/files/..%2f..%2fetc/passwd", "/files/out.txt", "/files/ground_truth/../../secret.txt",
                 "/files/nothing.csv", "/files/"):
        status, body = raw_get(server, path)
        assert status == 404, (path, body[:200])


def first_candidate(server):
    return server.request("/api/state")[1]["next"]


@pytest.mark.parametrize("body, content_type, status, message", [
    (b"{not json", "application/json", 400, "not JSON"),
    (b"\xff\xfe", "application/json", 400, "not JSON"),
    (b'{"op": "undo", "rev": 0}', "text/plain", 400, "Content-Type"),
    (b"[1, 2]", "application/json", 422, "expected a JSON object"),
    (b'{"op": "explode", "rev": 0}', "application/json", 422, "op: expected one of"),
    (b'{"op": "reject", "cand": 0}', "application/json", 422, "rev: expected the revision"),
    (b'{"op": "reject", "cand": "0", "rev": 0}', "application/json", 422, "cand: expected an integer"),
    (b'{"op": "reject", "cand": 0, "rev": 0, "sudo": true}', "application/json", 422, "unknown field(s) sudo"),
    (b'{"op": "split", "cand": 0, "k": 9, "rev": 0}', "application/json", 422, "k: expected 2-4"),
    (b'{"op": "add", "at": [1, "x", 2], "rev": 0}', "application/json", 422, "at: expected"),
    (b'{"op": "resize", "fruit": 1, "box": [0, 0, 0, 1, 1, 1], "rev": 0}', "application/json", 422, "no fruit 1"),
    (b'{"op": "reject", "cand": 99999, "rev": 0}', "application/json", 422, "no candidate 99999"),
])
def test_malformed_bodies_are_refused(shared, body, content_type, status, message):
    server = shared
    before = revision(server)
    got, answer = server.request("/api/action", body=body, headers={"Content-Type": content_type})
    assert got == status and message in answer["error"], answer
    assert revision(server) == before


def test_two_tabs_one_wins_the_other_is_told(server):
    state = server.request("/api/state")[1]
    a, b = state["order"][:2]
    status, s1 = server.act(op="reject", cand=a, rev=state["revision"])  # tab 1
    assert status == 200 and s1["revision"] == 1
    status, answer = server.act(op="reject", cand=b, rev=state["revision"])  # tab 2, still at revision 0
    assert status == 409 and "another tab" in answer["error"] and answer["state"]["revision"] == 1
    assert answer["state"]["status"][str(b)] == "pending"
    status, _ = server.act(op="reject", cand=b, rev=answer["state"]["revision"])  # tab 2 reloaded: it goes on
    assert status == 200
    assert [x["cand"] for x in read_journal(server_journal(server)).actions] == [a, b]


def test_a_second_server_on_the_same_folder_is_refused(scene, server, tmp_path):
    cloud, det, _ = scene
    r = run_mtls("label", cloud, "--detections", det, "-o", tmp_path / "labels", "--no-browser")
    assert r.returncode == 2 and "another mtls label is using this labels folder" in r.stderr


def test_actions_through_the_api_and_export_without_the_server(scene, server, tmp_path):
    """Accept, split, add and undo through the API; stopped (SIGTERM: 143) and exported by --export: the boxes
    CSV holds the fruit the state holds; the same inputs resume the same state; other inputs are refused."""
    cloud, det, _ = scene
    state = server.request("/api/state")[1]
    order = state["order"]
    rev = 0
    status, s = server.act(op="accept", cand=order[0], rev=rev)
    assert status == 200
    rev += 1
    info = server.request(f"/api/candidate?id={order[1]}")[1]
    status, s = server.act(op="split", cand=order[1], k=2, rev=rev)
    assert status == 200 and len([f for f in s["fruit"] if f["cand"] == order[1]]) == 2
    rev += 1
    status, crop = server.request(f"/api/crop?cand={order[1]}")
    assert status == 200 and crop["n"] > 0 and crop["cand"] == order[1]
    status, s = server.act(op="add", at=info["centroid"][:2], rev=rev)  # a click in the top view
    assert status == 200 and s["fruit"][-1]["source"] == "add"
    rev += 1
    status, s = server.act(op="undo", rev=rev)
    assert status == 200 and len(s["fruit"]) == 3
    fruit = s["fruit"]
    assert server.stop(signal.SIGTERM) == 143
    boxes = read_boxes_csv(tmp_path / "labels" / "boxes.csv")
    assert sorted(boxes.ids.tolist()) == [f["id"] for f in fruit]
    (tmp_path / "labels" / "boxes.csv").unlink()
    r = run_mtls("label", cloud, "--detections", det, "-o", tmp_path / "labels", "--export")
    assert r.returncode == 0 and "3 fruit, 2 of" in r.stdout and "revision 4" in r.stdout, r.stdout + r.stderr
    again = read_boxes_csv(tmp_path / "labels" / "boxes.csv")
    assert again.equals(boxes)
    reviewed = (tmp_path / "labels" / "reviewed.csv").read_text().splitlines()
    statuses = {int(line.split(",")[0]): line.split(",")[5] for line in reviewed[1:]}
    assert statuses[order[0]] == "accepted" and statuses[order[1]] == "split"
    r = run_mtls("detect", cloud, "-o", tmp_path / "det2", "--split", "none")  # other detections of the same cloud
    assert r.returncode == 0, r.stderr
    other = run_mtls("label", cloud, "--detections", tmp_path / "det2", "-o", tmp_path / "labels", "--export")
    assert other.returncode == 2 and "labels other inputs (detections differ" in other.stderr, other.stderr
