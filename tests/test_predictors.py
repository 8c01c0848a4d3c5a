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
P = BaselineParams(smoothing=0.25, last_seen_mass=0.95, hour_bin_h=2.0, backoff_weight=2.0, min_seen_confidence=0.5)


def _obs(eid: str, t: float, state: str, outcome: str = "seen", confidence: float = 0.9) -> dict:
    """A public ``observation`` row (every public column of schemas/observation.schema.json)."""
    return {"evidence_id": eid, "household_id": HH, "t": t, "object_id": OBJ, "state_id": state,
            "outcome": outcome, "confidence": confidence, "coverage": 1.0, "new_coverage": 1.0,
            "camera_pose": [0.0, 0.0, 1.2, 0.0, -0.5], "source": "patrol", "frame_id": None}


def _episode(eid: str, query_time: float, history: list[str], candidates=(A, B, C)) -> dict:
    return {"episode_id": eid, "household_id": HH, "object_id": OBJ, "query_time": query_time,
            "candidate_states": [*candidates, "unknown"], "history_evidence_ids": history}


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
