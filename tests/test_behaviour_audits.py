"""Behavioural audits: owner tracking, irregular independence, mobility rule, regime coverage."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from audits import behaviour as B
from evoworld_build import household as H
from evoworld_build import worlds as W
from tests.test_household import small_space

DAYS = 40


@pytest.fixture(scope="module")
def paired():
    space = small_space()
    pri = H.HouseholdPriors.fallback_only()
    prof = H.draw_household(pri, space, root_seed=21, n_residents=2)
    return W.generate(prof, space, pri, root_seed=21, days=DAYS)


def _by_check(rows):
    return {r["check"]: r for r in rows}


def test_personal_objects_do_not_track_owners(paired):
    rows = _by_check(B.personal_owner_tracking(paired))
    assert rows["personal_owner_colocation"]["passed"], rows
    assert rows["personal_carried_share"]["passed"], rows
    assert rows["personal_owner_region_vs_habit"]["passed"], rows


def test_owner_tracking_audit_fails_on_a_tracking_world(paired):
    """A world where each personal object follows its owner's region at every stay must fail."""
    pw = copy.copy(paired)
    rows, space = [], paired.space
    for o in paired.profile.objects:
        if o.regime != "personal":
            continue
        st = paired.stays
        for k in np.flatnonzero(st.resident == o.owner):
            reg = int(st.region[k])
            cand = [r for r in o.legal if int(space.rec_region[r]) == reg]
            if cand:
                rows.append((float(st.start[k]), o.index, cand[0], -1, 0, o.owner, "x", 0))
    rows.sort(key=lambda x: x[0])
    ev = W.EventLog.from_rows(rows, presorted=True)
    pw.worlds = {"routine": W.World("routine", ev, {})}
    res = _by_check(B.personal_owner_tracking(pw))
    assert not res["personal_owner_colocation"]["passed"], res["personal_owner_colocation"]


def test_irregular_destinations_do_not_depend_on_actor(paired):
    rows = _by_check(B.irregular_independence(paired))
    assert rows["irregular_actor_independence"]["passed"], rows
    assert rows["irregular_activity_independence"]["passed"], rows


def test_irregular_audit_fails_when_actor_picks_destination(paired):
    pw = copy.copy(paired)
    ev = paired.worlds["routine"].events
    _, rel = B.event_sources(paired, "routine")
    to = ev.to_rec.copy()
    for e in np.flatnonzero(rel):
        o = paired.profile.objects[int(ev.obj[e])]
        if o.regime == "irregular" and ev.actor[e] >= 0:
            to[e] = o.legal[int(ev.actor[e]) % len(o.legal)]  # each resident has its own destination
    pw.worlds = {"routine": W.World("routine", replace(ev, to_rec=to), {})}
    rows = _by_check(B.irregular_independence(pw))
    assert not rows["irregular_actor_independence"]["passed"], rows


def test_mobility_rule_runs_and_reports_per_regime(paired):
    row = B.mobility_rule(paired)[0]
    assert row["check"] == "mobility_rule_recovery"
    import json

    extra = json.loads(row["detail"].split(" | ", 1)[1])
    assert set(extra["per_regime"]) <= set(H.REGIMES)
    assert extra["per_regime"]["stable"] >= 0.8  # rare movers are told apart reliably
    f = B.mobility_features(paired, "routine", (0, DAYS - 1))
    reg = np.array([o.regime for o in paired.profile.objects])
    assert f["r_move"][reg == "stable"].mean() < f["r_move"][reg == "personal"].mean()
    # chain steps happen at activity boundaries; personal drops/returns and irregular moves mostly not
    g = {r: f["G_act"][reg == r].mean() for r in ("routine", "personal", "irregular")}
    assert g["routine"] > g["personal"] + 0.2 and g["personal"] > g["irregular"], g
    assert row["value"] >= float(B.definitions()["audit_regime_recovery_min"]), row


def test_mobility_rule_thresholds_fit_on_windows_of_the_evaluation_length():
    wins = B._train_windows((0, 79), 10)
    assert [w for w, _ in wins] == [(40, 49), (50, 59), (60, 69), (70, 79)]
    assert [ref for _, ref in wins] == [(0, 39), (0, 49), (0, 59), (0, 69)]


def test_activity_lock_gain_is_zero_for_moves_at_random_times(paired):
    """Shifting every routine move 30 min off its activity boundary removes the locking."""
    pw = copy.copy(paired)
    ev = paired.worlds["routine"].events
    pw.worlds = {"routine": W.World("routine", replace(ev, t=ev.t + 1800.0), {})}
    f = B.mobility_features(pw, "routine", (0, DAYS - 2))
    reg = np.array([o.regime for o in paired.profile.objects])
    assert abs(f["G_act"][reg == "routine"].mean()) < 0.15


def test_regime_coverage(paired):
    rows = _by_check(B.regime_coverage([paired]))
    assert rows["regime_spans_categories"]["passed"], rows
    assert rows["no_category_reveals_regime"]["passed"], rows


def test_regime_coverage_fails_when_a_category_reveals_its_regime(paired):
    pw = copy.copy(paired)
    objs = list(paired.profile.objects)
    cat = next(c for c in {o.category for o in objs} if sum(o.category == c for o in objs) >= 2)
    objs = [replace(o, regime="stable") if o.category == cat else o for o in objs]
    pw.profile = replace(paired.profile, objects=tuple(objs))
    rows = _by_check(B.regime_coverage([pw]))
    assert not rows["no_category_reveals_regime"]["passed"]
    assert cat in rows["no_category_reveals_regime"]["detail"]


def test_audit_rows_fit_the_audit_schema(paired):
    from evoworld_build import schemas

    rows = B.run([paired])
    assert {r["family"] for r in rows} == {"behaviour"}
    table = schemas.table_from_rows("audit_result", rows)
    schemas.check_table("audit_result", table)
    assert table.num_rows == len(rows)


@pytest.mark.slow
@pytest.mark.parametrize(("scene", "seed"), [(None, None), (None, 11), ("evo-house-000", None)])
def test_mobility_rule_recovers_regimes_on_real_houses(scene, seed):
    """Paper B.4 on the real default house (default seed) and two more households, 90 days,
    priors fitted from the real sources: thresholds frozen on train days, >= the bound."""
    from evoworld_build import params

    seed = int(seed if seed is not None else params.value("build/default", "dev_root_seed"))
    inp = H.load_inputs(scene, None)
    prof = H.draw_household(inp.priors, inp.space, root_seed=seed, scene_id=inp.scene_id)
    pw = W.generate(prof, inp.space, inp.priors, root_seed=seed, days=90)
    row = B.mobility_rule(pw)[0]
    assert row["passed"] and row["value"] >= float(B.definitions()["audit_regime_recovery_min"]), row


@pytest.mark.slow
def test_regimes_span_several_real_scenes():
    """Two built-in houses with priors fitted from the real sources: every regime appears in
    both scenes with several categories, and within each household no category with several
    instances reveals a regime. (Across households a single-instance category, e.g. one set of
    keys, mixes regimes only statistically: every category's authored regime weights are < 1.)"""
    from evoworld_build import catalog

    entries = [e for e in catalog.load_catalog() if e.split == "release"]
    default = catalog.default_scene_id()
    other = next(e.scene_id for e in entries if e.scene_id != default)
    worlds = []
    for k, sid in enumerate((default, other)):
        inp = H.load_inputs(sid, None)
        prof = H.draw_household(inp.priors, inp.space, root_seed=100 + k, scene_id=sid)
        worlds.append(W.generate(prof, inp.space, inp.priors, root_seed=100 + k, days=20))
    rows = _by_check(B.regime_coverage(worlds))
    assert rows["regime_spans_scenes"]["passed"] and rows["regime_spans_scenes"]["value"] == 2, rows
    assert rows["regime_spans_categories"]["passed"], rows
    for pw in worlds:
        assert _by_check(B.regime_coverage([pw]))["no_category_reveals_regime"]["passed"]
    cats = H._categories()
    assert all(max(c["regimes"].values()) / sum(c["regimes"].values()) < 1 for c in cats.values())
