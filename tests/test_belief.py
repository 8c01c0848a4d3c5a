"""The persistence-relocation belief and the event-driven filter against hand-computed posteriors,
and the fit on a real build (public shards only)."""

from __future__ import annotations

import json
import math

import pytest

from evoworld_build import belief, parquet_io
from evoworld_build.belief import (
    UNKNOWN,
    BeliefModel,
    MissRateCalibrator,
    PersistenceTable,
    RelocationModel,
    StateGeometry,
    TransitionKernel,
)
from evoworld_build.belief_filter import BeliefFilter, ReferencePolicy
from tests.evaluation_fixtures import built_scene

A, B, C = "st_a", "st_b", "st_c"
PARAMS = belief.BeliefParams.from_manifest()


def _model(recall: float = 0.931, rate: float = 0.0) -> BeliefModel:
    """A model whose calibrator is r = recall x dC (so dC = 1 gives r = recall)."""
    rel = RelocationModel(1, 0.25, 2.0, [0.0, 0.0, 1.0, 0.0])
    return BeliefModel(PersistenceTable([600.0], 1, 1.0), rel, TransitionKernel({}, rate),
                       MissRateCalibrator(fallback_recall=recall), StateGeometry(), dict(PARAMS.values))


def _filter(prior: dict[str, float], *, task: str = "N3", variant: str = "full", rate: float = 0.0,
            recall: float = 0.931) -> BeliefFilter:
    ep = {"object_id": "obj_x", "target_category": "mug", "query_time": 10 * 86400.0 + 3600.0, "task_type": task,
          "candidate_states": [A, B, C, UNKNOWN], "start_pose": [0.0, 0.0, 0.0, 0.0]}
    f = BeliefFilter(_model(recall, rate), ep, [], variant)
    f.b = dict(prior)
    return f


def _ev(eid: str, state: str, *, cov: float = 1.0, new: float | None = None, outcome: str = "notseen",
        conf: float = 0.9) -> dict:
    return {"evidence_id": eid, "state_id": state, "outcome": outcome, "confidence": conf, "coverage": cov,
            "new_coverage": cov if new is None else new, "camera_pose": [0.0, 0.0, 1.2, 0.0, -0.5],
            "t": 0.0, "view": "inspect"}


PRIOR = {A: 0.62, B: 0.25, C: 0.13, UNKNOWN: 0.0}


def test_worked_example_of_the_paper():
    # r = 0.931 at the last-seen state; likelihood 0.069: (0.62, 0.25, 0.13) -> (0.10, 0.59, 0.31)
    f = _filter(PRIOR)
    f.incorporate([_ev("ev_1", A)])
    z = 0.62 * 0.069 + 0.25 + 0.13
    assert f.b[A] == pytest.approx(0.62 * 0.069 / z, abs=1e-9)
    assert f.b[B] == pytest.approx(0.25 / z, abs=1e-9)
    assert (round(f.b[A], 2), round(f.b[B], 2), round(f.b[C], 2)) == (0.10, 0.59, 0.31)
    assert sum(f.b.values()) == pytest.approx(1.0)


def test_each_evidence_id_is_incorporated_once():
    f = _filter(PRIOR)
    f.incorporate([_ev("ev_1", A)])
    once = dict(f.b)
    f.incorporate([_ev("ev_1", A), _ev("ev_1", A)])
    assert f.b == once
    # a second, different id with new coverage does multiply in
    f.incorporate([_ev("ev_2", B, cov=1.0, new=0.5)])
    assert f.b[B] < once[B]


def test_coverage_gate_needs_more_than_delta_c():
    f = _filter(PRIOR)
    f.incorporate([_ev("ev_1", A, cov=0.9, new=0.05)])  # dC = 0.05 is not > 0.05
    assert f.b == PRIOR
    f.incorporate([_ev("ev_2", A, cov=0.9, new=0.06)])
    assert f.b[A] == pytest.approx(0.62 * (1 - 0.931 * 0.06) / (1 - 0.62 * 0.931 * 0.06), abs=1e-12)


def test_update_rule_variants():
    hard = _filter(PRIOR, variant="hard_removal")
    hard.incorporate([_ev("ev_1", A, cov=0.5, new=0.5)])  # not yet a covered inspection
    assert hard.b[A] == pytest.approx(0.62)
    hard.incorporate([_ev("ev_2", A, cov=0.9, new=0.4)])  # round coverage 0.9 >= 0.70
    assert hard.b[A] == 0.0 and hard.b[B] == pytest.approx(0.25 / 0.38)
    none = _filter(PRIOR, variant="no_update")
    none.incorporate([_ev("ev_1", A)])
    assert none.b == PRIOR
    unc = _filter(PRIOR, variant="bayes")  # r = 0.8 x dC
    unc.incorporate([_ev("ev_1", A)])
    assert unc.b[A] == pytest.approx(0.62 * 0.2 / (0.62 * 0.2 + 0.38))


def test_positive_report_mixes_toward_its_state():
    f = _filter(PRIOR)
    f.incorporate([_ev("ev_1", B, outcome="seen", conf=0.8)])
    assert f.b[B] == pytest.approx(0.2 * 0.25 + 0.8)
    assert f.b[A] == pytest.approx(0.2 * 0.62)


def test_kernel_rows_sum_to_one_and_identity_without_time():
    m = _model(rate=1.0 / 600.0)
    states = [A, B, C, UNKNOWN]
    k = m.kernel.matrix(states, "obj_x", 300.0, m.relocation, 0.0)
    assert all(sum(row) == pytest.approx(1.0) for row in k)
    assert k[0][0] == pytest.approx(math.exp(-0.5))
    k0 = m.kernel.matrix(states, "obj_x", 0.0, m.relocation, 0.0)
    assert k0 == [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]


def test_static_protocols_never_propagate_and_reopen_only_on_belief():
    f = _filter(PRIOR, task="N3", rate=1.0 / 60.0, recall=0.95)
    f.incorporate([_ev("ev_1", A)])
    before = dict(f.b)
    f.propagate(600.0)  # K = identity; b(A) = 0.075 < tau_b: stays covered
    assert f.b == before and f.ledger[A].round == 0
    g = _filter(PRIOR, task="N3", rate=1.0 / 60.0)  # r = 0.931 leaves b(A) = 0.101 > tau_b
    g.incorporate([_ev("ev_1", A)])
    held = dict(g.b)
    g.propagate(1.0)
    assert g.b == held and g.ledger[A].round == 1 and g.ledger[A].coverage == 0.0
    n = _filter(PRIOR, task="N3", variant="no_update")  # its belief never falls: never reopens
    n.incorporate([_ev("ev_1", A)])
    n.propagate(1.0)
    assert n.ledger[A].round == 0


def test_reopening_starts_a_new_round_with_a_fresh_gate():
    # N4, fast-moving target: after a covered negative at A, time passes; mass flows back
    # into A (return probability > tau_return), so A reopens and the SAME viewpoint (env
    # dC = 0 because the union already holds it) gives a new measurement.
    f = _filter(PRIOR, task="N4", rate=1.0 / 120.0)
    f.incorporate([_ev("ev_1", A)])
    assert f.ledger[A].coverage == pytest.approx(1.0) and f.ledger[A].round == 0
    after_first = f.b[A]
    f.propagate(300.0)
    assert f.return_probability(A, 300.0) > PARAMS.reopen_tau_return
    assert f.ledger[A].round == 1 and f.ledger[A].coverage == 0.0
    regained = f.b[A]
    assert regained > after_first
    f.incorporate([_ev("ev_2", A, cov=1.0, new=0.0)])
    assert f.b[A] < regained
    assert [n[0] for n in f.ledger[A].negatives] == [0, 1]  # both rounds stay in the ledger
    # without reopening (no motion, belief 0.075 < tau_b), a repeat of that view inside the
    # round changes nothing
    g = _filter(PRIOR, task="N4", rate=0.0, recall=0.95)
    g.incorporate([_ev("ev_1", A)])
    g.propagate(300.0)
    held = dict(g.b)
    g.incorporate([_ev("ev_2", A, cov=1.0, new=0.0)])
    assert g.b == held and g.ledger[A].round == 0
    # belief above tau_b after propagation reopens even without motion (paper A.4)
    h = _filter(PRIOR, task="N4", rate=0.0)
    h.incorporate([_ev("ev_1", A)])
    assert h.b[A] > PARAMS.reopen_tau_b
    h.propagate(1.0)
    assert h.ledger[A].round == 1


def test_arrival_forecast_uses_the_kernel_only_in_n4():
    f = _filter(PRIOR, task="N4", rate=1.0 / 600.0)
    assert f.arrival(A, 600.0) < 0.62  # A leaks mass to the others
    assert f.arrival(C, 600.0) > 0.13
    g = _filter(PRIOR, task="N2", rate=1.0 / 600.0)
    assert g.arrival(A, 600.0) == 0.62


def test_selection_prefers_mass_per_metre():
    pol = ReferencePolicy(_model(), "full")
    ep = {"object_id": "obj_x", "target_category": "mug", "query_time": 3600.0, "task_type": "N2",
          "candidate_states": [A, B, C, UNKNOWN], "start_pose": [0.0, 0.0, 0.0, 0.0]}
    pol.model.geometry = StateGeometry({A: [[10.0, 0.0, 1.0]], B: [[1.0, 0.0, 1.0]], C: [[2.0, 0.0, 1.0]]},
                                       {A: [10.5, 0.0], B: [1.5, 0.0], C: [2.5, 0.0]})
    pol.reset(ep, [], {"pose": [0.0, 0.0, 0.0, 0.0], "budgets": {"path_m": 50.0, "time_s": 500.0,
                                                                   "inspections": 10, "explorations": 10}})
    pol.f.b = dict(PRIOR)
    u = pol.utilities()
    # A has 2.5x B's mass but is 10x as far: B first
    assert max(u, key=u.get) == B
    assert pol.act({"type": "reset"})["action"] == "NAVIGATE_TO"


# -- fitted on a real build ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene():
    return built_scene()


@pytest.mark.slow
def test_fit_reads_public_files_only_and_is_deterministic(scene, monkeypatch, tmp_path):
    opened = []
    real = parquet_io.read_table

    def spy(path, *a, **k):
        opened.append(str(path))
        return real(path, *a, **k)

    monkeypatch.setattr(parquet_io, "read_table", spy)
    m1 = belief.fit_from_build(scene.parent)
    assert opened and all("/public/" in p and "/private/" not in p for p in opened)
    rel = {p.split(scene.name + "/", 1)[1].split("/")[1] for p in opened}
    assert rel == {"train", "val"}  # never the test split
    m1.save(tmp_path / "a.json")
    belief.fit_from_build(scene.parent).save(tmp_path / "b.json")
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    m2 = BeliefModel.load(tmp_path / "a.json")
    eps, hist = belief.read_public_split(scene, "test")
    assert eps
    for ep in eps[:40]:
        h = [hist[e] for e in ep["history_evidence_ids"] if e in hist]
        p1, p2 = m1.predict(ep, h), m2.predict(ep, h)
        assert p1 == p2
        assert set(p1) == set(ep["candidate_states"]) and sum(p1.values()) == pytest.approx(1.0)
        assert all(v >= 0 for v in p1.values())
    meta = json.loads((tmp_path / "a.json").read_text())["meta"]
    assert meta["train_pseudo_queries"] > 100 and meta["calibration_examples"] > 0


@pytest.mark.slow
def test_fitted_belief_beats_last_seen_on_validation_pseudo_queries(scene):
    m = belief.fit_from_build(scene.parent)
    eps, hist = belief.read_public_split(scene, "val")
    qs = belief.pseudo_queries(eps, hist, m.params["min_pseudo_query_gap_s"])
    assert len(qs) > 20
    nll_model = belief.prediction_nll(m, qs)
    # Last Seen with the reference agent prior's smoothing (0.95 on the last state)
    nll_ls = 0.0
    for q in qs:
        last = belief.sightings(q.history, set(q.candidates))[-1][1]
        n = len(q.candidates) - 1
        nll_ls -= math.log(0.95 if q.label == last else 0.05 / n)
    assert nll_model < nll_ls / len(qs)


def test_history_rounds_count_one_measurement_per_sweep_and_pose():
    def row(eid, t, cov, pose):
        return {"evidence_id": eid, "t": t, "state_id": A, "outcome": "notseen", "coverage": cov,
                "camera_pose": [pose, 0.0, 1.2, 0.0, -0.5]}

    rows = [row("e1", 0.0, 0.4, 1.0), row("e2", 60.0, 0.9, 1.0),  # one sweep: best coverage 0.9
            row("e3", 4000.0, 0.9, 1.0),  # same pose, later round: replaces the first
            row("e4", 9000.0, 0.8, 2.0),  # another pose: a second measurement
            row("e5", 20000.0, 0.03, 3.0)]  # below delta_C: no measurement
    got = belief.history_rounds(rows, 1800.0, 0.05)
    assert [(s, c, r["evidence_id"], t) for s, c, r, t in got] == [(A, 0.9, "e3", 4000.0), (A, 0.8, "e4", 9000.0)]
