"""Baseline current-state predictors (paper appendix A.5), fitted from public training data.

Every predictor maps one episode (its public row) and the target's public history (the
``observation`` rows its ``history_evidence_ids`` name) to a distribution over the episode's
``candidate_states``, ``unknown`` included:

- **Uniform**: the same mass on every candidate and ``unknown``.
- **Last Seen**: ``last_seen_mass`` on the latest positive sighting in the history, the rest
  spread evenly (the reference agent's prior; a one-hot belief would floor the NLL).
- **Object Frequency**: P(state | object) from the object's positive sightings in the
  training split, additively smoothed.
- **Time Frequency**: P(state | object, hour-of-day bin), backed off to Object Frequency.
- **Markov**: P(next sighting's state | last sighting's state, object) from consecutive
  positive sightings of the training histories, backed off to Object Frequency; applied
  from the episode's last seen state.

Fitting reads only the **public** tree of the training split (``public/train/history`` and
the ``history_evidence_ids`` of ``public/train/<family>``): the answers of training episodes
are private and never used. The three paired worlds are observed separately but their
public rows are indistinguishable, so the counts pool the worlds, as a researcher holding
the release would. Consecutive-sighting pairs come from each training episode's own history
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
from .belief import public_scene_dirs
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

    @classmethod
    def from_manifest(cls) -> BaselineParams:
        vals = manifest_params.values(MANIFEST)
        return cls(**{k: float(vals[k]) for k in cls.__dataclass_fields__})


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

    def history_of(self, episode: Mapping[str, Any]) -> list[dict[str, Any]]:
        """The episode's history rows in their stored (time) order."""
        return [self.history[e] for e in episode.get("history_evidence_ids") or [] if e in self.history]


def load_public(build_dir: str | Path, split: str, families: Sequence[str] = EPISODE_FAMILIES, *,
                scene_id: str | None = None) -> PublicSplit:
    """Public episodes of ``families`` in ``split`` and their history (public columns only)."""
    from . import schemas

    public_cols = set(schemas.columns_with("observation", "public"))
    episodes: list[dict[str, Any]] = []
    history: dict[str, dict[str, Any]] = {}
    for sd in public_scene_dirs(build_dir, scene_id):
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
        data = load_public(build_dir, split, scene_id=scene_id)
        if not data.history:
            msg = describe("no public training history to fit a baseline from", file=build_dir,
                           record=f"split {split}", expected="public/<split>/history/part-*.parquet rows",
                           found="none", fix="build the scene first (a held-out home has no training split)")
            raise EvaluationError(msg)
        model = cls(params=params or BaselineParams.from_manifest())
        model.fit_data(data)
        model.fitted_on = {"split": split, "scenes": [p.name for p in public_scene_dirs(build_dir, scene_id)],
                           "episodes": len(data.episodes), "history_rows": len(data.history)}
        return model

    def fit_data(self, data: PublicSplit) -> None:
        counts: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
        for r in sorted(data.history.values(), key=lambda r: r["evidence_id"]):
            if is_positive(r, self.params):
                counts[_key(r["household_id"], r["object_id"])][r["state_id"]] += 1.0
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
    name: ClassVar[str] = "time_frequency"
    #: object key -> hour bin (as str) -> state -> sightings
    hour_counts: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)

    def fit_data(self, data: PublicSplit) -> None:
        super().fit_data(data)
        counts: dict[str, dict[str, dict[str, float]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(float)))
        for r in sorted(data.history.values(), key=lambda r: r["evidence_id"]):
            if is_positive(r, self.params):
                b = str(hour_bin(float(r["t"]), self.params))
                counts[_key(r["household_id"], r["object_id"])][b][r["state_id"]] += 1.0
        self.hour_counts = _plain(counts)

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        base = self.object_frequency(episode)
        b = str(hour_bin(float(episode["query_time"]), self.params))
        counts = self.hour_counts.get(_key(episode["household_id"], episode["object_id"]), {}).get(b, {})
        return _backoff(counts, base, self.params.backoff_weight, _candidates(episode))

    def tables(self) -> dict[str, Any]:
        return {**super().tables(), "hour_counts": self.hour_counts}

    def load_tables(self, doc: Mapping[str, Any]) -> None:
        self.hour_counts = _plain(doc.get("hour_counts") or {})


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


PREDICTORS: dict[str, type[Predictor]] = {c.name: c for c in (Uniform, LastSeen, ObjectFrequency, TimeFrequency,
                                                             Markov)}
#: Display names used in the paper's tables.
DISPLAY = {"uniform": "Uniform", "last_seen": "Last Seen", "object_frequency": "Object Frequency",
           "time_frequency": "Time Frequency", "markov": "Markov"}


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
