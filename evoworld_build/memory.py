"""Causal 4D memory: versioned entity states materialized only from past evidence.

The memory at time ``t`` is a pure function of the observation rows with time <= ``t``
(paper eq. 1: M_{<=t} = Materialize(dM_0..dM_t)). Each entity version is
``([valid_from, valid_to), state, confidence, evidence handles)``; an observed change
appends a version and closes the previous one, never erasing it.

Update rules (paper appendix, evidence thresholds in ``manifests/build/default.json``):
- a positive detection (``seen``) at state s: if the current version is not s, close it
  and append a version at s; otherwise add the evidence to the current version;
- a negative (``notseen``) at the current version's state counts only when the view is
  a sufficient inspection (coverage C >= 0.70) and brings new coverage dC > 0.05; then the
  entity's state becomes ``unknown`` (it is known not to be where it was).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from . import params, schemas

UNKNOWN = "unknown"


@dataclass(frozen=True)
class EvidenceRules:
    """Thresholds of the evidence update (paper values, read from the build manifest)."""

    sufficient_coverage: float
    min_new_coverage: float
    history_k: int

    @classmethod
    def from_manifest(cls) -> EvidenceRules:
        return cls(
            sufficient_coverage=params.value("build/default", "inspection_coverage"),
            min_new_coverage=params.value("build/default", "negative_update_new_coverage"),
            history_k=params.value("build/default", "history_capacity_k"),
        )


@dataclass
class _Version:
    object_id: str
    household_id: str
    version: int
    state_id: str
    valid_from: float
    confidence: float
    evidence_ids: list[str] = field(default_factory=list)
    valid_to: float | None = None


def _sorted_observations(obs: pa.Table, t: float | None) -> pa.Table:
    if t is not None:
        obs = obs.filter(pa.compute.less_equal(obs["t"], t))
    return obs.sort_by([("household_id", "ascending"), ("object_id", "ascending"),
                        ("t", "ascending"), ("evidence_id", "ascending")])


def materialize(observations: pa.Table, t: float | None = None,
                rules: EvidenceRules | None = None) -> pa.Table:
    """The ``memory_version`` table at time ``t`` (all evidence when ``t`` is None).

    Parameters
    ----------
    observations : pa.Table
        Rows of the ``observation`` schema (public columns suffice).
    t : float, seconds, optional
        Decision time; only evidence with ``t_obs <= t`` is used.
    """
    rules = rules or EvidenceRules.from_manifest()
    obs = _sorted_observations(observations, t)
    cols = {c: obs[c].to_pylist() for c in ("household_id", "object_id", "t", "evidence_id",
                                            "state_id", "outcome", "confidence", "coverage",
                                            "new_coverage")}
    versions: list[_Version] = []
    current: dict[tuple[str, str], _Version] = {}
    for i in range(obs.num_rows):
        key = (cols["household_id"][i], cols["object_id"][i])
        cur = current.get(key)
        state, time_i, ev = cols["state_id"][i], cols["t"][i], cols["evidence_id"][i]
        if cols["outcome"][i] == "seen":
            if cur is not None and cur.state_id == state:
                cur.evidence_ids.append(ev)
                cur.confidence = max(cur.confidence, cols["confidence"][i])
                continue
            new_state, conf = state, cols["confidence"][i]
        else:
            informative = (cols["coverage"][i] >= rules.sufficient_coverage
                           and cols["new_coverage"][i] > rules.min_new_coverage)
            if cur is None or cur.state_id != state or not informative:
                continue
            new_state, conf = UNKNOWN, cols["confidence"][i]
        if cur is not None:
            cur.valid_to = time_i
        version = _Version(key[1], key[0], 0 if cur is None else cur.version + 1, new_state,
                           time_i, conf, [ev])
        versions.append(version)
        current[key] = version
    rows = [v.__dict__ for v in versions]
    return schemas.table_from_rows("memory_version", rows)


def state_at(memory: pa.Table, object_id: str, t: float) -> str:
    """The remembered state of ``object_id`` at time ``t`` (``unknown`` before any evidence)."""
    mask = np.asarray(memory["object_id"].to_pylist()) == object_id
    starts = np.asarray(memory["valid_from"].to_pylist(), dtype=float)[mask]
    states = np.asarray(memory["state_id"].to_pylist(), dtype=object)[mask]
    before = np.flatnonzero(starts <= t)
    return UNKNOWN if before.size == 0 else str(states[before[-1]])


def target_history(observations: pa.Table, object_id: str, query_time: float,
                   k: int | None = None) -> pa.Table:
    """The last ``k`` evidence rows of the target at or before ``query_time`` (oldest first)."""
    k = k if k is not None else EvidenceRules.from_manifest().history_k
    obs = observations.filter(pa.compute.and_(
        pa.compute.equal(observations["object_id"], object_id),
        pa.compute.less_equal(observations["t"], query_time)))
    obs = obs.sort_by([("t", "ascending"), ("evidence_id", "ascending")])
    return obs.slice(max(0, obs.num_rows - k))


class HistoryIndex:
    """Per-object evidence sorted by time, for many causal lookups on one observation log.

    ``history(o, t, k)`` returns the same rows as :func:`target_history` (tested), in
    O(log n) per call instead of a scan of the whole log.
    """

    def __init__(self, observations: pa.Table) -> None:
        obs = observations.sort_by([("object_id", "ascending"), ("t", "ascending"),
                                    ("evidence_id", "ascending")])
        self.table = obs
        self.t = obs["t"].to_numpy(zero_copy_only=False).astype(np.float64)
        self.seen = _strings(obs["outcome"]) == "seen"
        self.state = _strings(obs["state_id"])
        self.evidence = _strings(obs["evidence_id"])
        objs = _strings(obs["object_id"])
        bounds = np.flatnonzero(np.r_[True, objs[1:] != objs[:-1], True]) if len(objs) else np.array([0])
        self.ranges = {objs[a]: (int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)}
        self._times = {o: self.t[a:b] for o, (a, b) in self.ranges.items()}  # per-object views

    def rows(self, object_id: str, t: float, since: float = -np.inf) -> np.ndarray:
        """Row numbers of the object's evidence with ``since <= t_obs <= t``, oldest first."""
        times = self._times.get(object_id)
        if times is None:
            return np.arange(0)
        a = self.ranges[object_id][0]
        lo = a + int(times.searchsorted(since, side="left"))
        hi = a + int(times.searchsorted(t, side="right"))
        return np.arange(lo, max(lo, hi))

    def history(self, object_id: str, t: float, k: int) -> np.ndarray:
        """Row numbers of the last ``k`` evidence rows at or before ``t``."""
        r = self.rows(object_id, t)
        return r[max(0, len(r) - k):]

    def seen_rows(self, object_id: str, t: float, since: float = -np.inf) -> np.ndarray:
        r = self.rows(object_id, t, since)
        return r[self.seen[r]]


def _strings(column: pa.ChunkedArray) -> np.ndarray:
    """(n,) object array of a string column's values (None for nulls), as ``to_pylist`` gives."""
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=object)
