"""The patrol on a real catalog house: what it reports, what it may know, determinism."""

from __future__ import annotations

import inspect

import numpy as np
import pyarrow as pa
import pytest

from evoworld_build import observation as ob
from evoworld_build import parquet_io, patrol, schemas
from evoworld_build.errors import UsageError, VisibilityError
from tests.patrol_fixtures import small_house_index, synthetic_world

SEED = 11
DAYS = 3


@pytest.fixture(scope="module")
def index():
    return small_house_index()


@pytest.fixture(scope="module")
def shared(index):
    """Model and map shared by the runs (as the build shares them across paired worlds)."""
    model = ob.ObservationModel(index)
    params = patrol.PatrolParams.from_manifest()
    pmap = patrol.PatrolMap.build(index, model, params, model.state_ids(SEED))
    return model, params, pmap


def _run(index, shared, timeline, world_id="wld_a", days=DAYS, seed=SEED):
    model, params, pmap = shared
    return patrol.patrol_world(index, timeline, root_seed=seed, world_id=world_id, household_id="hh_test",
                               days=days, params=params, model=model, pmap=pmap)


@pytest.fixture(scope="module")
def world(index):
    objects, initial, events = synthetic_world(index, n_objects=30, days=DAYS, moves_per_day=40)
    return objects, initial, events


@pytest.fixture(scope="module")
def result(index, shared, world):
    objects, initial, events = world
    return _run(index, shared, ob.WorldTimeline.from_tables(index, objects, initial, events))


def test_policy_signature_takes_no_world():
    """By construction: the policy's inputs are the public map, clock, memory and parameters."""
    sig = inspect.signature(patrol.plan_route)
    assert list(sig.parameters) == ["pmap", "patrol", "t_start", "memory", "params"]
    mem_fields = set(patrol.PatrolMemory.__dataclass_fields__)
    assert mem_fields == {"n_states", "state_index", "rules", "tracked_k", "t_inspected", "last_state",
                          "seen_states", "change_t"}
    map_fields = set(patrol.PatrolMap.__dataclass_fields__)
    assert map_fields == {"vp_rows", "viewpoint_ids", "poses", "cover", "travel_m", "dock", "state_ids"}
    src = inspect.getsource(patrol.plan_route) + inspect.getsource(patrol.PatrolMemory)
    for hidden in ("timeline", "state_at", "world_id", "slot_rec", "true_visible"):
        assert hidden not in src


def test_public_rows_hold_detector_reports_not_oracle(result, tmp_path):
    pub, priv = result.public, result.private
    assert set(pub.column_names) == set(schemas.columns_with("observation", "public"))
    assert "true_visible_fraction" not in pub.column_names and "world_id" not in pub.column_names
    parquet_io.write_table(pub, tmp_path / "pub.parquet", schema="observation", tree="public")
    with pytest.raises(VisibilityError):
        parquet_io.write_table(priv, tmp_path / "bad.parquet", schema="observation", tree="public")
    outcome = np.asarray(priv["outcome"].to_pylist())
    vis = priv["true_visible_fraction"].to_numpy()
    misses = (outcome == "notseen") & (vis > 0)  # the object is there, the detector missed it
    false_alarms = (outcome == "seen") & (vis == 0)  # reported where it is not
    assert misses.sum() > 0 and false_alarms.sum() > 0
    assert result.stats["misses"] == misses.sum() and result.stats["false_alarms"] == false_alarms.sum()
    # Confidence of a notseen row is the public estimate, the same for present and absent objects.
    conf = priv["confidence"].to_numpy()
    assert np.all((conf > 0) & (conf < 1))
    cov, dc = priv["coverage"].to_numpy(), priv["new_coverage"].to_numpy()
    assert np.all((dc <= cov + 1e-12) & (cov >= 0.05 - 1e-12) & (dc >= 0))
    assert np.all(dc[outcome == "notseen"] > 0.05)
    assert len(set(priv["evidence_id"].to_pylist())) == priv.num_rows


def test_false_alarm_share_is_as_designed(result):
    """About 2-3% of positive reports are false alarms (manifest note); never zero."""
    s = result.stats
    share = s["false_alarms"] / s["seen"]
    assert 0.002 < share < 0.08


def test_rows_are_made_at_their_time_in_the_world_as_it_was(index, shared, world, result):
    """No observation lies in the future of the clock at which it was made: every row's
    truth column is what a fresh timeline holds at the row's own time."""
    model, _, _ = shared
    objects, initial, events = world
    priv = result.private
    t = priv["t"].to_numpy()
    assert np.all(np.diff(t) >= 0) and t.max() < DAYS * 86400
    view_times = {tv for r in result.routes for tv in r.t_view}
    assert set(t.tolist()) <= view_times
    for r in result.routes:
        assert r.t_start <= (r.t_view[0] if r.t_view else r.t_end) and all(
            a < b for a, b in zip(r.t_view, r.t_view[1:], strict=False))
    fresh = ob.WorldTimeline.from_tables(index, objects, initial, events)
    obj_of = objects.index_of()
    state_rec = {s: i for i, s in enumerate(shared[2].state_ids)}
    vis = priv["true_visible_fraction"].to_numpy()
    objs, states = priv["object_id"].to_pylist(), priv["state_id"].to_pylist()
    for i in range(0, priv.num_rows, 7):
        slot = fresh.state_at(float(t[i]))[obj_of[objs[i]]]
        here = slot >= 0 and model.slot_rec[slot] == state_rec[states[i]]
        assert (vis[i] > 0) <= here  # visible only where it truly is at that instant


def test_routes_rederive_from_public_rows_alone(shared, result):
    _, params, pmap = shared
    public_only = pa.table({c: result.public[c] for c in result.public.column_names})
    # the schedule is public (published with the routes); the root seed is not needed
    schedule = patrol.patrol_schedule(params, SEED, "hh_test", DAYS)
    assert np.array_equal(schedule, result.schedule)
    again = patrol.rederive_routes(pmap, public_only, list(result.schedule), days=DAYS, params=params)
    assert again == result.routes
    assert sum(len(r.stops) for r in again) > 10 * DAYS


def test_identical_histories_give_identical_routes(index, shared, world):
    """Two worlds that differ only after t* observe the same until t* and route the same
    until the first patrol that can see the difference; afterwards the histories differ."""
    objects, initial, events = world
    t_star = 1.5 * 86400
    moved = objects.object_ids[0]
    free = sorted(set(index.slots.slot_id) - set(initial.values()) - set(events["slot_id"].drop_null().to_pylist()))
    _, _, events_b = synthetic_world(index, n_objects=30, days=DAYS, moves_per_day=40,
                                     extra_events=[(t_star, moved, free[0]), (t_star + 1, objects.object_ids[1], None)])
    a = _run(index, shared, ob.WorldTimeline.from_tables(index, objects, initial, events), world_id="wld_same")
    b = _run(index, shared, ob.WorldTimeline.from_tables(index, objects, initial, events_b), world_id="wld_same")
    before = [r for r in a.routes if r.t_start <= t_star]
    assert before and before == b.routes[:len(before)]
    cut_a = a.public.filter(pa.compute.less(a.public["t"], t_star))
    cut_b = b.public.filter(pa.compute.less(b.public["t"], t_star))
    assert cut_a.equals(cut_b)
    assert not a.public.equals(b.public)  # the change is observed: histories follow the world


def test_paired_worlds_have_different_histories(index, shared, world):
    objects, initial, events = world
    static = _run(index, shared, ob.WorldTimeline.from_tables(index, objects, initial, None), world_id="wld_s")
    routine = _run(index, shared, ob.WorldTimeline.from_tables(index, objects, initial, events), world_id="wld_r")
    assert static.routes[0] == routine.routes[0]  # same schedule and nothing observed yet
    key = lambda tab: set(zip(tab["object_id"].to_pylist(), tab["state_id"].to_pylist(),  # noqa: E731
                              tab["outcome"].to_pylist(), strict=True))
    assert key(static.public) != key(routine.public)
    # in the static world an object is only ever truly seen at its initial state
    priv = static.private
    true_seen = np.asarray(priv["outcome"].to_pylist()) == "seen"
    true_seen &= priv["true_visible_fraction"].to_numpy() > 0
    per_obj = {}
    for o, s in zip(np.asarray(priv["object_id"].to_pylist())[true_seen],
                    np.asarray(priv["state_id"].to_pylist())[true_seen], strict=True):
        per_obj.setdefault(o, set()).add(s)
    assert per_obj and all(len(v) == 1 for v in per_obj.values())


def test_same_seed_gives_byte_identical_logs(index, shared, world, result, tmp_path):
    objects, initial, events = world
    again = _run(index, shared, ob.WorldTimeline.from_tables(index, objects, initial, events))
    for name, a, b in (("public", result.public, again.public), ("private", result.private, again.private)):
        pa_, pb_ = tmp_path / f"a_{name}.parquet", tmp_path / f"b_{name}.parquet"
        parquet_io.write_table(a, pa_, schema="observation", tree=name)
        parquet_io.write_table(b, pb_, schema="observation", tree=name)
        assert pa_.read_bytes() == pb_.read_bytes()
    other = _run(index, shared, ob.WorldTimeline.from_tables(index, objects, initial, events), seed=SEED + 1)
    assert not other.public.equals(result.public)


def test_schedule_is_authored_and_keyed_by_household():
    params = patrol.PatrolParams.from_manifest()
    t = patrol.patrol_schedule(params, 1, "hh_a", 3)
    assert len(t) == 3 * len(params.patrol_hours) and np.all(np.diff(t) > 0)
    nominal = np.concatenate([d * 86400 + np.asarray(params.patrol_hours) * 3600 for d in range(3)])
    assert np.all(np.abs(t - nominal) <= params.start_jitter_min * 60)
    assert np.array_equal(t, patrol.patrol_schedule(params, 1, "hh_a", 3))
    assert not np.array_equal(t, patrol.patrol_schedule(params, 1, "hh_b", 3))


def test_routes_follow_geodesics_within_budget(index, shared, result):
    _, params, pmap = shared
    for r in result.routes:
        assert r.t_end - r.t_start <= params.patrol_budget_s + 1e-6
        prev = pmap.dock
        t = r.t_start
        for stop, tv, leg in zip(r.stops, r.t_view, r.leg_m, strict=True):
            expect = 0.0 if stop == prev else index.geodesic(pmap.poses[prev, :2], pmap.poses[stop, :2])
            assert leg == pytest.approx(expect, abs=1e-6)
            assert tv == pytest.approx(t + leg / params.speed_m_s)
            t = tv + params.inspect_s
            prev = stop
        hops = list(zip((pmap.dock, *r.stops), r.stops, r.leg_m, strict=False))
        a, b, leg = next(h for h in hops if h[0] != h[1])
        path = index.shortest_path(pmap.poses[a, :2], pmap.poses[b, :2])  # the walked polyline
        assert len(path) >= 2 and np.isclose(np.linalg.norm(np.diff(path, axis=0), axis=1).sum(), leg)


def test_cli_patrol_run_writes_public_and_private_logs(index, world, tmp_path):
    from click.testing import CliRunner

    from evoworld_build import cli_patrol

    objects, initial, events = world
    idx_dir = index.save(tmp_path / "index")
    profile = {"household_id": "hh_cli", "objects": [
        {"object_id": o, "category": c, "initial_slot": initial[o]}
        for o, c in zip(objects.object_ids, objects.categories, strict=True)]}
    parquet_io.atomic_write_json(tmp_path / "profile.json", profile)
    parquet_io.write_table(events, tmp_path / "events.parquet", schema="world_event", tree="private")
    out = tmp_path / "out"
    res = CliRunner().invoke(cli_patrol.patrol_group, ["run", "--scene-index", str(idx_dir), "--profile",
                                                       str(tmp_path / "profile.json"), "--world-events",
                                                       str(tmp_path / "events.parquet"), "--out", str(out),
                                                       "--days", "1", "--seed", "5", "--frame-every", "25",
                                                       "--frame-size", "32x24"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "patrolled 1 days" in res.output
    pub = parquet_io.read_table(out / "public" / "observations.parquet", schema="observation")
    priv = parquet_io.read_table(out / "private" / "observations.parquet", schema="observation")
    assert pub.num_rows == priv.num_rows > 0 and "true_visible_fraction" not in pub.column_names
    assert set(priv["world_id"].to_pylist()) == {"wld_test"}
    frame_ids = sorted({f for f in pub["frame_id"].to_pylist() if f})
    public_frames = sorted(p.stem for p in (out / "public" / "frames").glob("*.npz"))
    assert frame_ids and set(frame_ids) <= set(public_frames)
    with np.load(out / "public" / "frames" / f"{frame_ids[0]}.npz") as z:
        assert z["depth"].shape == (24, 32) and set(z.files) == {"depth", "pose", "t"}  # no segmentation
        assert (z["depth"] > 0).any()
    with np.load(out / "private" / "frames" / f"{frame_ids[0]}.npz") as z:
        assert z["instance"].shape == (24, 32)
    doc = parquet_io.read_json(out / "public" / "patrol_routes.json")
    routes = doc["routes"]
    assert len(doc["schedule"]) == len(patrol.PatrolParams.from_manifest().patrol_hours)
    assert {r["t"] for r in routes} >= set(pub["t"].to_pylist())
    bad = CliRunner().invoke(cli_patrol.patrol_group, ["run", "--scene-index", str(idx_dir), "--profile",
                                                       str(tmp_path / "profile.json"), "--out", str(out),
                                                       "--days", "0"])
    assert isinstance(bad.exception, UsageError)


@pytest.mark.slow
def test_default_house_paired_worlds_90_days(tmp_path):
    """The default house's household (issue 5's generator), all three paired worlds, 90 days:
    routes re-derive from public rows, histories differ between worlds, nothing public is private."""
    from evoworld_build import catalog, household, params, replay, worlds

    seed = params.value("build/default", "dev_root_seed")
    index = replay.prepare(catalog.load(catalog.default_scene_id(), tmp_path / "scene"))
    priors = household.HouseholdPriors.fallback_only()
    space = household.PlacementSpace.from_scene_index(index)
    prof = household.draw_household(priors, space, root_seed=seed)
    pw = worlds.generate(prof, space, priors, root_seed=seed, days=90)
    doc = household.profile_document(prof, space, priors)
    model = ob.ObservationModel(index)
    pp = patrol.PatrolParams.from_manifest()
    pmap = patrol.PatrolMap.build(index, model, pp, model.state_ids(seed))
    assert list(pmap.state_ids) == [worlds.state_ids(pw)[space.rec_index[r]] for r in model.rec_ids]
    keys = {}
    for variant in worlds.VARIANTS:
        events = worlds.world_event_table(pw, variant)
        res = patrol.patrol_world(index, ob.WorldTimeline.from_profile(index, doc, events), root_seed=seed,
                                  world_id=worlds.world_id(pw, variant), household_id=prof.household_id, days=90,
                                  params=pp, model=model, pmap=pmap)
        assert res.stats["patrols"] == 90 * len(pp.patrol_hours)
        assert res.stats["misses"] > 0 and res.stats["false_alarms"] > 0
        assert res.public["t"].to_numpy().max() < 90 * 86400
        assert patrol.rederive_routes(pmap, res.public, res.schedule, days=90, params=pp) == res.routes
        # every seen state is a state the world events can name
        assert set(res.public["state_id"].to_pylist()) <= set(worlds.state_ids(pw))
        keys[variant] = set(zip(res.public["object_id"].to_pylist(), res.public["state_id"].to_pylist(),
                                res.public["outcome"].to_pylist(), res.public["t"].to_pylist(), strict=True))
        parquet_io.write_table(res.public, tmp_path / f"{variant}.parquet", schema="observation", tree="public")
    assert keys["static"] != keys["routine"] != keys["random"] != keys["static"]
