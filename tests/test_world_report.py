"""World report: statistics recomputed from events, fairness, learnability, heatmaps, grounding."""

from __future__ import annotations

import numpy as np
import pytest

from evoworld_build import household as H
from evoworld_build import world_report as R
from evoworld_build import worlds as W
from tests.test_household import small_space

DAYS = 30


@pytest.fixture(scope="module")
def paired():
    space = small_space()
    pri = H.HouseholdPriors.fallback_only()
    prof = H.draw_household(pri, space, root_seed=8, n_residents=2)
    return W.generate(prof, space, pri, root_seed=8, days=DAYS)


def test_realized_stats_are_counted_from_events(paired):
    s = R.realized_stats(paired, "routine")
    _, rel = R.event_sources(paired, "routine")
    assert s["relocations"] == int(rel.sum())
    assert sum(s["relocations_per_hour"]) == s["relocations"]
    assert sum(v["relocations"] for v in s["per_regime"].values()) == s["relocations"]
    assert 0.0 < s["within_region_share"] < 1.0
    assert s["terminal_collisions"] == 0
    st = R.realized_stats(paired, "static")
    assert st["relocations"] == 0 and st["region_transitions_per_resident_day"] == s["region_transitions_per_resident_day"]


def test_collision_check_catches_a_conflict(paired):
    """Prepend a move of object 1 into object 0's home slot: the replay must count it."""
    import copy

    ev = paired.worlds["routine"].events
    o0, o1 = paired.profile.objects[0], paired.profile.objects[1]
    assert ev.t.min() > 0.0
    cat = lambda x, y: np.concatenate([np.asarray([x], dtype=np.asarray(y).dtype), y])  # noqa: E731
    bad = copy.copy(paired)
    bad.worlds = {"routine": W.World("routine", W.EventLog(
        cat(float(ev.t.min()) / 2, ev.t), cat(o1.index, ev.obj), cat(o0.home_rec, ev.to_rec), cat(o0.home_slot, ev.slot),
        cat(0, ev.cause), cat(0, ev.actor), cat("x", ev.activity), cat(0, ev.rule)), {})}
    assert R.collisions(bad, "routine")["during"] >= 1
    assert R.collisions(paired, "routine")["during"] == 0


def test_target_check_flags_misses():
    stats = {"region_transitions_per_resident_day": 42.6 * 1.2, "relocations_per_personal_object_day": 6.56,
             "within_region_share": 0.526 * 0.9, "terminal_collisions": 0}
    t = R.target_check(stats)
    assert not t["region_transitions_per_resident_day"]["ok"]
    assert t["relocations_per_personal_object_day"]["ok"] and t["within_region_share"]["ok"]
    assert t["terminal_collisions"]["ok"]


def test_fairness_report(paired):
    f = R.fairness(paired)
    assert f["objects_with_equal_moves"] == f["objects"]
    for key in ("dwell", "visible"):
        assert {"routine_median", "random_median", "ks", "decile_rel_diff", "ok"} <= set(f[key])


def test_learnability_predictors_on_a_synthetic_world(paired):
    """A world where object 0 sits on receptacle B from 9 to 15 h every day and on A otherwise:
    the time-of-day predictor must win. In the control the object toggles between A and B once
    a day at a uniform random time, so where it went carries no time-of-day information."""
    import copy

    o = paired.profile.objects[0]
    a_rec = o.home_rec
    b_rec = next(r for r in o.legal if r != a_rec)
    s_a, s_b = o.home_slot, int(paired.space.rec_slots[(b_rec, o.size)][0])
    g = np.random.Generator(np.random.PCG64(0))  # test-local randomness, not library code
    for timed, expect_gain in ((True, True), (False, False)):
        rows = []
        for d in range(90):
            if timed:
                rows.append((d * W.DAY + 9 * W.HOUR, 0, b_rec, s_b, 0, 0, "eating", 0))
                rows.append((d * W.DAY + 15 * W.HOUR, 0, a_rec, s_a, 0, 0, "eating", 0))
            else:
                to_b = d % 2 == 0
                rows.append((d * W.DAY + float(g.uniform(6, 23)) * W.HOUR, 0, b_rec if to_b else a_rec,
                             s_b if to_b else s_a, 0, 0, "eating", 0))
        pw = copy.copy(paired)
        pw.days = 90
        pw.worlds = {"routine": W.World("routine", W.EventLog.from_rows(rows), {})}
        res = R.learnability(pw, "routine", objects=np.array([0]))
        assert (res["gain"] > 0.2) == expect_gain, (timed, res)


def _with_worlds(paired, routine_rows, random_rows, days=90):
    import copy

    pw = copy.copy(paired)
    pw.days = days
    pw.worlds = {"routine": W.World("routine", W.EventLog.from_rows(routine_rows), {}),
                 "random": W.World("random", W.EventLog.from_rows(random_rows), {})}
    return pw


def _two_places(paired, regime=None):
    o = next(x for x in paired.profile.objects if regime is None or x.regime == regime)
    b_rec = next(r for r in o.legal if r != o.home_rec)
    return o, b_rec, int(paired.space.rec_slots[(b_rec, o.size)][0])


def test_occupancy_distance_by_hand(paired):
    """Object 0 rests on B from 9 to 15 h every day in the routine world (a quarter of the
    time); in the control it goes to B once, at 09:00 on day 0, and stays: TV = 0.996 - 0.25."""
    o, b_rec, s_b = _two_places(paired)
    days = 90
    timed = [row for d in range(days) for row in (
        (d * W.DAY + 9 * W.HOUR, o.index, b_rec, s_b, 0, 0, "eating", 0),
        (d * W.DAY + 15 * W.HOUR, o.index, o.home_rec, o.home_slot, 0, 0, "eating", 0))]
    once = [(9 * W.HOUR, o.index, b_rec, s_b, 0, 0, "eating", 0)]
    same = R.occupancy_distance(_with_worlds(paired, timed, timed))
    assert same["per_regime"][o.regime]["max_tv"] == 0.0
    pw = _with_worlds(paired, timed, once)
    assert R.occupancy(pw, "routine", o.index)[b_rec] == pytest.approx(0.25)
    moved = R.occupancy_distance(pw)
    expect = (days * W.DAY - 9 * W.HOUR) / (days * W.DAY) - 0.25
    assert moved["per_regime"][o.regime]["max_tv"] == pytest.approx(expect, abs=1e-4)
    assert moved["per_regime"][o.regime]["max_category"] == o.category


def _banding(pw):
    return R.time_banding(R.realized_stats(pw, "routine"), R.realized_stats(pw, "random"))


def test_time_banding_separates_clock_bound_moves(paired):
    """A routine object moved at 09:00 and 15:00 every day has 1 bit of hour entropy; moved at
    uniform hours it has about log2(17); only the first world passes the banding check."""
    o, b_rec, s_b = _two_places(paired, "routine")
    g = np.random.Generator(np.random.PCG64(3))  # test-local randomness, not library code
    rows = lambda hours: [(d * W.DAY + h * W.HOUR, o.index, rec, slot, 0, 0, "eating", 0)  # noqa: E731
                          for d in range(90) for h, rec, slot in zip(hours(d), (b_rec, o.home_rec), (s_b, o.home_slot),
                                                                   strict=True)]
    banded = rows(lambda d: (9.0, 15.0))
    spread = rows(lambda d: tuple(sorted(g.uniform(6.0, 23.0, 2))))
    tb = _banding(_with_worlds(paired, banded, spread))
    assert tb["routine"]["routine"] == pytest.approx(1.0)
    assert tb["random"]["routine"] > 3.8
    assert tb["ok"] and tb["routine_objects_gap_bits"] > 2.5
    assert not _banding(_with_worlds(paired, spread, banded))["ok"]
    assert R.hour_entropy_bits(np.zeros(24)) is None


def test_heatmap_png(paired, tmp_path):
    m = R.change_density(paired, "routine")
    assert m.shape == (DAYS, 24) and m.sum() == R.realized_stats(paired, "routine")["relocations"]
    path = R.write_heatmaps(paired, tmp_path / "heat.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_grounding_ks():
    rng = np.random.Generator(np.random.PCG64(1))
    same = {"eating": rng.lognormal(6.5, 0.9, 400)}
    fake = type("PW", (), {})()
    fake.activities = W.Activities(resident=np.zeros(400, dtype=np.int64), activity=np.array(["eating"] * 400, dtype=object),
                                   start=np.zeros(400), end=same["eating"].copy(), region=np.zeros(400, dtype=np.int64),
                                   meal=np.array([""] * 400, dtype=object), kind=np.array(["activity"] * 400, dtype=object))
    g = R.grounding(fake, {"eating": rng.lognormal(6.5, 0.9, 400)}, label="same law")
    assert g["activities"]["eating"]["ks"] < 0.12
    g2 = R.grounding(fake, {"eating": rng.lognormal(8.0, 0.9, 400)}, label="other law")
    assert g2["activities"]["eating"]["ks"] > 0.4


def test_report_formats(paired, tmp_path):
    rep = R.build_report(paired, out_dir=tmp_path)
    text = R.format_report(rep)
    for key in ("region_transitions_per_resident_day", "paired-world fairness", "marginal placement", "time banding",
                "learnability", "parameters"):
        assert key in text
    assert (tmp_path / "change_density_routine_vs_random.png").is_file()


@pytest.mark.slow
def test_grounding_against_real_aras_traces():
    real, label = R.aras_heldout_durations((25, 30))
    assert "toileting" in real and len(real["toileting"]) > 20
    assert "ARAS" in label


@pytest.mark.slow
def test_learnability_on_the_real_default_house():
    inp = H.load_inputs(None, None)
    prof = H.draw_household(inp.priors, inp.space, root_seed=20260101, scene_id=inp.scene_id)
    pw = W.generate(prof, inp.space, inp.priors, root_seed=20260101, days=90)
    margin = float(W.definitions()["learnability_margin"])
    routine, random = R.learnability(pw, "routine"), R.learnability(pw, "random")
    assert routine["gain"] >= margin, routine
    assert random["gain"] <= margin, random
