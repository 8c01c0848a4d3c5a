"""Causal memory: versions from past evidence only; negatives need coverage; last-K history."""

from __future__ import annotations

import pyarrow as pa
from hypothesis import given, settings
from hypothesis import strategies as st

from evoworld_build import memory, schemas

RULES = memory.EvidenceRules(sufficient_coverage=0.70, min_new_coverage=0.05, history_k=64)


def _obs(rows):
    base = {"household_id": "h", "source": "patrol", "confidence": 0.9}
    full = []
    for i, r in enumerate(rows):
        row = {**base, "evidence_id": f"ev{i:03d}", "object_id": "mug", "coverage": 0.9,
               "new_coverage": 0.9, **r}
        full.append(row)
    return schemas.table_from_rows("observation", full)


def test_change_appends_a_version_and_closes_the_previous():
    obs = _obs([{"t": 10.0, "state_id": "shelf", "outcome": "seen"},
                {"t": 20.0, "state_id": "shelf", "outcome": "seen"},
                {"t": 30.0, "state_id": "table", "outcome": "seen"}])
    mem = memory.materialize(obs, rules=RULES).to_pylist()
    assert [(v["state_id"], v["valid_from"], v["valid_to"]) for v in mem] == [
        ("shelf", 10.0, 30.0), ("table", 30.0, None)]
    assert mem[0]["evidence_ids"] == ["ev000", "ev001"]


def test_negative_needs_sufficient_and_new_coverage():
    weak = _obs([{"t": 1.0, "state_id": "shelf", "outcome": "seen"},
                 {"t": 2.0, "state_id": "shelf", "outcome": "notseen", "coverage": 0.5}])
    stale = _obs([{"t": 1.0, "state_id": "shelf", "outcome": "seen"},
                  {"t": 2.0, "state_id": "shelf", "outcome": "notseen", "new_coverage": 0.05}])
    clear = _obs([{"t": 1.0, "state_id": "shelf", "outcome": "seen"},
                  {"t": 2.0, "state_id": "shelf", "outcome": "notseen"}])
    assert memory.materialize(weak, rules=RULES).num_rows == 1
    assert memory.materialize(stale, rules=RULES).num_rows == 1
    assert memory.materialize(clear, rules=RULES)["state_id"].to_pylist() == ["shelf", "unknown"]


def test_future_evidence_is_invisible():
    obs = _obs([{"t": 10.0, "state_id": "shelf", "outcome": "seen"},
                {"t": 50.0, "state_id": "table", "outcome": "seen"}])
    mem_at_20 = memory.materialize(obs, 20.0, rules=RULES)
    assert memory.state_at(mem_at_20, "mug", 100.0) == "shelf"
    assert memory.state_at(memory.materialize(obs, rules=RULES), "mug", 100.0) == "table"
    assert memory.state_at(mem_at_20, "mug", 5.0) == "unknown"


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 1000), st.sampled_from(["a", "b", "c"]),
                          st.sampled_from(["seen", "notseen"])), min_size=1, max_size=30),
       st.floats(0, 1000))
def test_memory_at_t_equals_memory_built_from_evidence_before_t(events, t):
    obs = _obs([{"t": ti, "state_id": s, "outcome": o} for ti, s, o in events])
    past = obs.filter(pa.compute.less_equal(obs["t"], t))
    a = memory.materialize(obs, t, rules=RULES)
    b = memory.materialize(past, None, rules=RULES)
    assert a.to_pylist() == b.to_pylist()
    assert all(v <= t for v in a["valid_from"].to_pylist())


def test_history_is_last_k_before_query():
    obs = _obs([{"t": float(i), "state_id": "shelf", "outcome": "seen"} for i in range(100)])
    hist = memory.target_history(obs, "mug", 79.5, k=64)
    times = hist["t"].to_pylist()
    assert len(times) == 64 and times[-1] == 79.0 and times[0] == 16.0


def test_history_index_columns_equal_the_table_rows():
    """The index's arrays are the sorted log's values (strings as to_pylist gives them)."""
    obs = _obs([{"object_id": o, "t": t, "state_id": s, "outcome": out}
                for o, t, s, out in [("mug", 5.0, "a", "seen"), ("book", 1.0, "b", "notseen"),
                                     ("mug", 2.0, "b", "notseen"), ("mug", 9.0, "a", "seen")]])
    idx = memory.HistoryIndex(obs)
    rows = idx.table.to_pylist()
    assert [r["object_id"] for r in rows] == ["book", "mug", "mug", "mug"]
    assert idx.state.tolist() == [r["state_id"] for r in rows]
    assert idx.evidence.tolist() == [r["evidence_id"] for r in rows]
    assert idx.seen.tolist() == [r["outcome"] == "seen" for r in rows]
    assert idx.rows("mug", 5.0).tolist() == [1, 2] and idx.rows("mug", 9.0, since=3.0).tolist() == [2, 3]
    assert idx.rows("cup", 9.0).tolist() == [] and idx.seen_rows("mug", 9.0).tolist() == [2, 3]
