"""Metric definitions on hand-built episodes whose values are known exactly, plus properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evoworld_build import metrics, seeding
from evoworld_build.metrics import MetricParams, NavOutcome, ScheduledState

P = MetricParams.from_manifest()


def _nav_summary(outcomes):
    cols = metrics.navigation_columns(outcomes)
    res = metrics.summarize(cols, metrics.NAV_METRICS, [f"q{i}" for i in range(len(outcomes))], None, P,
                            seed_key="test")
    return {k: v["value"] for k, v in res.overall.items()}


# -- navigation --------------------------------------------------------------------------


def test_spl_first_inspection_and_recovery_on_hand_built_episodes():
    outcomes = [
        # success, walked twice the oracle: SPL term 0.5; first inspection right
        NavOutcome(success=True, path_m=10.0, elapsed_s=30.0, inspections=1, ref_path_m=5.0, first_inspection=True,
                   found=True),
        # success after a wrong first inspection, shorter than the oracle: term 1 (max(L, L_ref))
        NavOutcome(success=True, path_m=4.0, elapsed_s=50.0, inspections=2, ref_path_m=5.0, first_inspection=False,
                   found=True),
        # never covered a candidate, failed: counts as a failed first inspection, recovery not achieved
        NavOutcome(success=False, path_m=3.0, elapsed_s=10.0, inspections=0, ref_path_m=3.0,
                   first_inspection=None),
        # crashed agent: a failure that stays in every denominator
        NavOutcome(success=False, path_m=0.0, elapsed_s=0.0, inspections=0, ref_path_m=6.0, failure="timeout"),
    ]
    m = _nav_summary(outcomes)
    assert m["SR"] == pytest.approx(0.5)
    assert m["SPL"] == pytest.approx((0.5 + 1.0) / 4)
    assert m["First-Inspection SR"] == pytest.approx(1 / 4)
    assert m["Recovery SR"] == pytest.approx(1 / 3)  # eligible: episodes 2, 3, 4; recovered: 2
    assert m["Search SR"] == pytest.approx(0.5)
    assert m["Excess Distance (m)"] == pytest.approx(((10 - 5) + (4 - 5)) / 2)
    assert m["Inspections"] == pytest.approx(3 / 4)
    assert m["Distance (m)"] == pytest.approx(17 / 4)
    assert m["Agent failure rate"] == pytest.approx(1 / 4)
    # no dynamic episodes and no revisits: empty denominators are None, never 0
    assert m["Dynamic SR"] is None and m["Online Recovery SR"] is None and m["Revisit Success"] is None


def test_dynamic_oracle_distance_and_spl():
    near = np.array([[0.0, 10.0, 1.0, 0.0, 0.0]])
    far = np.array([[0.0, 20.0, 1.0, 0.0, 0.0]])

    def dist(v):
        return float(v[0, 1])  # the test's geodesic: the y coordinate

    kw = {"speed_m_s": 1.0, "inspection_s": 1.0, "budget_path_m": 100.0, "budget_time_s": 100.0}
    # The target stays at the near receptacle until t = 15 s: reach (10 s) + inspect (1 s) fits.
    stays = [ScheduledState(0.0, "A", near), ScheduledState(15.0, "B", far)]
    assert metrics.dynamic_oracle_path(stays, dist, **kw) == 10.0
    # It leaves at t = 10 s: the near state is gone before an inspection can finish; it is
    # carried (no viewpoint) from 10 s to 12 s, then at the far one: 20 m.
    leaves = [ScheduledState(0.0, "A", near), ScheduledState(10.0, "carried", np.zeros((0, 5))),
              ScheduledState(12.0, "B", far)]
    ref = metrics.dynamic_oracle_path(leaves, dist, **kw)
    assert ref == 20.0
    # Arriving at the far state early means waiting; the distance stays 20 m.
    late = [ScheduledState(0.0, "A", near), ScheduledState(10.0, "B", far)]
    assert metrics.dynamic_oracle_path(late, dist, **kw) == 20.0
    # A path budget of 15 m rules the far state out: no feasible oracle.
    assert math.isinf(metrics.dynamic_oracle_path(leaves, dist, **{**kw, "budget_path_m": 15.0}))
    # Dynamic-oracle SPL: the agent walked 25 m and succeeded after the transition.
    o = NavOutcome(success=True, path_m=25.0, elapsed_s=40.0, inspections=2, ref_path_m=ref, first_inspection=False,
                   found=True, success_time_s=40.0, dynamic_member=True, first_invalidating_s=10.0)
    early = NavOutcome(success=True, path_m=10.0, elapsed_s=9.0, inspections=1, ref_path_m=ref,
                       first_inspection=True, found=True, success_time_s=9.0, dynamic_member=True,
                       first_invalidating_s=10.0)
    m = _nav_summary([o, early])
    assert m["SPL"] == pytest.approx((20 / 25 + 1.0) / 2)
    assert m["Dynamic SR"] == 1.0
    # Only the stop after the transition is an online recovery; the early stop stays in the denominator.
    assert m["Online Recovery SR"] == pytest.approx(0.5)


def test_schedule_helpers():
    sched = metrics.parse_schedule('[{"time_s": 50, "to_state": "B", "slot_id": "s2"},'
                                   ' {"time_s": 20, "to_state": "A", "slot_id": "s1"}]')
    assert [r["time_s"] for r in sched] == [20, 50]
    assert metrics.first_invalidating(sched, "A") == 50.0  # 20 s: a move within the same state
    assert metrics.first_invalidating(sched, "C") == 20.0
    assert metrics.first_invalidating([], "A") is None


def test_revisit_success_is_pooled():
    outs = [NavOutcome(True, 5.0, 10.0, 3, 5.0, revisits=2, revisit_successes=1),
            NavOutcome(False, 5.0, 10.0, 2, 5.0, revisits=1, revisit_successes=0)]
    assert _nav_summary(outs)["Revisit Success"] == pytest.approx(1 / 3)


# -- prediction --------------------------------------------------------------------------


def _belief(rows, n_cand):
    ep = np.array([r[0] for r in rows])
    prob = np.array([r[1] for r in rows], dtype=np.float64)
    true = np.array([r[2] for r in rows], dtype=bool)
    return metrics.belief_columns(ep, prob, true, np.asarray(n_cand), P)


def test_nll_brier_and_ranks_exact():
    cols = _belief([(0, 0.5, True), (0, 0.5, False), (1, 0.25, True), (1, 0.75, False)], [2, 2])
    assert cols["nll"].mean() == pytest.approx(1.5 * math.log(2))
    assert cols["brier"][0] == pytest.approx(0.5**2 + 0.5**2)
    assert cols["brier"][1] == pytest.approx(0.75**2 + 0.75**2)
    # episode 0 is a two-way tie: rank 1.5, MRR (1 + 1/2) / 2, Top-1 credit 1/2
    assert cols["rank"][0] == 1.5 and cols["mrr"][0] == pytest.approx(0.75) and cols["top1"][0] == 0.5
    assert cols["rank"][1] == 2.0 and cols["mrr"][1] == 0.5 and cols["top1"][1] == 0.0


def test_omitted_candidates_have_probability_zero():
    # 4 candidates, all mass on a wrong one; the true state is not listed.
    cols = _belief([(0, 1.0, False)], [4])
    assert cols["nll"][0] == pytest.approx(-math.log(P.nll_floor))
    assert cols["rank"][0] == pytest.approx(1 + (3 + 1) / 2)  # tied with the 2 other zeros
    assert cols["mrr"][0] == pytest.approx((1 / 2 + 1 / 3 + 1 / 4) / 3)
    assert cols["brier"][0] == pytest.approx(2.0)
    assert cols["r@3"][0] == pytest.approx(2 / 3)


def test_ece_exact():
    rows = [(0, 0.9, True), (0, 0.1, False),
            (1, 0.9, False), (1, 0.1, True),
            (2, 0.62, True), (2, 0.38, False),
            (3, 0.31, False), (3, 0.30, True), (3, 0.29, False), (3, 0.10, False)]
    cols = _belief(rows, [2, 2, 2, 4])
    assert list(cols["confidence"]) == pytest.approx([0.9, 0.9, 0.62, 0.31])
    # bins: 0.9 (two episodes, accuracy 1/2), 0.62 (accuracy 1), 0.31 (accuracy 0)
    expected = (2 * abs(0.5 - 0.9) + abs(1 - 0.62) + abs(0 - 0.31)) / 4
    assert metrics.ece(cols["confidence"], cols["top1"], P.ece_bins) == pytest.approx(expected)
    cols["one"] = np.ones(4)
    cols.update(metrics.ece_columns(cols, P))
    res = metrics.summarize(cols, metrics.belief_metric_table(cols, P), ["a", "b", "c", "d"], None, P,
                            seed_key="t", with_ece=True)
    assert res.overall["ECE"]["value"] == pytest.approx(expected)


def test_ece_bins_are_right_closed():
    assert list(metrics.ece_bin(np.array([0.0, 1 / 15, 1 / 15 + 1e-9, 1.0]), 15)) == [0, 0, 1, 14]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=2, max_value=13), min_size=1, max_size=20), st.integers(0, 2**31 - 1))
def test_perfect_prediction_scores_perfectly(sizes, seed):
    g = seeding.rng(seed, "test-metrics")
    rows = []
    for e, n in enumerate(sizes):
        t = int(g.integers(0, n))
        rows += [(e, 1.0 if k == t else 0.0, k == t) for k in range(n)]
    cols = _belief(rows, sizes)
    assert np.all(cols["top1"] == 1.0) and np.all(cols["mrr"] == 1.0) and np.all(cols["rank"] == 1.0)
    assert np.allclose(cols["nll"], 0.0) and np.allclose(cols["brier"], 0.0)
    assert metrics.ece(cols["confidence"], cols["top1"], P.ece_bins) == pytest.approx(0.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=2, max_value=13), min_size=1, max_size=20), st.integers(0, 2**31 - 1))
def test_random_predictions_stay_in_range(sizes, seed):
    g = seeding.rng(seed, "test-metrics")
    rows = []
    for e, n in enumerate(sizes):
        p = g.dirichlet(np.ones(n))
        if g.random() < 0.3:
            p = np.round(p, 1)
            p = p / p.sum()  # creates ties
        t = int(g.integers(0, n))
        rows += [(e, float(p[k]), k == t) for k in range(n)]
    cols = _belief(rows, sizes)
    n = np.asarray(sizes)
    assert np.all((cols["top1"] >= 0) & (cols["top1"] <= 1))
    assert np.all((cols["mrr"] > 0) & (cols["mrr"] <= 1))
    assert np.all((cols["rank"] >= 1) & (cols["rank"] <= n))
    assert np.all(cols["nll"] >= 0) and np.all((cols["brier"] >= -1e-12) & (cols["brier"] <= 2 + 1e-12))
    assert np.all(cols["r@3"] >= cols["top1"] - 1e-12)


@settings(max_examples=100, deadline=None)
@given(st.booleans(), st.floats(0, 1e3), st.floats(0, 1e3))
def test_spl_term_in_unit_interval(success, path, ref):
    v = metrics.spl_term(success, path, ref)
    assert 0.0 <= v <= 1.0
    assert v == 0.0 or success


def test_bootstrap_is_seeded_and_clusters_move_together():
    cols = {"success": np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]), "one": np.ones(6)}
    table = {"SR": ("success", "one")}
    clusters = ["a", "a", "a", "b", "b", "b"]
    r1 = metrics.summarize(cols, table, clusters, {"variant": ["x", "y", "z"] * 2}, P, seed_key="k")
    r2 = metrics.summarize(cols, table, clusters, {"variant": ["x", "y", "z"] * 2}, P, seed_key="k")
    assert r1.to_dict() == r2.to_dict()
    # Two clusters: every resample holds 0, 1 or 2 copies of cluster a -> SR in {0, 0.5, 1}.
    lo, hi = r1.overall["SR"]["ci"]
    assert lo in (0.0, 0.5) and hi in (0.5, 1.0)
    assert r1.strata["variant"]["x"]["SR"]["value"] == 0.5
    assert r1.strata["variant"]["x"]["_episodes"]["value"] == 2


def test_staleness_labels():
    edges = P.staleness_edges_h
    assert metrics.staleness_label(0.5, edges) == "0-1h"
    assert metrics.staleness_label(30.0, edges) == ">=24h"
    assert metrics.staleness_label(None, edges) == "never_seen"
