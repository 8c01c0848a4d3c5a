"""EQA answers come from public history rows at or before the query time, activity included.

A real patrol (the small catalog house, the shared observation model and detector) observes
a world with residents; questions are asked about its public log, and every answer is
recomputed here, independently, from public rows only: for activity association from exactly
the rows the episode references (the target's last K events plus the room's region history),
for the other kinds from the public log cut at the query time.
"""

from __future__ import annotations

import re
from collections import Counter
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

from evoworld_build import memory, patrol, schemas, tasks
from evoworld_build import observation as ob
from evoworld_build.queries import VARIANTS, Query, TaskParams
from tests.patrol_fixtures import small_house_index, synthetic_residents, synthetic_world

SEED = 11
DAYS = 3
K = 64
DAY = 86400.0


@pytest.fixture(scope="module")
def index():
    return small_house_index()


@pytest.fixture(scope="module")
def log(index):
    """(public log, private stays, objects) of a 3-day patrol of a world with 3 residents."""
    objects, initial, events = synthetic_world(index, n_objects=30, days=DAYS, moves_per_day=40)
    stays = synthetic_residents(index, n_residents=3, days=DAYS)
    res = patrol.patrol_world(index, ob.WorldTimeline.from_tables(index, objects, initial, events), root_seed=SEED,
                              world_id="wld_eqa", household_id="hh_test", days=DAYS, residents=stays)
    return res.public, stays, objects


@pytest.fixture(scope="module")
def info(index):
    hw = SimpleNamespace(root_seed=SEED, scene_id=index.scene_id,
                         state_id=lambda r: ob.receptacle_state_id(SEED, index.scene_id, r))
    return tasks._StateInfo(hw, index)


def _room_of_state(index) -> dict[str, str]:
    """Public state id -> room, from the scene index alone (independent of tasks._StateInfo)."""
    rec = index.receptacles
    return {ob.receptacle_state_id(SEED, index.scene_id, r): re.sub(r"_\d+$", "", g or "unknown")
            for r, g in zip(rec.receptacle_id, rec.region_id, strict=True)}


def _recompute(kind: str, rows: list[dict], target: str, cat: str, other: tuple[str, str], room: str, tq: float,
               room_of: dict[str, str], window: float) -> str | None:
    """The answer from the referenced public rows alone (plain Python over row dicts)."""
    seen = lambda o, since=-np.inf: sorted((r for r in rows if r["object_id"] == o and r["outcome"] == "seen"  # noqa: E731
                                            and since <= r["t"] <= tq), key=lambda r: (r["t"], r["evidence_id"]))
    mine, theirs = seen(target), seen(other[0])
    if kind == "existence":
        return "yes" if any(room_of[r["state_id"]] == room for r in seen(target, tq - DAY)) else "no"
    if kind == "location":
        return room_of[mine[-1]["state_id"]] if mine else "unknown"
    if kind == "temporal_order":
        return "unknown" if not mine or not theirs else ("yes" if mine[-1]["t"] < theirs[-1]["t"] else "no")
    if kind == "count":
        return str(len(seen(target, tq - DAY)))
    if kind == "compositional":
        if not mine or not theirs:
            return "unknown"
        return "yes" if room_of[mine[-1]["state_id"]] == room_of[theirs[-1]["state_id"]] else "no"
    if kind == "comparison":
        a, b = len(seen(target, tq - DAY)), len(seen(other[0], tq - DAY))
        return cat if a > b else other[1] if b > a else "same"
    there = [r for r in mine if room_of[r["state_id"]] == room]
    if not there:
        return None
    t_star = there[-1]["t"]
    labels = {r["activity"] for r in rows if r["outcome"] == ob.ACTIVITY
              and re.sub(r"_\d+$", "", r["region_id"]) == room and t_star - window <= r["t"] <= min(t_star + window, tq)}
    return labels.pop() if len(labels) == 1 else None


def _questions(log, index, n: int = 160):
    """Deterministic (query, other, room) triples over the log's objects and rooms."""
    pub, _, objects = log
    g = np.random.Generator(np.random.PCG64(5))  # test-only sampling of questions
    rooms = sorted(set(_room_of_state(index).values()))
    act = pub.filter(pc.equal(pub["outcome"], ob.ACTIVITY))
    act_t = act["t"].to_numpy()
    out = []
    for i in range(n):
        o = int(g.integers(len(objects)))
        other = int(g.integers(len(objects) - 1))
        other += other >= o
        # half the queries shortly after an activity row, where association questions can be asked
        tq = float(act_t[int(g.integers(len(act_t)))] + g.uniform(0, 3600)) if i % 2 else float(g.uniform(0.3, DAYS) * DAY)
        q = Query(i, objects.object_ids[o], objects.categories[o], tq, "natural")
        out.append((q, (objects.object_ids[other], objects.categories[other]), rooms[int(g.integers(len(rooms)))]))
    return out


def test_answers_recompute_from_referenced_public_rows_only(log, index, info):
    pub, _, _ = log
    hist = memory.HistoryIndex(pub)
    rows_of = {r["evidence_id"]: r for r in pub.to_pylist()}
    room_of = _room_of_state(index)
    window = TaskParams.from_manifest().eqa_activity_window_s
    asked = Counter()
    for q, other, room in _questions(log, index):
        for kind in tasks.EQA_TYPES:
            if kind == "activity_association":
                room_q = next((r for r in sorted(set(room_of.values()))
                               if tasks.activity_association(hist, q, r, info, window)[0] is not None), None)
                if room_q is None:
                    continue  # the evidence determines no answer: the question is not asked
            else:
                room_q = room
            answer = tasks.eqa_answer(kind, hist, q, other, room_q, info)
            extra = tasks.eqa_evidence(kind, hist, q, other, room_q, info, K)
            if kind == "activity_association":  # the episode's history: target's last K + region history
                ids = list(dict.fromkeys(hist.evidence[hist.history(q.object_id, q.query_time, K)].tolist() + extra))
                rows = [rows_of[e] for e in ids]
            else:  # answered from the public log as it was at the query time
                assert extra == []
                rows = [r for r in rows_of.values() if r["t"] <= q.query_time]
            assert all(r["t"] <= q.query_time for r in rows), "an answer may rest only on past evidence"
            again = _recompute(kind, rows, q.object_id, q.category, other, room_q, q.query_time, room_of, window)
            assert again == answer, (kind, q.query_time, room_q)
            asked[kind] += 1
    assert asked["activity_association"] >= 5  # the real patrol does observe residents at sightings
    assert len(asked) == len(tasks.EQA_TYPES)


def test_answers_never_use_future_evidence(log, index, info):
    """An answer at t from the whole log equals the answer from the log cut at t."""
    pub, _, _ = log
    full = memory.HistoryIndex(pub)
    window = TaskParams.from_manifest().eqa_activity_window_s
    for q, other, room in _questions(log, index, n=60):
        cut = memory.HistoryIndex(pub.filter(pc.less_equal(pub["t"], q.query_time)))
        for kind in tasks.EQA_TYPES:
            assert tasks.eqa_answer(kind, full, q, other, room, info) == tasks.eqa_answer(kind, cut, q, other, room,
                                                                                            info)
        assert (tasks.activity_association(full, q, room, info, window)
                == tasks.activity_association(cut, q, room, info, window))


def test_activity_answers_are_in_the_ontology_and_private_activity_stays_private(log, index, info):
    pub, stays, _ = log
    hist = memory.HistoryIndex(pub)
    window = TaskParams.from_manifest().eqa_activity_window_s
    labels = {tasks.activity_association(hist, q, room, info, window)[0] for q, _, room in _questions(log, index)}
    labels.discard(None)
    assert labels and labels <= set(ob.observable_activities())
    # Public rows carry only public columns; no private resident id or stay column leaks in.
    assert set(pub.column_names) == set(schemas.columns_with("observation", "public"))
    assert not {"true_visible_fraction", "world_id"} & set(pub.column_names)
    assert schemas.visibility("episode_private")["query_activity"] == "private"
    private_ids = set(stays["resident_id"].to_pylist())
    strings = {s for c in pub.column_names if pa.types.is_string(pub.schema.field(c).type)
               for s in pub[c].drop_null().to_pylist()}
    assert not strings & private_ids
    # The activity column is filled only on activity rows (what the detector reported).
    is_act = np.asarray(pub["outcome"].to_pylist()) == ob.ACTIVITY
    assert pub.filter(pa.array(~is_act))["activity"].null_count == int((~is_act).sum())


class _Objects(SimpleNamespace):
    pass


def test_eqa_pick_follows_the_manifest_mix_and_asks_only_determined_association(log, index, info):
    pub, _, objects = log
    tp = TaskParams.from_manifest()
    assert set(tp.eqa_kind_mix) == set(tasks.EQA_TYPES) and "EQA" in tp.protocol_mix
    hist = memory.HistoryIndex(pub)
    hw = SimpleNamespace(objects=objects, histories={v: hist for v in VARIANTS})
    cands = sorted(info.by_state)
    kinds = Counter()
    for i, (q, _, _) in enumerate(_questions(log, index, n=160)):
        q.candidates = cands
        g = np.random.Generator(np.random.PCG64(i))
        kind, other, room = tasks.eqa_pick(hw, info, q, g, tp)
        kinds[kind] += 1
        if kind == "activity_association":
            assert tasks.activity_association(hist, q, room, info, tp.eqa_activity_window_s)[0] is not None
        assert other[0] != q.object_id
    assert set(kinds) == set(tasks.EQA_TYPES)
    # Without the evidence check every kind is drawn by its weight (equal: about 1/7 each).
    draws = Counter(tasks._weighted(list(tasks.EQA_TYPES), tp.eqa_kind_mix, np.random.Generator(np.random.PCG64(j)))
                    for j in range(2100))
    assert all(abs(n / 2100 - 1 / 7) < 0.04 for n in draws.values())


def test_region_history_is_recomputable_from_the_public_log(log, index, info):
    """What an audit does: from the episode's public fields and its world's public log alone
    (room = the region of its activity rows), the activity association history is re-derived."""
    pub, _, _ = log
    hist = memory.HistoryIndex(pub)
    window = TaskParams.from_manifest().eqa_activity_window_s
    rows_of = {r["evidence_id"]: r for r in pub.to_pylist()}
    checked = 0
    for q, other, _ in _questions(log, index, n=80):
        for room in sorted(set(_room_of_state(index).values())):
            if tasks.activity_association(hist, q, room, info, window)[0] is None:
                continue
            ids = list(dict.fromkeys(hist.evidence[hist.history(q.object_id, q.query_time, K)].tolist()
                                     + tasks.eqa_evidence("activity_association", hist, q, other, room, info, K)))
            rooms = {re.sub(r"_\d+$", "", rows_of[e]["region_id"]) for e in ids if rows_of[e]["outcome"] == ob.ACTIVITY}
            assert rooms == {room}
            again = list(dict.fromkeys(hist.evidence[hist.history(q.object_id, q.query_time, K)].tolist()
                                       + tasks.eqa_region_history(hist, q.object_id, q.query_time, rooms.pop(), info, K)))
            assert again == ids
            checked += 1
    assert checked > 0
