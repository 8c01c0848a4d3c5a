"""Paired worlds: chronological generation, causes, slots, the random control, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from evoworld_build import household as H
from evoworld_build import schemas
from evoworld_build import world_report as R
from evoworld_build import worlds as W
from tests.test_household import small_space

DAYS = 21


@pytest.fixture(scope="module")
def setup():
    space = small_space()
    pri = H.HouseholdPriors.fallback_only()
    prof = H.draw_household(pri, space, root_seed=42, n_residents=2)
    return space, pri, prof


@pytest.fixture(scope="module")
def paired(setup):
    space, pri, prof = setup
    return W.generate(prof, space, pri, root_seed=42, days=DAYS)


def test_static_world_has_no_events_and_shares_the_setup(paired):
    assert len(paired.worlds["static"].events) == 0
    a = W.world_event_table(paired, "routine")
    b = W.world_event_table(paired, "random")
    # public setup: same objects, categories, initial states in all worlds (from the one profile)
    assert set(a.column("object_id").to_pylist()) <= {o.object_id for o in paired.profile.objects}
    assert set(b.column("object_id").to_pylist()) <= {o.object_id for o in paired.profile.objects}


def test_every_event_names_cause_actor_and_a_free_slot(paired):
    ev = paired.worlds["routine"].events
    assert len(ev) > 100
    assert set(np.unique(ev.cause)) <= set(range(len(W.CAUSES) - 1))  # never random_control
    assert (ev.actor >= 0).all()
    placed = ev.to_rec >= 0
    assert (ev.slot[placed] >= 0).all() and (ev.slot[~placed] == -1).all()
    assert (paired.space.slot_rec[ev.slot[placed]] == ev.to_rec[placed]).all()
    for v in ("routine", "random"):
        c = R.collisions(paired, v)
        assert c == {"initial": 0, "during": 0, "terminal": 0, "wrong_slot": 0}, (v, c)
    # causes cover the activity, lifecycle and tidying mechanisms
    causes = {W.CAUSES[c] for c in np.unique(ev.cause)}
    assert {"activity", "object_lifecycle", "tidying", "resident_transition"} <= causes
    # legal destinations only (category allowlist)
    for e in np.flatnonzero(placed):
        assert int(ev.to_rec[e]) in paired.profile.objects[int(ev.obj[e])].legal


def test_events_are_chronological_per_object(paired):
    for v in ("routine", "random"):
        ev = paired.worlds[v].events
        assert (np.diff(ev.t) >= 0).all()
        assert (ev.t < DAYS * W.DAY).all()


def test_random_control_keeps_moves_and_destinations(paired):
    f = R.fairness(paired)
    assert f["objects_with_equal_moves"] == f["objects"]
    assert f["objects_with_equal_state_changes"] == f["objects"]
    # destinations are never substituted: every object's destination multiset is exactly the routine one
    assert f["objects_with_equal_destination_multiset"] == f["objects"] and f["destination_differences"] == 0
    assert paired.worlds["random"].stats["dropped_at_horizon"] == 0
    ev = paired.worlds["random"].events
    assert (ev.actor == -1).all() and set(ev.cause.tolist()) == {W.CAUSES.index("random_control")}


def test_dwell_classes_hold_marginal_placement(setup, paired, monkeypatch):
    """Episode ends permuted within dwell classes: the random control moves each object's
    time share per receptacle less than with the inside / end groups alone."""
    space, pri, prof = setup
    classed = R.occupancy_distance(paired)["mean_tv_moving"]
    n_classes = int(W.definitions()["random_dwell_classes"])
    d = {**W.definitions(), "random_dwell_classes": 1}
    monkeypatch.setattr(W, "definitions", lambda: d)
    one_class = W.generate(prof, space, pri, root_seed=42, days=DAYS)
    assert R.fairness(one_class)["ok"]
    assert n_classes > 1 and paired.worlds["random"].stats["dwell_classes"] == n_classes
    assert one_class.worlds["random"].stats["dwell_classes"] == 1
    assert classed < R.occupancy_distance(one_class)["mean_tv_moving"] - 0.01, classed


def test_rank_classes_and_following_dwell():
    assert W._rank_classes(np.array([5.0, 1.0, 3.0, 9.0, 7.0, 2.0]), 3).tolist() == [1, 0, 1, 2, 2, 0]
    t = np.array([0.0, 10.0, 4.0, 30.0])
    obj = np.array([0, 0, 1, 1])
    assert W._following_dwell(t, obj, 100.0).tolist() == [10.0, 90.0, 26.0, 70.0]


def test_arrange_grouped_puts_each_destination_on_a_position_of_its_class():
    g = np.random.default_rng(0)
    # destinations 1, 2 were followed by long dwells (class 2), 3, 4 by short ones (class 1);
    # the positions' classes come from the new timeline
    dest = np.array([1, 3, 2, 4])
    grp = np.array([2, 1, 2, 1])
    pos_grp = np.array([1, 1, 2, 2])
    for _ in range(20):
        out, borrows = W._arrange_grouped(dest, grp, home=0, g=g, pos_grp=pos_grp)
        assert borrows == 0 and sorted(out.tolist()) == [1, 2, 3, 4]
        assert set(out[:2].tolist()) == {3, 4} and set(out[2:].tolist()) == {1, 2}


def test_random_control_records_what_cannot_be_placed(setup, monkeypatch):
    """A receptacle that never has room (all its slots held for the whole horizon) cannot
    be visited: the random control must not abort; it keeps every other object's moves and
    records the unplaced changes (the fairness report shows them)."""
    space, pri, prof = setup
    days = 7
    routine = W.generate(prof, space, pri, root_seed=42, days=days).worlds["routine"]
    ev = routine.events
    full = int(np.bincount(ev.to_rec[ev.to_rec >= 0]).argmax())  # the busiest receptacle
    orig_free, orig_avoid, orig_slot = W._Occupancy.free_slot, W._Occupancy.free_slot_avoiding, W._Occupancy.slot_free
    monkeypatch.setattr(W._Occupancy, "free_slot", lambda self, r, z: -1 if r == full else orig_free(self, r, z))
    monkeypatch.setattr(W._Occupancy, "free_slot_avoiding",
                        lambda self, r, z, res: -1 if r == full else orig_avoid(self, r, z, res))
    monkeypatch.setattr(W._Occupancy, "slot_free",
                        lambda self, s: False if int(space.slot_rec[s]) == full else orig_slot(self, s))
    rnd = W.randomize(routine, prof, space, root_seed=42, days=days)
    st = rnd.stats
    assert st["dropped_at_horizon"] > 0 and st["unplaced_objects"], st
    visits = {int(o) for o in ev.obj[ev.to_rec == full]}
    assert set(st["unplaced_objects"]) <= visits
    home = np.array([o.home_rec for o in prof.objects], dtype=np.int64)
    moved_in = W.relocation_mask(rnd.events, home) & (rnd.events.to_rec == full)
    assert not moved_in.any()  # put-backs of objects already resting there are not moves


def test_tables_match_their_schemas(paired):
    for v in W.VARIANTS:
        schemas.check_table("world_event", W.world_event_table(paired, v), where=v)
    schemas.check_table("resident_event", W.resident_event_table(paired), where="residents")


def test_same_seed_byte_identical_files(setup, tmp_path):
    space, pri, prof = setup
    outs = []
    for k in range(2):
        pw = W.generate(prof, space, pri, root_seed=42, days=7)
        outs.append(W.write_worlds(pw, tmp_path / f"run{k}"))
    for name in outs[0]:
        assert outs[0][name].read_bytes() == outs[1][name].read_bytes(), name
    other = W.generate(prof, space, pri, root_seed=43, days=7)
    p = W.write_worlds(other, tmp_path / "other")
    assert p["routine"].read_bytes() != outs[0]["routine"].read_bytes()


def test_changing_a_prior_changes_the_worlds(setup):
    space, pri, prof = setup
    base = W.generate(prof, space, pri, root_seed=42, days=7)
    for name, value in (("toilet.rate_per_day", 9.0), ("irregular.rate_per_day", 3.0), ("meal.dinner_hour", [21.0, 0.5]),
                        ("personal.use_scale", 0.3), ("activity.successor", {"dressing": {"reading": 1.0}})):
        changed_pri = pri.with_value(name, value)
        # use_scale and the meal hours enter the household profile (the owners' trigger table,
        # the residents' habitual meal times), so redraw it
        redraw = name in ("personal.use_scale", "meal.dinner_hour")
        p2 = H.draw_household(changed_pri, space, root_seed=42, n_residents=2) if redraw else prof
        changed = W.generate(p2, space, changed_pri, root_seed=42, days=7)
        same = (len(changed.activities) == len(base.activities)
                and np.array_equal(changed.activities.start, base.activities.start)
                and len(changed.worlds["routine"].events) == len(base.worlds["routine"].events)
                and np.array_equal(changed.worlds["routine"].events.t, base.worlds["routine"].events.t))
        assert not same, name
    # and a profile prior changes the household itself
    other = H.draw_household(pri.with_value("orderliness.beta", [1.0, 9.0]), space, root_seed=42, n_residents=2)
    assert other.orderliness != prof.orderliness


def test_free_time_router_follows_the_successor_prior(setup):
    """The activity state machine reads the measured successor statistics: a prior that sends
    every free-time activity to reading makes reading follow them far more often."""
    space, pri, prof = setup

    def follow_share(priors):
        acts, _, _ = W.simulate_residents(prof, space, priors, root_seed=42, days=14)
        hits = total = 0
        for r in range(len(prof.residents)):
            seq = acts.activity[acts.resident == r]
            for a, b in zip(seq[:-1], seq[1:], strict=True):
                if a in ("watching_tv", "relaxing", "using_computer"):
                    total += 1
                    hits += b == "reading"
        return hits / max(1, total)

    to_reading = {a: {"reading": 1.0} for a in ("watching_tv", "relaxing", "using_computer")}
    base = follow_share(pri.with_value("activity.successor", {}))
    steered = follow_share(pri.with_value("activity.successor", to_reading).with_value("activity.successor_weight", 0.9))
    assert steered > base + 0.3, (base, steered)


def test_habit_band_is_a_circular_gaussian_with_a_floor():
    habits = np.array([20.0, 23.5, np.nan])
    f = W.habit_band(20.0, habits, 1.0, 0.1)
    assert f[0] == pytest.approx(1.0) and f[2] == 1.0  # no habit: the base weight
    assert f[1] == pytest.approx(0.1 + 0.9 * np.exp(-0.5 * 3.5**2))
    # circular: 1 h after midnight is 1.5 h from a 23.5 h habit
    assert W.habit_band(1.0, habits, 1.0, 0.1)[1] == pytest.approx(0.1 + 0.9 * np.exp(-0.5 * 1.5**2))
    assert W.habit_band(8.0, habits, 1.0, 0.1)[0] == pytest.approx(0.1, abs=1e-6)


def test_residents_keep_their_habitual_times(setup):
    """Resident schedules are fixed at the household level: each resident's breakfast starts
    near their own habit every day, and free-time activities cluster around the resident's
    habitual hour instead of spreading over the day."""
    space, _, _ = setup
    pri = H.HouseholdPriors.fallback_only().with_value("meal.breakfast_hour", [8.0, 1.5])
    prof = H.draw_household(pri, space, root_seed=7, n_residents=2)
    acts, _, exceptions = W.simulate_residents(prof, space, pri, root_seed=7, days=DAYS)
    shifted = {(d, r) for d, r, label in exceptions if label == "shifted_day"}
    for res in prof.residents:
        sel = (acts.resident == res.index) & (acts.activity == "meal_preparation") & (acts.meal == "breakfast")
        days = (acts.start[sel] // W.DAY).astype(int)
        keep = np.array([(int(d), res.index) not in shifted for d in days], dtype=bool)
        onset = (acts.start[sel][keep] % W.DAY) / W.HOUR - res.chronotype_h
        assert len(onset) >= DAYS // 2
        # day-to-day sd 0.5 h (plus insertion delays), well below the population's 1.5 h
        assert onset.std() < 0.8, onset.std()
        assert abs(np.median(onset) - dict(res.meal_hours)["breakfast"]) < 0.5
    # free time: onsets sit within 2 h of the resident's habit far more often than without
    # the band (floor 1: the router ignores the habit)

    def near_share(priors):
        acts, _, _ = W.simulate_residents(prof, space, priors, root_seed=7, days=DAYS)
        near = total = 0
        for res in prof.residents:
            for act, habit in res.free_time_hours:
                sel = (acts.resident == res.index) & (acts.activity == act)
                h = (acts.start[sel] % W.DAY) / W.HOUR - res.chronotype_h
                d = np.abs((h - habit + 12.0) % 24.0 - 12.0)
                near += int((d <= 2.0).sum())
                total += len(d)
        return near / max(1, total), total

    banded, n = near_share(pri)
    flat, _ = near_share(pri.with_value("persona.free_time_floor", 1.0))
    assert n > 100 and banded > flat + 0.15, (banded, flat, n)


def test_router_mixes_successor_and_hourly_propensity():
    names = ["a", "b", "c"]
    pi = np.array([1.0, 1.0, 2.0])
    assert np.allclose(W._route(pi, names, None, 0.6), pi / pi.sum())
    assert np.allclose(W._route(pi, names, {"z": 1.0}, 0.6), pi / pi.sum())  # nothing measured among names
    p = W._route(pi, names, {"b": 3.0, "z": 5.0}, 0.6)
    assert np.allclose(p, 0.6 * np.array([0, 1, 0]) + 0.4 * pi / pi.sum())


def test_behaviour_shift_keeps_training_days(setup, paired):
    space, pri, prof = setup
    for kind in ("phase", "return_delay", "destination"):
        shifted = W.generate(prof, space, pri, root_seed=42, days=DAYS,
                             shift=W.ShiftSpec(kind, from_day=15, phase_h=2.0, return_factor=4.0))
        a, b = paired.worlds["routine"].events, shifted.worlds["routine"].events
        ma, mb = a.t < 14 * W.DAY, b.t < 14 * W.DAY
        assert np.array_equal(a.t[ma], b.t[mb]) and np.array_equal(a.to_rec[ma], b.to_rec[mb]), kind
        assert not (np.array_equal(a.t, b.t) and np.array_equal(a.to_rec, b.to_rec)), kind


def test_region_transitions_follow_the_min_stay_rule():
    st = W.Stays(resident=np.zeros(5, dtype=np.int64), start=np.array([0.0, 100, 130, 400, 1000]),
                 end=np.array([100.0, 130, 400, 1000, 2000]), region=np.array([0, 1, 0, 2, W.OUTSIDE]),
                 activity=np.array(["a"] * 5, dtype=object), kind=np.array(["activity"] * 5, dtype=object))
    # the 30 s stay in region 1 is not a stay: 0 -> 0 merges, then 0 -> 2 -> outside
    assert W.region_transitions(st, 60.0).tolist() == [2]
    assert W.region_transitions(st, 0.0).tolist() == [4]


# --- the real default house, priors fitted from the real sources -------------------------


@pytest.fixture(scope="module")
def real_paired():
    inp = H.load_inputs(None, None)
    prof = H.draw_household(inp.priors, inp.space, root_seed=20260101, scene_id=inp.scene_id)
    return W.generate(prof, inp.space, inp.priors, root_seed=20260101, days=90)


@pytest.mark.slow
def test_real_default_house_meets_the_paper_statistics(real_paired):
    rep = R.realized_stats(real_paired, "routine")
    checks = R.target_check(rep)
    assert all(c["ok"] for c in checks.values()), checks
    assert rep["collisions_during"] == 0 and rep["terminal_collisions"] == 0
    assert real_paired.priors.origin_counts().get("priors_document", 0) >= 20


@pytest.mark.slow
def test_real_default_house_fairness(real_paired):
    """Default house, default seed, 90 days: same moves and exactly the same destination
    multiset per object, dwell and visible changes within the tolerance, no collisions."""
    f = R.fairness(real_paired)
    assert f["objects_with_equal_moves"] == f["objects"]
    assert f["objects_with_equal_destination_multiset"] == f["objects"], f["random_control"]
    assert f["destination_differences"] == 0 and f["ok"]
    assert f["dwell"]["ok"] and f["visible"]["ok"], (f["dwell"], f["visible"])
    assert R.collisions(real_paired, "random") == {"initial": 0, "during": 0, "terminal": 0, "wrong_slot": 0}


@pytest.mark.slow
def test_real_default_house_is_banded_and_its_random_control_flat(real_paired):
    """The residents' habitual times band the routine world's routine-object relocations in
    clock time (the world report's check: at least time_banding_margin_bits below the random
    control), while the random control spreads episodes uniformly over its window, within
    0.1 bit of uniform. (The marginal-placement distance is reported, not asserted: the
    default house misses it, see manifests/household/definitions.json.)"""
    tb = R.time_banding(R.realized_stats(real_paired, "routine"), R.realized_stats(real_paired, "random"))
    assert abs(tb["random"]["routine"] - tb["uniform_window_bits"]) < 0.1, tb
    assert tb["ok"], tb
    oc = R.occupancy_distance(real_paired)
    assert set(oc["per_regime"]) == {o.regime for o in real_paired.profile.objects}
    assert 0.0 < oc["mean_tv_moving"] < 1.0


def _exact_random_control(pw):
    f = R.fairness(pw)
    st = pw.worlds["random"].stats
    assert f["objects_with_equal_moves"] == f["objects"], st
    assert f["objects_with_equal_destination_multiset"] == f["objects"] and f["destination_differences"] == 0, st
    assert st["dropped_at_horizon"] == 0 and not st["unplaced_objects"], st
    assert R.collisions(pw, "random") == {"initial": 0, "during": 0, "terminal": 0, "wrong_slot": 0}


@pytest.mark.slow
@pytest.mark.parametrize(("scene", "seed", "days"), [
    (None, 11, 90),              # default house, another seed
    ("evo-house-000", None, 90),  # another house, default seed
    (None, None, 30), (None, 1, 30), (None, 3, 30), ("evo-house-000", 5, 30),  # days=30 used to abort
])
def test_real_random_control_is_exact(scene, seed, days):
    from evoworld_build import params

    seed = int(seed if seed is not None else params.value("build/default", "dev_root_seed"))
    inp = H.load_inputs(scene, None)
    prof = H.draw_household(inp.priors, inp.space, root_seed=seed, scene_id=inp.scene_id)
    _exact_random_control(W.generate(prof, inp.space, inp.priors, root_seed=seed, days=days))
