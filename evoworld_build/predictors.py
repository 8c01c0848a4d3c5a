"""Baseline current-state predictors (paper appendix A.5), fitted from public training data.

Every predictor maps one episode (its public row) and the target's public history (the
``observation`` rows its ``history_evidence_ids`` name) to a distribution over the episode's
``candidate_states``, ``unknown`` included:

- **Uniform**: the same mass on every candidate and ``unknown``.
- **Last Seen**: ``last_seen_mass`` on the latest positive sighting in the history, the rest
  spread evenly (the reference agent's prior; a one-hot belief would floor the NLL).
- **Object Frequency**: P(state | object) from the object's positive sightings and training
  labels in the training split, additively smoothed.
- **Time Frequency** (the paper's Time-Conditioned Prior): P(state | object, hour-of-day
  bin, weekday bin) of the query time, backed off hierarchically (hour x weekday cell ->
  hour bin -> Object Frequency), so a thin cell stays near its parent.
- **Markov**: P(next state | last sighting's state, object) from consecutive positive
  sightings of the training histories and (last sighting, training label) pairs, backed off
  to Object Frequency; applied from the episode's last seen state.
- **Instance Hotspot**: where the target instance spends its time along its own training
  trajectory (time between consecutive sightings credited to the states), nothing else.
- **History Role**: a category-level prior over each candidate's role in the episode's own
  public history (last seen / seen earlier / looked at / never looked at / unknown), the one
  public state description that means the same in every scene (leave-one-scene-out).

Fitting reads only the **public** tree of the training split (``public/train/history`` and
the ``history_evidence_ids`` of ``public/train/<family>``). Object Frequency, Time Frequency
and Markov count the history's sightings and, once per (query, history), the train
episodes' training labels (``label_state`` at the query time; :func:`labelled_examples`):
the labels say where targets are at the hours queries are asked, which patrols may not
observe. Instance Hotspot (but for its Object Frequency fallback) and History Role use the
histories only. The three paired worlds are observed separately but their
public rows are indistinguishable (``world_id`` is private; household, object and state ids
are shared by the paired worlds), so the counts pool the worlds, as a researcher holding
the release would. This is why Time Frequency gains little over Object Frequency on a
build: the routine world's hour-of-day structure is averaged with the static world (the
same state at every hour) and the random one. Consecutive-sighting pairs come from each training episode's own history
(one world each), deduplicated by evidence id, so no pair joins two worlds.

Counts are keyed by (household, object, state): a predictor fitted on one build applies to
that household's episodes of every split; an object it never saw (a held-out home) gets the
smoothing alone, i.e. uniform. Authored numbers: ``manifests/baselines/baselines.json``.
A fitted predictor is a small JSON document (:meth:`Predictor.save` / :func:`load_model`),
which is what the baseline navigation agent (``agents/baseline.py``) loads.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from . import params as manifest_params
from .belief import labelled_queries, public_scene_dirs
from .errors import ConfigError, EvaluationError, UsageError, describe

UNKNOWN = "unknown"
MANIFEST = "baselines/baselines"
MODEL_FORMAT = "evoworld-baseline-predictor"
MODEL_VERSION = 1
DAY_S = 86400.0
EPISODE_FAMILIES = ("P", "N1", "N2", "N3", "N4", "N5", "VLN", "EQA")


@dataclass(frozen=True)
class BaselineParams:
    """Typed view of ``manifests/baselines/baselines.json`` (see each value's note there)."""

    smoothing: float
    last_seen_mass: float
    hour_bin_h: float
    backoff_weight: float
    min_seen_confidence: float
    #: weekday bin of each day index mod 7 (7 ints)
    weekday_bins: tuple[int, ...]
    hotspot_max_gap_h: float
    #: History Role's elapsed-time bin edges (s since the last positive sighting)
    role_dt_edges_s: tuple[float, ...]

    def __post_init__(self) -> None:
        # JSON model files hold lists; keep the frozen values hashable and typed.
        object.__setattr__(self, "weekday_bins", tuple(int(b) for b in self.weekday_bins))
        object.__setattr__(self, "role_dt_edges_s", tuple(float(e) for e in self.role_dt_edges_s))
        if len(self.weekday_bins) != 7:
            msg = describe("weekday_bins must give a bin for each day of the week", file=f"manifests/{MANIFEST}.json",
                           field="weekday_bins", expected="7 integers (day index mod 7 -> bin)",
                           found=list(self.weekday_bins))
            raise ConfigError(msg)

    @classmethod
    def from_manifest(cls) -> BaselineParams:
        vals = manifest_params.values(MANIFEST)
        lists = ("weekday_bins", "role_dt_edges_s")
        out: dict[str, Any] = {k: float(vals[k]) for k in cls.__dataclass_fields__ if k not in lists}
        return cls(**{k: tuple(vals[k]) for k in lists}, **out)


# ---------------------------------------------------------------------------------------
# Public data of a build
# ---------------------------------------------------------------------------------------


def _parts(folder: Path, schema: str) -> list[dict[str, Any]]:
    from . import parquet_io

    rows: list[dict[str, Any]] = []
    for path in sorted(folder.glob("part-*.parquet")):
        rows.extend(parquet_io.read_table(path, schema=schema).to_pylist())
    return rows


@dataclass
class PublicSplit:
    """The public episodes of one split and the history rows they reference."""

    episodes: list[dict[str, Any]]  # sorted by episode id
    history: dict[str, dict[str, Any]]  # evidence id -> public observation row
    #: :func:`labelled_examples` by sighting-confidence threshold (filled on first use)
    labels: dict[float, list[LabelledExample]] = field(default_factory=dict, repr=False, compare=False)

    def history_of(self, episode: Mapping[str, Any]) -> list[dict[str, Any]]:
        """The episode's history rows in their stored (time) order."""
        return [self.history[e] for e in episode.get("history_evidence_ids") or [] if e in self.history]


def load_public(build_dir: str | Path, split: str, families: Sequence[str] = EPISODE_FAMILIES, *,
                scene_id: str | None = None) -> PublicSplit:
    """Public episodes of ``families`` in ``split`` and their history (public columns only)."""
    return load_public_dirs(public_scene_dirs(build_dir, scene_id), split, families)


def load_public_dirs(scene_dirs: Sequence[Path], split: str,
                     families: Sequence[str] = EPISODE_FAMILIES) -> PublicSplit:
    """:func:`load_public` of exactly these scene folders (e.g. every scene but a held-out one);
    only ``<scene>/public/<split>/...`` files are opened."""
    from . import schemas

    public_cols = set(schemas.columns_with("observation", "public"))
    episodes: list[dict[str, Any]] = []
    history: dict[str, dict[str, Any]] = {}
    for sd in scene_dirs:
        for fam in families:
            episodes.extend(_parts(sd / "public" / split / fam, "episode_public"))
        for r in _parts(sd / "public" / split / "history", "observation"):
            history[r["evidence_id"]] = {k: v for k, v in r.items() if k in public_cols}
    episodes.sort(key=lambda r: r["episode_id"])
    return PublicSplit(episodes, history)


def is_positive(row: Mapping[str, Any], p: BaselineParams) -> bool:
    """A public observation that counts as a sighting of its object at its state."""
    return row.get("outcome") == "seen" and float(row.get("confidence") or 0.0) >= p.min_seen_confidence


def last_positive(history: Iterable[Mapping[str, Any]], query_time: float, p: BaselineParams) -> str | None:
    """State of the latest positive sighting at or before the query time (ties: larger id)."""
    best: tuple[float, str] | None = None
    for r in history:
        t = float(r["t"])
        if t <= query_time and is_positive(r, p):
            key = (t, str(r["state_id"]))
            if best is None or key > best:
                best = key
    return None if best is None else best[1]


def hour_bin(t: float, p: BaselineParams) -> int:
    """Hour-of-day bin of a time in seconds since the world's start."""
    n = max(1, int(round(24.0 / p.hour_bin_h)))
    return min(int(((t % DAY_S) / 3600.0) // p.hour_bin_h), n - 1)


def weekday_bin(t: float, p: BaselineParams) -> int:
    """Weekday bin of a time in seconds since the world's start (day index mod 7, public)."""
    return p.weekday_bins[int(t // DAY_S) % 7]


def calendar_cell(t: float, p: BaselineParams) -> str:
    """Key of the (hour bin, weekday bin) cell of a time: ``"<hour bin>|<weekday bin>"``."""
    return f"{hour_bin(t, p)}|{weekday_bin(t, p)}"


# ---------------------------------------------------------------------------------------
# Count tables
# ---------------------------------------------------------------------------------------


def _key(household_id: str, object_id: str) -> str:
    return f"{household_id}|{object_id}"


def _smoothed(counts: Mapping[str, float], candidates: Sequence[str], alpha: float) -> dict[str, float]:
    """Counts restricted to ``candidates`` plus additive smoothing; sightings at states
    outside the candidate set are mass of ``unknown`` (the object was somewhere else)."""
    cand = set(candidates)
    w = {s: alpha + float(counts.get(s, 0.0)) for s in candidates}
    outside = sum(float(c) for s, c in counts.items() if s not in cand)
    if UNKNOWN in w:
        w[UNKNOWN] += outside
    return _normalized(w)


def _normalized(w: Mapping[str, float]) -> dict[str, float]:
    total = math.fsum(w.values())
    if total <= 0:
        n = len(w)
        return {s: 1.0 / n for s in w}
    return {s: v / total for s, v in w.items()}


def _backoff(counts: Mapping[str, float], base: Mapping[str, float], weight: float,
             candidates: Sequence[str]) -> dict[str, float]:
    """(c(s) + w * base(s)) / (n + w) over the candidates (outside counts -> unknown)."""
    cand = set(candidates)
    w = {s: weight * base.get(s, 0.0) + float(counts.get(s, 0.0)) for s in candidates}
    outside = sum(float(c) for s, c in counts.items() if s not in cand)
    if UNKNOWN in w:
        w[UNKNOWN] += outside
    return _normalized(w)


def _candidates(episode: Mapping[str, Any]) -> list[str]:
    cs = [str(s) for s in episode["candidate_states"]]
    if UNKNOWN not in cs:
        cs.append(UNKNOWN)
    return cs


@dataclass(frozen=True)
class LabelledExample:
    """One training label: the target's state at a train episode's query time."""

    key: str  # household | object
    t: float
    state: str  # a candidate state or 'unknown'
    last_seen: str | None  # the latest positive sighting of the episode's history before it


def labelled_examples(data: PublicSplit, p: BaselineParams) -> list[LabelledExample]:
    """The train split's labels, once per (query, history) as the reference belief takes them
    (:func:`evoworld_build.belief.labelled_queries`): the protocols of one query in one world
    share both, and counting each would weigh a query by its number of protocols. Computed
    once per split (a fit of Time Frequency or Markov reads them twice)."""
    cached = data.labels.get(p.min_seen_confidence)
    if cached is None:
        household = {e["episode_id"]: e["household_id"] for e in data.episodes}
        cached = [LabelledExample(_key(household[q.key], q.object_id), q.t, q.label,
                                  last_positive(q.history, q.t, p))
                  for q in labelled_queries(data.episodes, data.history)]
        data.labels[p.min_seen_confidence] = cached
    return cached


# ---------------------------------------------------------------------------------------
# Predictors
# ---------------------------------------------------------------------------------------


@dataclass
class Predictor:
    """Base class: ``fit`` from a build, ``predict(episode, history) -> {state: p}``."""

    name: ClassVar[str] = ""
    params: BaselineParams = field(default_factory=BaselineParams.from_manifest)
    #: object key -> state -> positive sightings in the training split
    state_counts: dict[str, dict[str, float]] = field(default_factory=dict)
    fitted_on: dict[str, Any] = field(default_factory=dict)

    # -- fitting -------------------------------------------------------------------------

    @classmethod
    def fit(cls, build_dir: str | Path, scene_id: str | None = None, *, split: str = "train",
            params: BaselineParams | None = None) -> Predictor:
        """Fit from the public ``split`` (training) tree of a build."""
        return cls.fit_dirs(public_scene_dirs(build_dir, scene_id), split=split, params=params)

    @classmethod
    def fit_dirs(cls, scene_dirs: Sequence[Path], *, split: str = "train",
                 params: BaselineParams | None = None) -> Predictor:
        """Fit from the public ``split`` trees of exactly these scene folders (LOSO: the others)."""
        data = load_public_dirs(scene_dirs, split)
        if not data.history:
            msg = describe("no public training history to fit a baseline from",
                           file=", ".join(str(d) for d in scene_dirs), record=f"split {split}",
                           expected="public/<split>/history/part-*.parquet rows",
                           found="none", fix="build the scene first (a held-out home has no training split)")
            raise EvaluationError(msg)
        model = cls(params=params or BaselineParams.from_manifest())
        model.fit_data(data)
        model.fitted_on = {"split": split, "scenes": [Path(p).name for p in scene_dirs],
                           "episodes": len(data.episodes), "history_rows": len(data.history)}
        return model

    def fit_data(self, data: PublicSplit) -> None:
        counts: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
        for r in sorted(data.history.values(), key=lambda r: r["evidence_id"]):
            if is_positive(r, self.params):
                counts[_key(r["household_id"], r["object_id"])][r["state_id"]] += 1.0
        for ex in labelled_examples(data, self.params):
            counts[ex.key][ex.state] += 1.0
        self.state_counts = _plain(counts)

    # -- prediction ----------------------------------------------------------------------

    def object_frequency(self, episode: Mapping[str, Any]) -> dict[str, float]:
        counts = self.state_counts.get(_key(episode["household_id"], episode["object_id"]), {})
        return _smoothed(counts, _candidates(episode), self.params.smoothing)

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        raise NotImplementedError

    # -- persistence ---------------------------------------------------------------------

    def tables(self) -> dict[str, Any]:
        return {"state_counts": self.state_counts}

    def to_dict(self) -> dict[str, Any]:
        return {"format": MODEL_FORMAT, "version": MODEL_VERSION, "predictor": self.name,
                "params": asdict(self.params), "fitted_on": self.fitted_on, **self.tables()}

    def save(self, path: str | Path) -> Path:
        from .parquet_io import atomic_write_text

        path = Path(path)
        atomic_write_text(path, json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":")) + "\n")
        return path

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> Predictor:
        model = cls(params=BaselineParams(**doc["params"]))
        model.fitted_on = dict(doc.get("fitted_on") or {})
        model.state_counts = _plain(doc.get("state_counts") or {})
        model.load_tables(doc)
        return model

    def load_tables(self, doc: Mapping[str, Any]) -> None:
        """Predictor-specific tables beyond the state counts."""


@dataclass
class Uniform(Predictor):
    name: ClassVar[str] = "uniform"

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        cs = _candidates(episode)
        return {s: 1.0 / len(cs) for s in cs}


@dataclass
class LastSeen(Predictor):
    name: ClassVar[str] = "last_seen"

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        cs = _candidates(episode)
        last = last_positive(history, float(episode["query_time"]), self.params)
        if last is None:
            return {s: 1.0 / len(cs) for s in cs}
        top = last if last in cs else UNKNOWN
        rest = (1.0 - self.params.last_seen_mass) / (len(cs) - 1) if len(cs) > 1 else 0.0
        return {s: (self.params.last_seen_mass if len(cs) > 1 else 1.0) if s == top else rest for s in cs}


@dataclass
class ObjectFrequency(Predictor):
    name: ClassVar[str] = "object_frequency"

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        return self.object_frequency(episode)


@dataclass
class TimeFrequency(Predictor):
    """The paper's Time-Conditioned Prior: P(state | object, hour bin, weekday bin).

    Counts of the object's positive training sightings per hour-of-day bin and per (hour
    bin, weekday bin) cell of the sighting time, backed off hierarchically to the query's
    hour bin and then to Object Frequency (:func:`_backoff`), so a thin cell follows its
    parent. Both bins are functions of the public time only.
    """

    name: ClassVar[str] = "time_frequency"
    #: object key -> hour bin (as str) -> state -> sightings
    hour_counts: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    #: object key -> "<hour bin>|<weekday bin>" -> state -> sightings
    cell_counts: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)

    def fit_data(self, data: PublicSplit) -> None:
        super().fit_data(data)
        hours: dict[str, dict[str, dict[str, float]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(float)))
        cells: dict[str, dict[str, dict[str, float]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(float)))
        for r in sorted(data.history.values(), key=lambda r: r["evidence_id"]):
            if is_positive(r, self.params):
                key, t = _key(r["household_id"], r["object_id"]), float(r["t"])
                hours[key][str(hour_bin(t, self.params))][r["state_id"]] += 1.0
                cells[key][calendar_cell(t, self.params)][r["state_id"]] += 1.0
        for ex in labelled_examples(data, self.params):
            hours[ex.key][str(hour_bin(ex.t, self.params))][ex.state] += 1.0
            cells[ex.key][calendar_cell(ex.t, self.params)][ex.state] += 1.0
        self.hour_counts = _plain(hours)
        self.cell_counts = _plain(cells)

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        cands = _candidates(episode)
        key, t = _key(episode["household_id"], episode["object_id"]), float(episode["query_time"])
        w = self.params.backoff_weight
        by_hour = _backoff(self.hour_counts.get(key, {}).get(str(hour_bin(t, self.params)), {}),
                           self.object_frequency(episode), w, cands)
        return _backoff(self.cell_counts.get(key, {}).get(calendar_cell(t, self.params), {}), by_hour, w, cands)

    def tables(self) -> dict[str, Any]:
        return {**super().tables(), "hour_counts": self.hour_counts, "cell_counts": self.cell_counts}

    def load_tables(self, doc: Mapping[str, Any]) -> None:
        self.hour_counts = _plain(doc.get("hour_counts") or {})
        self.cell_counts = _plain(doc.get("cell_counts") or {})


@dataclass
class Markov(Predictor):
    name: ClassVar[str] = "markov"
    #: object key -> from state -> to state -> consecutive-sighting pairs
    transition_counts: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)

    def fit_data(self, data: PublicSplit) -> None:
        super().fit_data(data)
        pairs: set[tuple[str, str]] = set()
        counts: dict[str, dict[str, dict[str, float]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(float)))
        for ep in data.episodes:
            chain = [r for r in data.history_of(ep) if is_positive(r, self.params)]
            chain.sort(key=lambda r: (float(r["t"]), r["evidence_id"]))
            for a, b in zip(chain, chain[1:], strict=False):
                if (a["evidence_id"], b["evidence_id"]) in pairs:
                    continue  # the same pair seen through another episode's overlapping history
                pairs.add((a["evidence_id"], b["evidence_id"]))
                counts[_key(a["household_id"], a["object_id"])][a["state_id"]][b["state_id"]] += 1.0
        for ex in labelled_examples(data, self.params):  # last sighting -> state at the query
            if ex.last_seen is not None:
                counts[ex.key][ex.last_seen][ex.state] += 1.0
        self.transition_counts = _plain(counts)

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        base = self.object_frequency(episode)
        last = last_positive(history, float(episode["query_time"]), self.params)
        if last is None:
            return base
        row = self.transition_counts.get(_key(episode["household_id"], episode["object_id"]), {}).get(last, {})
        return _backoff(row, base, self.params.backoff_weight, _candidates(episode))

    def tables(self) -> dict[str, Any]:
        return {**super().tables(), "transition_counts": self.transition_counts}

    def load_tables(self, doc: Mapping[str, Any]) -> None:
        self.transition_counts = _plain(doc.get("transition_counts") or {})


def sighting_chains(data: PublicSplit, p: BaselineParams) -> dict[str, list[list[Mapping[str, Any]]]]:
    """Object key -> the positive-sighting chains of its training histories, in time order.

    Each training episode's history is the target's own evidence in one world, so a chain
    never joins two paired worlds. Only the episode's target object is kept (its history
    holds nothing else).
    """
    out: dict[str, list[list[Mapping[str, Any]]]] = defaultdict(list)
    for ep in data.episodes:
        chain = [r for r in data.history_of(ep) if is_positive(r, p) and r["object_id"] == ep["object_id"]]
        chain.sort(key=lambda r: (float(r["t"]), r["evidence_id"]))
        if chain:
            out[_key(ep["household_id"], ep["object_id"])].append(chain)
    return out


@dataclass
class InstanceHotspot(Predictor):
    """The paper's Instance Hotspot: where the target instance spends its time, from its own
    training trajectory only.

    The trajectory is the target's positive sightings in each training history (one world
    each). Between two consecutive sightings ``a -> b`` the instance is credited with the
    elapsed time (capped at ``hotspot_max_gap_h``): all of it to the state when both are at
    the same state, half to each state otherwise. Each interval is counted once (histories
    of one world overlap). The occupancy is turned into pseudo-counts with the number of
    intervals as the sample size, so the smoothing weighs like Object Frequency's:
    ``p(s) = (n * share(s) + alpha) / (n + alpha * |candidates|)``. Unlike Object
    Frequency (a count of sightings, which follows where and how often the patrol looks),
    a state the instance sits at for long stretches weighs more than one it is briefly seen
    at on every patrol. No other object's rows enter the instance's table.
    """

    name: ClassVar[str] = "instance_hotspot"
    #: object key -> state -> share of the instance's observed time there (sums to 1)
    dwell_share: dict[str, dict[str, float]] = field(default_factory=dict)
    #: object key -> number of sighting intervals behind the share
    intervals: dict[str, float] = field(default_factory=dict)

    def fit_data(self, data: PublicSplit) -> None:
        super().fit_data(data)
        cap = self.params.hotspot_max_gap_h * 3600.0
        shares: dict[str, dict[str, float]] = {}
        n_int: dict[str, float] = {}
        for key, chains in sighting_chains(data, self.params).items():
            seen: set[tuple[str, str]] = set()
            dwell: dict[str, float] = defaultdict(float)
            for chain in chains:
                for a, b in zip(chain, chain[1:], strict=False):
                    pair = (a["evidence_id"], b["evidence_id"])
                    if pair in seen:
                        continue
                    seen.add(pair)
                    dt = min(max(float(b["t"]) - float(a["t"]), 0.0), cap)
                    if a["state_id"] == b["state_id"]:
                        dwell[a["state_id"]] += dt
                    else:
                        dwell[a["state_id"]] += dt / 2.0
                        dwell[b["state_id"]] += dt / 2.0
            total = math.fsum(dwell.values())
            if total > 0:
                shares[key] = {s: v / total for s, v in dwell.items()}
                n_int[key] = float(len(seen))
        self.dwell_share = _plain(shares)
        self.intervals = {k: float(n_int[k]) for k in sorted(n_int)}

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        key = _key(episode["household_id"], episode["object_id"])
        share = self.dwell_share.get(key)
        if not share:
            return self.object_frequency(episode)  # one sighting or none: no interval to weigh
        n = self.intervals.get(key, 0.0)
        return _smoothed({s: n * v for s, v in share.items()}, _candidates(episode), self.params.smoothing)

    def tables(self) -> dict[str, Any]:
        return {**super().tables(), "dwell_share": self.dwell_share, "intervals": self.intervals}

    def load_tables(self, doc: Mapping[str, Any]) -> None:
        self.dwell_share = _plain(doc.get("dwell_share") or {})
        self.intervals = {str(k): float(v) for k, v in sorted((doc.get("intervals") or {}).items())}


#: History-relative roles of a candidate state (History Role); every candidate has exactly one.
ROLES = ("last", "seen", "viewed", "never", UNKNOWN)
ALL_CATEGORIES = "*"


def dt_bin_label(dt: float | None, p: BaselineParams) -> str:
    """Elapsed-time bin since the last positive sighting ("none": no sighting in the history)."""
    if dt is None:
        return "none"
    return str(sum(1 for e in p.role_dt_edges_s if dt >= e))


def candidate_roles(candidates: Sequence[str], history: Iterable[Mapping[str, Any]], query_time: float,
                    p: BaselineParams) -> tuple[dict[str, str], str]:
    """Role of each candidate relative to the public history before ``query_time`` and the
    elapsed-time bin since the last sighting.

    ``last``: the state of the latest positive sighting; ``seen``: sighted there earlier;
    ``viewed``: looked at (a seen/notseen row) without a positive sighting; ``never``: no
    row at it; ``unknown``: the unknown candidate. A last sighting outside the candidates
    leaves no candidate with the ``last`` role.
    """
    rows = sorted((r for r in history if float(r["t"]) <= query_time and r.get("outcome") != "activity"),
                  key=lambda r: (float(r["t"]), str(r["evidence_id"])))
    pos = [r for r in rows if is_positive(r, p)]
    last = str(pos[-1]["state_id"]) if pos else None
    seen = {str(r["state_id"]) for r in pos}
    viewed = {str(r["state_id"]) for r in rows}
    roles = {}
    for s in candidates:
        if s == UNKNOWN:
            roles[s] = UNKNOWN
        elif s == last:
            roles[s] = "last"
        elif s in seen:
            roles[s] = "seen"
        elif s in viewed:
            roles[s] = "viewed"
        else:
            roles[s] = "never"
    dt = None if not pos else query_time - float(pos[-1]["t"])
    return roles, dt_bin_label(dt, p)


@dataclass
class HistoryRole(Predictor):
    """Category-level prior over the *history-relative role* of the current state.

    State ids are per-scene keyed hashes and the public tree carries no per-state attribute
    (no receptacle category, no room), so the only public description of a candidate that
    means the same thing in every scene is its role in the target's own public history
    (:func:`candidate_roles`). The model is the per-candidate hit rate of each role,
    ``q(role | target_category, dt bin)``, from pseudo-queries: every positive sighting in a
    training history, "predicted" from the part of that history before it (one world each;
    each sighting used once). Smoothed ``(hits + alpha) / (n + 2 alpha)`` for the pooled
    categories and backed off per category ``(hits + w q_all) / (n + w)``; the belief is
    ``p(s) ∝ q(role(s))`` over the episode's candidates. Nothing is keyed by scene,
    household or state id, so a model fitted on other scenes applies to a held-out one
    (the LOSO column of the prediction table).
    """

    name: ClassVar[str] = "history_role"
    #: category (or "*") -> dt bin -> role -> [hits, candidates of that role]
    role_counts: dict[str, dict[str, dict[str, list[float]]]] = field(default_factory=dict)

    def fit_data(self, data: PublicSplit) -> None:
        super().fit_data(data)
        counts: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(
            lambda: defaultdict(lambda: defaultdict(lambda: [0.0, 0.0])))
        used: set[str] = set()
        for ep in data.episodes:  # sorted by episode id: deterministic choice among overlapping histories
            rows = sorted((r for r in data.history_of(ep) if r.get("outcome") != "activity"),
                          key=lambda r: (float(r["t"]), str(r["evidence_id"])))
            cands = _candidates(ep)
            for i, r in enumerate(rows):
                if not is_positive(r, self.params) or r["evidence_id"] in used:
                    continue
                used.add(r["evidence_id"])
                roles, dtb = candidate_roles(cands, rows[:i], float(r["t"]), self.params)
                label = str(r["state_id"]) if r["state_id"] in roles else UNKNOWN
                for cat in (str(ep.get("target_category") or ""), ALL_CATEGORIES):
                    cell = counts[cat][dtb]
                    for s, role in roles.items():
                        cell[role][1] += 1.0
                        cell[role][0] += 1.0 if s == label else 0.0
        self.role_counts = {c: {b: {r: [float(x) for x in v] for r, v in sorted(cell.items())}
                                for b, cell in sorted(bins.items())} for c, bins in sorted(counts.items())}

    def role_rate(self, category: str, dtb: str, role: str) -> float:
        """Smoothed probability that a candidate of ``role`` holds the target."""
        a, w = self.params.smoothing, self.params.backoff_weight
        hits, n = self.role_counts.get(ALL_CATEGORIES, {}).get(dtb, {}).get(role, [0.0, 0.0])
        q_all = (hits + a) / (n + 2.0 * a)
        hits, n = self.role_counts.get(category, {}).get(dtb, {}).get(role, [0.0, 0.0])
        return (hits + w * q_all) / (n + w)

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        roles, dtb = candidate_roles(_candidates(episode), history, float(episode["query_time"]), self.params)
        cat = str(episode.get("target_category") or "")
        return _normalized({s: self.role_rate(cat, dtb, role) for s, role in roles.items()})

    def tables(self) -> dict[str, Any]:
        return {**super().tables(), "role_counts": self.role_counts}

    def load_tables(self, doc: Mapping[str, Any]) -> None:
        self.role_counts = {c: {b: {r: [float(x) for x in v] for r, v in sorted(cell.items())}
                                for b, cell in sorted(bins.items())}
                            for c, bins in sorted((doc.get("role_counts") or {}).items())}


PREDICTORS: dict[str, type[Predictor]] = {c.name: c for c in (Uniform, LastSeen, ObjectFrequency, TimeFrequency,
                                                             Markov, InstanceHotspot, HistoryRole)}
#: Display names used in the paper's tables.
DISPLAY = {"uniform": "Uniform", "last_seen": "Last Seen", "object_frequency": "Object Frequency",
           "time_frequency": "Time Frequency", "markov": "Markov", "instance_hotspot": "Instance Hotspot",
           "history_role": "History Role"}


def predictor_class(name: str) -> type[Predictor]:
    if name not in PREDICTORS:
        msg = describe("unknown baseline predictor", field="--predictor", expected=sorted(PREDICTORS), found=name)
        raise UsageError(msg)
    return PREDICTORS[name]


def fit(name: str, build_dir: str | Path, scene_id: str | None = None, *, split: str = "train") -> Predictor:
    """Fit the named baseline from a build's public training split."""
    return predictor_class(name).fit(build_dir, scene_id, split=split)


def load_model(path: str | Path) -> Predictor:
    """A predictor saved with :meth:`Predictor.save`."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        msg = describe("baseline model file not found", file=path, fix="fit it first (evoworld validate-solvability "
                       "writes models/<predictor>.json)")
        raise UsageError(msg) from exc
    except json.JSONDecodeError as exc:
        msg = describe("baseline model file is not JSON", file=path, line=exc.lineno, expected="JSON",
                       found=exc.msg)
        raise ConfigError(msg) from exc
    if not isinstance(doc, dict) or doc.get("format") != MODEL_FORMAT:
        msg = describe("not a baseline model file", file=path, field="format", expected=MODEL_FORMAT,
                       found=doc.get("format") if isinstance(doc, dict) else type(doc).__name__)
        raise ConfigError(msg)
    if doc.get("version") != MODEL_VERSION:
        msg = describe("unsupported baseline model version", file=path, field="version", expected=MODEL_VERSION,
                       found=doc.get("version"), fix="refit the model with this code version")
        raise ConfigError(msg)
    return predictor_class(str(doc.get("predictor"))).from_dict(doc)


# ---------------------------------------------------------------------------------------
# P-track prediction files
# ---------------------------------------------------------------------------------------


def prediction_rows(model: Predictor, data: PublicSplit) -> dict[str, list]:
    """Columns of a ``submission_prediction`` table for every episode of ``data``."""
    eid: list[str] = []
    sid: list[str] = []
    prob: list[float] = []
    for ep in data.episodes:
        belief = model.predict(ep, data.history_of(ep))
        for s in ep["candidate_states"]:
            eid.append(ep["episode_id"])
            sid.append(s)
            prob.append(float(belief.get(s, 0.0)))
    return {"episode_id": eid, "state_id": sid, "probability": prob}


def write_predictions(model: Predictor, build_dir: str | Path, split: str, path: str | Path, *,
                      scene_id: str | None = None) -> Path:
    """A P-track submission (Parquet) of ``model`` for the split's P episodes (public data only)."""
    import pyarrow as pa

    from . import parquet_io

    data = load_public(build_dir, split, ("P",), scene_id=scene_id)
    cols = prediction_rows(model, data)
    table = pa.table({"episode_id": pa.array(cols["episode_id"], pa.string()),
                      "state_id": pa.array(cols["state_id"], pa.string()),
                      "probability": pa.array(cols["probability"], pa.float64())})
    path = Path(path)
    parquet_io.write_table(table, path, schema="submission_prediction", tree="public")
    return path


def _plain(d: Any) -> Any:
    """Nested defaultdicts -> plain dicts with sorted keys (stable JSON, equality in tests)."""
    if isinstance(d, Mapping):
        return {str(k): _plain(d[k]) for k in sorted(d)}
    return float(d)
