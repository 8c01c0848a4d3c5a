"""Persistence-relocation belief, transition kernel and miss-rate calibrator (paper section 3).

The belief over a target's current state at query time ``t_q`` factorises (paper eq. prior)

    b(s_last) = rho,    b(i) = (1 - rho) pi(i)  for every alternative i (incl. ``unknown``),

where ``s_last`` is the last positively observed state. This module's default is
non-parametric, fitted from PUBLIC train-split shards only and selected on validation days:

- ``rho`` (:class:`PersistenceTable`): counts of "the next positive sighting is at the last
  one" conditioned on elapsed time (``dt_edges_s`` bins), the number of distinct states the
  episode's own history saw the target at (mobility), the hour-of-day bin of the query
  (calendar) and the object, hierarchically smoothed ``(stays + a rho_parent) / (n + a)``.
- ``pi`` (:class:`RelocationModel`): a mixture of smoothed count distributions over the
  alternatives: transitions from ``s_last``, the object's hour-of-day occupancy, its
  marginal occupancy, and an hour kernel over the episode's own past sightings (same world),
  with mixture weights fitted by EM on validation pseudo-queries.
- Calendar analogues (:class:`AnalogModel`): training pseudo-queries of the same object,
  last state and mobility bin, kernel-weighted by the hours of the last sighting and of the
  query and by log elapsed time, blended into the prior (widths and strength selected on
  validation days; left out when they do not lower the validation NLL).
- Negative history after the last sighting (no-detection views, grouped into time-valid
  rounds) is applied with the likelihood ``1 - gamma r`` (r from the calibrator, discounted
  by the probability that the target moved since that view; gamma selected on validation
  days because repeated patrol views from one pose are correlated).

Training examples are *pseudo-queries*: each positive sighting in a public history, predicted
from the part of that history before it (the episode's history is one world, so a sequence
never mixes paired worlds). No private field and no private file is read.

:class:`TransitionKernel` ``K(dt)`` (for N4; identity for N1-N3) is a continuous-time
relocation model from the same chronological tuples: ``K = e^{-lambda dt} I + (1 -
e^{-lambda dt}) M`` with the object's fitted move rate ``lambda`` and the relocation rows
``M``. :class:`MissRateCalibrator` is the logistic ``r = P(detect | coverage, range, angle,
category)`` fitted on validation observations whose presence label comes from neighbouring
sightings. :class:`StateGeometry` holds what the agent knows of the map: each state's
viewpoint positions and an anchor point (least-squares intersection of viewing rays), both
from public camera poses.

Interface (stable, used by the baselines and the reference agent)::

    model = fit_from_build(build_dir, scene_id=None)      # -> BeliefModel
    model.save(path); model = BeliefModel.load(path)
    model.predict(episode: dict, history: list[dict]) -> {state_id: p, ..., "unknown": p}

Only numpy is needed at prediction time (the agent's interpreter may lack pyarrow); the
fitting functions import the Parquet reader lazily.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import params as manifest_params
from .config import scene_build_dirs
from .errors import ConfigError, UsageError, describe

UNKNOWN = "unknown"
MODEL_FORMAT = "evoworld-belief/1"
PARAMS_NAME = "agents/reference"
DAY_S = 86400.0
#: Relocation mixture components, in weight order.
COMPONENTS = ("transition", "hour", "marginal", "own_history")


# ---------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BeliefParams:
    """Authored parameters of the belief and filter (``manifests/agents/reference.json``)."""

    values: Mapping[str, Any]

    @classmethod
    def from_manifest(cls) -> BeliefParams:
        return cls(manifest_params.values(PARAMS_NAME))

    def __getattr__(self, name: str) -> Any:
        if name == "values":
            raise AttributeError(name)
        try:
            return self.values[name]
        except KeyError:
            msg = describe("reference-agent parameter missing", file=f"manifests/{PARAMS_NAME}.json", field=name,
                           expected="an entry {value, provenance, note}", found="none")
            raise ConfigError(msg) from None


def hour_of(t: float) -> float:
    """Hour of day in [0, 24) of a time in seconds since the world start (day d = [d 86400, ...))."""
    return (float(t) % DAY_S) / 3600.0


def hour_bin(t: float, n_bins: int) -> int:
    return min(int(hour_of(t) * n_bins / 24.0), n_bins - 1)


def dt_bin(dt: float, edges: Sequence[float]) -> int:
    """Index of the elapsed-time bin (0 = below the first edge)."""
    k = 0
    for e in edges:
        if dt >= e:
            k += 1
    return k


def _sorted_rows(history: Iterable[Mapping[str, Any]], t_max: float) -> list[Mapping[str, Any]]:
    rows = [r for r in history if float(r["t"]) <= t_max]
    rows.sort(key=lambda r: (float(r["t"]), str(r["evidence_id"])))
    return rows


# ---------------------------------------------------------------------------------------
# Map knowledge from public camera poses
# ---------------------------------------------------------------------------------------


@dataclass
class StateGeometry:
    """Per state: viewpoint positions (x, y, coverage) and an anchor (x, y) of the receptacle.

    Viewpoints are the camera positions of public views that covered the state well
    (C >= ``sufficient_coverage``, else its best views); the anchor is the least-squares
    intersection of the viewing rays of views that covered it (C >= 0.3), i.e. where the
    receptacle is in front of those cameras.
    """

    viewpoints: dict[str, list[list[float]]] = field(default_factory=dict)
    anchors: dict[str, list[float]] = field(default_factory=dict)

    @classmethod
    def fit(cls, rows: Iterable[Mapping[str, Any]], sufficient: float, max_viewpoints: int = 8) -> StateGeometry:
        views: dict[str, dict[tuple[float, float, float], float]] = {}
        for r in rows:
            pose = r.get("camera_pose")
            if pose is None or r.get("outcome") not in ("seen", "notseen") or r.get("state_id") is None:
                continue  # activity rows (a resident seen in a region) are not surface views
            key = (round(float(pose[0]), 2), round(float(pose[1]), 2), round(float(pose[3]), 3))
            d = views.setdefault(str(r["state_id"]), {})
            d[key] = max(d.get(key, 0.0), float(r["coverage"]))
        geo = cls()
        for s in sorted(views):
            items = sorted(views[s].items(), key=lambda kv: (-kv[1], kv[0]))
            good = [kv for kv in items if kv[1] >= sufficient] or items[:3]
            vps: dict[tuple[float, float], float] = {}
            for (x, y, _), c in good:
                vps.setdefault((x, y), c)
            geo.viewpoints[s] = [[x, y, c] for (x, y), c in list(vps.items())[:max_viewpoints]]
            rays = [(x, y, yaw, c) for (x, y, yaw), c in items if c >= 0.3] or [(x, y, yaw, c) for (x, y, yaw), c
                                                                                   in items[:1]]
            geo.anchors[s] = _ray_intersection(rays)
        return geo

    def viewpoint_distance(self, xy: Sequence[float], state: str) -> float | None:
        """Straight-line metres from ``xy`` to the state's nearest known viewpoint (None if unknown)."""
        vps = self.viewpoints.get(state)
        if not vps:
            return None
        return min(math.hypot(v[0] - xy[0], v[1] - xy[1]) for v in vps)

    def view_features(self, pose: Sequence[float], state: str) -> tuple[float, float]:
        """(range m, cos of the angle between the camera heading and the ray to the anchor)."""
        a = self.anchors.get(state)
        if a is None or pose is None:
            return 2.0, 1.0
        dx, dy = a[0] - float(pose[0]), a[1] - float(pose[1])
        dist = math.hypot(dx, dy)
        if dist < 1e-6:
            return 0.0, 1.0
        return dist, (dx * math.cos(float(pose[3])) + dy * math.sin(float(pose[3]))) / dist

    def to_dict(self) -> dict[str, Any]:
        return {"viewpoints": self.viewpoints, "anchors": self.anchors}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StateGeometry:
        return cls({k: [list(v) for v in vs] for k, vs in d["viewpoints"].items()},
                   {k: list(v) for k, v in d["anchors"].items()})


def _ray_intersection(rays: Sequence[tuple[float, float, float, float]]) -> list[float]:
    """Least-squares point closest to 2-D rays (x, y, yaw, weight); 1 m ahead if degenerate."""
    a = np.zeros((2, 2))
    b = np.zeros(2)
    for x, y, yaw, w in rays:
        d = np.array([math.cos(yaw), math.sin(yaw)])
        proj = np.eye(2) - np.outer(d, d)
        a += w * proj
        b += w * proj @ np.array([x, y])
    x0, y0, yaw0, _ = max(rays, key=lambda r: r[3])
    ahead = [x0 + math.cos(yaw0), y0 + math.sin(yaw0)]
    if np.linalg.cond(a) > 1e6:
        return [round(v, 4) for v in ahead]
    p = np.linalg.solve(a, b)
    # A point far from every camera (nearly parallel rays) is not a receptacle in view.
    if min(math.hypot(p[0] - x, p[1] - y) for x, y, _, _ in rays) > 5.0:
        return [round(v, 4) for v in ahead]
    return [round(float(p[0]), 4), round(float(p[1]), 4)]


# ---------------------------------------------------------------------------------------
# Miss-rate calibrator
# ---------------------------------------------------------------------------------------


@dataclass
class MissRateCalibrator:
    """Logistic ``r = P(detect | target at the state, view features)`` (paper eq. negative).

    Features: coverage C, C^2, range and angle cosine to the state's anchor (standardised),
    plus a category one-hot. ``coef is None`` means the fallback ``recall x C``.
    """

    categories: list[str] = field(default_factory=list)
    mean: list[float] = field(default_factory=list)
    scale: list[float] = field(default_factory=list)
    coef: list[float] | None = None
    intercept: float = 0.0
    fallback_recall: float = 0.8
    n_train: int = 0
    positives: int = 0

    def _x(self, coverage: float, range_m: float, angle_cos: float, category: str) -> list[float]:
        num = [coverage, coverage * coverage, range_m, angle_cos]
        # Standardised and clipped to +-3: views unlike every calibration view (e.g. a
        # travel view far off-axis) get the edge of the fitted range, never an extrapolation.
        z = [min(max((v - m) / s, -3.0), 3.0) for v, m, s in zip(num, self.mean, self.scale, strict=True)]
        return z + [1.0 if category == c else 0.0 for c in self.categories]

    def r(self, coverage: float, range_m: float, angle_cos: float, category: str) -> float:
        """Detection probability of a view adding ``coverage`` of the state (in [0, 1))."""
        coverage = min(max(float(coverage), 0.0), 1.0)
        if coverage <= 0.0:
            return 0.0
        if self.coef is None:
            return self.fallback_recall * coverage
        logit = self.intercept + sum(w * x for w, x in zip(self.coef, self._x(coverage, range_m, angle_cos,
                                                                               category), strict=True))
        logit = max(-30.0, min(30.0, logit))  # the reference clips the logit at +-30
        return 1.0 / (1.0 + math.exp(-logit))

    @classmethod
    def fit(cls, feats: Sequence[tuple[float, float, float, str]], labels: Sequence[int], *, l2: float,
            fallback_recall: float) -> MissRateCalibrator:
        """Penalised logistic regression by Newton's method (deterministic)."""
        if len(labels) < 20 or len(set(labels)) < 2:
            return cls(fallback_recall=fallback_recall, n_train=len(labels), positives=int(sum(labels)))
        num = np.array([[c, c * c, rg, an] for c, rg, an, _ in feats], dtype=np.float64)
        mean = num.mean(axis=0)
        scale = np.where(num.std(axis=0) > 1e-9, num.std(axis=0), 1.0)
        cats = sorted({f[3] for f in feats})
        cal = cls(cats, mean.tolist(), scale.tolist(), None, 0.0, fallback_recall, len(labels), int(sum(labels)))
        x = np.array([cal._x(c, rg, an, cat) for c, rg, an, cat in feats])
        x = np.hstack([np.ones((len(x), 1)), x])
        y = np.asarray(labels, dtype=np.float64)
        w = np.zeros(x.shape[1])
        pen = np.full(x.shape[1], float(l2))
        pen[0] = 0.0
        for _ in range(50):
            p = 1.0 / (1.0 + np.exp(-np.clip(x @ w, -30, 30)))
            grad = x.T @ (p - y) + pen * w
            hess = (x * (p * (1 - p))[:, None]).T @ x + np.diag(pen) + 1e-9 * np.eye(len(w))
            step = np.linalg.solve(hess, grad)
            w -= step
            if float(np.abs(step).max()) < 1e-9:
                break
        cal.intercept = float(w[0])
        cal.coef = [float(v) for v in w[1:]]
        return cal

    def to_dict(self) -> dict[str, Any]:
        return {"categories": self.categories, "mean": self.mean, "scale": self.scale, "coef": self.coef,
                "intercept": self.intercept, "fallback_recall": self.fallback_recall, "n_train": self.n_train,
                "positives": self.positives}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MissRateCalibrator:
        return cls(list(d["categories"]), list(d["mean"]), list(d["scale"]),
                   None if d["coef"] is None else list(d["coef"]), float(d["intercept"]),
                   float(d["fallback_recall"]), int(d["n_train"]), int(d["positives"]))


# ---------------------------------------------------------------------------------------
# Pseudo-queries (training / validation examples from public histories)
# ---------------------------------------------------------------------------------------


@dataclass
class PseudoQuery:
    """A positive sighting ``label`` at ``t`` and the same episode's public history before it."""

    object_id: str
    category: str
    candidates: list[str]
    t: float
    label: str
    history: list[Mapping[str, Any]]
    key: str

    def episode(self) -> dict[str, Any]:
        return {"object_id": self.object_id, "target_category": self.category, "query_time": self.t,
                "candidate_states": self.candidates, "task_type": "P"}


def last_positive(rows: Sequence[Mapping[str, Any]], states: set[str]) -> Mapping[str, Any] | None:
    best = None
    for r in rows:
        if r["outcome"] == "seen" and r["state_id"] in states:
            best = r
    return best


def pseudo_queries(episodes: Sequence[Mapping[str, Any]], history: Mapping[str, Mapping[str, Any]],
                   min_gap_s: float) -> list[PseudoQuery]:
    """Every positive sighting that follows an earlier one by >= ``min_gap_s`` in some episode's
    history, once per evidence id (episodes in id order, the first wins)."""
    out: list[PseudoQuery] = []
    done: set[str] = set()
    for ep in sorted(episodes, key=lambda e: str(e["episode_id"])):
        ids = ep.get("history_evidence_ids") or []
        rows = _sorted_rows((history[e] for e in ids if e in history), float(ep["query_time"]))
        states = {s for s in ep["candidate_states"] if s != UNKNOWN}
        last_t = None
        for k, r in enumerate(rows):
            if r["outcome"] != "seen" or r["state_id"] not in states:
                continue
            if last_t is not None and float(r["t"]) - last_t >= min_gap_s and r["evidence_id"] not in done:
                done.add(str(r["evidence_id"]))
                before = [h for h in rows[:k] if float(h["t"]) < float(r["t"])]
                out.append(PseudoQuery(str(ep["object_id"]), str(ep["target_category"]),
                                       list(ep["candidate_states"]), float(r["t"]), str(r["state_id"]), before,
                                       str(r["evidence_id"])))
            last_t = float(r["t"])
    return out


def labelled_queries(episodes: Sequence[Mapping[str, Any]], history: Mapping[str, Mapping[str, Any]]
                     ) -> list[PseudoQuery]:
    """One query per labelled episode (train): its public history before the query time and
    its training label ``label_state``. Unlike sightings, these sit at the hours queries are
    asked, where patrols may not look. Once per (query, history): the protocols of one
    query in one world share both."""
    out: list[PseudoQuery] = []
    done: set[tuple[str, tuple[str, ...]]] = set()
    for ep in sorted(episodes, key=lambda e: str(e["episode_id"])):
        label = ep.get("label_state")
        if label is None or not ep.get("object_id"):
            continue
        ids = tuple(ep.get("history_evidence_ids") or ())
        key = (str(ep["query_id"]), ids)
        if key in done:
            continue
        done.add(key)
        t = float(ep["query_time"])
        rows = [r for r in _sorted_rows((history[e] for e in ids if e in history), t) if float(r["t"]) < t]
        out.append(PseudoQuery(str(ep["object_id"]), str(ep["target_category"]), list(ep["candidate_states"]), t,
                               str(label), rows, str(ep["episode_id"])))
    return out


def sightings(rows: Sequence[Mapping[str, Any]], states: set[str]) -> list[tuple[float, str]]:
    return [(float(r["t"]), str(r["state_id"])) for r in rows if r["outcome"] == "seen" and r["state_id"] in states]


def mobility_of(sight: Sequence[tuple[float, str]], bins: Sequence[int]) -> int:
    return min(len({s for _, s in sight}), int(bins[-1]))


# ---------------------------------------------------------------------------------------
# rho: persistence table
# ---------------------------------------------------------------------------------------


@dataclass
class PersistenceTable:
    """Hierarchical (global > dt > dt,mobility > dt,mobility,hour > ...,object) stay counts."""

    dt_edges: list[float]
    n_hours: int
    a: float
    counts: dict[str, list[float]] = field(default_factory=dict)  # level key -> [stays, n]

    def _keys(self, dt: float, mob: int, t: float, obj: str) -> list[str]:
        d = dt_bin(dt, self.dt_edges)
        h = hour_bin(t, self.n_hours)
        return ["g", f"d{d}", f"d{d}|m{mob}", f"d{d}|m{mob}|h{h}", f"d{d}|m{mob}|h{h}|{obj}"]

    def add(self, dt: float, mob: int, t: float, obj: str, stay: bool) -> None:
        for k in self._keys(dt, mob, t, obj):
            c = self.counts.setdefault(k, [0.0, 0.0])
            c[0] += float(stay)
            c[1] += 1.0

    def rho(self, dt: float, mob: int, t: float, obj: str) -> float:
        p = 0.5
        for k in self._keys(dt, mob, t, obj):
            s, n = self.counts.get(k, (0.0, 0.0))
            p = (s + self.a * p) / (n + self.a)
        return min(max(p, 1e-4), 1.0 - 1e-4)

    def to_dict(self) -> dict[str, Any]:
        return {"dt_edges": self.dt_edges, "n_hours": self.n_hours, "a": self.a, "counts": self.counts}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PersistenceTable:
        return cls([float(x) for x in d["dt_edges"]], int(d["n_hours"]), float(d["a"]),
                   {k: list(v) for k, v in d["counts"].items()})


# ---------------------------------------------------------------------------------------
# pi: relocation mixture
# ---------------------------------------------------------------------------------------


def _smoothed(counts: Mapping[str, float] | None, alts: Sequence[str], c: float) -> list[float]:
    counts = counts or {}
    v = [float(counts.get(s, 0.0)) + c for s in alts]
    tot = sum(v)
    return [x / tot for x in v]


@dataclass
class RelocationModel:
    """pi(i) = sum_c w_c P_c(i) over alternatives (``COMPONENTS`` order)."""

    n_hours: int
    smoothing: float
    sigma_h: float
    weights: list[float]
    transitions: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)  # obj > from > to
    hourly: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)  # obj > hour bin > state
    marginal: dict[str, dict[str, float]] = field(default_factory=dict)  # obj > state
    _own_key: Any = field(default=None, repr=False, compare=False)
    _own: dict[str, float] = field(default_factory=dict, repr=False, compare=False)

    def components(self, alts: Sequence[str], obj: str, s_last: str | None, t: float,
                   sight: Sequence[tuple[float, str]]) -> list[list[float]]:
        """(4, len(alts)) component distributions over ``alts``."""
        c = self.smoothing
        trans = _smoothed(self.transitions.get(obj, {}).get(s_last or "", {}), alts, c)
        hourly = _smoothed(self.hourly.get(obj, {}).get(str(hour_bin(t, self.n_hours)), {}), alts, c)
        marg = _smoothed(self.marginal.get(obj, {}), alts, c)
        return [trans, hourly, marg, _smoothed(self.own_history(t, sight), alts, c)]

    def own_history(self, t: float, sight: Sequence[tuple[float, str]]) -> dict[str, float]:
        """Hour-kernel weight of each state among the episode's own sightings (memoised for
        the last (t, sightings) asked: the kernel's rows all ask the same)."""
        key = (float(t), tuple(sight))
        if self._own_key == key:
            return self._own
        hq = hour_of(t)
        own: dict[str, float] = {}
        for ts, s in sight:
            dh = abs(hour_of(ts) - hq)
            dh = min(dh, 24.0 - dh)
            own[s] = own.get(s, 0.0) + math.exp(-0.5 * (dh / self.sigma_h) ** 2)
        self._own_key, self._own = key, own
        return own

    def probs(self, alts: Sequence[str], obj: str, s_last: str | None, t: float,
              sight: Sequence[tuple[float, str]]) -> list[float]:
        comps = self.components(alts, obj, s_last, t, sight)
        out = [sum(w * comp[k] for w, comp in zip(self.weights, comps, strict=True)) for k in range(len(alts))]
        tot = sum(out)
        return [x / tot for x in out]

    def to_dict(self) -> dict[str, Any]:
        return {"n_hours": self.n_hours, "smoothing": self.smoothing, "sigma_h": self.sigma_h,
                "weights": self.weights, "transitions": self.transitions, "hourly": self.hourly,
                "marginal": self.marginal}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RelocationModel:
        return cls(int(d["n_hours"]), float(d["smoothing"]), float(d["sigma_h"]), list(d["weights"]),
                   d["transitions"], d["hourly"], d["marginal"])


# ---------------------------------------------------------------------------------------
# K(dt): transition kernel
# ---------------------------------------------------------------------------------------


@dataclass
class TransitionKernel:
    """``K(dt) = e^{-lambda dt} I + (1 - e^{-lambda dt}) M`` over a state list (rows sum to 1).

    ``lambda`` is the object's move rate (1/s) fitted on chronological training tuples;
    ``M`` the relocation rows (from each source state, :class:`RelocationModel`).
    """

    rates: dict[str, float]
    default_rate: float

    def rate(self, obj: str) -> float:
        return self.rates.get(obj, self.default_rate)

    def stay_prob(self, obj: str, dt: float) -> float:
        """P(no move in dt seconds) = exp(-lambda dt)."""
        rate, dt = self.rate(obj), max(float(dt), 0.0)
        return 1.0 if rate <= 0.0 or dt == 0.0 else math.exp(-rate * dt)

    def relocation_rows(self, states: Sequence[str], obj: str, relocation: RelocationModel, t: float,
                        sight: Sequence[tuple[float, str]] = ()) -> list[list[float]]:
        """(n, n) M: where the target goes when it moves from each state (zero diagonal; a row
        is all zero only when there is nowhere else to go)."""
        out = []
        for i, src in enumerate(states):
            row = [0.0] * len(states)
            alts = [s for s in states if s != src]
            if alts:
                pr = relocation.probs(alts, obj, None if src == UNKNOWN else src, t, sight)
                others = [j for j in range(len(states)) if j != i]
                for j, v in zip(others, pr, strict=True):
                    row[j] = v
            out.append(row)
        return out

    def matrix(self, states: Sequence[str], obj: str, dt: float, relocation: RelocationModel, t: float,
               sight: Sequence[tuple[float, str]] = ()) -> list[list[float]]:
        """(n, n) row-stochastic K(dt) over ``states`` (``unknown`` included as a state)."""
        stay = self.stay_prob(obj, dt)
        if stay >= 1.0:
            return [[1.0 if i == j else 0.0 for j in range(len(states))] for i in range(len(states))]
        rows = self.relocation_rows(states, obj, relocation, t, sight)
        return [[stay if i == j else (1.0 - stay) * m for j, m in enumerate(row)] if any(row) else
                [1.0 if i == j else 0.0 for j in range(len(row))] for i, row in enumerate(rows)]

    def to_dict(self) -> dict[str, Any]:
        return {"rates": self.rates, "default_rate": self.default_rate}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TransitionKernel:
        return cls({k: float(v) for k, v in d["rates"].items()}, float(d["default_rate"]))


def fit_move_rate(dts: Sequence[float], moved: Sequence[bool], prior: tuple[float, float] = (0.0, 0.0)) -> float:
    """Rate lambda maximising sum log P(moved | dt) under P(moved) = 1 - exp(-lambda dt), with a
    gamma-like prior of ``prior[0]`` pseudo moves over ``prior[1]`` pseudo seconds."""
    dt = np.asarray(dts, dtype=np.float64)
    mv = np.asarray(moved, dtype=bool)

    def ll(log_rate: float) -> float:
        lam = math.exp(log_rate)
        x = lam * dt
        val = float(np.sum(np.log(-np.expm1(-x[mv]) + 1e-300))) - float(np.sum(x[~mv]))
        return val + prior[0] * log_rate - lam * prior[1]

    lo, hi = math.log(1e-8), math.log(1e-1)
    g = (math.sqrt(5) - 1) / 2
    a, b = lo, hi
    for _ in range(80):  # golden-section search (ll is unimodal in log lambda)
        c1, c2 = b - g * (b - a), a + g * (b - a)
        if ll(c1) < ll(c2):
            a = c1
        else:
            b = c2
    return math.exp((a + b) / 2)


@dataclass
class AnalogModel:
    """Calendar analogues: training pseudo-queries of the same object, last state and mobility
    bin, weighted by a Gaussian kernel on the hour of the last sighting, the hour of the query
    (circular, ``sigma_h`` hours) and log elapsed time (``sigma_logdt``). Their label
    distribution ``P_a`` (effective count ``n``) is blended with the count prior ``b_c``:
    ``b = (n P_a + strength b_c) / (n + strength)``. This is what learns a routine ("seen at
    the desk in the morning -> on the counter by evening"); ``strength = inf`` disables it.
    """

    sigma_h: float
    sigma_logdt: float
    strength: float
    examples: dict[str, list[list[Any]]] = field(default_factory=dict)  # "obj|state|mob" -> rows
    _arrays: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]] = field(
        default_factory=dict, repr=False, compare=False)

    @staticmethod
    def key(obj: str, s_last: str, mob: int) -> str:
        return f"{obj}|{s_last}|{mob}"

    def add(self, obj: str, s_last: str, mob: int, t_last: float, t_q: float, label: str) -> None:
        self.examples.setdefault(self.key(obj, s_last, mob), []).append(
            [round(hour_of(t_last), 4), round(hour_of(t_q), 4), round(math.log(max(t_q - t_last, 1.0)), 4), label])

    def distribution(self, obj: str, s_last: str, mob: int, t_last: float, t_q: float) -> tuple[dict[str, float],
                                                                                                 float]:
        """(label -> weight share, effective count) of the analogues (empty when none)."""
        if not math.isfinite(self.strength):
            return {}, 0.0
        k = self.key(obj, s_last, mob)
        if k not in self._arrays:
            rows = self.examples.get(k) or []
            self._arrays[k] = (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                               np.array([r[2] for r in rows]), [str(r[3]) for r in rows])
        h1, h2, ldt, labels = self._arrays[k]
        if not labels:
            return {}, 0.0
        d1 = np.abs(h1 - hour_of(t_last))
        d1 = np.minimum(d1, 24.0 - d1)
        d2 = np.abs(h2 - hour_of(t_q))
        d2 = np.minimum(d2, 24.0 - d2)
        dd = ldt - math.log(max(t_q - t_last, 1.0))
        w = np.exp(-0.5 * ((d1 / self.sigma_h) ** 2 + (d2 / self.sigma_h) ** 2 + (dd / self.sigma_logdt) ** 2))
        n = float(w.sum())
        if n <= 1e-12:
            return {}, 0.0
        out: dict[str, float] = {}
        for lab, wi in zip(labels, w.tolist(), strict=True):
            out[lab] = out.get(lab, 0.0) + wi / n
        return out, n

    def to_dict(self) -> dict[str, Any]:
        return {"sigma_h": self.sigma_h, "sigma_logdt": self.sigma_logdt,
                "strength": self.strength if math.isfinite(self.strength) else None, "examples": self.examples}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> AnalogModel:
        return cls(float(d["sigma_h"]), float(d["sigma_logdt"]),
                   math.inf if d["strength"] is None else float(d["strength"]), d["examples"])


# ---------------------------------------------------------------------------------------
# The belief model
# ---------------------------------------------------------------------------------------


@dataclass
class BeliefModel:
    """The fitted belief (see the module docstring). Build with :func:`fit_from_build`."""

    persistence: PersistenceTable
    relocation: RelocationModel
    kernel: TransitionKernel
    calibrator: MissRateCalibrator
    geometry: StateGeometry
    params: dict[str, Any]
    meta: dict[str, Any] = field(default_factory=dict)
    analog: AnalogModel | None = None
    #: weight gamma of the history's no-detection rounds (r -> gamma r), selected on val days:
    #: repeated patrol views from one pose are correlated, so their misses are weaker evidence
    #: than independent looks.
    history_weight: float = 1.0

    # -- prediction ------------------------------------------------------------------------

    def miss_r(self, row: Mapping[str, Any], coverage: float, category: str) -> float:
        """Calibrated detection probability of a view (row's camera pose) adding ``coverage``."""
        rg, an = self.geometry.view_features(row.get("camera_pose"), str(row["state_id"]))
        return self.calibrator.r(coverage, rg, an, category)

    def prior(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        """b_q^-: persistence-relocation prior before the negative history (sums to 1)."""
        cands = list(episode["candidate_states"])
        if UNKNOWN not in cands:
            cands.append(UNKNOWN)
        states = [s for s in cands if s != UNKNOWN]
        t_q = float(episode["query_time"])
        obj = str(episode["object_id"])
        rows = _sorted_rows(history, t_q)
        sight = sightings(rows, set(states))
        u = float(self.params["unknown_share"])
        if not sight:
            rho, s_last = 0.0, None
        else:
            t_last, s_last = sight[-1]
            mob = mobility_of(sight, self.params["mobility_bins"])
            rho = self.persistence.rho(t_q - t_last, mob, t_q, obj)
        alts = [s for s in states if s != s_last]
        pi = self.relocation.probs(alts, obj, s_last, t_q, sight) if alts else []
        out = {s: 0.0 for s in cands}
        for s, p in zip(alts, pi, strict=True):
            out[s] = (1.0 - rho) * (1.0 - u) * p
        out[UNKNOWN] = (1.0 - rho) * u if alts else 1.0 - rho
        if s_last is not None:
            out[s_last] = rho
            if self.analog is not None:
                dist, n = self.analog.distribution(obj, s_last, mob, t_last, t_q)
                dist = {k: v for k, v in dist.items() if k in out}
                tot = sum(dist.values())
                if tot > 0:
                    a = self.analog.strength
                    for k in out:
                        out[k] = (n * dist.get(k, 0.0) / tot + a * out[k]) / (n + a)
        return out

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        """Belief over ``candidate_states`` (incl. ``unknown``) at the query time; sums to 1.

        The prior, then every no-detection round after the last positive sighting (paper
        eq. bayes, ``1 - r`` at the looked-at state, r discounted by the chance that the
        target moved since that view).
        """
        b = self.prior(episode, history)
        t_q = float(episode["query_time"])
        rows = _sorted_rows(history, t_q)
        states = {s for s in b if s != UNKNOWN}
        last = last_positive(rows, states)
        t_last = -math.inf if last is None else float(last["t"])
        after = [r for r in rows if float(r["t"]) > t_last and r["outcome"] == "notseen" and r["state_id"] in states]
        obj = str(episode["object_id"])
        cat = str(episode.get("target_category", ""))
        for state, cov, row, t_end in history_rounds(after, float(self.params["calibration_window_s"]),
                                                     float(self.params["min_new_coverage"])):
            r = self.history_weight * self.miss_r(row, cov, cat) * self.kernel.stay_prob(obj, t_q - t_end)
            b[state] *= max(1.0 - r, 1e-9)
        tot = sum(b.values())
        return {s: v / tot for s, v in b.items()}

    # -- persistence -----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {"format": MODEL_FORMAT, "params": self.params, "meta": self.meta,
                "persistence": self.persistence.to_dict(), "relocation": self.relocation.to_dict(),
                "kernel": self.kernel.to_dict(), "calibrator": self.calibrator.to_dict(),
                "geometry": self.geometry.to_dict(), "analog": None if self.analog is None else self.analog.to_dict(),
                "history_weight": self.history_weight}

    def save(self, path: str | Path) -> Path:
        from .parquet_io import atomic_write_text

        return atomic_write_text(path, json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"),
                                                  allow_nan=False) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> BeliefModel:
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            msg = describe("belief model file not found", file=p, fix="run `evoworld agent fit --build OUT --out FILE`")
            raise UsageError(msg) from None
        except json.JSONDecodeError as exc:
            msg = describe("belief model file is not JSON", file=p, line=exc.lineno, expected="JSON", found=exc.msg)
            raise UsageError(msg) from None
        if not isinstance(d, dict) or d.get("format") != MODEL_FORMAT:
            msg = describe("not a belief model file", file=p, field="format", expected=MODEL_FORMAT,
                           found=d.get("format") if isinstance(d, dict) else type(d).__name__,
                           fix="refit with `evoworld agent fit`")
            raise UsageError(msg)
        return cls(PersistenceTable.from_dict(d["persistence"]), RelocationModel.from_dict(d["relocation"]),
                   TransitionKernel.from_dict(d["kernel"]), MissRateCalibrator.from_dict(d["calibrator"]),
                   StateGeometry.from_dict(d["geometry"]), dict(d["params"]), dict(d["meta"]),
                   None if d.get("analog") is None else AnalogModel.from_dict(d["analog"]),
                   float(d.get("history_weight", 1.0)))


def history_rounds(rows: Sequence[Mapping[str, Any]], window_s: float,
                   min_new: float) -> list[tuple[str, float, Mapping[str, Any], float]]:
    """No-detection rows (time order) grouped per state into time-valid rounds.

    A round starts at a state's first row and holds its rows within ``window_s``; one
    round is one measurement with the round's best coverage (overlapping views of one
    sweep never multiply), and rounds whose best view has the same camera pose count once
    (the latest). Rounds whose coverage is not above ``min_new`` are dropped.
    Returns (state, coverage, best row, last time) per round, in start-time order.
    """
    open_: dict[str, list[Any]] = {}
    out: list[list[Any]] = []
    for r in rows:
        s = str(r["state_id"])
        t = float(r["t"])
        cur = open_.get(s)
        if cur is None or t - cur[4] > window_s:
            cur = [s, float(r["coverage"]), r, t, t]
            open_[s] = cur
            out.append(cur)
        else:
            if float(r["coverage"]) > cur[1]:
                cur[1], cur[2] = float(r["coverage"]), r
            cur[3] = t
    # One measurement per (state, camera pose): repeated patrol views from the same pose share
    # their occlusions, so their misses are one piece of evidence, not independent ones (the
    # most recent round of each pose is kept).
    latest: dict[tuple[str, tuple[float, ...]], list[Any]] = {}
    for rnd in out:
        pose = rnd[2].get("camera_pose")
        key = (rnd[0], tuple(round(float(v), 2) for v in pose[:4]) if pose is not None else ())
        latest[key] = rnd
    keep = {id(r) for r in latest.values()}
    return [(s, c, row, t_end) for s, c, row, t_end, _ in (r for r in out if id(r) in keep) if c > min_new]


# ---------------------------------------------------------------------------------------
# Fitting from a build's public shards
# ---------------------------------------------------------------------------------------


def public_scene_dirs(build_dir: str | Path, scene_id: str | None = None) -> list[Path]:
    """Scene folders of a build (``OUT/<scene>`` holding ``public/``), optionally one scene."""
    return scene_build_dirs(build_dir, "public", scene_id=scene_id)


def _public_part_files(scene_dir: Path, split: str) -> tuple[list[Path], list[Path]]:
    base = scene_dir / "public" / split
    eps, hist = [], []
    if base.is_dir():
        for fam in sorted(p for p in base.iterdir() if p.is_dir()):
            parts = sorted(fam.glob("part-*.parquet"))
            (hist if fam.name == "history" else eps).extend(parts)
    return eps, hist


def _assert_public(path: Path, scene_dir: Path) -> None:
    rel = path.resolve().relative_to(scene_dir.resolve())
    if rel.parts[0] != "public":  # the fit never opens the private tree
        msg = describe("refusing to read a non-public file for fitting", file=path, expected="public/...",
                       found=str(rel))
        raise UsageError(msg)


def read_public_split(build_dir: str | Path, split: str,
                      scene_id: str | None = None) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]:
    """Public episode rows (every family) and public observation rows of one split."""
    from . import parquet_io, schemas

    obs_cols = [c for c in schemas.columns_with("observation", "public")]
    # Public columns plus the training labels (analysis columns: values in train only).
    ep_cols = set(schemas.columns_with("episode_public", "public")) | set(
        schemas.columns_with("episode_public", "analysis"))
    episodes: list[dict[str, Any]] = []
    history: dict[str, dict[str, Any]] = {}
    for sd in public_scene_dirs(build_dir, scene_id):
        eps, hist = _public_part_files(sd, split)
        for p in eps:
            _assert_public(p, sd)
            t = parquet_io.read_table(p, schema="episode_public")
            episodes += [{k: v for k, v in r.items() if k in ep_cols} for r in t.to_pylist()]
        for p in hist:
            _assert_public(p, sd)
            t = parquet_io.read_table(p, schema="observation")
            for r in t.select([c for c in obs_cols if c in t.column_names]).to_pylist():
                history[r["evidence_id"]] = r
    return episodes, history


def calibration_examples(episodes: Sequence[Mapping[str, Any]], history: Mapping[str, Mapping[str, Any]],
                         window_s: float) -> list[tuple[Mapping[str, Any], str, int]]:
    """(row, category, detected) for observations whose state is known to hold the target.

    Within each episode's history (one world), a row at state s is labelled present when
    another positive sighting at s lies within ``window_s`` of it (before or after) and none
    at another state does; its own outcome is the label (so selection never uses it). With
    about one move a day the target rarely leaves within the window.
    """
    out = []
    done: set[str] = set()
    for ep in sorted(episodes, key=lambda e: str(e["episode_id"])):
        rows = _sorted_rows((history[e] for e in ep.get("history_evidence_ids") or [] if e in history),
                            float(ep["query_time"]))
        pos = [(float(r["t"]), str(r["state_id"]), str(r["evidence_id"])) for r in rows if r["outcome"] == "seen"]
        for r in rows:
            eid = str(r["evidence_id"])
            if eid in done or r["outcome"] not in ("seen", "notseen"):
                continue
            t, s = float(r["t"]), str(r["state_id"])
            near = [(tp, sp) for tp, sp, ep_id in pos if ep_id != eid and abs(tp - t) <= window_s]
            if near and all(sp == s for _, sp in near):
                done.add(eid)
                out.append((r, str(ep["target_category"]), int(r["outcome"] == "seen")))
    return out


def _count_tables(pqs: Sequence[PseudoQuery], episodes: Sequence[Mapping[str, Any]],
                  history: Mapping[str, Mapping[str, Any]], n_hours: int) -> tuple[dict, dict, dict]:
    trans: dict[str, dict[str, dict[str, float]]] = {}
    for q in pqs:
        sight = sightings(q.history, set(q.candidates))
        if sight and sight[-1][1] != q.label:
            d = trans.setdefault(q.object_id, {}).setdefault(sight[-1][1], {})
            d[q.label] = d.get(q.label, 0.0) + 1.0
    hourly: dict[str, dict[str, dict[str, float]]] = {}
    marg: dict[str, dict[str, float]] = {}
    seen_keys: set[tuple[str, str, int]] = set()
    obj_of = {}
    for ep in episodes:
        for e in ep.get("history_evidence_ids") or []:
            obj_of[e] = str(ep["object_id"])
    for eid in sorted(obj_of):
        r = history.get(eid)
        if r is None or r["outcome"] != "seen":
            continue
        obj = obj_of[eid]
        key = (obj, str(r["state_id"]), int(float(r["t"]) // 1800))  # one count per sweep
        if key in seen_keys:
            continue
        seen_keys.add(key)
        h = str(hour_bin(float(r["t"]), n_hours))
        d = hourly.setdefault(obj, {}).setdefault(h, {})
        d[key[1]] = d.get(key[1], 0.0) + 1.0
        m = marg.setdefault(obj, {})
        m[key[1]] = m.get(key[1], 0.0) + 1.0
    return trans, hourly, marg


def _persistence_examples(pqs: Sequence[PseudoQuery], mob_bins: Sequence[int]) -> list[tuple[float, int, float, str,
                                                                                            bool]]:
    out = []
    for q in pqs:
        sight = sightings(q.history, set(q.candidates))
        if not sight:
            continue
        out.append((q.t - sight[-1][0], mobility_of(sight, mob_bins), q.t, q.object_id, sight[-1][1] == q.label))
    return out


def _em_weights(comps: np.ndarray, iters: int = 200) -> tuple[list[float], float]:
    """Mixture weights maximising sum log sum_c w_c comps[n, c] (EM); returns (w, mean NLL)."""
    n_c = comps.shape[1]
    w = np.full(n_c, 1.0 / n_c)
    for _ in range(iters):
        mix = comps @ w
        resp = comps * w / mix[:, None]
        w_new = resp.mean(axis=0)
        if float(np.abs(w_new - w).max()) < 1e-10:
            w = w_new
            break
        w = w_new
    return [round(float(x), 10) for x in w], float(-np.mean(np.log(comps @ w)))


def fit_from_build(build_dir: str | Path, scene_id: str | None = None) -> BeliefModel:
    """Fit the belief model from a build's PUBLIC train shards; select on val; calibrate on val.

    Parameters
    ----------
    build_dir : ``build-scene --out`` folder (or one scene folder in it).
    scene_id : only this scene (default: every scene of the build).
    """
    bp = BeliefParams.from_manifest()
    p = dict(bp.values)
    train_eps, train_hist = read_public_split(build_dir, "train", scene_id)
    val_eps, val_hist = read_public_split(build_dir, "val", scene_id)
    if not train_eps or not train_hist:
        msg = describe("build has no public train episodes with histories", file=build_dir, record=scene_id,
                       expected="public/train/<family>/part-*.parquet and public/train/history", found="none")
        raise UsageError(msg)
    gap = float(p["min_pseudo_query_gap_s"])
    # Sightings in the history, plus the train split's labelled queries (val has no labels).
    labelled = labelled_queries(train_eps, train_hist)
    tr_q = labelled + pseudo_queries(train_eps, train_hist, gap)
    va_q = pseudo_queries(val_eps, val_hist, gap)
    geometry = StateGeometry.fit([*train_hist.values(), *val_hist.values()], float(p["sufficient_coverage"]))
    mob_bins = p["mobility_bins"]
    tr_ex = _persistence_examples(tr_q, mob_bins)
    va_ex = _persistence_examples(va_q, mob_bins) or tr_ex  # no val days: select on train
    # -- rho: (hour bins, smoothing) by validation NLL of stay / move
    best = None
    for n_h in p["hour_bins_grid"]:
        for a in p["smoothing_grid"]:
            tab = PersistenceTable([float(e) for e in p["dt_edges_s"]], int(n_h), float(a))
            for ex in tr_ex:
                tab.add(*ex)
            nll = -float(np.mean([math.log(tab.rho(dt, m, t, o) if st else 1.0 - tab.rho(dt, m, t, o))
                                  for dt, m, t, o, st in va_ex])) if va_ex else 0.0
            if best is None or nll < best[0] - 1e-12:
                best = (nll, tab)
    assert best is not None
    rho_nll, persistence = best
    n_hours = persistence.n_hours
    trans, hourly, marg = _count_tables(tr_q, train_eps, train_hist, n_hours)
    # -- pi: mixture weights by EM on validation moves, per own-history kernel width
    moved_val = [q for q in (va_q or tr_q) if (s := sightings(q.history, set(q.candidates))) and s[-1][1] != q.label]
    best_r = None
    for sigma in p["hour_kernel_grid_h"]:
        rel = RelocationModel(n_hours, float(p["count_smoothing"]), float(sigma), [0.25] * 4, trans, hourly, marg)
        rows = []
        for q in moved_val:
            sight = sightings(q.history, set(q.candidates))
            alts = [s for s in q.candidates if s not in (UNKNOWN, sight[-1][1])]
            if q.label not in alts:
                continue
            comps = rel.components(alts, q.object_id, sight[-1][1], q.t, sight)
            k = alts.index(q.label)
            rows.append([c[k] for c in comps])
        if rows:
            w, nll = _em_weights(np.asarray(rows))
        else:
            w, nll = [0.25] * 4, 0.0
        if best_r is None or nll < best_r[0] - 1e-12:
            rel.weights = w
            best_r = (nll, rel)
    assert best_r is not None
    pi_nll, relocation = best_r
    # -- K(dt): move rates from chronological training tuples
    prior = tuple(float(x) for x in p["move_rate_prior"])
    default_rate = fit_move_rate([e[0] for e in tr_ex], [not e[4] for e in tr_ex]) if tr_ex else 1.0 / DAY_S
    rates = {}
    for obj in sorted({e[3] for e in tr_ex}):
        sub = [e for e in tr_ex if e[3] == obj]
        rates[obj] = fit_move_rate([e[0] for e in sub], [not e[4] for e in sub],
                                   (prior[0], prior[0] / max(default_rate, 1e-12)))
    kernel = TransitionKernel(rates, default_rate)
    # -- r: logistic miss-rate calibrator on validation observations
    cal_ex = calibration_examples(val_eps, val_hist, float(p["calibration_window_s"]))
    feats = []
    for row, cat, _ in cal_ex:
        rg, an = geometry.view_features(row.get("camera_pose"), str(row["state_id"]))
        feats.append((float(row["coverage"]), rg, an, cat))
    calibrator = MissRateCalibrator.fit(feats, [y for _, _, y in cal_ex], l2=float(p["calibration_l2"]),
                                        fallback_recall=float(p["uncalibrated_recall"]))
    meta = {"splits": {"fit": "train", "select": "val", "calibrate": "val"},
            "scenes": [sd.name for sd in public_scene_dirs(build_dir, scene_id)],
            "train_episodes": len(train_eps), "val_episodes": len(val_eps),
            "train_pseudo_queries": len(tr_q), "train_labelled_queries": len(labelled),
            "val_pseudo_queries": len(va_q),
            "calibration_examples": len(cal_ex), "calibration_detected": int(sum(y for _, _, y in cal_ex)),
            "selected": {"hour_bins": n_hours, "rho_smoothing": persistence.a, "sigma_h": relocation.sigma_h,
                         "weights": dict(zip(COMPONENTS, relocation.weights, strict=True))},
            "val_nll": {"rho_bernoulli": round(rho_nll, 6), "relocation": round(pi_nll, 6)},
            "default_move_rate_per_day": round(default_rate * DAY_S, 6)}
    model = BeliefModel(persistence, relocation, kernel, calibrator, geometry, p, meta)
    # -- calendar analogues: kernel widths and blend strength by validation NLL of predict
    examples = AnalogModel(1.0, 1.0, 1.0)
    for q in tr_q:
        sight = sightings(q.history, set(q.candidates))
        if sight:
            examples.add(q.object_id, sight[-1][1], mobility_of(sight, mob_bins), sight[-1][0], q.t, q.label)
    sel_q = va_q or tr_q[: min(len(tr_q), 2000)]
    best_nll, best_analog = prediction_nll(model, sel_q), None
    for sh in p["analog_sigma_h_grid"]:
        for sd in p["analog_sigma_logdt_grid"]:
            for a in p["analog_strength_grid"]:
                model.analog = AnalogModel(float(sh), float(sd), float(a), examples.examples)
                nll = prediction_nll(model, sel_q)
                if nll < best_nll - 1e-12:
                    best_nll, best_analog = nll, model.analog
    model.analog = best_analog
    # -- weight of the history's no-detection rounds
    best_w = model.history_weight
    for gw in p["history_weight_grid"]:
        model.history_weight = float(gw)
        nll = prediction_nll(model, sel_q)
        if nll < best_nll - 1e-12:
            best_nll, best_w = nll, float(gw)
    model.history_weight = best_w
    meta["selected"]["history_weight"] = best_w
    meta["selected"]["analog"] = None if best_analog is None else {
        "sigma_h": best_analog.sigma_h, "sigma_logdt": best_analog.sigma_logdt, "strength": best_analog.strength}
    if va_q:
        meta["val_nll"]["state"] = round(best_nll, 6)
    return model


def prediction_nll(model: BeliefModel, pqs: Sequence[PseudoQuery]) -> float:
    """Mean NLL of the full :meth:`BeliefModel.predict` on pseudo-queries (1e-12 floor)."""
    return float(np.mean([-math.log(max(model.predict(q.episode(), q.history).get(q.label, 0.0), 1e-12))
                          for q in pqs]))
