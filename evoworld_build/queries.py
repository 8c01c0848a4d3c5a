"""Queries shared by the paired worlds: target, time, candidates, start pose, validity.

A query group is sampled once per household and holds its public fields fixed across the
static, routine and random worlds (target, query time, candidate states, start pose,
budgets). Validity rules (i)-(v) of the paper's appendix are checked in every world, and
the group is kept or rejected as a whole; a rejection is counted by its reason and the
build goes on.

Inputs are stage outputs: the scene index, the household profile, the three worlds' event
tables (private) and their public observation logs.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa

from . import params as manifest_params
from .errors import GenerationError, describe
from .memory import HistoryIndex
from .observation import UNPLACED, ObjectSet, WorldTimeline, receptacle_state_id
from .replay import SceneIndex

DAY = 86400.0
VARIANTS = ("static", "routine", "random")
UNKNOWN = "unknown"


@dataclass(frozen=True)
class TaskParams:
    """Typed view of ``manifests/tasks/tasks.json`` (see each value's note there)."""

    queries_per_scene_day: int
    mechanism_share: float
    natural_hours: tuple[float, float]
    mechanism_window_s: tuple[float, float]
    protocol_mix: Mapping[str, float]
    vln_share: float
    start_min_geodesic_m: float
    start_max_visible_fraction: float
    start_tries: int
    success_radius_m: float  # from manifests/build/default.json (the paper's 1 m)
    path_budget_factor: float
    path_budget_slack_m: float
    max_inspections: int
    agent_speed_m_s: float
    inspection_time_s: float

    @classmethod
    def from_manifest(cls, overrides: Mapping[str, Any] | None = None) -> TaskParams:
        vals = {**manifest_params.values("tasks/tasks"), **(overrides or {})}
        vals.setdefault("success_radius_m", manifest_params.value("build/default", "success_radius_m"))
        vals["natural_hours"] = tuple(vals["natural_hours"])
        vals["mechanism_window_s"] = tuple(vals["mechanism_window_s"])
        return cls(**vals)


@dataclass
class HouseholdWorlds:
    """What the episode stages read about one household (all of it from stage outputs)."""

    scene_id: str
    heldout: bool
    profile: dict[str, Any]
    worlds: dict[str, pa.Table]  # world_event per variant (private)
    observations: dict[str, pa.Table]  # public observation log per variant
    root_seed: int
    days: int = 90
    world_ids: dict[str, str] = field(default_factory=dict)  # variant -> private world id
    objects: ObjectSet = field(init=False)
    timelines: dict[str, WorldTimeline] = field(init=False)
    histories: dict[str, HistoryIndex] = field(init=False)
    goals: GoalViewpoints = field(init=False)
    slots: dict[str, np.ndarray] = field(init=False)
    fields: DistanceFields = field(init=False)
    kept_receptacles: frozenset[str] = field(init=False)
    _rows: dict[str, dict[str, Any]] = field(init=False)
    slot_index: dict[str, int] = field(init=False)

    def attach(self, index: SceneIndex) -> HouseholdWorlds:
        """Index the worlds, histories and goal viewpoints once for many queries."""
        rows = self.profile["objects"]
        self.objects = ObjectSet.from_rows(rows)
        initial = {o["object_id"]: o["initial_slot"] for o in rows}
        self.timelines = {v: WorldTimeline.from_tables(index, self.objects, initial, self.worlds[v],
                                                       where=f"world {v}") for v in VARIANTS}
        self.histories = {v: HistoryIndex(self.observations[v]) for v in VARIANTS}
        self.goals = GoalViewpoints(index)
        self.slots = _slot_table(index)
        self.fields = DistanceFields(index, self.slots, self.goals)
        self.kept_receptacles = frozenset(index.kept_receptacles())
        self._rows = {o["object_id"]: o for o in rows}
        self.slot_index = {sid: i for i, sid in enumerate(self.slots["id"].tolist())}
        return self

    @property
    def household_id(self) -> str:
        return self.profile["household_id"]

    def object_row(self, object_id: str) -> dict[str, Any]:
        return self._rows[object_id]

    def candidate_receptacles(self, object_id: str) -> list[str]:
        """The object's legal receptacles that the replay kept (sorted): its candidate states."""
        return sorted(r for r in self._rows[object_id]["legal_receptacles"] if r in self.kept_receptacles)


@dataclass
class Query:
    """One query group before validation (public fields + what validation needs)."""

    index: int
    object_id: str
    category: str
    query_time: float
    sampling: str
    candidates: list[str] = field(default_factory=list)
    start_pose: tuple[float, float, float, float] | None = None
    true_slots: dict[str, int] = field(default_factory=dict)  # variant -> slot index (private)
    split: str = ""  # set by tasks.assign_splits


def sample_queries(hw: HouseholdWorlds, params: TaskParams, rng: np.random.Generator) -> list[Query]:
    """Query times and targets: natural times plus mechanism windows of the routine world."""
    n_total = params.queries_per_scene_day * hw.days
    n_mech = int(round(n_total * params.mechanism_share))
    objs = hw.objects
    queries: list[Query] = []
    # Natural: a uniform day, a uniform waking time, a uniform object.
    lo, hi = params.natural_hours
    days = rng.integers(0, hw.days, n_total - n_mech)
    times = days * DAY + rng.uniform(lo * 3600.0, hi * 3600.0, len(days))
    picks = rng.integers(0, len(objs), len(days))
    queries += [Query(0, objs.object_ids[p], objs.categories[p], float(t), "natural")
                for t, p in zip(times, picks, strict=True)]
    # Mechanism windows: after a routine-object move or a personal object's drop.
    queries += _mechanism_queries(hw, params, rng, n_mech)
    queries.sort(key=lambda q: (q.query_time, q.object_id))
    for i, q in enumerate(queries):
        q.index = i
    return queries


def _mechanism_queries(hw: HouseholdWorlds, params: TaskParams, rng: np.random.Generator,
                       n: int) -> list[Query]:
    ev = hw.worlds["routine"]
    if n == 0 or ev.num_rows == 0:
        return []
    mob = np.asarray(ev["mobility"].to_pylist(), dtype=object)
    to_state = np.asarray(ev["to_state"].to_pylist(), dtype=object)
    routine = np.flatnonzero(mob == "routine")
    drops = np.flatnonzero((mob == "personal") & (to_state != "carried"))
    pools = [("routine_stage", routine), ("personal_drop", drops)]
    pools = [(k, p) for k, p in pools if len(p)]
    if not pools:
        return []
    t = np.asarray(ev["t"].to_numpy(zero_copy_only=False))
    obj = ev["object_id"].to_pylist()
    cats = dict(zip(hw.objects.object_ids, hw.objects.categories, strict=True))
    out = []
    lo, hi = params.mechanism_window_s
    for k in range(n):
        kind, pool = pools[k % len(pools)]
        e = int(pool[rng.integers(0, len(pool))])
        qt = float(t[e] + rng.uniform(lo, hi))
        if qt >= hw.days * DAY:
            continue
        out.append(Query(0, obj[e], cats[obj[e]], qt, kind))
    return out


# -- candidates, start poses, validity ---------------------------------------------------


def _slot_table(index: SceneIndex) -> dict[str, np.ndarray]:
    s = index.slots
    return {"id": s.slot_id.to_numpy(), "rec": s.receptacle_id.to_numpy(),
            "xyz": s[["x", "y", "z"]].to_numpy(dtype=np.float64), "yaw": s.yaw.to_numpy(dtype=np.float64),
            "ext": s[["ext_x", "ext_y", "ext_z"]].to_numpy(dtype=np.float64)}


class DistanceFields:
    """Geodesic distance fields to each slot and to its goal viewpoints, computed once per slot.

    Many queries share a target slot, so one multi-source field per slot turns every
    start-pose and oracle-path check into a grid lookup.
    """

    def __init__(self, index: SceneIndex, slots: dict[str, np.ndarray], goals: GoalViewpoints) -> None:
        self.index, self.slots, self.goals = index, slots, goals
        self._to_slot: dict[int, np.ndarray] = {}
        self._to_goals: dict[int, np.ndarray] = {}
        self._to_receptacle: dict[str, np.ndarray] = {}

    def _lookup(self, field: np.ndarray, xy: np.ndarray) -> np.ndarray:
        xy = np.atleast_2d(xy)
        rc = self.index.world_to_cell(xy)
        ny, nx = field.shape
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < ny) & (rc[:, 1] >= 0) & (rc[:, 1] < nx)
        out = np.full(len(xy), np.inf)
        r, c = rc[inside, 0], rc[inside, 1]
        out[inside] = field[r, c] + np.linalg.norm(xy[inside] - self.index.cell_to_world(rc[inside]), axis=1)
        return out

    def to_slot(self, slot: int, xy: np.ndarray) -> np.ndarray:
        """(m,) geodesic metres from each point to the slot's centre on the floor."""
        if slot not in self._to_slot:
            self._to_slot[slot] = self.index.distance_field(self.slots["xyz"][slot:slot + 1, :2])
        return self._lookup(self._to_slot[slot], xy)

    def to_receptacle(self, receptacle_id: str, xy: np.ndarray) -> np.ndarray:
        """(m,) geodesic metres to the nearest inspection viewpoint of a receptacle (public)."""
        if receptacle_id not in self._to_receptacle:
            v = self.index.viewpoints_for(receptacle_id)[["x", "y"]].to_numpy(dtype=np.float64)
            self._to_receptacle[receptacle_id] = (self.index.distance_field(v) if len(v)
                                                  else np.full(self.index.nav.shape, np.inf))
        return self._lookup(self._to_receptacle[receptacle_id], xy)

    def to_goal(self, slot: int, xy: np.ndarray) -> np.ndarray:
        """(m,) geodesic metres from each point to the nearest success viewpoint of the slot."""
        if slot not in self._to_goals:
            v = self.goals.of(self.slots["id"][slot])
            self._to_goals[slot] = (self.index.distance_field(v[:, :2]) if len(v)
                                    else np.full(self.index.nav.shape, np.inf))
        return self._lookup(self._to_goals[slot], xy)


def candidate_states(hw: HouseholdWorlds, q: Query) -> list[str]:
    """Every kept legal receptacle of the target, as public state ids, plus ``unknown``.

    The set depends only on the target (never on where it is), so it is identical across
    the paired worlds and across every query of the object: a set that always contained
    the truth plus a varying sample of the rest would reveal the truth by intersection.
    Sorted, so its order says nothing either.
    """
    legal = set(hw.candidate_receptacles(q.object_id))
    truth = {hw.slots["rec"][s] for s in q.true_slots.values() if s != UNPLACED}
    if not truth <= legal:  # the generator only places objects on legal receptacles
        msg = describe("target rests on a receptacle outside its legal set", record=q.object_id,
                       expected=f"one of {len(legal)} legal receptacles", found=sorted(truth - legal))
        raise GenerationError(msg)
    states = sorted(receptacle_state_id(hw.root_seed, hw.scene_id, r) for r in legal)
    return [*states, UNKNOWN]


class GoalViewpoints:
    """Success viewpoints per slot (visible fraction >= success threshold), looked up once."""

    def __init__(self, index: SceneIndex) -> None:
        v = index.visibility
        good = v[v.visible_fraction >= index.params.success_visible_fraction]
        vps = index.viewpoints.set_index("viewpoint_id")
        self.poses: dict[str, np.ndarray] = {}
        for slot_id, rows in good.groupby("slot_id", sort=True):
            ids = rows.viewpoint_id.tolist()
            self.poses[slot_id] = vps.loc[ids, ["x", "y", "z", "yaw", "pitch"]].to_numpy(dtype=np.float64)

    def of(self, slot_id: str) -> np.ndarray:
        """(n, 5) x, y, z, yaw, pitch of the slot's success viewpoints (n may be 0)."""
        return self.poses.get(slot_id, np.zeros((0, 5)))


def path_budget_m(hw: HouseholdWorlds, q: Query, params: TaskParams) -> float:
    """Path budget from public inputs only: the farthest candidate's viewpoints from the start.

    A budget computed from the oracle path would tell (budget - slack) / factor = the
    distance to the true state; this one depends on the map, the start and the candidates.
    """
    start = np.asarray(q.start_pose[:2])
    far = max(float(hw.fields.to_receptacle(r, start)[0]) for r in hw.candidate_receptacles(q.object_id))
    return params.path_budget_factor * far + params.path_budget_slack_m


def oracle_path_m(fields: DistanceFields, start_xy: np.ndarray, slot: int) -> float:
    """Shortest geodesic from the start to any success viewpoint of the slot (inf if none).

    Exact (``geodesic_many``), not the grid-field lookup, which is short by up to half a
    cell diagonal because it snaps the goal end to its cell centre.
    """
    v = fields.goals.of(fields.slots["id"][slot])
    if len(v) == 0:
        return float("inf")
    return float(fields.index.nav.geodesic_many(start_xy, v[:, :2]).min())


def _may_see(index: SceneIndex, slots: dict[str, np.ndarray], pose: np.ndarray, slot: int) -> bool:
    """Cheap necessary condition for the slot's box to be visible: inside the horizontal fov."""
    d = slots["xyz"][slot, :2] - pose[:2]
    dist = float(np.hypot(*d))
    radius = float(np.linalg.norm(slots["ext"][slot, :2])) / 2.0
    if dist <= radius:
        return True
    off = abs((np.arctan2(d[1], d[0]) - pose[3] + np.pi) % (2 * np.pi) - np.pi)
    return off <= np.radians(index.params.hfov_deg) / 2.0 + np.arcsin(min(1.0, radius / dist))


def choose_start(index: SceneIndex, fields: DistanceFields, q: Query, params: TaskParams,
                 rng: np.random.Generator) -> tuple[tuple[float, float, float, float] | None, str]:
    """A start pose on the floor, >= 3 m geodesic from the target and not revealing it in any world."""
    placed = sorted({s for s in q.true_slots.values() if s != UNPLACED})
    if not placed:
        return None, "target_not_placed"
    slots, cam_h = fields.slots, index.params.camera_height_m
    xy = index.nav.random_points(params.start_tries, rng)
    yaws = rng.uniform(-np.pi, np.pi, params.start_tries)
    far = np.all([fields.to_slot(s, xy) >= params.start_min_geodesic_m for s in placed], axis=0)
    for k in np.flatnonzero(far):
        z = float(index.nav.floor_height(xy[k:k + 1])[0]) + cam_h
        pose = np.array([xy[k, 0], xy[k, 1], z, yaws[k], 0.0])
        hidden = all(not _may_see(index, slots, pose, s)
                     or index.object_visible_fraction(pose, slots["id"][s]) <= params.start_max_visible_fraction
                     for s in placed)
        # The field lookup is exact up to one cell; confirm the distance rules exactly. The
        # start must also lie outside the success radius of every goal viewpoint, or the
        # episode would be solved at its start.
        exact = all(index.geodesic(xy[k], slots["xyz"][s, :2]) >= params.start_min_geodesic_m
                    and oracle_path_m(fields, xy[k], s) > params.success_radius_m for s in placed)
        if hidden and exact:
            return (float(xy[k, 0]), float(xy[k, 1]), float(z - cam_h), float(yaws[k])), ""
    return None, "no_valid_start"


def validate(hw: HouseholdWorlds, q: Query) -> str:
    """The first failed validity rule of the group in any world ("" when all hold)."""
    slots = hw.slots
    for v in VARIANTS:
        s = q.true_slots[v]
        if len(hw.histories[v].seen_rows(q.object_id, q.query_time)) == 0:
            return f"no_positive_observation_{v}"  # rule (i)
        if s == UNPLACED:
            return f"target_carried_{v}"  # rule (ii): state unknown to any viewpoint
        if len(hw.goals.of(slots["id"][s])) == 0:
            return f"no_valid_viewpoint_{v}"  # rule (iii)
    # Rule (iv) is checked by choose_start; rule (v) holds by construction: every public
    # history is cut at the query time (memory.target_history) and audited later.
    return ""


def admit(hw: HouseholdWorlds, index: SceneIndex, queries: list[Query], params: TaskParams,
          rng_for) -> tuple[list[Query], Counter]:
    """Fill true states, candidates and start poses; keep the valid groups, count the rest."""
    rejected: Counter = Counter()
    kept: list[Query] = []
    position = hw.objects.index_of()
    for q in queries:  # sampled in time order, so each timeline only moves forward
        q.true_slots = {v: int(hw.timelines[v].state_at(q.query_time)[position[q.object_id]])
                        for v in VARIANTS}
        reason = validate(hw, q)
        if not reason:
            rng = rng_for(q.index)
            q.start_pose, reason = choose_start(index, hw.fields, q, params, rng)
            if not reason:
                q.candidates = candidate_states(hw, q)
        if reason:
            rejected[reason] += 1
            continue
        kept.append(q)
    return kept, rejected
