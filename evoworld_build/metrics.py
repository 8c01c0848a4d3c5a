"""Every metric of the paper, one definition each, used everywhere in the evaluator.

The paper (appendix B.3, B.5) fixes the success rule and SPL; its reference code has three
metric implementations that disagree on ECE bins, MRR ties, empty denominators and the
recovery variants (``research/reference-implementation.md`` section 11). This module picks
one definition for each open point; they are listed here and in the README section
"Evaluation metrics". Numbers come from ``manifests/evaluation/evaluation.json``.

Navigation (N1-N5), per episode (:class:`NavOutcome` -> :func:`navigation_columns`)
----------------------------------------------------------------------------------
- **Success** S: the agent issued STOP, its position is within ``success_radius_m`` (1 m)
  geodesic of a valid viewpoint of the target's state *at stop time*, the target's
  ground-truth visible fraction from the stop view is >= 0.20, and the state the agent
  named (STOP's argument, else its last inspection) holds the target instance. NOT_FOUND,
  budget exhaustion, a crash, a timeout or garbage output are failures (S = 0).
- **SR** = mean S over all episodes. **SPL** = mean S * L_ref / max(L, L_ref), L the
  executed path (m), L_ref the fixed oracle path, or for N4 the dynamic oracle
  (:func:`dynamic_oracle_path`). L_ref = 0 gives ratio 1; an infinite L_ref (no oracle
  can reach the target) gives 0 and is counted (``oracle_infeasible``).
- **First-Inspection SR**: the first sufficiently covered inspection holds the target at that
  moment. An inspection is a look the agent went to take at a state: an INSPECT, or the
  arrival view of a NAVIGATE_TO (both from the state's viewpoint). It is sufficiently
  covered when the state's cumulative coverage (union of every view so far, en-route views
  included) is then C >= 0.70. Views on the way to somewhere else add coverage but inspect
  nothing. An episode with no covered inspection counts as a failed first inspection.
  Denominator: all episodes.
- **Search SR**: the target was verified (true visible fraction >= 0.20 at its true state)
  by some view within the budgets, whether or not the agent then stopped correctly.
- **Recovery SR**: among episodes whose first inspection failed (including no covered
  inspection at all), the share with S = 1.
- **Dynamic SR** (N4): S over the preselected dynamic set, the episodes whose private
  schedule holds a change of target state inside the evaluation window (independent of
  the agent). **Online Recovery SR**: over the episodes whose scheduled transition moves
  the target away from its query-time state (the invalidating subset of the dynamic
  set), S = 1 *and* the successful stop happened at or after that transition. An early
  stop does not leave the denominator.
- **Excess Distance** = mean (L - L_ref) over successful episodes with a finite L_ref (a
  failed or crashed episode has no meaningful excess; counting it would reward giving up).
- **Revisit Success**: pooled over episodes, the share of dynamically reopened candidate
  visits (an INSPECT of a candidate the agent already inspected earlier in the episode)
  at which the target was verified (true visible fraction >= 0.20 at that candidate).
- **Inspections, distance, time**: means over all episodes (INSPECT actions, metres, seconds).
- **Agent failure rate**: share of episodes ended by a crash, timeout or protocol error.

Prediction (P track), per episode (:func:`belief_columns`)
----------------------------------------------------------
Candidates not listed in a submission have probability 0. Ties: candidates whose
probability is within ``tie_tolerance`` of the true state's are ties, and rank-based
metrics take their expectation under a uniformly random tie break:
rank = g + (t + 1) / 2 (g strictly greater, t tied including the truth);
MRR = mean of 1/r for r in g+1..g+t; Top-k / R@k = clip((k - g) / t, 0, 1); Top-1 = R@1.
NLL = -log(max(p_true, nll_floor)). Brier = sum over all candidates of (p - y)^2 (range [0, 2]).
ECE: confidence = max probability, accuracy = Top-1 credit, ``ece_bins`` equal-width
right-closed bins (the first also holds 0), ECE = sum_b (n_b / N) |acc_b - conf_b|.

Aggregation (:func:`summarize`)
-------------------------------
Every metric is a ratio of per-episode sums (ECE a sum of per-bin absolute values), so it is
computed overall and per stratum from the same columns. An empty denominator gives
``None`` (JSON null), never 0. Confidence intervals are a seeded percentile cluster
bootstrap: query groups (``query_id``, so the paired static/routine/random episodes move
together) are resampled with replacement ``bootstrap_resamples`` times.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import params as manifest_params
from . import seeding

MANIFEST = "evaluation/evaluation"


@dataclass(frozen=True)
class MetricParams:
    """Typed view of ``manifests/evaluation/evaluation.json`` (see each value's note there)."""

    success_visible_fraction: float
    success_radius_m: float
    sufficient_coverage: float
    chunk_m: float
    max_steps: int
    max_explorations: int
    agent_time_limit_s: float
    max_line_bytes: int
    nll_floor: float
    tie_tolerance: float
    sum_tolerance: float
    ece_bins: int
    recall_ks: tuple[int, ...]
    bootstrap_resamples: int
    bootstrap_confidence: float
    staleness_edges_h: tuple[float, ...]
    max_submission_bytes: int
    max_rows_per_episode: int

    @classmethod
    def from_manifest(cls, overrides: Mapping[str, Any] | None = None) -> MetricParams:
        vals = {**manifest_params.values(MANIFEST), **(overrides or {})}
        vals["recall_ks"] = tuple(int(k) for k in vals["recall_ks"])
        vals["staleness_edges_h"] = tuple(float(x) for x in vals["staleness_edges_h"])
        return cls(**vals)


# ---------------------------------------------------------------------------------------
# Navigation
# ---------------------------------------------------------------------------------------


@dataclass
class NavOutcome:
    """What one navigation episode produced, as the evaluator measured it.

    Times are seconds since the query time; distances metres. ``first_inspection`` is
    None when no candidate was ever sufficiently covered. ``first_invalidating_s`` is the
    offset of the first scheduled transition that moves the target away from its
    query-time state (None when there is none).
    """

    success: bool
    path_m: float
    elapsed_s: float
    inspections: int
    ref_path_m: float
    first_inspection: bool | None = None
    found: bool = False
    success_time_s: float | None = None
    dynamic_member: bool = False
    first_invalidating_s: float | None = None
    revisits: int = 0
    revisit_successes: int = 0
    failure: str = ""


NAV_COLUMNS = ("success", "spl", "first_inspection", "found", "recovery_eligible", "recovered",
               "dynamic", "dynamic_success", "online_eligible", "online_recovered", "excess_num",
               "excess_den", "revisits", "revisit_successes", "inspections", "path_m", "elapsed_s",
               "agent_failure", "oracle_infeasible", "one")


def spl_term(success: bool, path_m: float, ref_m: float) -> float:
    """S * L_ref / max(L, L_ref) for one episode (0 for an infinite or NaN reference)."""
    if not success or not math.isfinite(ref_m) or ref_m < 0:
        return 0.0
    den = max(path_m, ref_m)
    return 1.0 if den <= 0 else ref_m / den


def navigation_columns(outcomes: Sequence[NavOutcome]) -> dict[str, np.ndarray]:
    """(N,) float columns of per-episode numerators/denominators (see :data:`NAV_COLUMNS`)."""
    n = len(outcomes)
    col = {k: np.zeros(n) for k in NAV_COLUMNS}
    for i, o in enumerate(outcomes):
        s = bool(o.success)
        fis = o.first_inspection is True
        invalidating = o.dynamic_member and o.first_invalidating_s is not None
        col["success"][i] = s
        col["spl"][i] = spl_term(s, o.path_m, o.ref_path_m)
        col["first_inspection"][i] = fis
        col["found"][i] = bool(o.found)
        col["recovery_eligible"][i] = not fis
        col["recovered"][i] = (not fis) and s
        col["dynamic"][i] = bool(o.dynamic_member)
        col["dynamic_success"][i] = bool(o.dynamic_member) and s
        col["online_eligible"][i] = invalidating
        col["online_recovered"][i] = (invalidating and s and o.success_time_s is not None
                                      and o.success_time_s >= float(o.first_invalidating_s))
        finite_ref = math.isfinite(o.ref_path_m)
        col["excess_num"][i] = (o.path_m - o.ref_path_m) if (s and finite_ref) else 0.0
        col["excess_den"][i] = s and finite_ref
        col["revisits"][i] = o.revisits
        col["revisit_successes"][i] = o.revisit_successes
        col["inspections"][i] = o.inspections
        col["path_m"][i] = o.path_m
        col["elapsed_s"][i] = o.elapsed_s
        col["agent_failure"][i] = bool(o.failure)
        col["oracle_infeasible"][i] = not finite_ref
        col["one"][i] = 1.0
    return col


#: name -> (numerator column, denominator column) of every navigation rate / mean.
NAV_METRICS: dict[str, tuple[str, str]] = {
    "SR": ("success", "one"),
    "SPL": ("spl", "one"),
    "First-Inspection SR": ("first_inspection", "one"),
    "Search SR": ("found", "one"),
    "Recovery SR": ("recovered", "recovery_eligible"),
    "Dynamic SR": ("dynamic_success", "dynamic"),
    "Online Recovery SR": ("online_recovered", "online_eligible"),
    "Excess Distance (m)": ("excess_num", "excess_den"),
    "Revisit Success": ("revisit_successes", "revisits"),
    "Inspections": ("inspections", "one"),
    "Distance (m)": ("path_m", "one"),
    "Time (s)": ("elapsed_s", "one"),
    "Agent failure rate": ("agent_failure", "one"),
}


@dataclass(frozen=True)
class ScheduledState:
    """One interval of the target's scheduled state: from ``start_s`` (offset from the
    query) to the next interval's start; ``viewpoints`` (n, 5) its valid goal viewpoints
    (empty while carried)."""

    start_s: float
    state_id: str | None
    viewpoints: np.ndarray


def dynamic_oracle_path(intervals: Sequence[ScheduledState], start_distance, *, speed_m_s: float,
                        inspection_s: float, budget_path_m: float, budget_time_s: float) -> float:
    """Minimum travel distance of a time-feasible trajectory that verifies the target.

    The oracle knows the schedule. It may wait anywhere, so reaching interval k's goal
    viewpoints along the shortest path (``d_k = start_distance(viewpoints)``, geodesic m)
    and waiting is optimal for that interval. Interval k is feasible when the oracle can
    arrive and finish one inspection (``inspection_s``) while the state still holds,
    ``d_k / speed + inspection_s < end_k`` (end of the last interval: the time budget),
    within the path budget and the time budget. Returns min d_k over feasible intervals,
    ``inf`` when none is.
    """
    best = math.inf
    for k, iv in enumerate(intervals):
        if len(iv.viewpoints) == 0:
            continue
        end = intervals[k + 1].start_s if k + 1 < len(intervals) else math.inf
        end = min(end, budget_time_s + 1e-9)
        d = float(start_distance(iv.viewpoints))
        if not math.isfinite(d) or d > budget_path_m:
            continue
        done = max(d / speed_m_s, iv.start_s) + inspection_s
        if done <= end and d < best:
            best = d
    return best


def parse_schedule(text: str | None) -> list[dict[str, Any]]:
    """The private N4 schedule (JSON list of {time_s, to_state, slot_id}), sorted by time."""
    if not text:
        return []
    rows = json.loads(text)
    return sorted(rows, key=lambda r: float(r["time_s"]))


def first_invalidating(schedule: Sequence[Mapping[str, Any]], query_state: str) -> float | None:
    """Offset (s) of the first scheduled transition that takes the target away from its
    query-time state (to another receptacle or into a hand); None when none does."""
    for r in schedule:
        if r["to_state"] != query_state:
            return float(r["time_s"])
    return None


# ---------------------------------------------------------------------------------------
# Prediction (P track)
# ---------------------------------------------------------------------------------------


def _harmonic(n: int) -> np.ndarray:
    """H[0..n] harmonic numbers (H[0] = 0)."""
    return np.concatenate([[0.0], np.cumsum(1.0 / np.arange(1, n + 1))])


def belief_columns(ep: np.ndarray, prob: np.ndarray, is_true: np.ndarray, n_candidates: np.ndarray,
                   p: MetricParams) -> dict[str, np.ndarray]:
    """Per-episode prediction scores from long rows, vectorised.

    Parameters
    ----------
    ep : (rows,) int episode index of each row (0..E-1).
    prob : (rows,) float probability of each row.
    is_true : (rows,) bool whether the row's state is the episode's true state.
    n_candidates : (E,) int size of each episode's candidate set (omitted candidates have p 0).

    Returns (E,) columns ``top1, mrr, nll, brier, rank, confidence, r@k...``.
    """
    n_ep = len(n_candidates)
    ep = np.asarray(ep, dtype=np.int64)
    prob = np.asarray(prob, dtype=np.float64)
    tol = p.tie_tolerance
    p_true = np.bincount(ep, weights=np.where(is_true, prob, 0.0), minlength=n_ep)
    n_listed = np.bincount(ep, minlength=n_ep).astype(np.float64)
    pt_row = p_true[ep]
    greater = np.bincount(ep, weights=(prob > pt_row + tol).astype(np.float64), minlength=n_ep)
    tied = np.bincount(ep, weights=(np.abs(prob - pt_row) <= tol).astype(np.float64), minlength=n_ep)
    omitted = np.asarray(n_candidates, dtype=np.float64) - n_listed
    # Omitted candidates have probability 0: ties of a (near-)zero true probability. When
    # the truth itself is omitted it is among them.
    tied = tied + np.where(p_true <= tol, omitted, 0.0)
    tied = np.maximum(tied, 1.0)
    rank = greater + (tied + 1.0) / 2.0
    h = _harmonic(int(max(n_candidates.max(initial=1), (greater + tied).max(initial=1))) + 1)
    gi, ti = greater.astype(np.int64), tied.astype(np.int64)
    mrr = (h[gi + ti] - h[gi]) / ti
    cols = {"rank": rank, "mrr": mrr}
    for k in sorted({1, *p.recall_ks}):
        cols[f"r@{k}"] = np.clip((k - greater) / tied, 0.0, 1.0)
    cols["top1"] = cols["r@1"]
    cols["nll"] = -np.log(np.maximum(p_true, p.nll_floor))
    sq = np.bincount(ep, weights=prob * prob, minlength=n_ep)
    cols["brier"] = sq - 2.0 * p_true + 1.0
    conf = np.zeros(n_ep)
    if len(prob):
        _group_max(conf, ep, prob)
    cols["confidence"] = conf
    return cols


def _group_max(out: np.ndarray, ep: np.ndarray, prob: np.ndarray) -> None:
    """out[e] = max prob of episode e (sort-based; ufunc.at is slow on large inputs)."""
    order = np.lexsort((prob, ep))
    e_sorted = ep[order]
    last = np.flatnonzero(np.append(e_sorted[1:] != e_sorted[:-1], True))
    out[e_sorted[last]] = prob[order][last]


def ece_bin(confidence: np.ndarray, n_bins: int) -> np.ndarray:
    """Bin index of each confidence: equal-width right-closed bins (lo, hi], 0 in bin 0."""
    b = np.ceil(np.asarray(confidence, dtype=np.float64) * n_bins).astype(np.int64) - 1
    return np.clip(b, 0, n_bins - 1)


def ece(confidence: np.ndarray, accuracy: np.ndarray, n_bins: int) -> float | None:
    """Expected calibration error (see the module docstring); None for no episodes."""
    conf = np.asarray(confidence, dtype=np.float64)
    if len(conf) == 0:
        return None
    b = ece_bin(conf, n_bins)
    gap = np.bincount(b, weights=np.asarray(accuracy, dtype=np.float64) - conf, minlength=n_bins)
    return float(np.abs(gap).sum() / len(conf))


#: name -> (numerator column, denominator column) of every P-track mean.
BELIEF_METRICS: dict[str, tuple[str, str]] = {
    "Top-1": ("top1", "one"),
    "MRR": ("mrr", "one"),
    "NLL": ("nll", "one"),
    "Brier": ("brier", "one"),
    "True-state rank": ("rank", "one"),
}


def belief_metric_table(cols: Mapping[str, np.ndarray], p: MetricParams) -> dict[str, tuple[str, str]]:
    """BELIEF_METRICS plus one R@k entry per configured k."""
    out = dict(BELIEF_METRICS)
    for k in p.recall_ks:
        out[f"R@{k}"] = (f"r@{k}", "one")
    return {k: v for k, v in out.items() if v[0] in cols}


def ece_columns(cols: Mapping[str, np.ndarray], p: MetricParams) -> dict[str, np.ndarray]:
    """(E,) per-bin columns ``ece_gap_b`` = (acc - conf) * [bin == b] for the bootstrap."""
    b = ece_bin(cols["confidence"], p.ece_bins)
    gap = cols["top1"] - cols["confidence"]
    return {f"ece_gap_{k}": np.where(b == k, gap, 0.0) for k in range(p.ece_bins)}


# ---------------------------------------------------------------------------------------
# Aggregation: overall, per stratum, cluster bootstrap
# ---------------------------------------------------------------------------------------


@dataclass
class Summary:
    """Metric values and CIs overall and per stratum (``strata[family][value][metric]``)."""

    overall: dict[str, dict[str, Any]]
    strata: dict[str, dict[str, dict[str, dict[str, Any]]]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"overall": self.overall, "strata": self.strata}


def cluster_weights(n_clusters: int, b: int, g: np.random.Generator) -> np.ndarray:
    """(b, n_clusters) resample counts: each row draws n_clusters clusters with replacement."""
    draws = g.integers(0, n_clusters, size=(b, n_clusters))
    flat = (draws + np.arange(b)[:, None] * n_clusters).ravel()
    return np.bincount(flat, minlength=b * n_clusters).reshape(b, n_clusters).astype(np.float64)


def summarize(columns: Mapping[str, np.ndarray], metrics: Mapping[str, tuple[str, str]],
              clusters: Sequence[str] | np.ndarray, strata: Mapping[str, Sequence[str]] | None,
              p: MetricParams, *, seed_key: str, with_ece: bool = False,
              root_seed: int = 0) -> Summary:
    """Every metric overall and per stratum value, with percentile cluster-bootstrap CIs.

    ``columns`` (N,) per-episode columns (must hold ``one``); ``metrics`` name ->
    (numerator, denominator); ``clusters`` (N,) resampling unit (query id); ``strata``
    family -> (N,) labels; ``with_ece`` adds ECE from :func:`ece_columns` columns
    ``ece_gap_*``. The bootstrap generator is ``seeding.rng(root_seed, "bootstrap", seed_key)``
    so reruns give identical CIs.
    """
    n = len(columns["one"])
    groups: list[tuple[str, str, np.ndarray]] = [("", "", np.ones(n, dtype=bool))]
    for fam, labels in sorted((strata or {}).items()):
        lab = np.asarray([("null" if x is None else str(x)) for x in labels], dtype=object)
        for v in sorted(set(lab.tolist())):
            groups.append((fam, v, lab == v))
    names = sorted({c for pair in metrics.values() for c in pair})
    gap_names = sorted((c for c in columns if c.startswith("ece_gap_")), key=lambda c: int(c.rsplit("_", 1)[1]))
    if not with_ece:
        gap_names = []
    base = np.column_stack([np.asarray(columns[c], dtype=np.float64) for c in [*names, *gap_names]]) \
        if n else np.zeros((0, len(names) + len(gap_names)))
    # One column block per group: the masked columns, summed per cluster.
    codes, inv = np.unique(np.asarray(clusters, dtype=object).astype(str), return_inverse=True) if n else \
        (np.zeros(0), np.zeros(0, dtype=np.int64))
    n_cl = len(codes)
    blocks = [base * m[:, None] for _, _, m in groups]
    big = np.concatenate(blocks, axis=1) if blocks else np.zeros((n, 0))
    cl_sums = np.zeros((n_cl, big.shape[1]))
    if n:
        _add_rows(cl_sums, inv, big)
    point = cl_sums.sum(axis=0)
    n_boot = int(p.bootstrap_resamples) if n_cl > 1 else 0
    boot = np.zeros((0, big.shape[1]))
    if n_boot:
        g = seeding.rng(root_seed, "bootstrap", seed_key)
        parts = []
        step = max(1, min(n_boot, 20_000_000 // max(n_cl, 1)))
        for s in range(0, n_boot, step):
            w = cluster_weights(n_cl, min(step, n_boot - s), g)
            parts.append(w @ cl_sums)
        boot = np.concatenate(parts, axis=0)
    width = len(names) + len(gap_names)
    idx = {c: k for k, c in enumerate(names)}
    alpha = (1.0 - p.bootstrap_confidence) / 2.0
    out = Summary(overall={})
    for gi, (fam, v, m) in enumerate(groups):
        off = gi * width
        res: dict[str, dict[str, Any]] = {}
        for metric, (num, den) in metrics.items():
            a, b_ = off + idx[num], off + idx[den]
            res[metric] = _ratio(point[a], point[b_], boot[:, a], boot[:, b_], alpha)
        if gap_names:
            gcols = slice(off + len(names), off + width)
            one = off + idx["one"]
            res["ECE"] = _ece_stat(point[gcols], point[one], boot[:, gcols], boot[:, one], alpha)
        res["_episodes"] = {"value": int(m.sum())}
        if fam == "":
            out.overall = res
        else:
            out.strata.setdefault(fam, {})[v] = res
    return out


def _add_rows(out: np.ndarray, inv: np.ndarray, rows: np.ndarray) -> None:
    """out[inv[i]] += rows[i] (sort + reduceat: fast for large inputs)."""
    order = np.argsort(inv, kind="stable")
    s = inv[order]
    starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
    out[s[starts]] += np.add.reduceat(rows[order], starts, axis=0)


def percentile_ci(values: np.ndarray, alpha: float) -> list[float] | None:
    """[alpha, 1 - alpha] quantiles of the finite bootstrap values; None if there are none."""
    v = values[np.isfinite(values)]
    if len(v) == 0:
        return None
    lo, hi = np.quantile(v, [alpha, 1.0 - alpha])
    return [float(lo), float(hi)]


def _ratio(num: float, den: float, bnum: np.ndarray, bden: np.ndarray, alpha: float) -> dict[str, Any]:
    """A ratio metric: None for an empty denominator (never a silent 0)."""
    if den <= 0:
        return {"value": None, "ci": None, "n": 0.0}
    with np.errstate(invalid="ignore", divide="ignore"):
        bv = np.where(bden > 0, bnum / np.where(bden > 0, bden, 1.0), np.nan)
    return {"value": float(num / den), "ci": percentile_ci(bv, alpha) if len(bv) else None, "n": float(den)}


def _ece_stat(gaps: np.ndarray, n: float, bgaps: np.ndarray, bn: np.ndarray, alpha: float) -> dict[str, Any]:
    if n <= 0:
        return {"value": None, "ci": None, "n": 0.0}
    with np.errstate(invalid="ignore", divide="ignore"):
        bv = np.where(bn > 0, np.abs(bgaps).sum(axis=1) / np.where(bn > 0, bn, 1.0), np.nan)
    return {"value": float(np.abs(gaps).sum() / n), "ci": percentile_ci(bv, alpha) if len(bv) else None, "n": float(n)}


def staleness_label(hours: float | None, edges_h: Sequence[float]) -> str:
    """Stratum label of a staleness in hours (``None``: never seen before the query)."""
    if hours is None or not math.isfinite(hours):
        return "never_seen"
    lo = 0.0
    for e in edges_h:
        if hours < e:
            return f"{lo:g}-{e:g}h"
        lo = e
    return f">={lo:g}h"


def format_table(summary: Mapping[str, Any], title: str) -> str:
    """A readable Markdown table: one row per metric, overall then each stratum value."""
    overall = summary["overall"]
    metric_names = [k for k in overall if not k.startswith("_")]
    lines = [f"## {title}", "", "| group | episodes | " + " | ".join(metric_names) + " |",
             "|" + "---|" * (len(metric_names) + 2)]

    def cell(r: Mapping[str, Any] | None) -> str:
        if not r or r.get("value") is None:
            return "n/a"
        ci = r.get("ci")
        return f"{r['value']:.4g}" + (f" [{ci[0]:.3g}, {ci[1]:.3g}]" if ci else "")

    def row(name: str, res: Mapping[str, Any]) -> str:
        return f"| {name} | {res['_episodes']['value']} | " + " | ".join(cell(res.get(m)) for m in metric_names) + " |"

    lines.append(row("overall", overall))
    for fam, vals in summary.get("strata", {}).items():
        for v, res in vals.items():
            lines.append(row(f"{fam}={v}", res))
    return "\n".join(lines) + "\n"
