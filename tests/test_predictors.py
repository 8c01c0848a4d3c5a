"""Baseline predictors: hand-computed count tables, persistence, and a fit on a real build."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from evoworld_build import evaluator, predictors
from evoworld_build.errors import ConfigError, UsageError
from evoworld_build.predictors import BaselineParams, PublicSplit
from tests.evaluation_fixtures import built_scene

HH, OBJ = "hh_test", "obj_mug"
A, B, C = "st_a", "st_b", "st_c"
P = BaselineParams(smoothing=0.25, last_seen_mass=0.95, hour_bin_h=2.0, backoff_weight=2.0, min_seen_confidence=0.5,
                   weekday_bins=(0, 0, 0, 0, 0, 1, 1), hotspot_max_gap_h=12.0,
                   role_dt_edges_s=(3600.0, 21600.0, 86400.0))
H = 3600.0
DAY = 86400.0


def _obs(eid: str, t: float, state: str, outcome: str = "seen", confidence: float = 0.9) -> dict:
    """A public ``observation`` row (every public column of schemas/observation.schema.json)."""
    return {"evidence_id": eid, "household_id": HH, "t": t, "object_id": OBJ, "state_id": state,
            "outcome": outcome, "confidence": confidence, "coverage": 1.0, "new_coverage": 1.0,
            "camera_pose": [0.0, 0.0, 1.2, 0.0, -0.5], "source": "patrol", "frame_id": None}


def _episode(eid: str, query_time: float, history: list[str], candidates=(A, B, C)) -> dict:
    return {"episode_id": eid, "household_id": HH, "object_id": OBJ, "target_category": "mug",
            "query_time": query_time, "candidate_states": [*candidates, "unknown"], "history_evidence_ids": history}


def _data() -> PublicSplit:
    """Two training histories of one world (overlapping) and sightings at known hours."""
    h = 3600.0
    rows = [_obs("e1", 8 * h, A), _obs("e2", 9 * h, A), _obs("e3", 12 * h, B),
            _obs("e4", 13 * h, B, "notseen"), _obs("e5", 20 * h, A, confidence=0.3),  # weak: not a sighting
            _obs("e6", 24 * h + 8.5 * h, A), _obs("e7", 24 * h + 12.5 * h, B), _obs("e8", 24 * h + 14 * h, "st_x")]
    history = {r["evidence_id"]: r for r in rows}
    episodes = [_episode("ep1", 14 * h, ["e1", "e2", "e3", "e4"]),
                _episode("ep2", 24 * h + 15 * h, ["e2", "e3", "e4", "e5", "e6", "e7", "e8"])]
    return PublicSplit(episodes, history)


def _fitted(cls):
    m = cls(params=P)
    m.fit_data(_data())
    return m


def test_uniform_and_last_seen_by_hand():
    ep = _episode("q", 40 * 3600.0, [])
    u = predictors.Uniform(params=P).predict(ep, [])
    assert u == {A: 0.25, B: 0.25, C: 0.25, "unknown": 0.25}
    hist = [_obs("h1", 10.0, A), _obs("h2", 20.0, B), _obs("h3", 30.0, C, confidence=0.2),
            _obs("h4", 40.0, A, "notseen"), _obs("h5", 1e9, C)]  # h5 is after the query: ignored
    ls = predictors.LastSeen(params=P).predict({**ep, "query_time": 100.0}, hist)
    assert ls[B] == pytest.approx(0.95)
    assert ls[A] == ls[C] == ls["unknown"] == pytest.approx(0.05 / 3)
    # Last sighting on a state outside the candidates: the mass goes to unknown.
    ls2 = predictors.LastSeen(params=P).predict({**ep, "query_time": 100.0}, [_obs("h", 5.0, "st_far")])
    assert ls2["unknown"] == pytest.approx(0.95)
    # No positive sighting at all: uniform.
    assert predictors.LastSeen(params=P).predict(ep, [_obs("n", 1.0, A, "notseen")]) == u


def test_object_frequency_by_hand():
    m = _fitted(predictors.ObjectFrequency)
    # Positive sightings: A at e1, e2, e6; B at e3, e7; st_x at e8 (outside the candidates).
    assert m.state_counts[f"{HH}|{OBJ}"] == {A: 3.0, B: 2.0, "st_x": 1.0}
    p = m.predict(_episode("q", 0.0, []), [])
    w = {A: 3.25, B: 2.25, C: 0.25, "unknown": 1.25}  # st_x's sighting is unknown mass
    total = sum(w.values())
    assert p == pytest.approx({k: v / total for k, v in w.items()})
    assert math.fsum(p.values()) == pytest.approx(1.0)


def test_time_frequency_by_hand():
    m = _fitted(predictors.TimeFrequency)
    base = m.object_frequency(_episode("q", 0.0, []))
    # 08:00-10:00 bin (4): A at 8:00, 9:00, 8:30 the next day -> 3 sightings of A.
    p = m.predict(_episode("q", 5 * 86400 + 9.9 * 3600, []), [])
    want = {s: (2.0 * base[s] + (3.0 if s == A else 0.0)) / (3.0 + 2.0) for s in base}
    assert p == pytest.approx(want)
    # An hour without sightings backs off to the object frequency exactly.
    assert m.predict(_episode("q", 3 * 3600.0, []), []) == pytest.approx(base)


def test_time_frequency_weekday_cells_by_hand():
    """Hour x weekday cell -> hour bin -> object frequency, each level a pseudo-count backoff."""
    rows = [_obs("w1", 8.2 * H, A), _obs("w2", DAY + 8.4 * H, A), _obs("w3", 2 * DAY + 9.1 * H, A),
            _obs("s1", 5 * DAY + 8.5 * H, C),  # Saturday (day 5): weekend bin
            _obs("n1", 3 * DAY + 15.0 * H, B)]  # another hour bin
    m = predictors.TimeFrequency(params=P)
    m.fit_data(PublicSplit([_episode("ep", 6 * DAY, [r["evidence_id"] for r in rows])],
                           {r["evidence_id"]: r for r in rows}))
    key = f"{HH}|{OBJ}"
    assert m.hour_counts[key] == {"4": {A: 3.0, C: 1.0}, "7": {B: 1.0}}
    assert m.cell_counts[key] == {"4|0": {A: 3.0}, "4|1": {C: 1.0}, "7|0": {B: 1.0}}
    assert predictors.weekday_bin(7 * DAY + 9 * H, P) == 0 and predictors.weekday_bin(13 * DAY, P) == 1
    base = m.object_frequency(_episode("q", 0.0, []))
    hour = {s: (2.0 * base[s] + {A: 3.0, C: 1.0}.get(s, 0.0)) / (4.0 + 2.0) for s in base}
    weekday = m.predict(_episode("q", 7 * DAY + 9.5 * H, []), [])  # Monday 09:30: cell 4|0
    assert weekday == pytest.approx({s: (2.0 * hour[s] + (3.0 if s == A else 0.0)) / 5.0 for s in base})
    weekend = m.predict(_episode("q", 12 * DAY + 9.5 * H, []), [])  # Saturday 09:30: cell 4|1
    assert weekend == pytest.approx({s: (2.0 * hour[s] + (1.0 if s == C else 0.0)) / 3.0 for s in base})
    assert weekend[C] > weekday[C] and weekday[A] > weekend[A]
    # The object marginal does not depend on the time: Object Frequency gives one answer.
    of = predictors.ObjectFrequency(params=P)
    of.fit_data(PublicSplit([], {r["evidence_id"]: r for r in rows}))
    assert of.predict(_episode("q", 7 * DAY + 9.5 * H, []), []) == of.predict(_episode("q", 12 * DAY + 9.5 * H, []), [])


def test_instance_hotspot_by_hand():
    m = _fitted(predictors.InstanceHotspot)
    # Chains: ep1 e1 A(8h) -> e2 A(9h) -> e3 B(12h); ep2 e2 -> e3 (counted once) -> e6 A(32.5h)
    # -> e7 B(36.5h) -> e8 st_x(38h). Dwell: A 1 + 1.5 + 6 (20.5 h gap capped at 12 h, split) + 2;
    # B 1.5 + 6 + 2 + 0.75; st_x 0.75; 5 intervals.
    key = f"{HH}|{OBJ}"
    dwell = {A: 10.5, B: 10.25, "st_x": 0.75}
    assert m.intervals[key] == 5.0
    assert m.dwell_share[key] == pytest.approx({s: v / 21.5 for s, v in dwell.items()})
    w = {A: 5 * 10.5 / 21.5 + 0.25, B: 5 * 10.25 / 21.5 + 0.25, C: 0.25, "unknown": 5 * 0.75 / 21.5 + 0.25}
    total = sum(w.values())
    assert m.predict(_episode("q", 0.0, []), []) == pytest.approx({s: v / total for s, v in w.items()})
    # Object Frequency counts sightings (A 3, B 2): a different distribution.
    assert m.predict(_episode("q", 0.0, []), []) != pytest.approx(_fitted(predictors.ObjectFrequency).predict(
        _episode("q", 0.0, []), []))


def test_instance_hotspot_uses_only_the_target_instance():
    """Rows of other objects (even inside the target's episode history) never enter its table."""
    data = _data()
    other = [{**_obs("o1", 10 * H, C), "object_id": "obj_other"}, {**_obs("o2", 11 * H, C), "object_id": "obj_other"},
             {**_obs("o3", 30 * H, A), "object_id": "obj_other"}]
    hist = dict(data.history) | {r["evidence_id"]: r for r in other}
    eps = [{**data.episodes[0], "history_evidence_ids": [*data.episodes[0]["history_evidence_ids"], "o1", "o2"]},
           data.episodes[1],
           {**_episode("ep3", 40 * H, ["o1", "o2", "o3"]), "object_id": "obj_other"}]
    m = predictors.InstanceHotspot(params=P)
    m.fit_data(PublicSplit(eps, hist))
    ref = _fitted(predictors.InstanceHotspot)
    key = f"{HH}|{OBJ}"
    assert m.dwell_share[key] == ref.dwell_share[key] and m.intervals[key] == ref.intervals[key]
    assert f"{HH}|obj_other" in m.dwell_share
    # ...while a change to the target's own trajectory changes it.
    moved = {**data.history, "e6": {**data.history["e6"], "state_id": C}}
    m2 = predictors.InstanceHotspot(params=P)
    m2.fit_data(PublicSplit(data.episodes, moved))
    assert m2.dwell_share[key] != ref.dwell_share[key]


def test_history_roles_and_counts_by_hand():
    hist = [_obs("r1", 1 * H, A), _obs("r2", 2 * H, B, "notseen"), _obs("r3", 3 * H, B), _obs("r4", 4 * H, C, "notseen"),
            _obs("r5", 9 * H, A, confidence=0.2)]  # weak: a look, not a sighting
    roles, dtb = predictors.candidate_roles([A, B, C, "st_d", "unknown"], hist, 10 * H, P)
    assert roles == {B: "last", A: "seen", C: "viewed", "st_d": "never", "unknown": "unknown"}
    assert dtb == "2"  # 7 h since the last sighting: the 6-24 h bin
    assert predictors.candidate_roles([A, "unknown"], [], 10 * H, P)[1] == "none"
    m = _fitted(predictors.HistoryRole)
    # Pseudo-queries (see the module): e1 none/never; e2, e3 bin 1 from last A; e6 bin 2 (20.5 h after B),
    # a 'seen' hit; e7 bin 1 'seen' hit; e8 (st_x, outside the candidates) an 'unknown' hit.
    want = {"none": {"never": [1.0, 3.0], "unknown": [0.0, 1.0]},
            "1": {"last": [1.0, 4.0], "seen": [1.0, 2.0], "never": [1.0, 6.0], "unknown": [1.0, 4.0]},
            "2": {"last": [0.0, 1.0], "seen": [1.0, 1.0], "never": [0.0, 1.0], "unknown": [0.0, 1.0]}}
    assert m.role_counts == {"*": want, "mug": want}
    ep = _episode("q", 40 * H, [])
    p = m.predict(ep, [_obs("h1", 39 * H, A), _obs("h2", 38 * H, B)])  # last A 1 h ago (bin 1), B seen
    q_all = {r: (h + 0.25) / (n + 0.5) for r, (h, n) in want["1"].items()}
    q = {r: (h + 2.0 * q_all[r]) / (n + 2.0) for r, (h, n) in want["1"].items()}
    w = {A: q["last"], B: q["seen"], C: q["never"], "unknown": q["unknown"]}
    assert p == pytest.approx({s: v / sum(w.values()) for s, v in w.items()})
    # Nothing is keyed by household, object or state: another home's episode gets the same rates.
    other = {**ep, "household_id": "hh_other", "object_id": "obj_x", "candidate_states": ["st_1", "st_2", "unknown"]}
    p2 = m.predict(other, [{**_obs("h1", 39 * H, "st_1"), "object_id": "obj_x"}])
    w2 = {"st_1": q["last"], "st_2": q["never"], "unknown": q["unknown"]}
    assert p2 == pytest.approx({s: v / sum(w2.values()) for s, v in w2.items()})


def test_markov_pairs_by_hand_and_deduplicated():
    m = _fitted(predictors.Markov)
    # Chains: ep1 e1 A -> e2 A -> e3 B; ep2 e2 A -> e3 B -> e6 A -> e7 B -> e8 st_x.
    # The pair (e2, e3) appears in both histories and is counted once.
    assert m.transition_counts[f"{HH}|{OBJ}"] == {A: {A: 1.0, B: 2.0}, B: {A: 1.0, "st_x": 1.0}}
    ep = _episode("q", 100.0, [])
    base = m.object_frequency(ep)
    p = m.predict(ep, [_obs("h", 50.0, A)])
    want = {s: (2.0 * base[s] + {A: 1.0, B: 2.0}.get(s, 0.0)) / (3.0 + 2.0) for s in base}
    assert p == pytest.approx(want)
    # No sighting in the episode's history: the object frequency.
    assert m.predict(ep, []) == pytest.approx(base)


def test_training_labels_count_once_per_query_and_history():
    data = _data()
    h = 3600.0
    # Two protocols of one query in one world (same query and history): one label. A third
    # episode of another query is labelled 'unknown'; an unlabelled one (val/test) adds nothing.
    lab = {"query_id": "q1", "label_state": C}
    data.episodes += [{**_episode("ep3", 15 * h, ["e1", "e2", "e3"]), **lab},
                      {**_episode("ep4", 15 * h, ["e1", "e2", "e3"]), **lab},
                      {**_episode("ep5", 24 * h + 9 * h, ["e6"]), "query_id": "q2", "label_state": "unknown"},
                      {**_episode("ep6", 24 * h + 9 * h, ["e6"]), "query_id": "q3", "label_state": None}]
    ex = predictors.labelled_examples(data, P)
    assert [(e.t, e.state, e.last_seen) for e in ex] == [(15 * h, C, B), (33 * h, "unknown", A)]
    of = predictors.ObjectFrequency(params=P)
    of.fit_data(data)
    assert of.state_counts[f"{HH}|{OBJ}"] == {A: 3.0, B: 2.0, C: 1.0, "st_x": 1.0, "unknown": 1.0}
    tf = predictors.TimeFrequency(params=P)
    tf.fit_data(data)
    assert tf.hour_counts[f"{HH}|{OBJ}"]["7"] == {C: 1.0, "st_x": 1.0}  # 15:00 (and e8 at 14:00 the next day)
    assert tf.hour_counts[f"{HH}|{OBJ}"]["4"] == {A: 3.0, "unknown": 1.0}  # 09:00 the next day
    mk = predictors.Markov(params=P)
    mk.fit_data(data)
    assert mk.transition_counts[f"{HH}|{OBJ}"] == {A: {A: 1.0, B: 2.0, "unknown": 1.0},
                                                    B: {A: 1.0, C: 1.0, "st_x": 1.0}}


@pytest.mark.parametrize("name", sorted(predictors.PREDICTORS))
def test_save_load_roundtrip(tmp_path, name):
    m = _fitted(predictors.PREDICTORS[name])
    path = m.save(tmp_path / f"{name}.json")
    back = predictors.load_model(path)
    assert type(back) is type(m) and back.to_dict() == m.to_dict()
    ep = _episode("q", 12.3 * 3600, [])
    hist = [_obs("h", 100.0, B)]
    assert back.predict(ep, hist) == m.predict(ep, hist)
    assert path.read_bytes() == back.save(tmp_path / "again.json").read_bytes()


def test_model_file_errors_name_the_problem(tmp_path):
    with pytest.raises(UsageError, match="not found"):
        predictors.load_model(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad.json:1: baseline model file is not JSON"):
        predictors.load_model(bad)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"format": "something-else"}), encoding="utf-8")
    with pytest.raises(ConfigError, match="evoworld-baseline-predictor"):
        predictors.load_model(other)
    with pytest.raises(UsageError, match="unknown baseline predictor"):
        predictors.predictor_class("oracle")


# -- a real build ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene() -> Path:
    return built_scene()


@pytest.fixture(scope="module")
def public_only(scene, tmp_path_factory) -> Path:
    """A copy of the build holding only its public tree (what a researcher has)."""
    out = tmp_path_factory.mktemp("public-only") / scene.name
    shutil.copytree(scene / "public", out / "public")
    return out


@pytest.mark.parametrize("name", sorted(predictors.PREDICTORS))
def test_fit_reads_only_the_public_tree(scene, public_only, name):
    full = predictors.fit(name, scene)
    pub = predictors.fit(name, public_only)
    assert full.to_dict()["state_counts"] == pub.to_dict()["state_counts"]
    assert {k: v for k, v in full.to_dict().items() if k != "fitted_on"} == \
        {k: v for k, v in pub.to_dict().items() if k != "fitted_on"}
    assert full.fitted_on["split"] == "train" and full.fitted_on["history_rows"] > 0


def test_predictions_on_real_test_episodes_score_through_the_evaluator(scene, tmp_path):
    data = predictors.load_public(scene, "test", ("P",))
    assert data.episodes
    results = {}
    for name in sorted(predictors.PREDICTORS):
        model = predictors.fit(name, scene)
        for ep in data.episodes:
            belief = model.predict(ep, data.history_of(ep))
            assert set(belief) == set(ep["candidate_states"])
            assert math.fsum(belief.values()) == pytest.approx(1.0, abs=1e-9)
            assert min(belief.values()) > 0.0  # smoothed: never the NLL floor
        path = predictors.write_predictions(model, scene, "test", tmp_path / f"{name}.parquet")
        results[name] = evaluator.evaluate_predictions(scene, "test", path)["overall"]
    # Uniform ties every candidate: its Top-1 credit is 1 / |candidates| on average (< 0.2 here).
    assert results["uniform"]["Top-1"]["value"] < 0.2
    # The history carries information: Last Seen beats Uniform on Top-1 and NLL.
    assert results["last_seen"]["Top-1"]["value"] > results["uniform"]["Top-1"]["value"]
    assert results["last_seen"]["NLL"]["value"] < results["uniform"]["NLL"]["value"]


def test_last_seen_is_right_in_static_worlds(scene, tmp_path):
    """In a static world nothing moves: the last positive sighting is the current state
    (up to detector false alarms)."""
    pe = evaluator.p_episodes(scene, "test")
    model = predictors.LastSeen()
    path = predictors.write_predictions(model, scene, "test", tmp_path / "ls.parquet")
    res = evaluator.evaluate_predictions(scene, "test", path)
    static = res["strata"]["world_variant"]["static"]
    assert static["_episodes"]["value"] > 0
    assert static["Top-1"]["value"] >= 0.9, static
    assert len(pe.ids) == res["episodes"]


def test_fit_opens_only_public_train_files(scene, monkeypatch):
    """Every file a baseline fit opens is under ``<scene>/public/train/`` (mirrors the belief test)."""
    opened: list[Path] = []
    real = predictors._parts

    def spy(folder, schema):
        opened.append(Path(folder))
        return real(folder, schema)

    monkeypatch.setattr(predictors, "_parts", spy)
    for name in sorted(predictors.PREDICTORS):
        predictors.fit(name, scene)
    assert opened
    for folder in opened:
        rel = folder.resolve().relative_to(scene.resolve())
        assert rel.parts[:2] == ("public", "train"), rel


def test_time_frequency_is_time_conditioned_on_a_real_build(scene):
    """Time Frequency's answer moves with the query's hour and weekday where the training
    sightings do; Object Frequency's does not. Its cells are the raw public counts."""
    tf, of = predictors.fit("time_frequency", scene), predictors.fit("object_frequency", scene)
    data = predictors.load_public(scene, "test", ("P",))
    tv_hours, tv_of = [], []
    for ep in data.episodes:
        day = math.floor(float(ep["query_time"]) / predictors.DAY_S) * predictors.DAY_S
        by_hour = [tf.predict({**ep, "query_time": day + (h + 0.5) * H}, []) for h in range(6, 23)]
        tv_hours.append(max(0.5 * sum(abs(a[s] - b[s]) for s in a) for a in by_hour for b in by_hour))
        base = of.predict(ep, [])
        tv_of.append(max(0.5 * sum(abs(b[s] - base[s]) for s in b) for b in by_hour))
        assert all(of.predict({**ep, "query_time": day + h * H}, []) == base for h in (7, 13, 22))
    assert max(tv_hours) > 0.2, max(tv_hours)  # some object's distribution depends on the hour
    assert sum(tv_of) / len(tv_of) > 0.05  # and Time Frequency is not Object Frequency
    # The fitted cells are exactly the public positive sightings per (hour bin, weekday bin),
    # plus the train episodes' labels at their query times (once per query and history).
    train = predictors.load_public(scene, "train")
    p = tf.params
    key = max(tf.state_counts, key=lambda k: sum(tf.state_counts[k].values()))
    recount: dict[str, dict[str, float]] = {}

    def add(t, state):
        cell = recount.setdefault(predictors.calendar_cell(t, p), {})
        cell[state] = cell.get(state, 0.0) + 1.0

    for r in train.history.values():
        if f"{r['household_id']}|{r['object_id']}" == key and predictors.is_positive(r, p):
            add(float(r["t"]), r["state_id"])
    labelled = {(e["query_id"], tuple(e["history_evidence_ids"])): e for e in train.episodes
                if e["label_state"] is not None and f"{e['household_id']}|{e['object_id']}" == key}
    assert labelled  # the build's train episodes carry labels
    for e in labelled.values():
        add(float(e["query_time"]), e["label_state"])
    assert tf.cell_counts[key] == {c: dict(sorted(v.items())) for c, v in sorted(recount.items())}
    assert len({c.split("|")[1] for c in recount}) == 2  # both weekday bins are filled from 80 training days


def test_instance_hotspot_on_a_real_build_reads_only_the_instance(scene):
    """Fitting on the target instance's own episodes and rows alone gives the same table."""
    data = predictors.load_public(scene, "train")
    full = predictors.InstanceHotspot()
    full.fit_data(data)
    key = max(full.intervals, key=full.intervals.get)
    hh, obj = key.split("|")
    own = PublicSplit([e for e in data.episodes if e["object_id"] == obj and e["household_id"] == hh],
                      {k: r for k, r in data.history.items() if r["object_id"] == obj})
    alone = predictors.InstanceHotspot()
    alone.fit_data(own)
    assert alone.dwell_share == {key: full.dwell_share[key]} and alone.intervals == {key: full.intervals[key]}
    assert full.intervals[key] >= 10
    # and it is not the sighting frequency: for some instances the time shares differ from the
    # shares of sightings (a place the patrol looks at often but the object only passes through).
    gaps = []
    for k, share in full.dwell_share.items():
        counts = full.state_counts[k]
        n = sum(counts.values())
        gaps.append(max(abs(share.get(s, 0.0) - counts.get(s, 0.0) / n) for s in set(share) | set(counts)))
    assert max(gaps) > 0.05, max(gaps)
