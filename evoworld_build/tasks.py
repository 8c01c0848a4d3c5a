"""Episodes cut from admitted query groups: P, N1-N5, VLN and EQA, public and private rows.

Each query group yields one episode per paired world. The public part of the three is
identical except the history (each world is observed as it evolves), so nothing public
tells the variants apart; the private part holds the answer: the true state, target pose,
valid goal viewpoints, the hidden transition class, the oracle path, the N4 schedule.

Protocols (paper table "Prediction and navigation protocols"): P is cut from every group;
navigation groups get one of N1-N4 (N5 in held-out homes) by the paper's mix; a share of
them also gets a VLN episode; EQA groups get a question answered from the public history
at the query time (no question needs future evidence).
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from . import memory, schemas, seeding, splits
from . import params as manifest_params
from .metrics import first_invalidating
from .observation import ACTIVITY
from .queries import (
    DAY,
    UNKNOWN,
    VARIANTS,
    HouseholdWorlds,
    Query,
    TaskParams,
    path_budget_m,
)
from .replay import SceneIndex

NAVIGATION = ("N1", "N2", "N3", "N4")
#: The paper's EQA kinds (their weights: ``eqa_kind_mix`` of manifests/tasks/tasks.json).
EQA_TYPES = ("existence", "location", "temporal_order", "activity_association", "count", "comparison",
             "compositional")


@dataclass
class EpisodeSet:
    public: pa.Table
    private: pa.Table
    counts: Counter
    history_rows: pa.Table  # public observation rows referenced by the episodes
    rejected: Counter  # query groups dropped while cutting episodes, by reason


def room_of(region_id: str | None) -> str:
    """Room vocabulary term of a region id ('bedroom_2' -> 'bedroom')."""
    return "unknown" if not region_id else re.sub(r"_\d+$", "", region_id)


class _StateInfo:
    """Public state id -> receptacle, region and room, for one household."""

    def __init__(self, hw: HouseholdWorlds, index: SceneIndex) -> None:
        rec = index.receptacles
        self.by_state = {hw.state_id(r): (r, reg) for r, reg in zip(rec.receptacle_id, rec.region_id, strict=True)}
        self._rooms: dict[str, str] = {}

    def room(self, state_id: str) -> str:
        got = self._rooms.get(state_id)
        if got is None:
            got = self._rooms[state_id] = room_of(self.by_state.get(state_id, (None, None))[1])
        return got


def assign_protocols(queries: list[Query], heldout: bool, params: TaskParams,
                     rng: np.random.Generator) -> list[str]:
    """One protocol per group, drawn by the paper's mix (N5 only in held-out homes)."""
    mix = dict(params.protocol_mix)
    n5 = mix.pop("N5")
    names = list(mix)
    weights = np.array([mix[n] for n in names])
    protos = rng.choice(names, size=len(queries), p=weights / weights.sum()).tolist()
    # N5's share is realised by held-out homes, where every navigation group is N5.
    del n5
    return [("N5" if heldout and p in NAVIGATION else p) for p in protos]


def _target_pose(slots: dict[str, np.ndarray], slot: int) -> list[float]:
    """Position (m) and yaw-only rotation quaternion w, x, y, z of the target's slot."""
    half = float(slots["yaw"][slot]) / 2.0
    return [*(float(c) for c in slots["xyz"][slot]), math.cos(half), 0.0, 0.0, math.sin(half)]




def transition_class(hist: memory.HistoryIndex, object_id: str, t: float, true_state: str,
                     info: _StateInfo, event_times: np.ndarray) -> str:
    """How the target's state changed since its last positive observation (hidden label).

    ``event_times`` are the target's world-event times (sorted).
    """
    seen = hist.seen_rows(object_id, t)
    if len(seen) == 0:
        return "unchanged"
    last_state, last_t = hist.state[seen[-1]], hist.t[seen[-1]]
    moved = np.searchsorted(event_times, t, side="right") > np.searchsorted(event_times, last_t, side="right")
    if last_state == true_state:
        return "returned" if moved else "unchanged"
    return "within_region" if info.room(last_state) == info.room(true_state) else "cross_region"


def n4_rows(events: pa.Table, object_id: str, t: float, window: float) -> list[dict]:
    """The target's hidden transitions in (t, t + window]: seconds after the query, state, slot."""
    sel = events.filter(pc.and_(pc.and_(pc.equal(events["object_id"], object_id),
                                        pc.greater(events["t"], t)),
                                pc.less_equal(events["t"], t + window)))
    return [{"time_s": round(r["t"] - t, 3), "to_state": r["to_state"], "slot_id": r["slot_id"]}
            for r in sel.select(["t", "to_state", "slot_id"]).to_pylist()]


class EventIndex:
    """One world's events grouped by object (table order kept), for many window lookups.

    ``window`` returns exactly :func:`n4_rows` (tested) without a scan of the whole table;
    ``times`` is the object's sorted event times (:func:`_event_times`).
    """

    def __init__(self, events: pa.Table) -> None:
        self._t = events["t"].to_pylist()
        self._to = events["to_state"].to_pylist()
        self._slot = events["slot_id"].to_pylist()
        t = np.asarray(self._t, dtype=np.float64)
        self.rows: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.times: dict[str, np.ndarray] = {}
        if not self._t:
            return
        names, code = np.unique(np.asarray(events["object_id"].to_pylist(), dtype=object), return_inverse=True)
        order = np.argsort(code, kind="stable")  # per object, rows in table order
        bounds = np.searchsorted(code[order], np.arange(len(names) + 1))
        for i, name in enumerate(names.tolist()):
            idx = order[bounds[i]:bounds[i + 1]]
            self.rows[name] = (idx, t[idx])
            self.times[name] = np.sort(t[idx])

    def window(self, object_id: str, t: float, window: float) -> list[dict]:
        """The object's transitions in (t, t + window]: seconds after t, state, slot (:func:`n4_rows`)."""
        idx, tt = self.rows.get(object_id, (_NO_ROWS, _NO_EVENTS))
        sel = idx[(tt > t) & (tt <= t + window)].tolist()
        return [{"time_s": round(self._t[i] - t, 3), "to_state": self._to[i], "slot_id": self._slot[i]}
                for i in sel]


def dynamic_oracle(hw: HouseholdWorlds, index: SceneIndex, q: Query, v: str, start: np.ndarray,
                   schedule: list[dict], path_budget: float, time_budget: float,
                   params: TaskParams) -> float:
    """N4's time-feasible oracle path, by the evaluator's own definition (one implementation)."""
    from .metrics import ScheduledState, dynamic_oracle_path

    slot_id = hw.slots["id"][q.true_slots[v]]
    intervals = [ScheduledState(0.0, None, hw.goals.of(slot_id))]
    intervals += [ScheduledState(float(r["time_s"]), r["to_state"],
                                 hw.goals.of(r["slot_id"]) if r["slot_id"] else np.zeros((0, 5)))
                  for r in schedule]

    def distance(vps: np.ndarray) -> float:  # the exact geodesic to the nearest viewpoint
        return float(hw.fields.to_viewpoints(vps, start)[0])

    return dynamic_oracle_path(intervals, distance, speed_m_s=params.agent_speed_m_s,
                               inspection_s=params.inspection_time_s, budget_path_m=path_budget,
                               budget_time_s=time_budget)


# -- EQA ---------------------------------------------------------------------------------


def eqa_question(kind: str, q: Query, other: tuple[str, str], room: str) -> str:
    cat, other_cat = q.category.replace("_", " "), other[1].replace("_", " ")
    room_text = room.replace("_", " ")
    return {
        "existence": f"Has the robot seen the {cat} in the {room_text} in the last 24 hours?",
        "location": f"In which room was the {cat} last seen?",
        "temporal_order": f"Was the {cat} last seen before the {other_cat} was last seen?",
        "activity_association": (f"What was a resident observed doing in the {room_text} the last time the "
                                 f"{cat} was seen there?"),
        "count": f"How many times was the {cat} seen in the last 24 hours?",
        "comparison": f"Which was seen more often in the last 24 hours, the {cat} or the {other_cat}?",
        "compositional": f"Were the {cat} and the {other_cat} last seen in the same room?",
    }[kind]


class ActivityIndex:
    """A world's public activity evidence rows (outcome ``activity``) by room, sorted by time.

    Built from the public observation log (the same rows the history shards hold), never
    from the residents' private stays.
    """

    def __init__(self, observations: pa.Table) -> None:
        acts = observations.filter(pc.equal(observations["outcome"], ACTIVITY)) \
            if "activity" in observations.column_names else observations.slice(0, 0)
        acts = acts.sort_by([("t", "ascending"), ("evidence_id", "ascending")])
        rooms = np.asarray([room_of(r) for r in acts["region_id"].to_pylist()], dtype=object) \
            if acts.num_rows else np.zeros(0, dtype=object)
        t = acts["t"].to_numpy(zero_copy_only=False).astype(np.float64) if acts.num_rows else np.zeros(0)
        label = np.asarray(acts["activity"].to_pylist(), dtype=object) if acts.num_rows else np.zeros(0, object)
        ev = np.asarray(acts["evidence_id"].to_pylist(), dtype=object) if acts.num_rows else np.zeros(0, object)
        self.by_room = {}
        for room in sorted(set(rooms.tolist())):
            m = rooms == room
            self.by_room[room] = (t[m], label[m], ev[m])

    def rows(self, room: str, since: float, until: float) -> tuple[np.ndarray, np.ndarray]:
        """Labels and evidence ids of the room's activity rows with ``since <= t <= until``."""
        t, label, ev = self.by_room.get(room, (np.zeros(0), np.zeros(0, object), np.zeros(0, object)))
        a, b = int(np.searchsorted(t, since, side="left")), int(np.searchsorted(t, until, side="right"))
        return label[a:b], ev[a:b]

    def last(self, room: str, t: float, k: int) -> np.ndarray:
        """Evidence ids of the room's last ``k`` activity rows at or before ``t`` (its region history)."""
        times, _, ev = self.by_room.get(room, (np.zeros(0), np.zeros(0, object), np.zeros(0, object)))
        b = int(np.searchsorted(times, t, side="right"))
        return ev[max(0, b - k):b]


def _activities(hist: memory.HistoryIndex) -> ActivityIndex:
    """The activity index of a world's public log (built once per HistoryIndex)."""
    cache = hist.__dict__.get("_activity_index")
    if cache is None:
        cache = hist.__dict__["_activity_index"] = ActivityIndex(hist.table)
    return cache


def _activity_window_s() -> float:
    """``eqa_activity_window_s`` of manifests/tasks/tasks.json (s)."""
    return float(manifest_params.value("tasks/tasks", "eqa_activity_window_s"))


def activity_association(hist: memory.HistoryIndex, q: Query, room: str, info: _StateInfo,
                         window_s: float) -> tuple[str | None, list[str]]:
    """What a resident was reported doing in ``room`` when the target was last seen there.

    From public evidence at or before the query time only: the target's last positive row
    at a state of ``room`` (time t*), and the room's activity rows with
    ``t* - window <= t <= min(t* + window, query time)``. Returns ``(label, evidence ids)``;
    the label is None (the question is not asked) when there is no such sighting, no
    activity row, or the rows disagree.
    """
    seen = hist.seen_rows(q.object_id, q.query_time)
    in_room = [r for r in seen.tolist() if info.room(hist.state[r]) == room]
    if not in_room:
        return None, []
    last = in_room[-1]
    t_star = float(hist.t[last])
    labels, ev = _activities(hist).rows(room, t_star - window_s, min(t_star + window_s, q.query_time))
    distinct = set(labels.tolist())
    if len(distinct) != 1:
        return None, []
    return distinct.pop(), [str(hist.evidence[last]), *ev.tolist()]


def eqa_answer(kind: str, hist: memory.HistoryIndex, q: Query, other: tuple[str, str], room: str,
               info: _StateInfo) -> str:
    """The answer from the public history at the query time (normalized ontology)."""
    day_ago = q.query_time - DAY
    mine = hist.seen_rows(q.object_id, q.query_time)
    theirs = hist.seen_rows(other[0], q.query_time)
    if kind == "existence":
        recent = hist.state[hist.seen_rows(q.object_id, q.query_time, day_ago)]
        return "yes" if any(info.room(s) == room for s in recent) else "no"
    if kind == "location":
        return info.room(hist.state[mine[-1]]) if len(mine) else "unknown"
    if kind == "temporal_order":
        if not len(mine) or not len(theirs):
            return "unknown"
        return "yes" if hist.t[mine[-1]] < hist.t[theirs[-1]] else "no"
    if kind == "activity_association":
        label, _ = activity_association(hist, q, room, info, _activity_window_s())
        return label if label is not None else "unknown"  # eqa_pick only asks determined questions
    if kind == "count":
        return str(len(hist.seen_rows(q.object_id, q.query_time, day_ago)))
    if kind == "compositional":
        if not len(mine) or not len(theirs):
            return "unknown"
        same = info.room(hist.state[mine[-1]]) == info.room(hist.state[theirs[-1]])
        return "yes" if same else "no"
    a = len(hist.seen_rows(q.object_id, q.query_time, day_ago))
    b = len(hist.seen_rows(other[0], q.query_time, day_ago))
    return q.category if a > b else other[1] if b > a else "same"


def eqa_evidence(kind: str, hist: memory.HistoryIndex, q: Query, other: tuple[str, str], room: str,
                 info: _StateInfo, k: int) -> list[str]:
    """Evidence ids an EQA answer rests on beyond the target's last ``k`` events.

    Only activity association needs any: its answer rests on the target's sighting in the
    room (possibly older than the last ``k`` events) and on activity rows, which belong to
    the room's *region history*: the sighting, the room's activity rows around it and the
    room's last ``k`` activity rows at the query time (all at or before the query time).
    They are added to the episode's ``history_evidence_ids`` so the public history shard
    holds every row the answer is computed from. The other kinds are answered from the
    target's and the named object's public rows as they are.
    """
    if kind != "activity_association":
        return []
    return eqa_region_history(hist, q.object_id, q.query_time, room, info, k)


def eqa_region_history(hist: memory.HistoryIndex, object_id: str, query_time: float, room: str, info: _StateInfo,
                       k: int) -> list[str]:
    """The extra history of an activity association episode (see :func:`eqa_evidence`).

    A public function of the world's public log, so an audit can recompute it: ``info``
    needs only ``room(state_id) -> room``; the room is the region (``room_of(region_id)``)
    of the episode's activity rows. The episode's ``history_evidence_ids`` are the target's
    last ``k`` events followed by these ids (duplicates dropped, order kept).
    """
    q = Query(-1, object_id, "", query_time, "")
    _, ev = activity_association(hist, q, room, info, _activity_window_s())
    return ev + _activities(hist).last(room, query_time, k).tolist()


def eqa_pick(hw: HouseholdWorlds, info: _StateInfo, q: Query, rng: np.random.Generator, params: TaskParams,
             *, needed: bool = True) -> tuple[str, tuple[str, str], str]:
    """The EQA question of a group: ``(kind, other object, room)``, the same in the paired worlds.

    The kind is drawn by ``params.eqa_kind_mix``. An activity association question asks
    about a room where the public evidence determines the answer in every paired world (one
    drawn among those rooms); where no room does, another kind is drawn by the remaining
    weights. ``needed=False`` (a non-EQA group) skips that evidence check.
    """
    other = _other_object(hw, q, rng)
    names = [n for n in EQA_TYPES if params.eqa_kind_mix.get(n, 0) > 0]
    kind = _weighted(names, params.eqa_kind_mix, rng)
    room = _eqa_room(info, q, rng)
    if kind == "activity_association" and needed:
        rooms = sorted({info.room(s) for s in q.candidates if s != "unknown"})
        window = _activity_window_s()  # the one eqa_answer uses (tasks.json eqa_activity_window_s)
        ok = [r for r in rooms if all(activity_association(hw.histories[v], q, r, info, window)[0] is not None
                                      for v in VARIANTS)]
        if ok:
            room = ok[int(rng.integers(0, len(ok)))]
        else:
            kind = _weighted([n for n in names if n != kind], params.eqa_kind_mix, rng)
    return kind, other, room


def _weighted(names: list[str], mix: dict[str, float], rng: np.random.Generator) -> str:
    w = np.array([float(mix[n]) for n in names])
    return names[int(np.searchsorted(np.cumsum(w) / w.sum(), rng.random(), side="right").clip(0, len(names) - 1))]


# -- assembly ------------------------------------------------------------------------------


def build_episodes(hw: HouseholdWorlds, index: SceneIndex, queries: list[Query], params: TaskParams,
                   *, k: int, success_radius_m: float, schema_version: str) -> EpisodeSet:
    """Public and private episode rows for every admitted group and world."""
    rng = seeding.rng(hw.root_seed, "tasks", hw.scene_id, hw.household_id, "protocols")
    protos = assign_protocols(queries, hw.heldout, params, rng)
    secret = seeding.id_secret(hw.root_seed)
    info = _StateInfo(hw, index)
    slot_ids = index.slots.slot_id.to_numpy()
    hists, goals = hw.histories, hw.goals
    events = {v: EventIndex(hw.worlds[v]) for v in VARIANTS}
    event_times = {v: events[v].times for v in VARIANTS}
    pub_rows, priv_rows, history_ids = [], [], set()
    counts: Counter = Counter()
    rejected: Counter = Counter()
    for q, proto in zip(queries, protos, strict=True):
        split = q.split
        qrng = seeding.rng(hw.root_seed, "tasks", hw.scene_id, hw.household_id, "query", q.index)
        families = ["P", proto]
        if proto in (*NAVIGATION, "N5") and qrng.random() < params.vln_share:
            families.append("VLN")
        eqa_kind, other, eqa_room = eqa_pick(hw, info, q, qrng, params, needed=proto == "EQA")
        start = np.array(q.start_pose[:2])
        start_cells = hw.fields.cells(start)  # one cell lookup for the three worlds' oracles
        oracle = {v: float(hw.fields.oracle(q.true_slots[v], start_cells)[0]) for v in VARIANTS}
        n_insp = min(len(q.candidates) - 1, params.max_inspections)
        query_id = seeding.opaque_id(secret, hw.scene_id, hw.household_id, "query", q.index, prefix="q_")
        # Rounded once, so the schedule and oracle use exactly the published budgets.
        path_budget = round(path_budget_m(hw, q, params), 3)
        time_budget = round(path_budget / params.agent_speed_m_s + n_insp * params.inspection_time_s, 3)
        if proto == "N4":
            # The world clock runs in N4. The common post-query window is [t_q, t_q + time
            # budget] (paper B.5); the hidden transitions inside it are the schedule, and the
            # dynamic subset is the episodes with a change of target state in it.
            sched = {v: events[v].window(q.object_id, q.query_time, time_budget) for v in VARIANTS}
            dynamic = {v: dynamic_oracle(hw, index, q, v, start, sched[v], path_budget, time_budget, params)
                       for v in VARIANTS}
            if not all(np.isfinite(d) for d in dynamic.values()):
                rejected["n4_no_feasible_oracle"] += 1
                continue
        # What the families of the group share per world: its history, state and answers.
        base_ids = {v: hists[v].evidence[hists[v].history(q.object_id, q.query_time, k)].tolist() for v in VARIANTS}
        truth = {v: hw.state_id(hw.slots["rec"][q.true_slots[v]]) for v in VARIANTS}
        tclass = {v: transition_class(hists[v], q.object_id, q.query_time, truth[v], info,
                                      event_times[v].get(q.object_id, _NO_EVENTS)) for v in VARIANTS}
        viewpoints = {v: goals.of(slot_ids[q.true_slots[v]]).reshape(-1).tolist() for v in VARIANTS}
        target_poses = {v: _target_pose(hw.slots, q.true_slots[v]) for v in VARIANTS}
        for family in families:
            paths = dynamic if family == "N4" else oracle
            group = seeding.opaque_id(secret, hw.scene_id, hw.household_id, "group", q.index, family,
                                      prefix="pg_")
            for v in VARIANTS:
                hist = hists[v]
                ev_ids = base_ids[v]
                if family == "EQA":  # the rows the answer rests on (tasks.eqa_evidence)
                    ev_ids = list(dict.fromkeys(ev_ids + eqa_evidence(eqa_kind, hist, q, other, eqa_room, info, k)))
                history_ids.update(ev_ids)
                true_state = truth[v]
                eid = seeding.opaque_id(secret, hw.scene_id, hw.household_id, "episode", q.index,
                                        family, v, prefix="ep_")
                pub_rows.append({
                    "schema_version": schema_version, "episode_id": eid, "query_id": query_id,
                    "pair_group_id": group, "split": split, "task_type": family,
                    "scene_id": hw.scene_id, "household_id": hw.household_id,
                    "object_id": q.object_id, "target_category": q.category,
                    "target_description": f"the {q.category.replace('_', ' ')}",
                    "query_time": q.query_time, "start_pose": list(q.start_pose),
                    "candidate_states": q.candidates, "history_evidence_ids": ev_ids,
                    "budget_path_m": path_budget,
                    "budget_inspections": params.n1_inspections if family == "N1" else n_insp,
                    "budget_time_s": time_budget, "success_radius_m": success_radius_m,
                    "language_goal": _vln_goal(q, hw.object_row(q.object_id)["home_region"]) if family == "VLN" else None,
                    "question": eqa_question(eqa_kind, q, other, eqa_room) if family == "EQA" else None,
                    "answer_type": eqa_kind if family == "EQA" else None,
                    "label_state": training_label(split, true_state, q.candidates),
                })
                priv_rows.append({
                    "episode_id": eid,
                    "world_id": hw.world_ids[v],
                    "world_variant": v, "current_state": true_state,
                    "target_pose": target_poses[v],
                    "valid_viewpoints": viewpoints[v],
                    "transition_class": tclass[v],
                    "oracle_path_m": round(paths[v], 3) if np.isfinite(paths[v]) else None,
                    "mobility": hw.object_row(q.object_id)["mobility"],
                    "query_activity": None,
                    "n4_schedule": json.dumps(sched[v], sort_keys=True) if family == "N4" else None,
                    "dynamic_member": first_invalidating(sched[v], true_state) is not None
                    if family == "N4" else None,
                    "eqa_answer": eqa_answer(eqa_kind, hist, q, other, eqa_room, info) if family == "EQA" else None,
                })
                counts[(family, split)] += 1
    public = schemas.table_from_rows("episode_public", pub_rows)
    private = schemas.table_from_rows("episode_private", priv_rows)
    return EpisodeSet(public, private, counts, _history_table(hw, history_ids), rejected)


def training_label(split: str, true_state: str | None, candidates: list[str]) -> str | None:
    """The public training label of an episode: train only, as the evaluator scores it.

    Val stays unlabelled: its last days fall inside the test episodes' history windows,
    so a val label would tell a test-time agent a true state its robot never observed.
    """
    if split != "train" or true_state is None:
        return None
    return true_state if true_state in candidates else UNKNOWN


_NO_EVENTS = np.zeros(0)
_NO_ROWS = np.zeros(0, dtype=np.int64)


def _event_times(events: pa.Table) -> dict[str, np.ndarray]:
    """Object id -> sorted event times of one world."""
    return EventIndex(events).times


def assign_splits(hw: HouseholdWorlds, queries: list[Query]) -> tuple[list[Query], Counter]:
    """Give each group its split; keep linked groups together; never let a day straddle splits.

    Held-out homes are test. Elsewhere a group's split is its day's, and groups are linked
    when they are near-duplicates (same target within the same hour) or probe the same
    hidden transition (same target, same last move within the day before the query, in any
    world). A linked unit goes to the split of its earliest member; members whose own day
    belongs to another split are rejected rather than moved, so splits share no day.
    """
    rejected: Counter = Counter()
    if hw.heldout:
        for q in queries:
            q.split = "test"
        return queries, rejected
    days = np.array([int(q.query_time // DAY) for q in queries], dtype=np.int64)
    times = {v: _event_times(hw.worlds[v]) for v in VARIANTS}
    keys = []
    for q in queries:
        k = [("near", q.object_id, int(q.query_time // 3600))]
        for v in VARIANTS:
            t = times[v].get(q.object_id, _NO_EVENTS)
            n = int(np.searchsorted(t, q.query_time, side="right"))
            if n and q.query_time - t[n - 1] <= DAY:
                k.append(("transition", v, q.object_id, n))
        keys.append(k)
    unit_split = splits.assign_groups(days, keys)
    own_split = splits.split_of_day(days)
    kept = []
    for q, unit, own in zip(queries, unit_split, own_split, strict=True):
        if unit != own:
            rejected["group_straddles_split"] += 1
            continue
        q.split = str(own)
        kept.append(q)
    return kept, rejected


def _other_object(hw: HouseholdWorlds, q: Query, rng: np.random.Generator) -> tuple[str, str]:
    ids = [i for i in hw.objects.object_ids if i != q.object_id]
    pick = ids[int(rng.integers(0, len(ids)))]
    return pick, dict(zip(hw.objects.object_ids, hw.objects.categories, strict=True))[pick]


def _eqa_room(info: _StateInfo, q: Query, rng: np.random.Generator) -> str:
    rooms = sorted({info.room(s) for s in q.candidates if s != "unknown"})
    return rooms[int(rng.integers(0, len(rooms)))] if rooms else "unknown"


def _vln_goal(q: Query, home_region: str) -> str:
    """A templated language goal whose referent is grounded in the start of every history.

    The home placement is the same in the paired worlds and is what the first patrol saw,
    so the goal text is identical across them while still coming from the history.
    """
    home = room_of(home_region).replace("_", " ")
    return (f"Find the {q.category.replace('_', ' ')} that was in the {home} when the robot first "
            f"looked around; it may have been moved since. Verify it visually before you stop.")


def _history_table(hw: HouseholdWorlds, evidence_ids: set[str]) -> pa.Table:
    public_cols = schemas.columns_with("observation", "public")
    parts = [o.select(public_cols) for o in hw.observations.values()]
    table = pa.concat_tables(parts) if parts else schemas.empty_table("observation").select(public_cols)
    keep = pc.is_in(table["evidence_id"], value_set=pa.array(list(evidence_ids), pa.string()))  # order-free
    return table.filter(keep)

