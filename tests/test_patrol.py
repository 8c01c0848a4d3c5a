"""The patrol on a real catalog house: what it reports, what it may know, determinism."""

from __future__ import annotations

import inspect

import numpy as np
import pyarrow as pa
import pytest

from evoworld_build import observation as ob
from evoworld_build import parquet_io, patrol, schemas
from evoworld_build.errors import UsageError, VisibilityError
from tests.patrol_fixtures import small_house_index, synthetic_residents, synthetic_world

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


def _run(index, shared, timeline, world_id="wld_a", days=DAYS, seed=SEED, residents=None):
    model, params, pmap = shared
    return patrol.patrol_world(index, timeline, root_seed=seed, world_id=world_id, household_id="hh_test",
                               days=days, params=params, model=model, pmap=pmap, residents=residents)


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


def test_overlapping_patrol_windows_are_refused():
    """One robot patrols once at a time: jittered windows of consecutive patrols may not overlap."""
    from evoworld_build.errors import ConfigError

    with pytest.raises(ConfigError, match="patrol windows overlap"):
        patrol.PatrolParams.from_manifest({"patrol_hours": [8.0, 11.0], "start_jitter_min": 90.0})
    with pytest.raises(ConfigError, match="patrol windows overlap"):
        patrol.PatrolParams.from_manifest({"patrol_hours": [14.0, 8.0]})
    assert patrol.PatrolParams.from_manifest({"patrol_hours": [8.0, 14.0], "start_jitter_min": 170.0})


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
        assert z["depth"].shape == (24, 32) and set(z.files) == {"depth", "instance", "labels", "pose", "t"}
        assert (z["depth"] > 0).any()
    with np.load(out / "private" / "frames" / f"{frame_ids[0]}.npz") as z:
        assert z["instance"].shape == (24, 32) and set(z.files) == {"instance", "labels"}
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


# -- activity evidence --------------------------------------------------------------------


@pytest.fixture(scope="module")
def stays(index):
    return synthetic_residents(index, n_residents=3, days=DAYS)


@pytest.fixture(scope="module")
def with_residents(index, shared, world, stays):
    objects, initial, events = world
    return _run(index, shared, ob.WorldTimeline.from_tables(index, objects, initial, events), residents=stays)


def _activity(tab):
    return tab.filter(pa.compute.equal(tab["outcome"], ob.ACTIVITY))


def test_residents_never_steer_the_patrol(result, with_residents):
    """The policy's inputs stay public object evidence: adding residents to the world changes
    neither a route nor an object row; it only adds activity rows."""
    assert with_residents.routes == result.routes
    objects_only = with_residents.private.filter(pa.compute.not_equal(with_residents.private["outcome"], ob.ACTIVITY))
    assert objects_only.equals(result.private)
    assert with_residents.stats["activity"] == _activity(with_residents.private).num_rows > 0


def test_activity_rows_are_observed_public_evidence(index, with_residents, stays, tmp_path):
    pub, priv = _activity(with_residents.public), _activity(with_residents.private)
    parquet_io.write_table(with_residents.public, tmp_path / "pub.parquet", schema="observation", tree="public")
    # Public ids only: the tracker's opaque entity ids, never the private resident ids.
    private_ids = set(stays["resident_id"].to_pylist())
    ents = set(pub["object_id"].to_pylist())
    assert ents and not ents & private_ids and all(e.startswith("rs_") for e in ents)
    assert pub["state_id"].null_count == pub.num_rows
    assert set(pub["activity"].to_pylist()) <= set(ob.observable_activities())
    assert set(pub["region_id"].to_pylist()) <= {str(r) for r in index.receptacles.region_id if r}
    assert np.all(pub["coverage"].to_numpy() == 0) and np.all(pub["new_coverage"].to_numpy() == 0)
    # Each row was made at a patrol view, by the detector: a visible resident where they truly
    # were (label right except confusions), or a false alarm (nobody visible there).
    view_times = {tv for r in with_residents.routes for tv in r.t_view}
    assert set(pub["t"].to_pylist()) <= view_times
    timeline = ob.ResidentTimeline.from_table(index, stays, root_seed=SEED, household_id="hh_test")
    ent_of = dict(zip(timeline.entity_ids, range(len(timeline)), strict=True))
    vis = priv["true_visible_fraction"].to_numpy()
    right = wrong = 0
    for t, e, region, label, v in zip(priv["t"].to_pylist(), priv["object_id"].to_pylist(),
                                      priv["region_id"].to_pylist(), priv["activity"].to_pylist(), vis, strict=True):
        if v == 0:
            continue  # a false alarm
        r = ent_of[e]
        here = [j for rr, j in timeline.present(np.array([t]))[0] if rr == r]
        assert here, "a visible resident must be at home at the row's time"
        assert timeline.stays[r]["region"][here[0]] == region
        truth = timeline.stays[r]["activity"][here[0]]
        right, wrong = right + (label == truth), wrong + (label != truth)
    assert right > 0 and wrong / (right + wrong) < 0.35  # confusion rate 0.12
    assert with_residents.stats["activity_false_alarms"] == int((vis == 0).sum())
    # No row comes from a stay outside the home.
    assert "outside" not in set(pub["region_id"].to_pylist())


def test_routes_rederive_from_public_rows_with_activity(shared, with_residents):
    _, params, pmap = shared
    again = patrol.rederive_routes(pmap, with_residents.public, list(with_residents.schedule), days=DAYS,
                                   params=params)
    assert again == with_residents.routes


def test_activity_noise_is_seeded_per_view(index, shared, stays):
    """A view's resident reports do not depend on which other views were computed with it."""
    model, _, pmap = shared
    timeline = ob.ResidentTimeline.from_table(index, stays, root_seed=SEED, household_id="hh_test")
    times = np.linspace(9 * 3600.0, 20 * 3600.0, 40)
    poses = pmap.poses[np.arange(40) % len(pmap.poses)]
    looked = [np.flatnonzero(pmap.cover[k % len(pmap.poses)] >= 0.05) for k in range(40)]
    keys = [f"v{k}" for k in range(40)]
    full = ob.ResidentDetector(model, timeline).detect_route(poses, times, looked, root_seed=SEED,
                                                             stream_key="hh", view_keys=keys)
    rev = ob.ResidentDetector(model, timeline).detect_route(poses[::-1], times[::-1], looked[::-1],
                                                            root_seed=SEED, stream_key="hh", view_keys=keys[::-1])[::-1]
    for a, b in zip(full, rev, strict=True):
        assert a.resident.tolist() == b.resident.tolist() and a.activity.tolist() == b.activity.tolist()
        assert np.array_equal(a.confidence, b.confidence)


def test_frames_are_public_history_with_detector_instances_only(index, shared, world, tmp_path):
    """A build's frames (``observation.frames`` config): depth + pose + t of a view and the
    instance masks of what the detector reported there are public; ground truth is private."""
    objects, initial, events = world
    spec = patrol.frame_spec({"every": 9, "width": 48, "height": 36})
    assert patrol.frame_spec(None) is None and patrol.frame_spec({"every": 0}) is None
    model, params, pmap = shared
    res = patrol.patrol_world(index, ob.WorldTimeline.from_tables(index, objects, initial, events), root_seed=SEED,
                              world_id="wld_fr", household_id="hh_test", days=1, params=params, model=model,
                              pmap=pmap, frames=spec)
    assert res.frames and len(res.frames) == -(-res.stats["views"] // 9)
    n = patrol.write_frames(res.frames, tmp_path / "public", tmp_path / "private")
    assert n == len(res.frames)
    pub = res.public.to_pylist()
    object_ids = set(objects.object_ids)
    found_hidden = with_rows = 0
    for fr in res.frames:
        assert fr.frame_id.startswith("fr_") and "wld_fr" not in fr.frame_id
        rows = [r for r in pub if r["frame_id"] == fr.frame_id]  # none when the view reported nothing
        with_rows += bool(rows)
        assert {r["t"] for r in rows} <= {fr.t}
        assert all(np.allclose(r["camera_pose"], fr.pose) for r in rows)
        with np.load(tmp_path / "public" / f"{fr.frame_id}.npz") as z:
            inst, labels = z["instance"], z["labels"].tolist()
            assert z["depth"].shape == (36, 48) and z["t"][0] == fr.t and np.allclose(z["pose"], fr.pose)
        with np.load(tmp_path / "private" / f"{fr.frame_id}.npz") as z:
            truth, truth_labels = z["instance"], z["labels"].tolist()
        assert labels == truth_labels
        shown = {labels[i] for i in np.unique(inst[inst >= 0])} & object_ids
        seen_here = {r["object_id"] for r in rows if r["outcome"] == "seen"}
        assert shown <= seen_here  # an object is labelled only where the detector reported it
        in_truth = {truth_labels[i] for i in np.unique(truth[truth >= 0])} & object_ids
        found_hidden += len(in_truth - shown)
        assert np.array_equal(inst >= 0, (truth >= 0) & (inst >= 0))
    assert found_hidden > 0  # the ground truth shows objects the detector missed: private
    assert with_rows >= len(res.frames) // 2
