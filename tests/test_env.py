"""The high-level environment on a real build: travel, views, budgets, EXPLORE, N4 dynamics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evoworld_build import evaluator, schemas
from evoworld_build.env import HighLevelEnv, SceneWorld
from evoworld_build.errors import EvaluationError
from evoworld_build.metrics import MetricParams
from evoworld_build.queries import TaskParams
from tests.evaluation_fixtures import built_scene

PRIVATE_KEYS = set(schemas.columns_with("episode_private", "private")) - {"episode_id"}


@pytest.fixture(scope="module")
def scene():
    return built_scene()


@pytest.fixture(scope="module")
def world(scene):
    return SceneWorld.load(scene, evaluator.dev_root_seed())


@pytest.fixture(scope="module")
def episodes(scene):
    return evaluator.load_episodes(scene, "train", evaluator.NAV_FAMILIES)


def _env(world, episodes, k=0, family=None):
    rows = [r for r in episodes.public if family is None or r["task_type"] == family]
    pub = rows[k]
    return HighLevelEnv(world, pub, episodes.private[pub["episode_id"]])


def _walk_public(obj, path=""):
    """Every key anywhere in a message (to check no private field leaks)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield k
            yield from _walk_public(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _walk_public(v)


def test_oracle_actions_succeed_and_messages_are_public(world, episodes):
    env = _env(world, episodes)
    reset = env.reset()
    assert set(reset["episode"]) <= set(schemas.columns_with("episode_public", "public"))
    truth = env.priv["current_state"]
    obs = env.step({"action": "INSPECT", "state_id": truth})
    keys = set(_walk_public(obs)) | set(_walk_public(reset))
    assert not keys & (PRIVATE_KEYS | {"true_visible_fraction", "true_vis", "world_id"})
    assert obs["evidence"], "an inspection reports evidence"
    assert all(e["evidence_id"].startswith("ev_") for e in obs["evidence"])
    assert obs["arrived"] and env.inspections == 1
    env.step({"action": "STOP"})
    assert env.done and env.trace.success, env.trace.stop_checks
    chk = env.trace.stop_checks
    assert chk["goal_distance_m"] <= 1.0 and chk["visible_fraction"] >= 0.2 and chk["correct"]
    json.dumps(obs)  # the observation is plain JSON


def test_evidence_is_deterministic(world, episodes):
    a, b = _env(world, episodes, 3), _env(world, episodes, 3)
    truth = a.priv["current_state"]
    oa = a.step({"action": "INSPECT", "state_id": truth})
    ob = b.step({"action": "INSPECT", "state_id": truth})
    assert oa["evidence"] == ob["evidence"]


def test_navigate_moves_in_chunks_with_clock_and_distance(world, episodes):
    p, task = MetricParams.from_manifest(), TaskParams.from_manifest()
    env = _env(world, episodes, 1)
    target = env.priv["current_state"]
    last = 0.0
    for _ in range(50):
        obs = env.step({"action": "NAVIGATE_TO", "state_id": target})
        assert obs["distance_m"] - last <= p.chunk_m + 1e-9
        last = obs["distance_m"]
        assert obs["elapsed_s"] == pytest.approx(obs["distance_m"] / task.agent_speed_m_s)
        assert len(obs["pose"]) == 4
        if obs["arrived"] or obs["done"]:
            break
    assert obs["arrived"]
    assert env.distance == pytest.approx(env.w.index.nav.geodesic(np.array(env.pub["start_pose"][:2]), env.xy),
                                         abs=0.5)


def test_wrong_stop_and_not_found_fail(world, episodes):
    env = _env(world, episodes, 2)
    wrong = next(s for s in env.candidates if s != env.priv["current_state"])
    env.step({"action": "INSPECT", "state_id": wrong})
    env.step({"action": "STOP", "state_id": wrong})
    assert env.done and not env.trace.success and env.trace.stop_checks["correct"] is False
    env2 = _env(world, episodes, 2)
    env2.step({"action": "NOT_FOUND"})
    assert env2.done and not env2.trace.success and env2.trace.end_reason == "not_found"


def test_invalid_actions_end_the_episode(world, episodes):
    for bad in ({"action": "FLY"}, {"action": "INSPECT", "state_id": "st_not_a_candidate"}, ["INSPECT"]):
        env = _env(world, episodes, 0)
        obs = env.step(bad)
        assert obs["done"] and env.trace.end_reason.startswith("invalid_action")
        assert not env.trace.success
    with pytest.raises(EvaluationError, match="after the episode ended"):
        env.step({"action": "STOP"})


def test_path_budget_ends_the_episode(world, episodes):
    env = _env(world, episodes, 4)
    a, b = env.candidates[0], env.candidates[-1]
    for k in range(500):
        obs = env.step({"action": "INSPECT", "state_id": (a, b)[k % 2]})
        if obs["done"]:
            break
    assert env.trace.end_reason in ("budget_path", "budget_time", "budget_inspections")
    assert env.distance <= env.pub["budget_path_m"] + 1e-6
    assert env.elapsed <= env.pub["budget_time_s"] + TaskParams.from_manifest().inspection_time_s + 1e-6
    assert env.inspections <= env.pub["budget_inspections"]


def test_explore_reveals_states_outside_the_candidates(world, episodes):
    env = _env(world, episodes, 5)
    obs = env.step({"action": "EXPLORE"})
    assert obs["revealed_states"], "EXPLORE reveals at least the receptacle it travels to"
    assert not set(obs["revealed_states"]) & set(env.candidates)
    new = obs["revealed_states"][0]
    obs = env.step({"action": "INSPECT", "state_id": new})  # a revealed state can be named
    assert not obs["done"] or env.trace.end_reason.startswith("budget")


def _dynamic_episode(scene):
    """The N4 episode (any split) whose first in-window relocation comes earliest in its budget."""
    best = None
    for split in ("train", "val", "test"):
        eps = evaluator.load_episodes(scene, split, evaluator.NAV_FAMILIES)
        for pub in eps.public:
            if pub["task_type"] != "N4":
                continue
            priv = eps.private[pub["episode_id"]]
            sched = evaluator.window_schedule(pub, priv)
            placed = [r for r in sched if r["slot_id"] and r["to_state"] != priv["current_state"]]
            if placed and placed[0]["time_s"] < pub["budget_time_s"]:
                share = placed[0]["time_s"] / pub["budget_time_s"]
                # Several moves can share one timestamp (a chain step): the state just after
                # that time is the last of them.
                last = [r for r in sched if r["time_s"] <= placed[0]["time_s"]][-1]
                if last["slot_id"] and (best is None or share < best[0]):
                    best = (share, pub, priv, last)
    if best is None:
        pytest.fail("the quick build has no N4 episode with a transition inside its time budget")
    return best[1:]


def test_n4_world_clock_runs_and_the_target_moves(world, scene):
    pub, priv, move = _dynamic_episode(scene)
    env = HighLevelEnv(world, pub, priv)
    far = [s for s in env.candidates if s != priv["current_state"]]
    assert world.state_of_slot(int(env.world_slots()[env.obj])) == priv["current_state"]
    k = 0
    while env.elapsed <= move["time_s"] and not env.done and k < 3:
        env.step({"action": "INSPECT", "state_id": far[k % len(far)]})
        k += 1
    assert env.elapsed > 0, "actions advance the world clock"
    env.elapsed = move["time_s"] + 1e-3  # past the scheduled transition, whatever the budget left
    slot = int(env.world_slots()[env.obj])
    assert world.state_of_slot(slot) == move["to_state"]
    # N1-N3 freeze the world at the query time: the same episode run as N3 does not move.
    frozen = HighLevelEnv(world, {**pub, "task_type": "N3"}, priv)
    frozen.elapsed = env.elapsed
    assert world.state_of_slot(int(frozen.world_slots()[frozen.obj])) == priv["current_state"]
    # The dynamic oracle must reach the new state (or the old one before it leaves).
    ref = evaluator.reference_path(pub, priv)
    assert np.isfinite(ref) and ref > 0


def test_wrong_seed_is_refused(scene, episodes):
    other = SceneWorld.load(scene, evaluator.dev_root_seed() + 1)
    pub = episodes.public[0]
    with pytest.raises(EvaluationError, match="disagrees"):
        HighLevelEnv(other, pub, episodes.private[pub["episode_id"]])


def test_reported_beliefs_are_kept_and_malformed_ones_counted(world, episodes):
    env = _env(world, episodes, 0)
    cs = env.pub["candidate_states"]
    good = {s: 1.0 / len(cs) for s in cs}
    env.step({"action": "NAVIGATE_TO", "state_id": env.candidates[0], "belief": good})
    env.step({"action": "NAVIGATE_TO", "state_id": env.candidates[0], "belief": {cs[0]: 0.5}})
    env.step({"action": "NAVIGATE_TO", "state_id": env.candidates[0], "belief": {"st_x": 1.0}})
    env.step({"action": "NAVIGATE_TO", "state_id": env.candidates[0], "belief": {cs[0]: float("nan")}})
    assert len(env.trace.beliefs) == 1 and env.trace.beliefs[0]["true_state"] == env.priv["current_state"]
    assert [p.split(": ", 1)[1].split(" ")[0] for p in env.trace.belief_problems] == ["probabilities", "state",
                                                                                       "probabilities"]


def test_first_inspection_is_the_first_place_the_agent_went_to_look(world, episodes):
    """Going to the true state is a right first inspection even when views on the way covered
    other candidates first; going to a wrong state first is a wrong one."""
    p = MetricParams.from_manifest()
    passed_others = right = wrong_first = 0
    for k, pub in enumerate(r for r in episodes.public if r["task_type"] == "N2"):
        truth = episodes.private[pub["episode_id"]]["current_state"]
        others = [s for s in pub["candidate_states"] if s not in (truth, "unknown")]
        if not others:
            continue
        env = _env(world, episodes, k, "N2")
        covered_before = False
        while not env.step({"action": "NAVIGATE_TO", "state_id": truth}).get("arrived"):
            assert not env.done
            covered_before |= any(env.covered_fraction(world.rec_of_state[s]) >= p.sufficient_coverage
                                  for s in others)
        if env.covered_fraction(world.rec_of_state[truth]) < p.sufficient_coverage:
            continue  # the arrival view covered too little: no covered inspection yet
        assert env.trace.first_inspection is True
        right += 1
        passed_others += covered_before
        other = _env(world, episodes, k, "N2")
        other.step({"action": "INSPECT", "state_id": others[0]})
        if other.covered_fraction(world.rec_of_state[others[0]]) >= p.sufficient_coverage:
            assert other.trace.first_inspection is False
            wrong_first += 1
        if passed_others >= 2 and wrong_first >= 2:
            break
    assert passed_others >= 1 and wrong_first >= 1, (right, passed_others, wrong_first)
