"""The shared observation model on a real catalog house (evo-house-000)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from evoworld_build import observation as ob
from evoworld_build import params
from evoworld_build.errors import ConfigError, SchemaError
from tests.patrol_fixtures import small_house_index, synthetic_world


@pytest.fixture(scope="module")
def index():
    return small_house_index()


@pytest.fixture(scope="module")
def model(index):
    return ob.ObservationModel(index)


def _best_view(model: ob.ObservationModel, index) -> tuple[ob.ViewGeometry, int]:
    """A rank-0 viewpoint geometry and the slot it sees best."""
    rows = np.flatnonzero(index.viewpoints["rank"].to_numpy() == 0)
    geoms = model.viewpoint_geometry(rows)
    g = max(geoms, key=lambda x: x.slot_vis.max())
    return g, int(np.argmax(g.slot_vis))


def test_manifest_values_have_provenance_and_load():
    doc = params.load("observation/detector")
    for key, entry in doc.items():
        if not key.startswith("_") and key != "provenance":
            assert entry["provenance"] in {"authored", "derived", "paper"} and entry["note"]
    p = ob.DetectorParams.from_manifest()
    assert p.recall_for("keys") == p.recall_by_category["keys"]
    assert p.recall_for("laptop") == p.recall_by_size["large"]
    assert p.recall_for("no-such-category") == p.recall_default
    with pytest.raises(ConfigError, match="unknown detector parameter"):
        ob.DetectorParams.from_manifest({"recal": 1.0})


def test_viewpoint_visibility_matches_scene_index_table(index, model):
    """Visible fractions from the precomputed viewpoint path equal the SceneIndex table."""
    vp = index.viewpoints
    rows = np.flatnonzero(vp["rank"].to_numpy() < 2)[:20]
    geoms = model.viewpoint_geometry(rows)
    slot_pos = {s: i for i, s in enumerate(model.slot_ids)}
    vis = index.visibility.set_index(["viewpoint_id", "slot_id"]).visible_fraction
    checked = 0
    for r, g in zip(rows, geoms, strict=True):
        vid = vp.viewpoint_id.iloc[r]
        rec = model.rec_of[vp.receptacle_id.iloc[r]]
        assert g.coverage[rec] == pytest.approx(vp.receptacle_fraction.iloc[r])
        for (v, s), f in vis.loc[[vid]].items():
            assert g.slot_vis[slot_pos[s]] == pytest.approx(f), (v, s)
            checked += 1
    assert checked > 50


def test_live_pose_geometry_equals_precomputed(index, model):
    g, _ = _best_view(model, index)
    live = model.pose_geometry(g.pose)
    np.testing.assert_array_equal(live.bits, g.bits)
    np.testing.assert_allclose(live.slot_vis, g.slot_vis)
    np.testing.assert_allclose(live.coverage, g.coverage)


def test_detection_probability_shape():
    p = ob.DetectorParams.from_manifest()
    vis = np.array([0.0, 0.05, 0.12, 0.3, 0.6])
    prob = ob.detection_probability(vis, np.ones(5), np.ones(5), np.ones(5), p)
    assert prob[0] == 0.0 and np.all(np.diff(prob) > 0) and prob[2] == pytest.approx(0.5)
    far = ob.detection_probability(np.full(3, 0.5), np.array([1.0, 3.0, 5.0]), np.ones(3), np.ones(3), p)
    assert far[0] > far[1] > far[2]
    side = ob.detection_probability(np.full(2, 0.5), np.ones(2), np.array([1.0, 0.5]), np.ones(2), p)
    assert side[0] > side[1]


def test_detector_fires_at_the_designed_rate(index, model):
    """Empirical detection frequency of an object at a fixed slot matches its probability."""
    g, slot = _best_view(model, index)
    objects, _, _ = synthetic_world(index, n_objects=1)
    recall = objects.recall(model.detector)
    state = np.array([slot])
    p_true = ob.detection_probability(g.slot_vis[[slot]], g.slot_range[[slot]], g.slot_angle_cos[[slot]], recall,
                                      model.detector)[0]
    n = 2000
    hits = 0
    for k in range(n):
        det = model.detect(g, state, recall, root_seed=3, stream_key="hh", view_key=f"v{k}")
        hits += int(((det.obj == 0) & ~det.false_alarm).any())
    sd = np.sqrt(n * p_true * (1 - p_true))
    assert abs(hits - n * p_true) < 4 * sd + 1
    assert hits < n  # a fully visible object is still missed sometimes


def test_false_alarms_at_the_designed_rate(index, model):
    """Reports of objects that are not there occur at rate x C per (object, looked-at state)."""
    g, _ = _best_view(model, index)
    objects, _, _ = synthetic_world(index, n_objects=40)
    recall = objects.recall(model.detector)
    state = np.full(len(objects), ob.UNPLACED)  # everything carried: every report is false
    looked = g.coverage >= model.detector.min_report_coverage
    expected_per_view = float((g.coverage[looked]).sum() * model.detector.false_alarm_rate * len(objects))
    n = 3000
    count = 0
    for k in range(n):
        det = model.detect(g, state, recall, root_seed=4, stream_key="hh", view_key=f"fa{k}")
        assert det.false_alarm.all() and (det.true_vis == 0).all()
        assert looked[det.rec].all()
        count += len(det.obj)
    mean = n * expected_per_view
    assert count > 0
    assert abs(count - mean) < 4 * np.sqrt(mean) + 1


def test_noise_does_not_depend_on_call_order(index):
    objects, initial, _ = synthetic_world(index, n_objects=25)
    tl = ob.WorldTimeline.from_tables(index, objects, initial, None)
    state = tl.state_at(0.0)
    rows = np.flatnonzero(index.viewpoints["rank"].to_numpy() == 0)[:6]

    def run(order):
        m = ob.ObservationModel(index)  # fresh caches each time
        recall = objects.recall(m.detector)
        geoms = dict(zip(order, m.viewpoint_geometry(order), strict=True))
        return {r: m.detect(geoms[r], state, recall, root_seed=9, stream_key="hh", view_key=f"view-{r}")
                for r in order}

    a, b = run(list(rows)), run(list(rows[::-1]))
    for r in rows:
        for field in ("obj", "rec", "confidence", "false_alarm", "true_vis", "object_vis"):
            np.testing.assert_array_equal(getattr(a[r], field), getattr(b[r], field))
    # and the noise is real: another view identity gives other draws
    m = ob.ObservationModel(index)
    g = m.viewpoint_geometry([rows[0]])[0]
    recall = objects.recall(m.detector)
    confs = {tuple(np.round(m.detect(g, state, recall, root_seed=9, stream_key="hh", view_key=f"k{k}").confidence, 9))
             for k in range(20)}
    assert len(confs) > 1


def test_notseen_confidence_uses_public_features_only(index, model):
    g, slot = _best_view(model, index)
    objects, _, _ = synthetic_world(index, n_objects=2)
    recall = objects.recall(model.detector)
    rec = np.array([model.slot_rec[slot]] * 2)
    conf = model.notseen_confidence(g, rec, recall)
    # the same whatever the world holds: the function never sees a world state
    assert conf.shape == (2,) and np.all((conf > 0) & (conf < 1))
    expected = ob.expected_detection(g.coverage[rec], g.range_m[rec], g.angle_cos[rec], recall, model.detector)
    np.testing.assert_allclose(conf, expected)


def test_timeline_state_and_errors(index):
    objects, initial, events = synthetic_world(index, n_objects=10, days=1, moves_per_day=20)
    tl = ob.WorldTimeline.from_tables(index, objects, initial, events)
    slot_of = {s: i for i, s in enumerate(index.slots.slot_id)}
    obj_of = objects.index_of()
    t_all = events["t"].to_pylist()
    o_all = events["object_id"].to_pylist()
    s_all = events["slot_id"].to_pylist()
    for t in (0.0, t_all[5], t_all[5] - 1e-6, 86399.0, 10.0):  # includes a backwards query
        expect = np.array([slot_of[initial[o]] for o in objects.object_ids])
        for te, o, s in zip(t_all, o_all, s_all, strict=True):
            if te <= t:
                expect[obj_of[o]] = ob.UNPLACED if s is None else slot_of[s]
        np.testing.assert_array_equal(tl.state_at(t), expect)
    bad = dict(initial)
    bad[objects.object_ids[0]] = "no-such-slot"
    with pytest.raises(SchemaError, match="initial slot is not in the scene index"):
        ob.WorldTimeline.from_tables(index, objects, bad, events)
    col = events.schema.get_field_index("slot_id")
    bad_events = events.set_column(col, "slot_id", pa.array(["nowhere", *s_all[1:]], pa.string()))
    with pytest.raises(SchemaError, match="world event slot is not in the scene index"):
        ob.WorldTimeline.from_tables(index, objects, initial, bad_events)


def test_agent_reports_cover_every_looked_state(index, model):
    """The evaluation environment's call: one report per looked-at state of the asked object."""
    g, slot = _best_view(model, index)
    objects, _, _ = synthetic_world(index, n_objects=3)
    recall = objects.recall(model.detector)
    state = np.array([slot, ob.UNPLACED, ob.UNPLACED])
    looked = np.flatnonzero(g.coverage >= model.detector.min_report_coverage)
    seen_any = 0
    for k in range(50):
        rep = model.reports(g, state, recall, np.array([0]), root_seed=1, stream_key="hh", view_key=f"a{k}")
        assert sorted(rep["rec"].tolist()) == sorted(looked.tolist()) and (rep["obj"] == 0).all()
        own = rep["rec"] == model.slot_rec[slot]
        assert rep["true_vis"][own][0] == pytest.approx(g.slot_vis[slot]) and (rep["true_vis"][~own] == 0).all()
        seen_any += int(rep["seen"][own][0])
    assert seen_any > 0


def test_detect_many_equals_one_view_at_a_time(index, model):
    objects, initial, events = synthetic_world(index, n_objects=30, days=1, moves_per_day=40)
    tl = ob.WorldTimeline.from_tables(index, objects, initial, events)
    recall = objects.recall(model.detector)
    rows = np.flatnonzero(index.viewpoints["rank"].to_numpy() == 0)[:12]
    geoms = model.viewpoint_geometry(rows)
    times = np.linspace(1000.0, 80000.0, len(rows))
    states = np.stack([tl.state_at(t) for t in times])
    keys = [f"k{i}" for i in range(len(rows))]
    many = model.detect_many(geoms, states, recall, root_seed=2, stream_key="hh", view_keys=keys)
    n_fa = 0
    for g, st, k, d in zip(geoms, states, keys, many, strict=True):
        one = model.detect(g, st, recall, root_seed=2, stream_key="hh", view_key=k)
        for field in ("obj", "rec", "confidence", "false_alarm", "true_vis", "object_vis"):
            np.testing.assert_array_equal(getattr(one, field), getattr(d, field))
        n_fa += int(d.false_alarm.sum())
    # the high-rate path is exercised too
    hot = ob.ObservationModel(index, ob.DetectorParams.from_manifest({"false_alarm_rate": 0.05}))
    hot_geoms = hot.viewpoint_geometry(rows)
    many = hot.detect_many(hot_geoms, states, recall, root_seed=2, stream_key="hh", view_keys=keys)
    assert sum(int(d.false_alarm.sum()) for d in many) > 0
    for g, st, k, d in zip(hot_geoms, states, keys, many, strict=True):
        one = hot.detect(g, st, recall, root_seed=2, stream_key="hh", view_key=k)
        for field in ("obj", "rec", "confidence", "false_alarm", "true_vis"):
            np.testing.assert_array_equal(getattr(one, field), getattr(d, field))


def test_rng_streams_equal_the_seed_tree():
    """The patrol's per-view generator shortcut is the seed tree's own generator."""
    from evoworld_build.seeding import rng, rng_streams

    streams = rng_streams(123456789)
    for key in ("observation|hh|patrol|1234.5|vp_a", "activity-observation|hh_x|v7", ""):
        a, b = streams(key), rng(123456789, key)
        assert np.array_equal(a.random(7), b.random(7)) and a.poisson(3.0) == b.poisson(3.0)


def test_resident_detector_is_the_object_detector_form(index, model):
    """A visible resident is reported at the rate of detection_probability (person recall,
    visible fraction of the body points, range, angle); labels are confused at the authored
    rate; ids are the tracker's public ones."""
    from evoworld_build import schemas

    region = sorted({str(r) for r in index.receptacles.region_id if r})[0]
    rows = [{"household_id": "hh", "resident_id": "res_private_0", "stay_index": 0, "day": 0, "t_start": 0.0,
             "t_end": 86400.0, "region_id": region, "room_type": region, "activity": "reading", "meal": None,
             "kind": "activity", "counted": True}]
    tl = ob.ResidentTimeline.from_table(index, schemas.table_from_rows("resident_event", rows), root_seed=3,
                                        household_id="hh")
    assert tl.entity_ids[0].startswith("rs_") and "res_private_0" not in tl.entity_ids[0]
    det = ob.ResidentDetector(model, tl)
    anchor = int(tl.stays[0]["anchor"][0])
    # a viewpoint that sees the resident's body (the one whose floor point is the anchor cannot)
    vp = index.viewpoints[["x", "y", "z", "yaw", "pitch"]].to_numpy(dtype=np.float64)
    det._visibility(vp, [(v, anchor) for v in range(len(vp))])
    vis = np.array([det._vis[(vp[v].tobytes(), anchor)] for v in range(len(vp))])
    v = int(np.argmax(vis))
    assert vis[v] > 0 and (vis == 0).sum() > 0  # seen from some views, hidden from others
    n = 3000
    reps = det.detect_route(np.repeat(vp[v:v + 1], n, axis=0), np.full(n, 3600.0), [np.zeros(0, int)] * n,
                            root_seed=3, stream_key="hh", view_keys=[f"k{i}" for i in range(n)])
    p = model.detector
    rel = det.centre[anchor] - vp[v, :3]
    fwd = ob.visibility.camera_axes(vp[v:v + 1, 3], vp[v:v + 1, 4])[0][0]
    expect = ob.detection_probability(np.array([vis[v]]), np.array([np.linalg.norm(rel)]),
                                      np.array([rel @ fwd / np.linalg.norm(rel)]), np.array([p.person_recall]), p)[0]
    true_hits = [r for r in reps if len(r) and r.true_vis[0] > 0]
    rate = len(true_hits) / n
    assert abs(rate - expect) < 4 * np.sqrt(expect * (1 - expect) / n) + 1e-9
    wrong = np.mean([r.activity[0] != "reading" for r in true_hits])
    assert abs(wrong - p.activity_confusion_rate) < 0.05
    assert all(r.region[0] == region for r in true_hits)
