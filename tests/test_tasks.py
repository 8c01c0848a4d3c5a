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


# -- the fast paths of admission and episode assembly equal their reference computations ------


def _small_fields():
    from tests.patrol_fixtures import small_house_index

    index = small_house_index()
    slots = queries._slot_table(index)
    goals = queries.GoalViewpoints(index)
    return index, slots, goals, queries.DistanceFields(index, slots, goals)


def test_goal_viewpoints_equal_the_per_slot_lookup():
    index, _, goals, _ = _small_fields()
    v = index.visibility
    good = v[v.visible_fraction >= index.params.success_visible_fraction]
    vps = index.viewpoints.set_index("viewpoint_id")
    ref = {s: vps.loc[rows.viewpoint_id.tolist(), ["x", "y", "z", "yaw", "pitch"]].to_numpy(dtype=np.float64)
           for s, rows in good.groupby("slot_id", sort=True)}
    assert ref and list(goals.poses) == list(ref)
    assert all(np.array_equal(goals.poses[s], ref[s]) for s in ref)


def test_field_geodesics_equal_the_exact_geodesics():
    """Slot, goal and viewpoint fields give geodesic_many's values (to rounding) at any start."""
    index, slots, goals, fields = _small_fields()
    g = seeding.rng(3, "field-test")
    pts = index.nav.random_points(60, g)
    with_goals = [i for i, s in enumerate(slots["id"]) if len(goals.of(s))]
    assert len(with_goals) >= 5
    for slot in [with_goals[int(i)] for i in g.choice(len(with_goals), 5, replace=False)]:
        exact_goal = np.array([index.nav.geodesic_many(p, goals.of(slots["id"][slot])[:, :2]).min() for p in pts])
        assert np.allclose(fields.oracle(slot, pts), exact_goal, rtol=0, atol=1e-9)
        assert all(np.isclose(fields.oracle(slot, p)[0], queries.oracle_path_m(fields, p, slot), rtol=0, atol=1e-9)
                   for p in pts[:5])
        exact_slot = np.array([index.nav.geodesic_to_target(p, slots["xyz"][slot, :2]) for p in pts])
        assert np.isfinite(exact_slot).all()  # rule (iv) measures a real distance to every target
        est = fields.to_slot(slot, pts) + fields.slot_offset(slot)
        assert np.allclose(est, exact_slot, rtol=0, atol=1e-9)
    some = index.viewpoints[["x", "y", "z", "yaw", "pitch"]].to_numpy()[:7]
    exact = np.array([index.nav.geodesic_many(p, some[:, :2]).min() for p in pts])
    assert np.allclose(fields.to_viewpoints(some, pts), exact, rtol=0, atol=1e-9)


def test_farthest_receptacle_is_the_max_of_the_lookups():
    index, _, _, fields = _small_fields()
    recs = index.kept_receptacles()[:6]
    for p in index.nav.random_points(20, seeding.rng(4, "far-test")):
        ref = max(float(fields.to_receptacle(r, p)[0]) for r in recs)
        assert fields.farthest_receptacle(recs, p) == ref  # bit for bit


def _reference_choose_start(index, fields, q, params, rng):
    """The admission's start-pose rule as first written: every check on every pose, in order."""
    placed = sorted({s for s in q.true_slots.values() if s != queries.UNPLACED})
    if not placed:
        return None, "target_not_placed"
    slots, cam_h = fields.slots, index.params.camera_height_m
    xy = index.nav.random_points(params.start_tries, rng)
    yaws = rng.uniform(-np.pi, np.pi, params.start_tries)
    far = np.all([fields.to_slot(s, xy) >= params.start_min_geodesic_m for s in placed], axis=0)
    for k in np.flatnonzero(far):
        z = float(index.nav.floor_height(xy[k:k + 1])[0]) + cam_h
        pose = np.array([xy[k, 0], xy[k, 1], z, yaws[k], 0.0])
        hidden = all(not queries._may_see(index, slots, pose, s)
                     or index.object_visible_fraction(pose, slots["id"][s]) <= params.start_max_visible_fraction
                     for s in placed)
        exact = all(index.nav.geodesic_to_target(xy[k], slots["xyz"][s, :2]) >= params.start_min_geodesic_m
                    and queries.oracle_path_m(fields, xy[k], s) > params.success_radius_m for s in placed)
        if hidden and exact:
            return (float(xy[k, 0]), float(xy[k, 1]), float(z - cam_h), float(yaws[k])), ""
    return None, "no_valid_start"


def test_choose_start_equals_the_reference_rule():
    """Same pose (or rejection) as checking every rule on every pose, for real slots."""
    index, slots, goals, fields = _small_fields()
    params = queries.TaskParams.from_manifest({"start_tries": 12})
    g = seeding.rng(5, "start-test")
    with_goals = [i for i, s in enumerate(slots["id"]) if len(goals.of(s))]
    outcomes = Counter()
    for i in range(25):
        picks = [with_goals[int(j)] for j in g.integers(0, len(with_goals), 3)]
        q = queries.Query(i, "o", "mug", 0.0, "natural", true_slots=dict(zip(queries.VARIANTS, picks, strict=True)))
        got = queries.choose_start(index, fields, q, params, seeding.rng(6, "start", i))
        ref = _reference_choose_start(index, fields, q, params, seeding.rng(6, "start", i))
        assert got == ref
        outcomes[ref[1]] += 1
    assert outcomes[""] > 0  # the comparison covers accepted poses


def test_event_index_windows_equal_n4_rows():
    g = seeding.rng(7, "events")
    n = 300
    t = g.uniform(0, 20000, n).round(1)
    ev = schemas.table_from_rows("world_event", [
        {"world_id": "w", "variant": "routine", "event_index": i, "t": float(t[i]), "day": 0,
         "object_id": f"o{int(g.integers(0, 4))}", "category": "mug", "from_state": "a",
         "to_state": f"s{int(g.integers(0, 3))}", "cause": "activity", "mobility": "routine",
         "slot_id": None if i % 5 == 0 else f"slot{i}"} for i in range(n)])  # table order is not time order
    idx = tasks.EventIndex(ev)
    for o in ("o0", "o1", "o3", "missing"):
        for qt in (0.0, 3000.0, 12345.6, 19990.0):
            assert idx.window(o, qt, 1800.0) == tasks.n4_rows(ev, o, qt, 1800.0)
        if o != "missing":
            mask = np.asarray(ev["object_id"].to_pylist()) == o
            assert np.array_equal(idx.times[o], np.sort(t[mask]))
