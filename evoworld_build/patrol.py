"""Patrol: the robot that produces each world's public observation history.

The policy is split from the world by construction:

- :func:`plan_route` is the whole policy. Its only inputs are the public map
  (:class:`PatrolMap`: inspection viewpoints, their coverage of each candidate state and the
  geodesic travel costs between them), the clock (the patrol's start time), the parameters
  and :class:`PatrolMemory`, which is built only from the patrol's own past views and the
  public observation rows. It never receives a world, a resident or a generator latent.
- :func:`patrol_world` executes the routes in one world: it walks each route along geodesic
  shortest paths at the authored speed, and at every stop asks the shared
  :class:`~evoworld_build.observation.ObservationModel` what the detector reports about the
  world *as it is at that moment*. The world therefore evolves under the patrol, so paired
  worlds get different histories.
- :func:`rederive_routes` replays the policy from public inputs alone (map, published
  schedule, public observation table); it must reproduce the recorded routes exactly (the
  audit of "patrol access to hidden state").

Schedule: ``patrol_hours`` per day plus a jitter drawn from
``rng(root_seed, "patrol-schedule", household_key, day)`` (the same in paired worlds).
Route choice: greedy by value gained per second, where a receptacle's value grows with its
staleness (time since its last sufficient inspection) and with the changes and objects seen
there; the route ends when the budget (including the way back to the dock) is spent or no
stop adds ``min_gain``.

Evidence rows: every positive report gives a ``seen`` row; a ``notseen`` row is reported for
an object at a looked-at state only if the state is among the object's last
``tracked_states_k`` positively observed states and the view adds new coverage of it
``dC > 0.05`` (the paper's delta_C: "a no-detection event is created only if the previously
unused coverage exceeds delta_C") since the object's last positive in this patrol round
(each patrol is a new evidence round: time has passed and the world may have changed).
``coverage`` is the view's C of the state, ``new_coverage`` that dC; a notseen row's
``confidence`` is the detector's public estimate of its own detection probability there.
Detector noise and the schedule are keyed by the household id, so paired worlds share them
(common random numbers): their histories differ only where the worlds differ.

Activity evidence: when a view sees a resident (the household's stays, private world side
like the object timeline), the same observation model's person detector
(:class:`~evoworld_build.observation.ResidentDetector`: misses, false alarms, label
confusions, range/angle/visibility dependence, noise seeded per view) may add a row with
outcome ``activity``: the resident's opaque public entity id, the region, the reported
activity label (normalized ontology), the view's time, pose and confidence. The policy
ignores these rows (:meth:`PatrolMemory.record_rows` skips them), so residents never
steer a route and :func:`rederive_routes` still re-derives every route.

Optional frames (:class:`FrameSpec`): ray-cast depth with pose and time (public: the
robot's sensor history at an observation time), the detector-qualified instance image
(public: scene parts and the objects the detector reported there) and the ground-truth
instance image (private: it shows objects the detector missed), at every n-th view, with
the view's placed objects as boxes (:func:`write_frames`).

Parameters: ``manifests/observation/patrol.json`` (authored).
"""

from __future__ import annotations

import bisect
import contextlib
import hashlib
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from . import params as manifest_params
from . import schemas
from .errors import ConfigError, ReplayError, describe
from .memory import EvidenceRules
from .observation import (
    ACTIVITY,
    ActivityReports,
    Detections,
    ObservationModel,
    ResidentDetector,
    ResidentTimeline,
    ViewGeometry,
    WorldTimeline,
)
from .replay import SceneIndex
from .seeding import id_secret, opaque_id, rng

DAY_S = 86400.0

PUBLIC_COLUMNS = ("evidence_id", "household_id", "t", "object_id", "state_id", "outcome", "confidence",
                  "coverage", "new_coverage", "camera_pose", "source", "frame_id", "region_id", "activity")
PRIVATE_COLUMNS = (*PUBLIC_COLUMNS, "world_id", "true_visible_fraction")


@dataclass(frozen=True)
class PatrolParams:
    """Patrol parameters (see ``manifests/observation/patrol.json`` for each value's note)."""

    patrol_hours: tuple[float, ...]
    start_jitter_min: float
    patrol_budget_s: float
    speed_m_s: float
    inspect_s: float
    viewpoints_per_receptacle: int
    staleness_full_h: float
    change_weight: float
    presence_weight: float
    change_window_days: float
    min_gain: float
    tracked_states_k: int
    dock: str

    @classmethod
    def from_manifest(cls, overrides: Mapping[str, Any] | None = None) -> PatrolParams:
        vals = dict(manifest_params.values("observation/patrol"))
        for k, v in (overrides or {}).items():
            if k not in vals:
                msg = describe("unknown patrol parameter", file="manifests/observation/patrol.json", field=k,
                               expected=sorted(vals), found=k)
                raise ConfigError(msg)
            vals[k] = v
        vals["patrol_hours"] = tuple(float(h) for h in vals["patrol_hours"])
        p = cls(**vals)
        if p.speed_m_s <= 0 or p.inspect_s <= 0 or p.patrol_budget_s <= 0:
            msg = describe("patrol speed, inspection time and budget must be positive",
                           file="manifests/observation/patrol.json", field="speed_m_s/inspect_s/patrol_budget_s",
                           expected="> 0", found=(p.speed_m_s, p.inspect_s, p.patrol_budget_s))
            raise ConfigError(msg)
        step_s = np.diff(np.asarray(p.patrol_hours, dtype=np.float64)) * 3600.0
        if np.any(step_s <= 0) or np.any(step_s - 2.0 * p.start_jitter_min * 60.0 < p.patrol_budget_s):
            # A patrol could start before the previous one has ended (one robot, one patrol at a time).
            msg = describe("patrol windows overlap", file="manifests/observation/patrol.json",
                           field="patrol_hours/start_jitter_min",
                           expected="increasing hours at least 2 x jitter + patrol_budget_s apart",
                           found=f"hours {list(p.patrol_hours)}, jitter {p.start_jitter_min} min")
            raise ConfigError(msg)
        if p.dock != "navigable_medoid":
            msg = describe("unknown dock rule", file="manifests/observation/patrol.json", field="dock",
                           expected="navigable_medoid", found=p.dock)
            raise ConfigError(msg)
        return p

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class FrameSpec:
    """Optional depth + instance frames: rendered at every ``every``-th view (``width`` x ``height``)."""

    width: int = 160
    height: int = 120
    every: int = 1


@dataclass(frozen=True)
class PatrolFrame:
    """One rendered view: ``frame_id`` (opaque, the rows' ``frame_id``), time, pose and the
    frame, plus ``detected``: the public ids of the objects the detector truly reported in
    this view (its true positives).

    The depth image is sensor data at an observation time (public history). The full
    instance image is ground-truth segmentation: it would show objects the detector missed
    (oracle visibility), so it stays private; the public instance image
    (:meth:`public_instance`) labels only the static scene and the detected objects.
    """

    frame_id: str
    t: float
    pose: np.ndarray
    frame: Any  # frames.Frame
    detected: tuple[str, ...] = ()

    def public_instance(self) -> tuple[np.ndarray, tuple[str, ...]]:
        """(h, w) int32 instance image and its labels as the robot's detector segments the view:
        static scene parts keep their (public scene) labels, detected objects their public
        object ids; pixels of placed objects the detector did not report are -1 (unlabelled)."""
        labels = list(self.frame.labels)
        keep = np.ones(len(labels), dtype=bool)
        det = set(self.detected)
        for i in range(self.frame.n_scene, len(labels)):
            keep[i] = labels[i] in det
        inst = self.frame.instance
        safe = np.where(inst >= 0, inst, 0)
        out = np.where((inst >= 0) & keep[safe], inst, -1).astype(np.int32)
        return out, tuple(labels)


# ---------------------------------------------------------------------------------------
# Public map
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PatrolMap:
    """Everything public the policy knows about the scene.

    ``vp_rows`` (V,) rows of ``index.viewpoints``; ``viewpoint_ids`` (V,); ``poses`` (V, 5);
    ``cover`` (V, R) coverage C of every kept receptacle (state) from each viewpoint;
    ``travel_m`` (V, V) geodesic metres between viewpoints; ``dock`` the viewpoint index
    where patrols start and end; ``state_ids`` (R,) public state ids.
    """

    vp_rows: np.ndarray
    viewpoint_ids: tuple[str, ...]
    poses: np.ndarray
    cover: np.ndarray
    travel_m: np.ndarray
    dock: int
    state_ids: tuple[str, ...]

    @classmethod
    def build(cls, index: SceneIndex, model: ObservationModel, params: PatrolParams,
              state_ids: Sequence[str]) -> PatrolMap:
        vp = index.viewpoints
        rows = np.flatnonzero(vp["rank"].to_numpy() < params.viewpoints_per_receptacle)
        if len(rows) == 0:
            msg = describe("scene has no inspection viewpoints to patrol", record=index.scene_id,
                           expected="at least one kept viewpoint", found=0, fix="check the replay exclusions")
            raise ReplayError(msg)
        geoms = model.viewpoint_geometry(rows)
        cover = np.stack([g.coverage for g in geoms])
        poses = np.stack([g.pose for g in geoms])
        xy = poses[:, :2]
        travel = np.stack([index.nav.geodesic_many(xy[i], xy) for i in range(len(xy))])
        travel = np.minimum(travel, travel.T)  # exact symmetry (snapping can differ by a hair)
        np.fill_diagonal(travel, 0.0)
        # Dock: medoid of the viewpoints on the largest mutually reachable set.
        finite = np.isfinite(travel)
        reach = finite.sum(axis=1)
        mean = np.where(finite, travel, 0.0).sum(axis=1) / np.maximum(reach, 1)
        dock = int(np.lexsort((np.arange(len(xy)), mean, -reach))[0])
        ok = finite[dock]
        keep = np.flatnonzero(ok)
        dock = int(np.searchsorted(keep, dock))
        return cls(rows[keep], tuple(vp.viewpoint_id.iloc[rows[keep]].tolist()), poses[keep], cover[keep],
                   travel[np.ix_(keep, keep)], dock, tuple(state_ids))

    @property
    def n_states(self) -> int:
        return self.cover.shape[1]


# ---------------------------------------------------------------------------------------
# Public memory of the patrol
# ---------------------------------------------------------------------------------------


@dataclass
class PatrolMemory:
    """What the policy remembers: its own views and the public evidence rows, nothing else.

    ``t_inspected`` (R,) last time each state was covered with C >= the sufficient
    coverage; ``last_state`` object id -> state index of its last positive (None after a
    sufficient negative there); ``seen_states`` object id -> its distinct positively observed
    states, most recent last; ``change_t`` per state, times of observed arrivals/departures.
    """

    n_states: int
    state_index: Mapping[str, int]
    rules: EvidenceRules
    tracked_k: int
    t_inspected: np.ndarray = field(init=False)
    last_state: dict[str, int | None] = field(default_factory=dict)
    seen_states: dict[str, list[int]] = field(default_factory=dict)
    change_t: list[list[float]] = field(init=False)

    def __post_init__(self) -> None:
        self.t_inspected = np.full(self.n_states, -np.inf)
        self.change_t = [[] for _ in range(self.n_states)]
        #: state -> objects whose last ``tracked_k`` distinct positive states include it
        self.tracked_at: list[set[str]] = [set() for _ in range(self.n_states)]

    def record_view(self, t: float, cover: np.ndarray) -> None:
        self.t_inspected[np.asarray(cover) >= self.rules.sufficient_coverage] = t

    def record_rows(self, rows: Mapping[str, Sequence[Any]]) -> None:
        """Apply one view's public rows (columns ``t, object_id, state_id, outcome, coverage, new_coverage``).

        Activity rows (outcome ``activity``) are ignored: the policy never steers by residents.
        """
        n = len(rows["t"])
        order = sorted((i for i in range(n) if rows["outcome"][i] != ACTIVITY),
                       key=lambda i: (rows["object_id"][i], rows["state_id"][i], rows["outcome"][i]))
        for i in order:
            self.apply(rows["object_id"][i], self.state_index[rows["state_id"][i]], rows["outcome"][i] == "seen",
                       float(rows["t"][i]), rows["coverage"][i], rows["new_coverage"][i])

    def apply(self, o: str, s: int, seen_now: bool, t: float, coverage: float, new_coverage: float) -> None:
        """One evidence row: object ``o`` seen (or not seen) at state index ``s`` at ``t``.

        Rows of one view must be applied in (object id, state id, outcome) order
        (:meth:`record_rows` sorts them; the patrol's executor applies them in that order).
        """
        last = self.last_state.get(o)
        if seen_now:
            if last != s:
                self.change_t[s].append(t)
                if last is not None:
                    self.change_t[last].append(t)
            self.last_state[o] = s
            seen = self.seen_states.setdefault(o, [])
            for r in seen[-self.tracked_k:]:
                self.tracked_at[r].discard(o)
            if s in seen:
                seen.remove(s)
            seen.append(s)
            for r in seen[-self.tracked_k:]:
                self.tracked_at[r].add(o)
        elif (last == s and coverage >= self.rules.sufficient_coverage
              and new_coverage > self.rules.min_new_coverage):
            self.change_t[s].append(t)  # a clear view of an empty last-known place: a departure
            self.last_state[o] = None

    def tracked(self) -> dict[str, list[int]]:
        """Object id -> its last ``tracked_k`` distinct positively observed states."""
        return {o: s[-self.tracked_k:] for o, s in self.seen_states.items()}

    def state_values(self, t: float, params: PatrolParams) -> np.ndarray:
        """(R,) value of inspecting each state at time ``t`` (staleness x interest)."""
        age = t - self.t_inspected
        stale = np.where(np.isfinite(age), np.clip(age / (params.staleness_full_h * 3600.0), 0.0, 1.0), 1.0)
        window = params.change_window_days * DAY_S
        # change_t lists are appended in time order: count the window by bisection
        rate = np.array([bisect.bisect_left(ct, t) - bisect.bisect_left(ct, t - window) for ct in self.change_t],
                        dtype=np.float64)
        rate /= params.change_window_days
        presence = np.bincount([s for s in self.last_state.values() if s is not None], minlength=self.n_states)
        return (1.0 + params.change_weight * rate + params.presence_weight * presence) * stale


# ---------------------------------------------------------------------------------------
# Policy
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Route:
    """One patrol: ``stops`` (k,) viewpoint indices of the map, ``t_view`` (k,) capture
    times (arrival), ``leg_m`` (k,) geodesic metres walked to each stop, ``t_end`` when the
    robot is back at the dock."""

    patrol: int
    t_start: float
    stops: tuple[int, ...]
    t_view: tuple[float, ...]
    leg_m: tuple[float, ...]
    t_end: float


def patrol_schedule(params: PatrolParams, root_seed: int, household_key: str, days: int) -> np.ndarray:
    """(days * n,) patrol start times in seconds since the world start, sorted."""
    out = []
    for d in range(days):
        g = rng(root_seed, "patrol-schedule", household_key, d)
        jit = g.uniform(-1.0, 1.0, len(params.patrol_hours)) * params.start_jitter_min * 60.0
        out.extend(d * DAY_S + np.asarray(params.patrol_hours) * 3600.0 + jit)
    t = np.sort(np.asarray(out, dtype=np.float64))
    return t[(t >= 0) & (t < days * DAY_S)]


def plan_route(pmap: PatrolMap, patrol: int, t_start: float, memory: PatrolMemory, params: PatrolParams) -> Route:
    """The patrol policy: choose and time one route from public inputs only.

    Greedy: from the dock, repeatedly go to the viewpoint with the largest value gained
    per second of travel and inspection, where the gain of a viewpoint is the sum over
    states of ``value x`` the coverage it adds beyond what this route already covered; a
    stop is admissible only if the robot can still return to the dock within the budget.
    """
    value = memory.state_values(t_start, params)
    covered = np.zeros(pmap.n_states)
    cur, used = pmap.dock, 0.0
    stops: list[int] = []
    t_view: list[float] = []
    legs: list[float] = []
    visited = np.zeros(len(pmap.vp_rows), dtype=bool)
    back = pmap.travel_m[:, pmap.dock] / params.speed_m_s
    while True:
        gain = np.maximum(pmap.cover - covered[None, :], 0.0) @ value
        go = pmap.travel_m[cur] / params.speed_m_s
        cost = go + params.inspect_s
        ok = (~visited) & np.isfinite(go) & (used + cost + back <= params.patrol_budget_s) & (gain >= params.min_gain)
        if not ok.any():
            break
        score = np.where(ok, gain / cost, -np.inf)
        nxt = int(np.argmax(score))  # first maximum: deterministic ties
        legs.append(float(pmap.travel_m[cur, nxt]))
        t_view.append(t_start + used + float(go[nxt]))
        used += float(cost[nxt])
        stops.append(nxt)
        visited[nxt] = True
        covered = np.maximum(covered, pmap.cover[nxt])
        cur = nxt
    t_end = t_start + used + float(back[cur])
    return Route(patrol, float(t_start), tuple(stops), tuple(t_view), tuple(legs), float(t_end))


# ---------------------------------------------------------------------------------------
# Execution in a world
# ---------------------------------------------------------------------------------------


@dataclass
class PatrolResult:
    """Outputs of :func:`patrol_world`: observation tables and the routes (all public but ``private``)."""

    public: pa.Table
    private: pa.Table
    routes: list[Route]
    stats: dict[str, Any]
    pmap: PatrolMap
    schedule: np.ndarray  # (n_patrols,) scheduled start times, s (public)
    frames: list[PatrolFrame] = field(default_factory=list)

    def routes_table(self) -> pd.DataFrame:
        """One row per stop: patrol, stop, t, viewpoint_id, pose, leg_m (public)."""
        pmap = self.pmap
        rows = []
        for r in self.routes:
            for k, (s, t, leg) in enumerate(zip(r.stops, r.t_view, r.leg_m, strict=True)):
                x, y, z, yaw, pitch = (float(v) for v in pmap.poses[s])
                rows.append({"patrol": r.patrol, "stop": k, "t": t, "viewpoint_id": pmap.viewpoint_ids[s],
                             "x": x, "y": y, "z": z, "yaw": yaw, "pitch": pitch, "leg_m": leg,
                             "t_start": r.t_start, "t_end": r.t_end})
        return pd.DataFrame(rows, columns=["patrol", "stop", "t", "viewpoint_id", "x", "y", "z", "yaw", "pitch",
                                           "leg_m", "t_start", "t_end"])


class _Rows:
    """Observation rows in per-route chunks of arrays (columns are built once, at the end)."""

    def __init__(self) -> None:
        self.chunks: list[dict[str, Any]] = []
        self.activity: list[dict[str, Any]] = []  # activity rows, one dict per row
        self.n = 0

    def add(self, **chunk: Any) -> None:
        self.chunks.append(chunk)
        self.n += len(chunk["obj"])

    def add_activity(self, rows: list[dict[str, Any]]) -> None:
        self.activity.extend(rows)
        self.n += len(rows)

    def __len__(self) -> int:
        return self.n

    def table(self, ctx: dict[str, Any]) -> pa.Table:
        """The private observation table (all columns, schema order)."""
        full = schemas.arrow_schema("observation")
        ch = [c for c in self.chunks if len(c["obj"])]
        act = schemas.table_from_rows("observation", self.activity) if self.activity else None
        if not ch:
            return act if act is not None else schemas.empty_table("observation")
        cat = lambda k: np.concatenate([c[k] for c in ch])  # noqa: E731
        obj, rec, seen = cat("obj"), cat("rec"), cat("seen")
        n = len(obj)
        cols = {
            "evidence_id": pa.array([e for c in ch for e in c["evidence_id"]], pa.string()),
            "world_id": pa.array([ctx["world_id"]] * n, pa.string()),
            "household_id": pa.array([ctx["household_id"]] * n, pa.string()),
            "t": pa.array(cat("t"), pa.float64()),
            "object_id": pa.array(np.asarray(ctx["object_ids"], dtype=object)[obj], pa.string()),
            "state_id": pa.array(np.asarray(ctx["state_ids"], dtype=object)[rec], pa.string()),
            "outcome": pa.array(np.where(seen, "seen", "notseen").astype(object), pa.string()),
            "confidence": pa.array(cat("confidence"), pa.float64()),
            "coverage": pa.array(cat("coverage"), pa.float64()),
            "new_coverage": pa.array(cat("new_coverage"), pa.float64()),
            "camera_pose": pa.FixedSizeListArray.from_arrays(pa.array(cat("pose").ravel(), pa.float64()), 5),
            "source": pa.array(["patrol"] * n, pa.string()),
            "frame_id": pa.array([f for c in ch for f in c["frame_id"]], pa.string()),
            "region_id": pa.nulls(n, pa.string()),
            "activity": pa.nulls(n, pa.string()),
            "true_visible_fraction": pa.array(cat("true_visible_fraction"), pa.float64()),
        }
        table = pa.Table.from_pydict(cols)
        table = schemas.conform("observation", table.cast(pa.schema([full.field(c) for c in table.column_names])),
                                where="patrol observations")
        if act is None:
            return table
        # Observation order: by view time; a view's activity rows follow its object rows
        # (the sort is stable, so the object rows keep their order).
        both = pa.concat_tables([table, act])
        order = pc.sort_indices(both, sort_keys=[("t", "ascending")])
        return both.take(order)


def _view_key(t: float, viewpoint_id: str) -> str:
    return f"patrol|{t!r}|{viewpoint_id}"


def _observe_route(model: ObservationModel, geoms: Sequence[ViewGeometry], states: np.ndarray,
                   dets: Sequence[Detections], recall: np.ndarray, memory: PatrolMemory, *, stops: Sequence[int],
                   t_view: Sequence[float], view_keys: Sequence[str], frame_ids: Sequence[str | None],
                   cover: np.ndarray, ctx: dict[str, Any], out: _Rows) -> None:
    """Evidence rows of one route's views (appended to ``out``), updating the policy's memory
    after each view (the next view's negatives depend on it).

    Per view: every positive report (true detection or false alarm) is a ``seen`` row;
    a tracked (object, state) pair the view looks at gives a ``notseen`` row when the view
    adds new coverage dC > delta_C of it since the object's last positive in this round
    (``ledger``). The sequential part works on Python ints and sets; the numeric columns
    are filled for the whole route at once.
    """
    rec_n, min_dc = ctx["rec_n"], ctx["min_new_coverage"]
    oidx, obj_ids, rank = ctx["object_index"], ctx["object_ids"], ctx["state_rank"]
    tracked_at = memory.tracked_at
    ledger: dict[int, dict[int, int]] = {}  # object -> state -> covered samples this round (bitmask)
    r_view: list[int] = []
    r_obj: list[int] = []
    r_rec: list[int] = []
    r_seen: list[bool] = []
    r_dc: list[float] = []
    pos_conf, pos_vis = [], []
    for k, geom in enumerate(geoms):
        masks, looked = _state_masks(model, geom, ctx)
        det = dets[k]
        order = np.lexsort((det.rec, det.obj))
        p_obj, p_rec = det.obj[order].tolist(), det.rec[order].tolist()
        pos_conf.append(det.confidence[order])
        pos_vis.append(det.true_vis[order])
        rows: list[tuple[int, int, bool, float]] = []
        for o, r in zip(p_obj, p_rec, strict=True):
            bits = masks.get(r, 0)
            own = ledger.setdefault(o, {})
            prev = own.get(r, 0)
            own[r] = prev | bits
            rows.append((o, r, True, (bits & ~prev).bit_count() / rec_n[r]))
        positive = set(zip(p_obj, p_rec, strict=True))
        for o in set(p_obj):  # a positive starts a new round for the object
            ledger.pop(o, None)
        for o, r in sorted((oidx[oid], rr) for rr in looked for oid in tracked_at[rr]):
            if (o, r) in positive:
                continue
            bits = masks.get(r, 0)
            own = ledger.setdefault(o, {})
            prev = own.get(r, 0)
            own[r] = prev | bits
            dc = (bits & ~prev).bit_count() / rec_n[r]
            if dc > min_dc:  # paper: a no-detection event needs dC > delta_C
                rows.append((o, r, False, dc))
        cov = geom.coverage
        t = float(t_view[k])
        # The memory sees the view's rows in (object id, state id, outcome) order; object
        # indices follow id order and "notseen" < "seen".
        for o, r, sn, dc in sorted(rows, key=lambda x: (x[0], rank[x[1]], x[2])):
            memory.apply(obj_ids[o], r, sn, t, float(cov[r]), dc)
        memory.record_view(t, cover[stops[k]])
        for o, r, sn, dc in rows:
            r_view.append(k)
            r_obj.append(o)
            r_rec.append(r)
            r_seen.append(sn)
            r_dc.append(dc)
    if not r_obj:
        return
    view, obj, rec = np.asarray(r_view), np.asarray(r_obj, dtype=np.int64), np.asarray(r_rec, dtype=np.int64)
    seen = np.asarray(r_seen, dtype=bool)
    neg = ~seen
    cov_m = np.stack([g.coverage for g in geoms])
    pub_m = np.stack([model._detector_view(g)[3] for g in geoms])  # public r_hat per unit recall
    conf = np.empty(len(obj))
    conf[seen] = np.concatenate(pos_conf)
    conf[neg] = recall[obj[neg]] * pub_m[view[neg], rec[neg]]  # = model.notseen_confidence
    vis = np.empty(len(obj))
    vis[seen] = np.concatenate(pos_vis)
    slots = states[view[neg], obj[neg]]
    true_rec = np.where(slots >= 0, model.slot_rec[np.maximum(slots, 0)], -1)
    obj_vis = np.stack([d.object_vis for d in dets])
    vis[neg] = np.where(true_rec == rec[neg], obj_vis[view[neg], obj[neg]], 0.0)
    # Evidence ids: a keyed id of the view, hashed with the (object, state) pair.
    vids = [opaque_id(ctx["secret"], ctx["world_id"], key, length=32) for key in view_keys]
    sids = ctx["state_ids"]
    sha = hashlib.sha256
    ev = ["ev_" + sha(f"{vids[v]}|{obj_ids[o]}|{sids[r]}".encode()).hexdigest()[:16]
          for v, o, r in zip(r_view, r_obj, r_rec, strict=True)]
    poses = np.stack([g.pose for g in geoms])
    out.add(obj=obj, rec=rec, seen=seen, evidence_id=ev, t=np.asarray(t_view, dtype=np.float64)[view],
            pose=poses[view], frame_id=[frame_ids[v] for v in r_view], confidence=conf,
            coverage=cov_m[view, rec], new_coverage=np.asarray(r_dc, dtype=np.float64), true_visible_fraction=vis)


def _activity_rows(acts: ActivityReports, residents: ResidentTimeline, *, t: float, pose: np.ndarray,
                   view_key: str, ctx: dict[str, Any], frame_id: str | None) -> list[dict[str, Any]]:
    """Observation rows of one view's resident reports (outcome ``activity``)."""
    if not len(acts):
        return []
    view_id = opaque_id(ctx["secret"], ctx["world_id"], view_key, length=32)
    pose_l = [float(x) for x in pose]
    rows = []
    for r, region, label, conf, vis in zip(acts.resident.tolist(), acts.region.tolist(), acts.activity.tolist(),
                                           acts.confidence.tolist(), acts.true_vis.tolist(), strict=True):
        entity = residents.entity_ids[r]
        ev = "ev_" + hashlib.sha256(f"{view_id}|{entity}|{region}|{ACTIVITY}".encode()).hexdigest()[:16]
        rows.append({"evidence_id": ev, "world_id": ctx["world_id"], "household_id": ctx["household_id"], "t": t,
                     "object_id": entity, "state_id": None, "outcome": ACTIVITY, "confidence": conf,
                     "coverage": 0.0, "new_coverage": 0.0, "camera_pose": pose_l, "source": "patrol",
                     "frame_id": frame_id, "region_id": region, "activity": label, "true_visible_fraction": vis})
    return rows


def _state_masks(model: ObservationModel, geom: ViewGeometry, ctx: dict[str, Any]) -> tuple[dict[int, int], list[int]]:
    """Covered samples of every state a view covers as int bitmasks, and its looked-at
    states (C >= min_report_coverage), cached per view pose."""
    key = geom.pose.tobytes()
    cache = ctx["mask_cache"]
    if key not in cache:
        out = {}
        for r in np.flatnonzero(geom.coverage > 0).tolist():
            start, n = int(model.rec_start[r]), int(model.rec_n[r])
            out[r] = int.from_bytes(np.packbits(geom.bits[start:start + n], bitorder="little").tobytes(), "little")
        cache[key] = (out, np.flatnonzero(geom.coverage >= model.detector.min_report_coverage).tolist())
    return cache[key]


def _context(model: ObservationModel, timeline: WorldTimeline, pmap: PatrolMap, *, root_seed: int, world_id: str,
             household_id: str, params: PatrolParams) -> dict[str, Any]:
    return {"root_seed": root_seed, "world_id": world_id, "household_id": household_id,
            "secret": id_secret(root_seed), "object_ids": timeline.objects.object_ids,
            "object_index": timeline.objects.index_of(), "state_ids": pmap.state_ids, "rec_start": model.rec_start,
            "mask_cache": {}, "rec_n": model.rec_n.tolist(), "min_new_coverage": EvidenceRules.from_manifest().min_new_coverage,
            # rank of each state id in string order (the memory's row order within a view)
            "state_rank": np.argsort(np.argsort(np.asarray(pmap.state_ids, dtype=object), kind="stable")).tolist()}


def patrol_world(index: SceneIndex, timeline: WorldTimeline, *, root_seed: int, world_id: str, household_id: str,
                 days: int, params: PatrolParams | None = None, model: ObservationModel | None = None,
                 pmap: PatrolMap | None = None, frames: FrameSpec | None = None,
                 residents: ResidentTimeline | pa.Table | None = None) -> PatrolResult:
    """Patrol one world for ``days`` days and return its observation logs.

    Parameters
    ----------
    index : the scene index (public map).
    timeline : the world's private state over time (initial placements + world events).
    root_seed : the release's root seed (detector noise, schedule jitter, evidence ids).
    world_id : private id of the world (private column only; keys the evidence ids).
    household_id : public household id; keys the schedule and the detector noise, which
        are therefore the same in the paired worlds of a household.
    days : horizon; no view is taken at or after ``days * 86400`` s.
    params, model, pmap : defaults from the manifests; pass them to share work between
        the paired worlds of one scene.
    frames : render depth + instance frames (ray cast, with every placed object on the
        view's looked-at states as its box) at every ``frames.every``-th view.
    residents : the household's resident stays (``resident_event`` table or a
        :class:`ResidentTimeline`; private world side, like ``timeline``). Where given, a
        view that sees a resident may add an activity evidence row
        (:class:`~evoworld_build.observation.ResidentDetector`). The policy never sees them.

    Returns
    -------
    PatrolResult with ``public`` (public columns of ``observation``), ``private`` (all
    columns) tables in observation order, the routes and counts.
    """
    params = params or PatrolParams.from_manifest()
    model = model or ObservationModel(index)
    pmap = pmap or PatrolMap.build(index, model, params, model.state_ids(root_seed))
    ctx = _context(model, timeline, pmap, root_seed=root_seed, world_id=world_id, household_id=household_id,
                   params=params)
    recall = timeline.objects.recall(model.detector)
    memory = PatrolMemory(pmap.n_states, {s: i for i, s in enumerate(pmap.state_ids)}, EvidenceRules.from_manifest(),
                          params.tracked_states_k)
    if residents is not None and not isinstance(residents, ResidentTimeline):
        residents = ResidentTimeline.from_table(index, residents, root_seed=root_seed, household_id=household_id)
    rdet = ResidentDetector(model, residents) if residents is not None and len(residents) else None
    min_cov = model.detector.min_report_coverage
    horizon = days * DAY_S
    out = _Rows()
    routes = []
    rendered: list[PatrolFrame] = []
    n_views = 0
    clock = -np.inf
    schedule = patrol_schedule(params, root_seed, household_id, days)
    for p_i, t0 in enumerate(schedule):
        if t0 < clock:  # patrols never overlap: a late patrol starts when the previous ends
            t0 = clock
        route = plan_route(pmap, p_i, float(t0), memory, params)
        route = _cut(route, horizon)
        routes.append(route)
        geoms = model.viewpoint_geometry(pmap.vp_rows[list(route.stops)]) if route.stops else []
        if route.t_view and route.t_view[0] < clock:
            msg = f"patrol clock went backwards at t={route.t_view[0]} (last {clock}); this is a bug"
            raise ReplayError(msg)
        # The world as it is at each stop's own time, never later.
        states = np.stack([timeline.state_at(t) for t in route.t_view]) if route.stops else None
        keys = [_view_key(t, pmap.viewpoint_ids[stop]) for stop, t in zip(route.stops, route.t_view, strict=True)]
        dets = model.detect_many(geoms, states, recall, root_seed=root_seed, stream_key=household_id,
                                 view_keys=keys) if route.stops else []
        acts = rdet.detect_route(np.stack([g.pose for g in geoms]), route.t_view,
                                 [np.flatnonzero(g.coverage >= min_cov) for g in geoms], root_seed=root_seed,
                                 stream_key=household_id, view_keys=keys) if rdet is not None and route.stops else []
        frame_ids: list[str | None] = []
        for k, (t, geom) in enumerate(zip(route.t_view, geoms, strict=True)):
            frame_id = None
            if frames is not None and (n_views + k) % max(frames.every, 1) == 0:
                frame_id = opaque_id(ctx["secret"], world_id, keys[k], prefix="fr_")
                true_pos = dets[k].obj[~dets[k].false_alarm].tolist()
                rendered.append(PatrolFrame(frame_id, t, geom.pose.copy(),
                                            _render(model, geom, states[k], timeline.objects.object_ids, frames),
                                            tuple(timeline.objects.object_ids[o] for o in true_pos)))
            frame_ids.append(frame_id)
        if route.stops:
            _observe_route(model, geoms, states, dets, recall, memory, stops=route.stops, t_view=route.t_view,
                           view_keys=keys, frame_ids=frame_ids, cover=pmap.cover, ctx=ctx, out=out)
            clock = route.t_view[-1]
        for k, (t, geom) in enumerate(zip(route.t_view, geoms, strict=True)):
            if acts:
                out.add_activity(_activity_rows(acts[k], residents, t=t, pose=geom.pose, view_key=keys[k], ctx=ctx,
                                                frame_id=frame_ids[k]))
        n_views += len(route.stops)
        clock = max(clock, route.t_end)
    private = out.table(ctx)
    public = private.select(list(PUBLIC_COLUMNS))
    outcome = np.asarray(private["outcome"].to_pylist())
    seen, notseen, act = outcome == "seen", outcome == "notseen", outcome == ACTIVITY
    vis = private["true_visible_fraction"].to_numpy(zero_copy_only=False)
    stats = {"patrols": len(routes), "views": n_views, "rows": len(out), "seen": int(seen.sum()),
             "notseen": int(notseen.sum()), "false_alarms": int((seen & (vis <= 0)).sum()),
             "misses": int((notseen & (vis > 0)).sum()), "activity": int(act.sum()),
             "activity_false_alarms": int((act & (vis <= 0)).sum())}
    return PatrolResult(public, private, routes, stats, pmap, schedule, rendered)


def write_frames(frames: Sequence[PatrolFrame], public_dir: Path, private_dir: Path) -> int:
    """Write rendered frames as ``<frame_id>.npz`` (atomic, deterministic bytes).

    Public (``public_dir``): ``depth`` (h, w) float32 m, ``instance`` (h, w) int32 as the
    detector segments the view (:meth:`PatrolFrame.public_instance`), ``labels``, ``pose``
    (5,) and ``t`` (1,) s. Private (``private_dir``): the ground-truth ``instance`` image and
    its ``labels``. File names are the opaque frame ids of the rows (no variant, no order).
    """
    for fr in frames:
        inst, labels = fr.public_instance()
        _write_npz(Path(public_dir) / f"{fr.frame_id}.npz", depth=fr.frame.depth, instance=inst,
                   labels=np.array(labels, dtype=str), pose=np.asarray(fr.pose, dtype=np.float64),
                   t=np.array([fr.t], dtype=np.float64))
        _write_npz(Path(private_dir) / f"{fr.frame_id}.npz", instance=fr.frame.instance,
                   labels=np.array(fr.frame.labels, dtype=str))
    return len(frames)


def copy_frames(src_dir: Path, frame_ids: Sequence[str | None], dst_dir: Path) -> int:
    """Copy the public frames named by ``frame_ids`` (e.g. a split's history rows) to ``dst_dir``."""
    from .parquet_io import atomic_write_bytes

    n = 0
    for f in sorted({f for f in frame_ids if f}):
        src = Path(src_dir) / f"{f}.npz"
        if not src.is_file():
            msg = describe("history row names a frame that was not rendered", file=src, record=f,
                           expected="the patrol stage's public frame", found="no file")
            raise ReplayError(msg)
        atomic_write_bytes(Path(dst_dir) / src.name, src.read_bytes())
        n += 1
    return n


def _write_npz(path: Path, **arrays: np.ndarray) -> None:
    import io

    from .parquet_io import atomic_write_bytes

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # fixed zip timestamps: deterministic bytes
    atomic_write_bytes(path, buf.getvalue())


def frame_spec(config: Mapping[str, Any] | None) -> FrameSpec | None:
    """The frame spec of a build config's ``observation.frames`` (None, or every <= 0: no frames)."""
    if not config or int(config.get("every", 0)) <= 0:
        return None
    return FrameSpec(int(config.get("width", FrameSpec.width)), int(config.get("height", FrameSpec.height)),
                     int(config["every"]))


#: The job of a forked patrol worker (set by :func:`patrol_worlds` just before forking).
_JOB: dict[str, Any] = {}
#: Most processes :func:`patrol_worlds` may use by default (None: the usable CPUs). A
#: scale-build unit sets 1 (:func:`single_process`): its executor already runs one unit per
#: CPU, and forking more there only oversubscribes the cores.
_MAX_WORKERS: int | None = None


@contextlib.contextmanager
def single_process() -> Iterator[None]:
    """Within the block, :func:`patrol_worlds` patrols the worlds in turn unless told otherwise."""
    global _MAX_WORKERS
    before, _MAX_WORKERS = _MAX_WORKERS, 1
    try:
        yield
    finally:
        _MAX_WORKERS = before


def _cpu_count() -> int:
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _patrol_job(name: str) -> PatrolResult:
    j = _JOB
    return patrol_world(j["index"], j["timelines"][name], root_seed=j["root_seed"], world_id=j["world_ids"][name],
                        household_id=j["household_id"], days=j["days"], params=j["params"], model=j["model"],
                        pmap=j["pmap"], frames=j["frames"], residents=j["residents"])


def patrol_worlds(index: SceneIndex, timelines: Mapping[str, WorldTimeline], *, root_seed: int,
                  world_ids: Mapping[str, str], household_id: str, days: int, params: PatrolParams | None = None,
                  model: ObservationModel | None = None, pmap: PatrolMap | None = None,
                  frames: FrameSpec | None = None, residents: ResidentTimeline | pa.Table | None = None,
                  workers: int | None = None) -> dict[str, PatrolResult]:
    """:func:`patrol_world` for the paired worlds of one household, in parallel where possible.

    The worlds are independent given the shared public map, so each is patrolled in its
    own forked worker (``workers``: default one per world up to the usable CPUs, or 1
    inside :func:`single_process`; 1 or a platform without ``fork`` runs them in turn). The
    map and the viewpoint geometry are built once, before forking, and inherited. Results are identical either way: every
    random draw is keyed by the view, never by the process or the order.
    """
    import multiprocessing as mp

    params = params or PatrolParams.from_manifest()
    model = model or ObservationModel(index)
    pmap = pmap or PatrolMap.build(index, model, params, model.state_ids(root_seed))
    if residents is not None and not isinstance(residents, ResidentTimeline):
        residents = ResidentTimeline.from_table(index, residents, root_seed=root_seed, household_id=household_id)
    names = list(timelines)
    if workers is None:
        workers = _cpu_count() if _MAX_WORKERS is None else _MAX_WORKERS
    n = min(workers, len(names))
    job = {"index": index, "timelines": timelines, "root_seed": root_seed, "world_ids": world_ids,
           "household_id": household_id, "days": days, "params": params, "model": model, "pmap": pmap,
           "frames": frames, "residents": residents}
    _JOB.clear()
    _JOB.update(job)
    try:
        if n <= 1 or "fork" not in mp.get_all_start_methods():
            return {v: _patrol_job(v) for v in names}
        with mp.get_context("fork").Pool(n) as pool:
            return dict(zip(names, pool.map(_patrol_job, names, chunksize=1), strict=True))
    finally:
        _JOB.clear()


def _render(model: ObservationModel, geom: ViewGeometry, state: np.ndarray, object_ids: Sequence[str],
            spec: FrameSpec) -> Any:
    """Depth + instance frame of a view with the objects on its looked-at states as boxes."""
    import trimesh

    from . import frames

    idx = model.index
    looked = geom.coverage >= model.detector.min_report_coverage
    extra = []
    slots = idx.slots
    for o in np.flatnonzero(state >= 0).tolist():
        s = int(state[o])
        if not looked[model.slot_rec[s]]:
            continue
        r = slots.iloc[s]
        box = trimesh.creation.box(extents=(r.ext_x, r.ext_y, r.ext_z))
        box.apply_translation((0.0, 0.0, r.ext_z / 2))
        box.apply_transform(trimesh.transformations.rotation_matrix(r.yaw, (0, 0, 1)))
        box.apply_translation((r.x, r.y, r.z))
        extra.append((object_ids[o], box))
    p = idx.params
    return frames.render(idx.raycaster, geom.pose, spec.width, spec.height, p.hfov_deg, p.depth_min_m,
                         p.depth_max_m, extra=extra or None)


def _cut(route: Route, horizon: float) -> Route:
    keep = [i for i, t in enumerate(route.t_view) if t < horizon]
    if len(keep) == len(route.stops):
        return route
    return Route(route.patrol, route.t_start, tuple(route.stops[i] for i in keep),
                 tuple(route.t_view[i] for i in keep), tuple(route.leg_m[i] for i in keep),
                 min(route.t_end, horizon))


def rederive_routes(pmap: PatrolMap, public_obs: pa.Table, schedule: Sequence[float], *, days: int,
                    params: PatrolParams | None = None) -> list[Route]:
    """Replay the policy from public inputs alone: the map, the patrol schedule (start times,
    published with the routes) and the public observation table; no world, no private column.

    Rows are matched to views by their time ``t`` (views of one world never share a time).
    """
    params = params or PatrolParams.from_manifest()
    cols = {c: public_obs[c].to_pylist() for c in ("t", "object_id", "state_id", "outcome", "coverage",
                                                   "new_coverage")}
    by_t: dict[float, list[int]] = {}
    for i, t in enumerate(cols["t"]):
        by_t.setdefault(t, []).append(i)
    memory = PatrolMemory(pmap.n_states, {s: i for i, s in enumerate(pmap.state_ids)}, EvidenceRules.from_manifest(),
                          params.tracked_states_k)
    horizon = days * DAY_S
    routes = []
    clock = -math.inf
    for p_i, t0 in enumerate(schedule):
        t0 = max(float(t0), clock)
        route = _cut(plan_route(pmap, p_i, t0, memory, params), horizon)
        routes.append(route)
        for stop, t in zip(route.stops, route.t_view, strict=True):
            idx = by_t.get(t, [])
            memory.record_rows({c: [cols[c][i] for i in idx] for c in cols})
            memory.record_view(t, pmap.cover[stop])
            clock = t
        clock = max(clock, route.t_end)
    return routes
