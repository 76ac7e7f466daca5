"""The review state: each action's effect, undo, replay, and the review order (by hand-made candidates)."""

import pytest

from mtls.label.state import ActionError, Candidate, LabelState, review_order


def cand(i, x, y=0.0, z=1.0, p=None):
    return Candidate(i, (x, y, z), (x - 0.03, y - 0.03, z - 0.03, x + 0.03, y + 0.03, z + 0.03), 20, probability=p)


def row():
    return [cand(0, 0.2), cand(1, 0.0), cand(2, 0.1), cand(3, 0.1, z=1.1), cand(4, 0.3)]


def test_order_without_a_model_is_along_the_row_then_bottom_to_top():
    # the row runs along x: 0 m (id 1), 0.1 m (ids 2 then 3 above it), 0.2 m (id 0), 0.3 m (id 4)
    assert review_order(row()) == [1, 2, 3, 0, 4]
    # the same row along y, and reversed in sign: the same order up to the direction of travel
    along_y = [Candidate(c.id, (0.0, -c.centroid[0], c.centroid[2]), c.box, 20) for c in row()]
    order = review_order(along_y)
    assert order in ([1, 2, 3, 0, 4], [4, 0, 2, 3, 1])


def test_order_with_a_model_is_the_most_uncertain_first():
    cands = [cand(0, 0.0, p=0.95), cand(1, 1.0, p=0.48), cand(2, 2.0, p=0.10), cand(3, 3.0, p=0.60),
             cand(4, 4.0, p=0.52)]
    # |p - 0.5|: 0.45, 0.02, 0.40, 0.10, 0.02 -> ids 1 and 4 tie (along the row: 1 first), then 3, 2, 0
    assert review_order(cands) == [1, 4, 3, 2, 0]


def box(x, z=1.0, h=0.03):
    return [x - h, -h, z - h, x + h, h, z + h]


def test_every_action_and_undo():
    s = LabelState(row())
    s.apply({"op": "accept", "cand": 1, "box": box(0.0)})
    assert s.status[1] == "accepted" and s.fruit_of(1) == [1] and s.fruit[1].box == tuple(box(0.0))
    s.apply({"op": "reject", "cand": 2})
    s.apply({"op": "split", "cand": 3, "boxes": [box(0.08, 1.1), box(0.12, 1.1)]})
    assert s.status[3] == "split" and s.fruit_of(3) == [2, 3]
    s.apply({"op": "merge", "cand": 0, "with": 4, "box": [0.17, -0.03, 0.97, 0.33, 0.03, 1.03]})
    assert s.status[0] == s.status[4] == "merged" and s.fruit[4].source == "merge"
    s.apply({"op": "nudge", "fruit": 1, "delta_m": [0.01, 0.0, -0.005]})
    assert s.fruit[1].box == pytest.approx((-0.02, -0.03, 0.965, 0.04, 0.03, 1.025))
    s.apply({"op": "resize", "fruit": 2, "box": box(0.08, 1.1, 0.04)})
    s.apply({"op": "add", "box": box(5.0)})
    assert s.fruit[5].source == "add" and s.fruit[5].cand is None
    s.apply({"op": "delete", "fruit": 5})
    assert 5 not in s.fruit and s.reviewed == 5 and s.next_pending() is None
    assert s.revision == 8
    # undo, one at a time, back to the start
    s.apply({"op": "undo"})
    assert s.fruit[5].box == tuple(box(5.0))  # the delete taken back
    s.apply({"op": "undo"})
    assert 5 not in s.fruit and s.next_fruit == 5  # the add taken back: its id is free again
    s.apply({"op": "undo"})
    assert s.fruit[2].box == tuple(box(0.08, 1.1))
    s.apply({"op": "undo"})
    assert s.fruit[1].box == tuple(box(0.0))
    s.apply({"op": "undo"})
    assert s.status[0] == s.status[4] == "pending" and 4 not in s.fruit
    for _ in range(3):
        s.apply({"op": "undo"})
    assert s.status == dict.fromkeys(range(5), "pending") and s.fruit == {} and s.next_fruit == 1
    with pytest.raises(ActionError, match="nothing to undo"):
        s.apply({"op": "undo"})
    assert s.counts["undo"] == 8 and s.revision == 16


def test_merge_into_an_accepted_neighbour_grows_its_fruit():
    s = LabelState(row())
    s.apply({"op": "accept", "cand": 2, "box": box(0.1)})
    s.apply({"op": "merge", "cand": 3, "with": 2, "box": [0.07, -0.03, 0.97, 0.13, 0.03, 1.13]})
    assert s.status[3] == "merged" and s.status[2] == "accepted" and list(s.fruit) == [1]
    assert s.fruit[1].box[5] == pytest.approx(1.13) and s.fruit[1].cand == 2
    s.apply({"op": "undo"})
    assert s.fruit[1].box == tuple(box(0.1)) and s.status[3] == "pending"


@pytest.mark.parametrize("action, message", [
    ({"op": "fly"}, "op: expected one of"),
    ({"op": "accept", "cand": 9, "box": box(0.0)}, "no candidate 9"),
    ({"op": "accept", "cand": 1}, "accept: missing box"),
    ({"op": "accept", "cand": 1, "box": [0, 0, 0, 1, 1]}, "expected \\[xmin"),
    ({"op": "accept", "cand": 1, "box": [0, 0, 0, -1, 1, 1]}, "each max must exceed its min"),
    ({"op": "accept", "cand": 1, "box": [0, 0, 0, 1, 0.1, 0.1]}, "above the 0.5 m"),
    ({"op": "accept", "cand": 1, "box": [0, 0, 0, "x", 1, 1]}, "expected 6 numbers"),
    ({"op": "split", "cand": 1, "boxes": [box(0.0)]}, "expected 2-4 boxes"),
    ({"op": "merge", "cand": 1, "with": 1, "box": box(0.0)}, "cannot merge with itself"),
    ({"op": "nudge", "fruit": 1, "delta_m": [0, 0, 0]}, "no fruit 1"),
    ({"op": "accept", "cand": True, "box": box(0.0)}, "no candidate True"),
])
def test_an_action_that_does_not_fit_changes_nothing(action, message):
    s = LabelState(row())
    before = (dict(s.status), dict(s.fruit), s.revision)
    with pytest.raises(ActionError, match=message):
        s.apply(action)
    assert (dict(s.status), dict(s.fruit), s.revision) == before


def test_a_reviewed_candidate_is_refused_until_undone():
    s = LabelState(row())
    s.apply({"op": "reject", "cand": 0})
    with pytest.raises(ActionError, match="candidate 0 is already rejected"):
        s.apply({"op": "accept", "cand": 0, "box": box(0.2)})
    s.apply({"op": "undo"})
    s.apply({"op": "accept", "cand": 0, "box": box(0.2)})
    assert s.status[0] == "accepted"
    with pytest.raises(ActionError, match="delta_m must be 3 numbers of at most 0.2 m"):
        s.apply({"op": "nudge", "fruit": 1, "delta_m": [0.5, 0, 0]})


def test_replay_gives_the_same_state_fruit_ids_included():
    actions = [{"op": "accept", "cand": 1, "box": box(0.0)}, {"op": "add", "box": box(9.0)},
               {"op": "split", "cand": 3, "boxes": [box(0.08, 1.1), box(0.12, 1.1), box(0.1, 1.15)]},
               {"op": "undo"}, {"op": "reject", "cand": 3}, {"op": "delete", "fruit": 2}]
    live = LabelState(row())
    for a in actions:
        live.apply(a)
    again = LabelState.replay(row(), actions)
    assert again.status == live.status and again.fruit == live.fruit and again.next_fruit == live.next_fruit
    assert sorted(again.fruit) == [1] and again.status[3] == "rejected"
