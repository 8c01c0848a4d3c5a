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
    before_move_s: tuple[float, float]
    protocol_mix: Mapping[str, float]
    vln_share: float
    eqa_kind_mix: Mapping[str, float]  # EQA question kinds and their weights (tasks.py owns their use)
    eqa_activity_window_s: float
    start_min_geodesic_m: float
    start_max_visible_fraction: float
    start_tries: int
    success_radius_m: float  # from manifests/build/default.json (the paper's 1 m)
    path_budget_factor: float
    path_budget_slack_m: float
    max_inspections: int
    n1_inspections: int  # N1 inspects the Top-1 destination only (First-Inspection SR)
    agent_speed_m_s: float
    inspection_time_s: float

    @classmethod
    def from_manifest(cls, overrides: Mapping[str, Any] | None = None) -> TaskParams:
        vals = {**manifest_params.values("tasks/tasks"), **(overrides or {})}
        vals.setdefault("success_radius_m", manifest_params.value("build/default", "success_radius_m"))
        vals["natural_hours"] = tuple(vals["natural_hours"])
        vals["mechanism_window_s"] = tuple(vals["mechanism_window_s"])
        vals["before_move_s"] = tuple(vals["before_move_s"])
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
    _candidates: dict[str, list[str]] = field(init=False, default_factory=dict)  # object -> sorted receptacles
    _state_ids: dict[str, str] = field(init=False, default_factory=dict)  # receptacle -> public state id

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
        if object_id not in self._candidates:
            self._candidates[object_id] = sorted(r for r in self._rows[object_id]["legal_receptacles"]
                                                 if r in self.kept_receptacles)
        return list(self._candidates[object_id])

    def state_id(self, receptacle_id: str) -> str:
        """Public state id of a receptacle (:func:`receptacle_state_id`, keyed hash computed once)."""
        sid = self._state_ids.get(receptacle_id)
        if sid is None:
            sid = self._state_ids[receptacle_id] = receptacle_state_id(self.root_seed, self.scene_id, receptacle_id)
        return sid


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
    # routine_stage / personal_drop: the query falls a while after the move (stale memory);
    # before_move: just before a routine move (the reference code's N4 query times), so an
    # N4 episode of such a query sees the move while the robot searches.
    pools = [("routine_stage", routine), ("personal_drop", drops), ("before_move", routine)]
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
        if kind == "before_move":
            qt = float(t[e] - rng.uniform(*params.before_move_s))
        else:
            qt = float(t[e] + rng.uniform(lo, hi))
        if qt >= hw.days * DAY or qt <= 0.0:
            continue
        out.append(Query(0, obj[e], cats[obj[e]], qt, kind))
    return out


# -- candidates, start poses, validity ---------------------------------------------------


def _slot_table(index: SceneIndex) -> dict[str, np.ndarray]:
    s = index.slots
    return {"id": s.slot_id.to_numpy(), "rec": s.receptacle_id.to_numpy(),
            "xyz": s[["x", "y", "z"]].to_numpy(dtype=np.float64), "yaw": s.yaw.to_numpy(dtype=np.float64),
            "ext": s[["ext_x", "ext_y", "ext_z"]].to_numpy(dtype=np.float64)}


#: Margin (metres) within which a field estimate of a geodesic is too close to a threshold
#: to decide it, so the exact ``geodesic_many`` value is computed instead. The estimate and
#: the exact value are the same sum of grid edges taken in another order; their rounding
#: difference is below 1e-12 m for any path in a house, so 1e-6 m decides every other case
#: exactly as the exact value would.
DECIDE_MARGIN_M = 1e-6


@dataclass(frozen=True)
class Cells:
    """Grid cells of m points, for field lookups and for exact geodesics.

    ``rc`` (m, 2) each point's own cell (``world_to_cell``, may lie outside the grid),
    ``inside`` (m,) bool, ``off`` (m,) metres to the own cell's centre (inf outside);
    ``snap_rc``, ``snap_ok``, ``snap_off``: the same for the cell ``NavGrid.snap`` joins the
    point to (what ``geodesic_many`` starts from; inf offset where it cannot snap).
    ``all_inside``, ``all_snap``: every point inside / snapped (the usual case: start poses
    are drawn on the floor), so a lookup needs no mask.
    """

    rc: np.ndarray
    inside: np.ndarray
    off: np.ndarray
    snap_rc: np.ndarray
    snap_ok: np.ndarray
    snap_off: np.ndarray
    all_inside: bool = False
    all_snap: bool = False


class DistanceFields:
    """Geodesic distance fields to each slot and to its goal viewpoints, computed once per slot.

    Many queries share a target slot, so one multi-source field per slot turns every
    start-pose and oracle-path check into a grid lookup. :meth:`to_viewpoints` adds the
    viewpoints' own offsets from their cell centres through a virtual source node, so it
    equals ``geodesic_many(start, viewpoints).min()`` (the same grid path, summed from the
    other end) without one Dijkstra per start.
    """

    _CELL_MEMO = 8  # recent point sets whose cells are kept (one start is looked up many times)

    def __init__(self, index: SceneIndex, slots: dict[str, np.ndarray], goals: GoalViewpoints) -> None:
        self.index, self.slots, self.goals = index, slots, goals
        self._to_slot: dict[int, np.ndarray] = {}
        self._to_goals: dict[int, np.ndarray] = {}
        self._to_receptacle: dict[str, np.ndarray] = {}
        self._to_viewpoints: dict[bytes, np.ndarray] = {}
        self._oracle: dict[int, np.ndarray] = {}  # slot -> to_viewpoints field of its goal viewpoints
        self._slot_offset: dict[int, float] = {}
        self._cells: dict[bytes, Cells] = {}

    def cells(self, xy: np.ndarray | Cells) -> Cells:
        """The :class:`Cells` of (m, 2) points (or (2,) one point); computed once for recent points."""
        if isinstance(xy, Cells):
            return xy
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))[:, :2]
        key = xy.tobytes()
        got = self._cells.get(key)
        if got is not None:
            return got
        nav = self.index.nav
        rc = nav.world_to_cell(xy)
        ny, nx = nav.shape
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < ny) & (rc[:, 1] >= 0) & (rc[:, 1] < nx)
        got = self._cells_on_floor(xy, rc, inside) if inside.all() else None
        if got is None:
            got = self._cells_masked(xy, rc, inside)
        if len(self._cells) >= self._CELL_MEMO:
            self._cells.pop(next(iter(self._cells)))
        self._cells[key] = got
        return got

    def _cells_on_floor(self, xy: np.ndarray, rc: np.ndarray, inside: np.ndarray) -> Cells | None:
        """:meth:`_cells_masked` without masks where every point lies on a navigable cell
        (each point snaps to its own cell); None otherwise. ``rc`` and ``off`` double as
        ``snap_rc`` and ``snap_off``: callers only read a :class:`Cells`."""
        nav = self.index.nav
        ok = nav.labels[rc[:, 0], rc[:, 1]] == nav.island
        if not ok.all():
            return None
        off = np.linalg.norm(xy - nav.cell_to_world(rc), axis=1)
        return Cells(rc, inside, off, rc, ok, off, True, True)

    def _cells_masked(self, xy: np.ndarray, rc: np.ndarray, inside: np.ndarray) -> Cells:
        """:class:`Cells` of any points: those off the grid get inf offsets, those off the
        navigable island are snapped (``NavGrid.snap``)."""
        nav = self.index.nav
        off = np.full(len(xy), np.inf)
        off[inside] = np.linalg.norm(xy[inside] - nav.cell_to_world(rc[inside]), axis=1)
        # A point on a navigable cell snaps to that cell (NavGrid.snap); only others need snap.
        ok = inside.copy()
        ok[inside] = nav.labels[rc[inside, 0], rc[inside, 1]] == nav.island
        snap_rc, snap_off = rc.copy(), np.where(ok, off, np.inf)
        todo = np.flatnonzero(~ok)
        if len(todo):
            rc2, ok2 = nav.snap(xy[todo])
            snap_rc[todo], ok[todo] = rc2, ok2
            good = todo[ok2]
            snap_off[good] = np.linalg.norm(xy[good] - nav.cell_to_world(snap_rc[good]), axis=1)
        return Cells(rc, inside, off, snap_rc, ok, snap_off, bool(inside.all()), bool(ok.all()))

    def _lookup(self, field: np.ndarray, xy: np.ndarray | Cells) -> np.ndarray:
        c = self.cells(xy)
        if c.all_inside:  # the same sums as the masked path below, without the masks
            return field[c.rc[:, 0], c.rc[:, 1]] + c.off
        out = np.full(len(c.rc), np.inf)
        out[c.inside] = field[c.rc[c.inside, 0], c.rc[c.inside, 1]] + c.off[c.inside]
        return out

    def to_slot(self, slot: int, xy: np.ndarray | Cells) -> np.ndarray:
        """(m,) geodesic metres from each point to the slot's centre on the floor (field estimate)."""
        if slot not in self._to_slot:
            self._to_slot[slot] = self.index.distance_field(self.slot_anchor(slot)[None])
        return self._lookup(self._to_slot[slot], xy)

    def slot_anchor(self, slot: int) -> np.ndarray:
        """(2,) the floor point the slot is measured from (``NavGrid.floor_anchor``)."""
        return self.index.nav.floor_anchor(self.slots["xyz"][slot, :2])[0][0]

    def slot_offset(self, slot: int) -> float:
        """Metres from the slot's centre to its floor anchor (inf when there is no floor).

        ``to_slot + slot_offset`` is ``nav.geodesic_to_target`` to the slot, to rounding.
        """
        if slot not in self._slot_offset:
            self._slot_offset[slot] = float(self.index.nav.floor_anchor(self.slots["xyz"][slot, :2])[1][0])
        return self._slot_offset[slot]

    def _receptacle_field(self, receptacle_id: str) -> np.ndarray:
        if receptacle_id not in self._to_receptacle:
            v = self.index.viewpoints_for(receptacle_id)[["x", "y"]].to_numpy(dtype=np.float64)
            self._to_receptacle[receptacle_id] = (self.index.distance_field(v) if len(v)
                                                  else np.full(self.index.nav.shape, np.inf))
        return self._to_receptacle[receptacle_id]

    def to_receptacle(self, receptacle_id: str, xy: np.ndarray | Cells) -> np.ndarray:
        """(m,) geodesic metres to the nearest inspection viewpoint of a receptacle (public)."""
        return self._lookup(self._receptacle_field(receptacle_id), xy)

    def farthest_receptacle(self, receptacle_ids: list[str], xy: np.ndarray) -> float:
        """max over ``receptacle_ids`` of ``to_receptacle(r, xy)`` for one point (-inf if none).

        One cell lookup per receptacle: the cell offset is common to all of them and
        rounding is monotone, so ``max(f_r) + offset == max(f_r + offset)`` exactly.
        """
        if not receptacle_ids:
            return -np.inf
        c = self.cells(xy)
        if not c.inside[0]:
            return np.inf
        r, col = int(c.rc[0, 0]), int(c.rc[0, 1])
        return float(max(self._receptacle_field(rid)[r, col] for rid in receptacle_ids) + c.off[0])

    def to_goal(self, slot: int, xy: np.ndarray | Cells) -> np.ndarray:
        """(m,) geodesic metres from each point to the nearest success viewpoint of the slot
        (field estimate: short by the viewpoint's offset from its cell centre)."""
        if slot not in self._to_goals:
            v = self.goals.of(self.slots["id"][slot])
            self._to_goals[slot] = (self.index.distance_field(v[:, :2]) if len(v)
                                    else np.full(self.index.nav.shape, np.inf))
        return self._lookup(self._to_goals[slot], xy)

    def to_viewpoints(self, viewpoints: np.ndarray, xy: np.ndarray | Cells) -> np.ndarray:
        """(m,) geodesic metres from each point to the nearest of ``viewpoints`` (n, >=2).

        Equal (to rounding) to ``nav.geodesic_many(point, viewpoints).min()``: both join
        the ends to their snapped cells by straight offsets; inf when unreachable.
        """
        return self._at_snapped(self._viewpoint_field(viewpoints), xy)

    def _viewpoint_field(self, viewpoints: np.ndarray) -> np.ndarray:
        vxy = np.ascontiguousarray(np.atleast_2d(viewpoints)[:, :2], dtype=np.float64)
        key = vxy.tobytes()
        if key not in self._to_viewpoints:
            self._to_viewpoints[key] = self._offset_field(vxy)
        return self._to_viewpoints[key]

    def _at_snapped(self, field: np.ndarray, xy: np.ndarray | Cells) -> np.ndarray:
        c = self.cells(xy)
        if c.all_snap:  # the same sums as the masked path below, without the masks
            return c.snap_off + field[c.snap_rc[:, 0], c.snap_rc[:, 1]]
        out = np.full(len(c.rc), np.inf)
        ok = c.snap_ok
        out[ok] = c.snap_off[ok] + field[c.snap_rc[ok, 0], c.snap_rc[ok, 1]]
        return out

    def _offset_field(self, vxy: np.ndarray) -> np.ndarray:
        """(ny, nx) min over viewpoints of (offset to its snapped cell + grid geodesic from that cell)."""
        c = self.cells(vxy)
        return self.index.nav.offset_distance_field(c.snap_rc[c.snap_ok], c.snap_off[c.snap_ok])

    def oracle(self, slot: int, xy: np.ndarray | Cells) -> np.ndarray:
        """(m,) oracle path metres: geodesic from each point to the slot's nearest success viewpoint."""
        if slot not in self._oracle:
            v = self.goals.of(self.slots["id"][slot])
            self._oracle[slot] = self._viewpoint_field(v) if len(v) else np.full(self.index.nav.shape, np.inf)
        return self._at_snapped(self._oracle[slot], xy)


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
    states = sorted(hw.state_id(r) for r in legal)
    return [*states, UNKNOWN]


class GoalViewpoints:
    """Success viewpoints per slot (visible fraction >= success threshold), looked up once."""

    def __init__(self, index: SceneIndex) -> None:
        v = index.visibility
        good = v[v.visible_fraction >= index.params.success_visible_fraction]
        vps = index.viewpoints.set_index("viewpoint_id")
        poses = vps[["x", "y", "z", "yaw", "pitch"]].to_numpy(dtype=np.float64)
        at = vps.index.get_indexer(good.viewpoint_id)
        if (at < 0).any():
            bad = good.viewpoint_id.to_numpy()[at < 0][0]
            msg = describe("visibility row names an unknown viewpoint", record=bad,
                           expected="a viewpoint_id of the scene index", found=bad)
            raise GenerationError(msg)
        rows = poses[at]
        # Group by slot keeping each slot's rows in table order (as a stable groupby does).
        slot_ids = good.slot_id.to_numpy(dtype=object)
        order = np.argsort(slot_ids, kind="stable")
        keys, starts = np.unique(slot_ids[order], return_index=True)
        bounds = [*starts.tolist(), len(order)]
        self.poses: dict[str, np.ndarray] = {
            str(k): rows[order[a:b]] for k, a, b in zip(keys, bounds[:-1], bounds[1:], strict=True)}

    def of(self, slot_id: str) -> np.ndarray:
        """(n, 5) x, y, z, yaw, pitch of the slot's success viewpoints (n may be 0)."""
        return self.poses.get(slot_id, np.zeros((0, 5)))


def path_budget_m(hw: HouseholdWorlds, q: Query, params: TaskParams) -> float:
    """Path budget from public inputs only: the farthest candidate's viewpoints from the start.

    A budget computed from the oracle path would tell (budget - slack) / factor = the
    distance to the true state; this one depends on the map, the start and the candidates.
    """
    start = np.asarray(q.start_pose[:2])
    far = hw.fields.farthest_receptacle(hw.candidate_receptacles(q.object_id), start)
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
    """A start pose on the floor, >= 3 m geodesic from the target and not revealing it in any world.

    The first of ``start_tries`` random poses (in draw order) that passes every rule; the
    cheap rules are checked first (field lookups, then the field-of-view test), so the
    ray-cast visibility test runs only for a pose that passes the distance rules.
    """
    placed = sorted({s for s in q.true_slots.values() if s != UNPLACED})
    if not placed:
        return None, "target_not_placed"
    slots, cam_h = fields.slots, index.params.camera_height_m
    xy = index.nav.random_points(params.start_tries, rng)
    yaws = rng.uniform(-np.pi, np.pi, params.start_tries)
    pts = fields.cells(xy)
    to_slot = {s: fields.to_slot(s, pts) for s in placed}
    far = np.all([to_slot[s] >= params.start_min_geodesic_m for s in placed], axis=0)
    cand = np.flatnonzero(far)
    if len(cand) == 0:
        return None, "no_valid_start"
    # The field lookup is exact up to one cell; the distance rules are decided exactly: the
    # start must be >= 3 m geodesic from the target and outside the success radius of every
    # goal viewpoint (or the episode would be solved at its start). The estimates below equal
    # the exact geodesics up to rounding; one too close to its threshold is recomputed exactly.
    # The target is measured to its floor anchor (NavGrid.floor_anchor), as the audit does.
    geo = {s: to_slot[s] + fields.slot_offset(s) for s in placed}
    snappable = {s: np.isfinite(fields.slot_offset(s)) for s in placed}
    orc = {s: fields.oracle(s, pts) for s in placed}
    for k in cand:
        exact = all(_decided(geo[s][k], params.start_min_geodesic_m,
                             (lambda s=s, k=k: index.nav.geodesic_to_target(xy[k], slots["xyz"][s, :2]))
                             if snappable[s] else None)
                    >= params.start_min_geodesic_m
                    and _decided(orc[s][k], params.success_radius_m,
                                 lambda s=s, k=k: oracle_path_m(fields, xy[k], s)) > params.success_radius_m
                    for s in placed)
        if not exact:
            continue
        z = float(index.nav.floor_height(xy[k:k + 1])[0]) + cam_h
        pose = np.array([xy[k, 0], xy[k, 1], z, yaws[k], 0.0])
        hidden = all(not _may_see(index, slots, pose, s)
                     or _visible_fraction(index, slots, pose, s) <= params.start_max_visible_fraction
                     for s in placed)
        if hidden:
            return (float(xy[k, 0]), float(xy[k, 1]), float(z - cam_h), float(yaws[k])), ""
    return None, "no_valid_start"


def _decided(estimate: float, threshold: float, exact) -> float:
    """A geodesic to compare with ``threshold``: ``estimate`` (equal to it up to rounding)
    when that decides the comparison or ``exact`` is None (the estimate is exact), else
    ``exact()`` (not finite, or within :data:`DECIDE_MARGIN_M` of the threshold)."""
    if exact is None or (np.isfinite(estimate) and abs(estimate - threshold) > DECIDE_MARGIN_M):
        return float(estimate)
    return float(exact())


def _visible_fraction(index: SceneIndex, slots: dict[str, np.ndarray], pose: np.ndarray, slot: int) -> float:
    """Ground-truth visible fraction of the slot's box from ``pose`` (box from the slot table)."""
    x, y, z = slots["xyz"][slot]
    return index.object_visible_fraction(pose, box=(x, y, z, slots["yaw"][slot], slots["ext"][slot]))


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
