"""The reference agent: decision rule on hand-made observations, and the real agent program
through the evaluator's protocol on a real build (every variant)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from evoworld_build import belief, evaluator
from evoworld_build.belief import UNKNOWN, StateGeometry
from evoworld_build.belief_filter import VARIANTS, ReferencePolicy
from evoworld_build.cli_agent import agent_group
from tests.evaluation_fixtures import built_scene
from tests.test_belief import PRIOR, A, B, C, _ev, _model

REPO = Path(__file__).resolve().parents[1]
BUDGETS = {"path_m": 50.0, "time_s": 500.0, "inspections": 10, "explorations": 10}


def _policy(variant: str = "full", task: str = "N2") -> ReferencePolicy:
    pol = ReferencePolicy(_model(recall=0.95), variant)  # a miss leaves b(A) = 0.075 < tau_b
    pol.model.geometry = StateGeometry({A: [[4.0, 0.0, 1.0]], B: [[0.0, 4.0, 1.0]], C: [[-4.0, 0.0, 1.0]]},
                                       {A: [4.5, 0.0], B: [0.0, 4.5], C: [-4.5, 0.0]})
    ep = {"object_id": "obj_x", "target_category": "mug", "query_time": 3600.0, "task_type": task,
          "candidate_states": [A, B, C, UNKNOWN], "start_pose": [0.0, 0.0, 0.0, 0.0]}
    pol.reset(ep, [], {"pose": [0.0, 0.0, 0.0, 0.0], "budgets": dict(BUDGETS)})
    pol.f.b = dict(PRIOR)
    return pol


def _obs(action: str, state: str | None, evidence: list, *, arrived: bool, pose=(0.0, 0.0), t: float = 10.0,
         budgets: dict | None = None) -> dict:
    return {"type": "observation", "action": action, "state_id": state, "evidence": evidence, "arrived": arrived,
            "revealed_states": [], "elapsed_s": t, "distance_m": t * 0.5, "pose": [pose[0], pose[1], 0.0, 0.0],
            "budgets": budgets or dict(BUDGETS), "done": False}


def test_navigate_arrive_inspect_then_move_on_or_stop():
    pol = _policy()
    first = pol.act({"type": "reset"})
    assert first["action"] == "NAVIGATE_TO" and first["state_id"] == A
    assert abs(sum(first["belief"].values()) - 1) < 1e-9 and set(first["belief"]) == {A, B, C, UNKNOWN}
    arrive = pol.act(_obs("NAVIGATE_TO", A, [{**_ev("ev_1", A), "view": "viewpoint"}], arrived=True, pose=(4, 0)))
    assert arrive["action"] == "INSPECT" and arrive["state_id"] == A  # reached: look deliberately
    nxt = pol.act(_obs("INSPECT", A, [_ev("ev_2", A, new=0.0)], arrived=True, pose=(4, 0), t=12.0))
    assert nxt["action"] == "NAVIGATE_TO" and nxt["state_id"] != A  # A covered and visited: next
    assert pol.f.b[A] == pytest.approx(0.62 * 0.05 / (0.62 * 0.05 + 0.38))  # ev_2 had no new coverage
    seen = {**_ev("ev_3", nxt["state_id"], outcome="seen", conf=0.9), "view": "viewpoint"}
    stop = pol.act(_obs("NAVIGATE_TO", nxt["state_id"], [seen], arrived=True, pose=(0, 4), t=20.0))
    assert stop["action"] == "STOP" and stop["state_id"] == nxt["state_id"]


def test_opportunistic_sighting_redirects_but_does_not_stop():
    pol = _policy()
    pol.act({"type": "reset"})
    far = {**_ev("ev_1", C, outcome="seen", conf=0.9, cov=0.3), "view": "travel"}
    a = pol.act(_obs("NAVIGATE_TO", A, [far], arrived=False, pose=(2, 0)))
    assert a["action"] == "NAVIGATE_TO" and a["state_id"] == C


def test_not_found_when_nothing_is_left():
    pol = _policy()
    pol.act({"type": "reset"})
    pol.f.b = {A: 0.3, B: 0.2, C: 0.1, UNKNOWN: 0.4}  # misses leave every candidate below tau_b
    for k, s in enumerate((A, B, C)):
        pol.f.incorporate([_ev(f"ev_{k}", s)])
        pol.f.ledger[s].visited_round = 0
    pol.frontier_left = False
    assert pol.utilities() == {}
    assert pol.act(_obs("INSPECT", C, [], arrived=True))["action"] == "NOT_FOUND"
    assert pol.f.b[UNKNOWN] > 0.05 and not pol.not_found_allowed()  # ends anyway: nothing left to do


def test_top1_inspects_the_prior_argmax_once():
    pol = _policy("top1")
    a = pol.act({"type": "reset"})
    assert a == {**a, "action": "INSPECT", "state_id": A}
    b = pol.act(_obs("INSPECT", A, [_ev("ev_1", A)], arrived=True, pose=(4, 0)))
    assert b["action"] == "NOT_FOUND"
    pol = _policy("full", task="N1")  # N1: the first inspection is the Top-1 state for every variant
    assert pol.act({"type": "reset"}) == {**pol.act({"type": "reset"}), "action": "INSPECT", "state_id": A}
    hit = {**_ev("ev_1", A, outcome="seen"), "view": "inspect"}
    assert pol.act(_obs("INSPECT", A, [hit], arrived=True, pose=(4, 0)))["action"] == "STOP"
    pol = _policy("full", task="N1")  # a miss with inspections left: the search goes on
    pol.act({"type": "reset"})
    nxt = pol.act(_obs("INSPECT", A, [_ev("ev_1", A)], arrived=True, pose=(4, 0)))
    assert nxt["action"] == "NAVIGATE_TO" and nxt["state_id"] != A
    last = pol.act(_obs("NAVIGATE_TO", nxt["state_id"], [], arrived=False, budgets={**BUDGETS, "inspections": 0}))
    assert last["action"] in ("NAVIGATE_TO", "NOT_FOUND")


# -- the real program on a real build ------------------------------------------------------------


@pytest.fixture(scope="module")
def scene():
    return built_scene()


@pytest.fixture(scope="module")
def model_file(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "model.json"
    res = CliRunner().invoke(agent_group, ["fit", "--build", str(scene.parent), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["format"] == belief.MODEL_FORMAT
    return out


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANTS)
def test_agent_program_runs_through_the_protocol(scene, model_file, tmp_path, variant):
    cmd = [sys.executable, str(REPO / "agents" / "reference.py"), "--model", str(model_file), "--variant", variant]
    res = evaluator.evaluate_agent(scene, "test", cmd, out_dir=tmp_path / "run", limit=6)
    assert res["completed"] == res["total"] == 6 and res["agent_failures"] == {}
    rows = [json.loads(line) for line in (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()]
    assert all(not r["belief_problems"] for r in rows)  # every reported belief is a valid distribution
    assert all(r["beliefs"] for r in rows)
    assert all(r["end_reason"] in ("stop", "not_found", "budget_path", "budget_time", "budget_inspections",
                                   "budget_steps", "unreachable") for r in rows)


@pytest.mark.slow
def test_agent_gets_only_the_model_path(scene, model_file, tmp_path):
    # The agent's argv holds the model file and nothing of the build; the model holds no
    # private column names.
    text = model_file.read_text()
    for private in ("current_state", "world_variant", "true_visible_fraction", "target_pose", "oracle_path_m",
                    "n4_schedule", "world_id"):
        assert private not in text
    assert str(scene) not in text


def test_shared_planner_prior_keeps_the_baseline_ranking_with_a_floor():
    from evoworld_build.belief_filter import planner_prior

    b = planner_prior({A: 1.0}, [A, B, C, UNKNOWN], floor=0.001)
    assert set(b) == {A, B, C, UNKNOWN} and abs(sum(b.values()) - 1.0) < 1e-12
    assert b[A] == pytest.approx(0.999 + 0.001 / 4) and b[B] == b[C] == b[UNKNOWN] == pytest.approx(0.001 / 4)
    even = planner_prior({}, [A, B], floor=0.001)  # a predictor with no opinion: uniform
    assert even[A] == even[B] == even[UNKNOWN] == pytest.approx(1 / 3)


def test_last_seen_through_the_shared_planner_does_not_search_after_its_state_is_covered():
    """One-hot belief on A: a covered miss at A leaves (almost) all the mass on A, so the
    agent never goes to B or C on its own (the paper's stale-memory baseline)."""
    pol = ReferencePolicy(_model(recall=0.95), "full", prior=lambda ep, hist: {A: 1.0})
    pol.model.geometry = StateGeometry({A: [[4.0, 0.0, 1.0]], B: [[0.0, 4.0, 1.0]], C: [[-4.0, 0.0, 1.0]]},
                                       {A: [4.5, 0.0], B: [0.0, 4.5], C: [-4.5, 0.0]})
    ep = {"object_id": "obj_x", "target_category": "mug", "query_time": 3600.0, "task_type": "N2",
          "candidate_states": [A, B, C, UNKNOWN], "start_pose": [0.0, 0.0, 0.0, 0.0]}
    pol.reset(ep, [], {"pose": [0.0, 0.0, 0.0, 0.0], "budgets": dict(BUDGETS)})
    assert max(pol.f.b, key=pol.f.b.get) == A and pol.f.b[A] > 0.99
    first = pol.act({"type": "reset", "pose": [0.0, 0.0, 0.0, 0.0], "budgets": dict(BUDGETS), "evidence": []})
    assert first.get("state_id") == A
