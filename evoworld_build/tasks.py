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
from .metrics import first_invalidating
from .observation import receptacle_state_id
from .queries import (
    DAY,
    VARIANTS,
    HouseholdWorlds,
    Query,
    TaskParams,
    oracle_path_m,
    path_budget_m,
)
from .replay import SceneIndex

NAVIGATION = ("N1", "N2", "N3", "N4")
EQA_TYPES = ("existence", "location", "temporal_order", "count", "comparison", "compositional")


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
        self.by_state = {receptacle_state_id(hw.root_seed, hw.scene_id, r): (r, reg)
                         for r, reg in zip(rec.receptacle_id, rec.region_id, strict=True)}

    def room(self, state_id: str) -> str:
        return room_of(self.by_state.get(state_id, (None, None))[1])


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

    def distance(vps: np.ndarray) -> float:
        return float(index.nav.geodesic_many(start, vps[:, :2]).min())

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
        "count": f"How many times was the {cat} seen in the last 24 hours?",
        "comparison": f"Which was seen more often in the last 24 hours, the {cat} or the {other_cat}?",
        "compositional": f"Were the {cat} and the {other_cat} last seen in the same room?",
    }[kind]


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
    event_times = {v: _event_times(hw.worlds[v]) for v in VARIANTS}
    pub_rows, priv_rows, history_ids = [], [], set()
    counts: Counter = Counter()
    rejected: Counter = Counter()
    for q, proto in zip(queries, protos, strict=True):
        split = q.split
        qrng = seeding.rng(hw.root_seed, "tasks", hw.scene_id, hw.household_id, "query", q.index)
        families = ["P", proto]
        if proto in (*NAVIGATION, "N5") and qrng.random() < params.vln_share:
            families.append("VLN")
        other = _other_object(hw, q, qrng)
        eqa_kind = EQA_TYPES[int(qrng.integers(0, len(EQA_TYPES)))]
        eqa_room = _eqa_room(info, q, qrng)
        start = np.array(q.start_pose[:2])
        oracle = {v: oracle_path_m(hw.fields, start, q.true_slots[v]) for v in VARIANTS}
        n_insp = min(len(q.candidates) - 1, params.max_inspections)
        query_id = seeding.opaque_id(secret, hw.scene_id, hw.household_id, "query", q.index, prefix="q_")
        # Rounded once, so the schedule and oracle use exactly the published budgets.
        path_budget = round(path_budget_m(hw, q, params), 3)
        time_budget = round(path_budget / params.agent_speed_m_s + n_insp * params.inspection_time_s, 3)
        if proto == "N4":
            # The world clock runs in N4. The common post-query window is [t_q, t_q + time
            # budget] (paper B.5); the hidden transitions inside it are the schedule, and the
            # dynamic subset is the episodes with a change of target state in it.
            sched = {v: n4_rows(hw.worlds[v], q.object_id, q.query_time, time_budget) for v in VARIANTS}
            dynamic = {v: dynamic_oracle(hw, index, q, v, start, sched[v], path_budget, time_budget, params)
                       for v in VARIANTS}
            if not all(np.isfinite(d) for d in dynamic.values()):
                rejected["n4_no_feasible_oracle"] += 1
                continue
        for family in families:
            paths = dynamic if family == "N4" else oracle
            group = seeding.opaque_id(secret, hw.scene_id, hw.household_id, "group", q.index, family,
                                      prefix="pg_")
            for v in VARIANTS:
                hist = hists[v]
                ev_ids = hist.evidence[hist.history(q.object_id, q.query_time, k)].tolist()
                history_ids.update(ev_ids)
                slot = q.true_slots[v]
                true_state = receptacle_state_id(hw.root_seed, hw.scene_id, hw.slots["rec"][slot])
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
                    "budget_path_m": path_budget, "budget_inspections": n_insp,
                    "budget_time_s": time_budget, "success_radius_m": success_radius_m,
                    "language_goal": _vln_goal(q, hw.object_row(q.object_id)["home_region"]) if family == "VLN" else None,
                    "question": eqa_question(eqa_kind, q, other, eqa_room) if family == "EQA" else None,
                    "answer_type": eqa_kind if family == "EQA" else None,
                })
                priv_rows.append({
                    "episode_id": eid,
                    "world_id": hw.world_ids[v],
                    "world_variant": v, "current_state": true_state,
                    "target_pose": _target_pose(hw.slots, slot),
                    "valid_viewpoints": goals.of(slot_ids[slot]).reshape(-1).tolist(),
                    "transition_class": transition_class(hist, q.object_id, q.query_time, true_state, info,
                                                         event_times[v].get(q.object_id, _NO_EVENTS)),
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


_NO_EVENTS = np.zeros(0)


def _event_times(events: pa.Table) -> dict[str, np.ndarray]:
    """Object id -> sorted event times of one world."""
    if events.num_rows == 0:
        return {}
    obj = np.asarray(events["object_id"].to_pylist(), dtype=object)
    t = events["t"].to_numpy(zero_copy_only=False).astype(np.float64)
    return {o: np.sort(t[obj == o]) for o in np.unique(obj)}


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
    keep = pc.is_in(table["evidence_id"], value_set=pa.array(sorted(evidence_ids), pa.string()))
    return table.filter(keep)

