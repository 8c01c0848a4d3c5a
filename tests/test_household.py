"""Household profile: priors from the real priors document, placement space, profile rules.

``small_space`` builds a PlacementSpace directly (the issue allows unit tests to do so); the
tests marked ``real`` read the real default house (scenes stage + replay) and the priors
fitted from the real sources.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from evoworld_build import household as H
from evoworld_build.errors import ConfigError

ROOMS = [("kitchen", "kitchen"), ("living", "living_room"), ("bed1", "bedroom"), ("bath", "bathroom"),
         ("office", "office"), ("hall", "hallway")]
FURN = {
    "kitchen": [("counter", ["top"], ["drawer_0", "drawer_1", "drawer_2"]), ("fridge", [], ["shelf_0", "shelf_1"]),
                ("table", ["top"], [])],
    "living": [("couch", ["seat"], []), ("table", ["top"], []), ("stand", ["top"], ["drawer_0"]),
               ("shelves", ["s0", "s1", "s2"], [])],
    "bed1": [("bed", ["mattress"], []), ("stand", ["top"], ["drawer_0"]), ("chest_of_drawers", ["top"], ["drawer_0"]),
             ("wardrobe", [], ["interior"]), ("chair", ["seat"], [])],
    "bath": [("sink", ["top"], ["drawer_0"]), ("shelves", ["s0", "s1"], [])],
    "office": [("table", ["top"], ["drawer_0"]), ("shelves", ["s0", "s1"], [])],
    "hall": [("console", ["top"], ["drawer"]), ("bench", ["seat"], [])],
}


def small_space(slots_per_class: int = 6) -> H.PlacementSpace:
    """A six-room house: every receptacle gets small/medium/large slots; a medium slot
    overlaps two small ones and a large slot two mediums and three smalls (conflict sets)."""
    recs, slots, pairs = [], [], []
    for region, furn in FURN.items():
        for fi, (cat, tops, ints) in enumerate(furn):
            for name, kind in [(n, "support") for n in tops] + [(n, "interior") for n in ints]:
                rid = f"{region}/{cat}_{fi}|{name}"
                recs.append({"receptacle_id": rid, "region_id": region, "parent_category": cat, "kind": kind,
                             "name": name})
                ids = {z: [f"{rid}#{z}{k}" for k in range(slots_per_class)] for z in H.SIZE_CLASSES}
                slots += [{"slot_id": s, "receptacle_id": rid, "size_class": z} for z in ids for s in ids[z]]
                for k in range(slots_per_class):
                    for j in (k, k + 1):
                        if j < slots_per_class:
                            pairs += [(ids["medium"][k], ids["small"][j]), (ids["large"][k], ids["medium"][j])]
                    pairs += [(ids["large"][k], ids["small"][j]) for j in (2 * k, 2 * k + 1, 2 * k + 2)
                              if j < slots_per_class]
    return H.PlacementSpace.build("small-house", ROOMS, recs, slots, pairs)


@pytest.fixture(scope="module")
def space() -> H.PlacementSpace:
    return small_space()


def test_receptacle_classes_use_room_and_parent(space):
    by = {(r.region_id, r.parent_category, r.kind): r.rclass for r in space.receptacles}
    assert by[("kitchen", "counter", "support")] == "counter"
    assert by[("kitchen", "counter", "interior")] == "cabinet"
    assert by[("kitchen", "table", "support")] == "dining_table"
    assert by[("bed1", "stand", "support")] == "nightstand"
    assert by[("living", "stand", "support")] == "tv_stand"
    assert by[("bath", "sink", "support")] == "vanity"
    assert by[("office", "table", "support")] == "desk"
    assert not space.unclassified


def test_slot_with_unknown_receptacle_is_a_clear_error():
    with pytest.raises(ConfigError, match="unknown receptacle"):
        H.PlacementSpace(scene_id="x", regions=(H.RegionInfo("a", "kitchen"),),
                         receptacles=(H.ReceptacleInfo("r", "a", "counter", "support", "top", "counter"),),
                         slots=(H.SlotInfo("s", "nope", "small"),))


def test_receptacle_without_slots_is_recorded_not_dropped():
    sp = H.PlacementSpace.build("x", [("k", "kitchen")],
                                [{"receptacle_id": "a", "region_id": "k", "parent_category": "counter", "kind": "support"},
                                 {"receptacle_id": "b", "region_id": "k", "parent_category": "counter", "kind": "support"}],
                                [{"slot_id": "s1", "receptacle_id": "a", "size_class": "small"}])
    assert [r.receptacle_id for r in sp.receptacles] == ["a"]
    assert ("receptacle", "b", "no_placement_slot") in sp.exclusions


def test_fallback_priors_are_labelled_and_overridable():
    pri = H.HouseholdPriors.fallback_only()
    origins = pri.origin_counts()
    assert set(origins) <= {"fallback_manifest", "calibration"}
    assert all(p.tag in H.TAGS for p in pri.params.values())
    changed = pri.with_value("toilet.rate_per_day", 9.0)
    assert changed["toilet.rate_per_day"] == 9.0 and changed.params["toilet.rate_per_day"].origin == "override"
    with pytest.raises(ConfigError, match="not defined"):
        pri["no.such.prior"]


def test_profile_rules(space):
    pri = H.HouseholdPriors.fallback_only()
    prof = H.draw_household(pri, space, root_seed=5, n_residents=3)
    assert len(prof.residents) == 3
    lo, hi = 40, 120
    assert lo <= len(prof.objects) <= hi
    # homes: distinct, non-conflicting slots of the object's size on a legal receptacle
    slots = [o.home_slot for o in prof.objects]
    assert len(set(slots)) == len(slots)
    occupied = set(slots)
    for o in prof.objects:
        assert not occupied & set(space.conflicts[o.home_slot].tolist())
        assert space.slot_rec[o.home_slot] == o.home_rec and o.home_rec in o.legal
        assert space.slot_size[o.home_slot] == o.size
        if o.regime == "personal":
            assert o.owner is not None and o.habit[0] == o.home_rec and o.triggers
        if o.regime == "routine":
            assert o.roles and all(t in o.legal for ro in o.roles for st in ro.steps for t in st.targets)
    # no category with >= 2 objects holds a single regime
    by_cat: dict[str, set[str]] = {}
    count = Counter(o.category for o in prof.objects)
    for o in prof.objects:
        by_cat.setdefault(o.category, set()).add(o.regime)
    assert all(len(by_cat[c]) >= 2 for c in by_cat if count[c] >= 2)
    assert len({o.regime for o in prof.objects}) == 4


def test_profile_is_deterministic_and_seed_dependent(space):
    pri = H.HouseholdPriors.fallback_only()
    a = H.draw_household(pri, space, root_seed=11)
    b = H.draw_household(pri, space, root_seed=11)
    c = H.draw_household(pri, space, root_seed=12)
    assert a == b
    assert a != c


def test_resident_count_out_of_range(space):
    with pytest.raises(ConfigError, match="resident count"):
        H.draw_household(H.HouseholdPriors.fallback_only(), space, root_seed=1, n_residents=5)


def test_profile_document_validates(space):
    from evoworld_build import schemas

    pri = H.HouseholdPriors.fallback_only()
    prof = H.draw_household(pri, space, root_seed=3)
    doc = H.profile_document(prof, space, pri)
    schemas.validate_document("household_profile", doc)
    assert doc["n_objects"] == len(doc["objects"])


# --- real inputs --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_priors_doc(tmp_path_factory):
    """The priors document fitted from the real sources by the sources stage (13 s)."""
    from evoworld_build import accounting

    _, fit, _ = accounting.accounting(None)
    return fit.doc


@pytest.mark.slow
def test_priors_from_real_document(real_priors_doc):
    pri = H.HouseholdPriors.from_document(real_priors_doc)
    doc_params = {p.name for p in pri.params.values() if p.origin == "priors_document"}
    # the schedule, durations, rates, hold time and put-back share come from the sources
    for name in ("sleep.wake_hour", "sleep.bed_hour", "away.rate_per_day", "meal.eat_duration", "toilet.rate_per_day",
                 "hold.duration", "putback.same_prob", "meal.dinner_hour", "leisure.duration"):
        assert name in doc_params, name
        assert pri.params[name].tag == "measured"
        assert "priors:" in pri.params[name].provenance
    wake = real_priors_doc["parameters"]["schedule.sleep_anchors"]["value"]["wake"]["mean_h"]
    assert pri["sleep.wake_hour"][0] == pytest.approx(wake)
    # the residents' habitual free-time hours are drawn from the measured onset profiles
    prof = pri["leisure.hour_profile"]
    measured = real_priors_doc["parameters"]["activity.hour_profile"]["value"]
    assert set(prof) == set(pri["leisure.weights"]) & set(measured)
    assert prof["reading"] == pytest.approx(measured["reading"])


def test_persona_keeps_the_population_meal_spread():
    """A resident's meal habit plus its day-to-day jitter reproduce the population's onset sd
    (the sources' meal.<m>_hour); habits stay inside the meal window and the waking day."""
    pri = H.HouseholdPriors.fallback_only().with_value("meal.lunch_hour", [12.5, 1.0])
    between, day = H.meal_habit_split(pri, "lunch")
    assert day == pytest.approx(0.5) and between == pytest.approx(np.sqrt(1.0 - 0.25))
    g = np.random.default_rng(3)
    habits = np.array([dict(H.draw_persona(pri, g)[0])["lunch"] for _ in range(3000)])
    assert habits.mean() == pytest.approx(12.5, abs=0.05)
    assert habits.std() == pytest.approx(between, abs=0.05)
    assert np.sqrt(habits.var() + day**2) == pytest.approx(1.0, abs=0.05)  # population sd kept
    # a meal sd below the day-to-day sd: everyone shares the habit, days carry the whole sd
    tight = pri.with_value("meal.lunch_hour", [12.5, 0.3])
    assert H.meal_habit_split(tight, "lunch") == (0.0, pytest.approx(0.3))
    # a dinner habit past bedtime would skip dinner every day: clipped to an hour before bed
    late = pri.with_value("meal.dinner_hour", [24.0, 3.0])
    bed = pri["sleep.bed_hour"][0]
    dinners = [dict(H.draw_persona(late, g)[0])["dinner"] for _ in range(300)]
    assert max(dinners) <= bed - 1.0 + 1e-9 and min(dinners) >= H.MEAL_WINDOWS["dinner"][0]


def test_persona_free_time_hours_follow_the_measured_profile():
    pri = H.HouseholdPriors.fallback_only()
    evening = [0.0] * 24
    evening[20] = 1.0
    pri = pri.with_value("leisure.hour_profile", {"reading": evening})
    g = np.random.default_rng(5)
    for _ in range(50):
        free = dict(H.draw_persona(pri, g)[1])
        assert set(free) == set(pri["leisure.weights"])
        assert 20.0 <= free["reading"] < 21.0
        # no profile: anywhere in the waking window of the sleep anchors
        assert pri["sleep.wake_hour"][0] + 1.0 <= free["exercise"] <= pri["sleep.bed_hour"][0] - 0.5


@pytest.mark.slow
def test_real_default_house_space_and_profile(real_priors_doc):
    sid, space, note = H.load_scene_space(None)
    assert len(space.regions) >= 3 and len(space.slots) > 100
    assert not space.unclassified, space.unclassified
    prof = H.draw_household(H.HouseholdPriors.from_document(real_priors_doc), space, root_seed=20260101)
    assert 40 <= len(prof.objects) <= 120
    assert {o.regime for o in prof.objects} == set(H.REGIMES)



@pytest.mark.slow
def test_a_cramped_house_is_topped_up_to_the_minimum_object_count(real_priors_doc):
    """evo-house-001 with this seed placed 38 of its planned objects (the paper-scale release
    lost it and three other houses); further objects of the categories that still fit are
    drawn until the minimum (40) is reached, from their own generator."""
    sid, space, _ = H.load_scene_space("evo-house-001")
    pri = H.HouseholdPriors.from_document(real_priors_doc)
    prof = H.draw_household(pri, space, root_seed=58213300917)
    assert len(prof.objects) >= 40
    assert len({o.object_id for o in prof.objects}) == len(prof.objects)
    assert len({o.home_slot for o in prof.objects}) == len(prof.objects)
    assert H.draw_household(pri, space, root_seed=58213300917) == prof
