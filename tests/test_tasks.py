"""Tasks: history lookups, protocol mix, transition classes, EQA answers from the past only."""

from __future__ import annotations

from collections import Counter

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from evoworld_build import memory, queries, schemas, seeding, tasks


def _obs(rows):
    full = []
    for i, r in enumerate(rows):
        full.append({"household_id": "h", "source": "patrol", "confidence": 0.9, "coverage": 0.9,
                     "new_coverage": 0.9, "evidence_id": f"ev{i:04d}", **r})
    return schemas.table_from_rows("observation", full)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["mug", "book"]), st.floats(0, 100),
                          st.sampled_from(["seen", "notseen"])), min_size=1, max_size=40),
       st.floats(0, 100), st.integers(1, 8))
def test_history_index_equals_the_reference_scan(rows, t, k):
    obs = _obs([{"object_id": o, "t": ti, "state_id": "s", "outcome": out} for o, ti, out in rows])
    idx = memory.HistoryIndex(obs)
    for obj in ("mug", "book"):
        ref = memory.target_history(obs, obj, t, k=k)["evidence_id"].to_pylist()
        assert idx.evidence[idx.history(obj, t, k)].tolist() == ref


def test_protocol_mix_follows_the_paper_and_n5_only_in_heldout_homes():
    params = queries.TaskParams.from_manifest()
    qs = [queries.Query(i, "o", "mug", 0.0, "natural") for i in range(20000)]
    release = Counter(tasks.assign_protocols(qs, False, params, seeding.rng(1, "p")))
    heldout = Counter(tasks.assign_protocols(qs, True, params, seeding.rng(1, "p")))
    assert "N5" not in release and set(heldout) == {"N5", "EQA"}
    mix = dict(params.protocol_mix)
    rest = 1.0 - mix["N5"]
    for name in ("N1", "N2", "N3", "N4", "EQA"):
        assert abs(release[name] / 20000 - mix[name] / rest) < 0.015


class _Info:
    def __init__(self, rooms):
        self.rooms = rooms

    def room(self, state):
        return self.rooms.get(state, "unknown")


def test_transition_class_from_last_positive():
    obs = _obs([{"object_id": "mug", "t": 10.0, "state_id": "shelf", "outcome": "seen"},
                {"object_id": "mug", "t": 20.0, "state_id": "shelf", "outcome": "notseen"}])
    hist = memory.HistoryIndex(obs)
    info = _Info({"shelf": "kitchen", "table": "kitchen", "bed": "bedroom"})
    assert tasks.transition_class(hist, "mug", 30.0, "shelf", info, np.array([])) == "unchanged"
    assert tasks.transition_class(hist, "mug", 30.0, "shelf", info, np.array([15.0, 25.0])) == "returned"
    assert tasks.transition_class(hist, "mug", 30.0, "table", info, np.array([15.0])) == "within_region"
    assert tasks.transition_class(hist, "mug", 30.0, "bed", info, np.array([15.0])) == "cross_region"


def test_eqa_answers_use_only_the_past():
    obs = _obs([{"object_id": "mug", "t": 100.0, "state_id": "shelf", "outcome": "seen"},
                {"object_id": "book", "t": 200.0, "state_id": "bed", "outcome": "seen"},
                {"object_id": "mug", "t": 900.0, "state_id": "bed", "outcome": "seen"}])  # after the query
    hist = memory.HistoryIndex(obs)
    info = _Info({"shelf": "kitchen", "bed": "bedroom"})
    q = queries.Query(0, "mug", "mug", 500.0, "natural")
    other = ("book", "book")
    assert tasks.eqa_answer("location", hist, q, other, "kitchen", info) == "kitchen"
    assert tasks.eqa_answer("existence", hist, q, other, "bedroom", info) == "no"
    assert tasks.eqa_answer("temporal_order", hist, q, other, "kitchen", info) == "yes"
    assert tasks.eqa_answer("count", hist, q, other, "kitchen", info) == "1"
    assert tasks.eqa_answer("comparison", hist, q, other, "kitchen", info) == "same"
    assert tasks.eqa_answer("compositional", hist, q, other, "kitchen", info) == "no"
    assert "mug" in tasks.eqa_question("location", q, other, "kitchen")


def test_n4_rows_list_only_the_window():
    ev = schemas.table_from_rows("world_event", [
        {"world_id": "w", "variant": "routine", "event_index": i, "t": t, "day": 0, "object_id": "mug",
         "category": "mug", "from_state": "a", "to_state": "b", "cause": "activity", "mobility": "routine",
         "slot_id": f"slot{i}"} for i, t in enumerate([50.0, 150.0, 5000.0])])
    assert tasks.n4_rows(ev, "mug", 100.0, 1800.0) == [{"slot_id": "slot1", "time_s": 50.0, "to_state": "b"}]


def _hw(heldout: bool, times_h: list[float], moves: list[float]):
    hw = queries.HouseholdWorlds.__new__(queries.HouseholdWorlds)
    hw.heldout = heldout
    ev = schemas.table_from_rows("world_event", [
        {"world_id": "w", "variant": "routine", "event_index": i, "t": t, "day": int(t // 86400),
         "object_id": "mug", "category": "mug", "from_state": "a", "to_state": "b", "cause": "activity",
         "mobility": "routine", "slot_id": "s"} for i, t in enumerate(moves)])
    hw.worlds = {"static": ev.slice(0, 0), "routine": ev, "random": ev.slice(0, 0)}
    qs = [queries.Query(i, "mug", "mug", h * 3600.0, "natural") for i, h in enumerate(times_h)]
    return hw, qs


def test_linked_groups_never_straddle_a_split():
    # Queries late on day 79 and early on day 80 probe the same move (made at 23:00 on day
    # 79): one unit, so the day-80 member is rejected instead of leaking across the boundary.
    hw, qs = _hw(False, [79 * 24 + 23.5, 80 * 24 + 0.5, 40 * 24 + 12], [(79 * 24 + 23) * 3600.0])
    kept, rejected = tasks.assign_splits(hw, qs)
    assert [(q.index, q.split) for q in kept] == [(0, "train"), (2, "train")]
    assert rejected == Counter({"group_straddles_split": 1})


def test_held_out_homes_are_test_only():
    hw, qs = _hw(True, [3 * 24, 50 * 24, 88 * 24], [])
    kept, rejected = tasks.assign_splits(hw, qs)
    assert {q.split for q in kept} == {"test"} and not rejected
