"""Validity audits: is every retained episode a well-posed, solvable search problem?

Each check takes :class:`audits.inputs.AuditInputs` and returns ``audit_result`` rows, one
per episode (plus release-level rows where a check is about a world or a file). The checks
re-derive what they compare from the private build products (scene index, world events,
private patrol logs), never from the episode row being checked:

- ``entity_identity``: public and private rows pair one to one; the target is an object of
  the household with the stated category; the private world id is the world's.
- ``event_ordering``: each world's events are in chronological order, numbered 0..n-1, on the
  right day, and every ``from_state`` is the state the previous event left the object in.
- ``placement_legal`` / ``placement_collision_free``: the target's slot at the query time is
  a kept slot of the SceneIndex on one of its legal receptacles, the private target pose is
  that slot's, and no other object occupies the same or a conflicting slot (at the query
  time and after every world event).
- ``viewpoints_reachable``: the valid viewpoints lie on the navigable floor and are reachable
  from the start; the oracle path is the geodesic to the nearest of them.
- ``observations_agree_with_world``: each positive history row says where the world had the
  object at that time, unless it is a detector false alarm (its private
  ``true_visible_fraction`` is 0); public history rows equal the world's private log.
- ``query_time_cutoff``: every history row is at or before the query (rule v) and the
  history is the last K rows of the target's log at the query time.
- ``target_episode_correspondence``: the private current state is the replayed state at the
  query time and is among the public candidate states; history rows are about the target.
- ``positive_observation``: at least one positive sighting in the public history (rule i).
- ``start_valid``: the start is on the floor, >= 3 m geodesic from the target (rule iv).
- ``budget_permits_search``: oracle path <= path budget, time and inspections suffice.
- ``goal_completeness``: the valid viewpoints are every success viewpoint of the true slot.
- ``not_solved_at_start``: the start is outside the success radius of every valid viewpoint.
- ``candidates_well_formed``: unique candidate ids ending with ``unknown`` (the not-found track).
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

import numpy as np
import pandas as pd

from evoworld_build import params as manifest_params
from evoworld_build.observation import UNPLACED, receptacle_state_id

from .inputs import VARIANTS, AuditInputs
from .results import Check, broadcast, episode_rows, row

FAMILY = "validity"
#: Numerical tolerance (m) when comparing a stored geodesic or pose with a recomputed one:
#: oracle paths are rounded to 1 mm when written (tasks.py rounds to 3 decimals).
PATH_TOL_M = 0.01
POSE_TOL = 1e-6


# ---------------------------------------------------------------------------------------
# Shared derived data (computed once per inputs object)
# ---------------------------------------------------------------------------------------


def _frame(inp: AuditInputs) -> pd.DataFrame:
    return inp.joined


def true_slots(inp: AuditInputs) -> np.ndarray:
    """(n_episodes,) slot row of each episode's target at its query time, replayed (-1 carried,
    -2 when the scene or variant is unknown)."""
    cache = inp.__dict__.setdefault("_true_slots", None)
    if cache is not None:
        return cache
    j = _frame(inp)
    out = np.full(len(j), -2, dtype=np.int64)
    for (scene, variant), grp in j.groupby(["scene_id", "world_variant"], sort=True):
        sd = inp.scenes.get(scene)
        if sd is None or variant not in VARIANTS:
            continue
        tl = sd.timelines[variant]
        obj_of = tl.objects.index_of()
        for i in grp.sort_values("query_time").index:
            o = obj_of.get(j.at[i, "object_id"])
            if o is not None:
                out[i] = int(tl.state_at(float(j.at[i, "query_time"]))[o])
    inp.__dict__["_true_slots"] = out
    return out


def _state_of_slot(inp: AuditInputs, scene: str, slot: int) -> str | None:
    if slot < 0:
        return None
    cache = inp.__dict__.setdefault("_state_ids", {})
    if (scene, slot) not in cache:
        sd = inp.scenes[scene]
        cache[(scene, slot)] = receptacle_state_id(inp.root_seed, scene, sd.index.slots.receptacle_id.iloc[slot])
    return cache[(scene, slot)]


def _needs_private(inp: AuditInputs, check: str) -> list[dict[str, Any]] | None:
    if inp.private.num_rows == 0 or not inp.scenes:
        return [row(FAMILY, check, False, detail="private bundle missing: cannot check (pass --private)")]
    return None


# ---------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------


def entity_identity(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "entity_identity")) is not None:
        return r
    j = _frame(inp)
    priv_ids = inp.private["episode_id"].to_pylist()
    extra_private = sorted(set(priv_ids) - set(j.episode_id))
    dup_private = len(priv_ids) - len(set(priv_ids))
    dup_public = int(j.episode_id.duplicated().sum())
    details = []
    for _, r in j.iterrows():
        problems = []
        if r["_merge"] != "both":
            problems.append("no private row for this public episode")
        sd = inp.scenes.get(r.scene_id)
        if sd is None:
            problems.append(f"scene {r.scene_id} has no private build products")
        else:
            objs = {o["object_id"]: o for o in sd.profile["objects"]}
            if r.household_id != sd.profile["household_id"]:
                problems.append(f"household_id {r.household_id} is not the scene's household")
            o = objs.get(r.object_id)
            if o is None:
                problems.append(f"object_id {r.object_id} is not an object of the household")
            elif o["category"] != r.target_category:
                problems.append(f"target_category {r.target_category} but the object is a {o['category']}")
        details.append("; ".join(problems) or None)
    summary = [row(FAMILY, "entity_identity", not extra_private and not dup_private and not dup_public,
                   value=len(extra_private) + dup_private + dup_public,
                   detail=(f"{len(extra_private)} private rows without a public episode, "
                           f"{dup_private} duplicate private ids, {dup_public} duplicate public ids"))]
    return summary + episode_rows(FAMILY, "entity_identity", j.episode_id.tolist(), [d is None for d in details],
                                  details=details)


def world_id_matches(inp: AuditInputs) -> list[dict[str, Any]]:
    """The private world id of each episode is the id its world was generated under."""
    if (r := _needs_private(inp, "world_id_matches")) is not None:
        return r
    j = _frame(inp)
    details = []
    for _, r in j.iterrows():
        sd = inp.scenes.get(r.scene_id)
        want = sd.world_ids.get(r.world_variant) if sd else None
        details.append(None if want == r.world_id else
                       f"world_id {r.world_id} but world_ids.json names the {r.world_variant} world {want}")
    return episode_rows(FAMILY, "world_id_matches", j.episode_id.tolist(), [d is None for d in details],
                        details=details)


def _event_chain_problems(sd, variant: str) -> list[str]:
    ev = sd.events[variant]
    if ev.num_rows == 0:
        return []
    problems = []
    t = ev["t"].to_numpy(zero_copy_only=False)
    idx = ev["event_index"].to_numpy(zero_copy_only=False)
    day = ev["day"].to_numpy(zero_copy_only=False)
    if (np.diff(t) < 0).any():
        problems.append(f"events out of time order at event {int(np.flatnonzero(np.diff(t) < 0)[0]) + 1}")
    if not np.array_equal(idx, np.arange(len(idx))):
        problems.append("event_index is not 0..n-1 in file order")
    bad_day = np.flatnonzero(day != np.floor(t / 86400.0).astype(np.int64))
    if len(bad_day):
        problems.append(f"event {int(bad_day[0])}: day {int(day[bad_day[0]])} but t={t[bad_day[0]]:.1f}")
    objs = {o["object_id"]: o for o in sd.profile["objects"]}
    index = sd.index
    rec_of_slot = dict(zip(index.slots.slot_id, index.slots.receptacle_id, strict=True))
    scene = sd.scene_id
    state = {}
    seed = sd.__dict__.get("_root_seed")
    for o in objs.values():
        slot = o["initial_slot"]
        state[o["object_id"]] = (receptacle_state_id(seed, scene, rec_of_slot[slot])
                                 if slot in rec_of_slot else "carried")
    for k, (o, fr, to, slot) in enumerate(zip(ev["object_id"].to_pylist(), ev["from_state"].to_pylist(),
                                              ev["to_state"].to_pylist(), ev["slot_id"].to_pylist(), strict=True)):
        if o not in objs:
            problems.append(f"event {k}: unknown object {o}")
            continue
        if state[o] != fr:
            problems.append(f"event {k}: from_state {fr} but the object was at {state[o]}")
            if len(problems) > 5:
                break
        if slot is not None and slot in rec_of_slot and to != receptacle_state_id(seed, scene, rec_of_slot[slot]):
            problems.append(f"event {k}: to_state {to} is not the state of slot {slot}")
        state[o] = to
    return problems


def event_ordering(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "event_ordering")) is not None:
        return r
    j = _frame(inp)
    summary, bad = [], {}
    for scene, sd in sorted(inp.scenes.items()):
        sd.__dict__["_root_seed"] = inp.root_seed
        for v in VARIANTS:
            problems = _event_chain_problems(sd, v)
            summary.append(row(FAMILY, "event_ordering", not problems, value=len(problems),
                               detail=f"{scene} {v} world: " + ("; ".join(problems[:5]) or "ok")))
            if problems:
                bad[(scene, v)] = problems[0]
    failures = {r.episode_id: f"its world: {bad[(r.scene_id, r.world_variant)]}" for _, r in j.iterrows()
                if (r.scene_id, r.world_variant) in bad}
    return broadcast(FAMILY, "event_ordering", j.episode_id.tolist(), failures, summary)


def _occupancy_conflicts(sd, state: np.ndarray) -> list[tuple[int, int, str]]:
    """(object a, object b, why) for objects on the same or conflicting slots in ``state``."""
    slots = sd.index.slots.slot_id.to_numpy()
    conflicts = _conflict_map(sd)
    where = {}
    out = []
    for o, s in enumerate(state):
        if s < 0:
            continue
        if int(s) in where:
            out.append((where[int(s)], o, f"both on slot {slots[s]}"))
        where.setdefault(int(s), o)
    for s, o in where.items():
        for c in conflicts.get(s, ()):
            if c in where and c > s:
                out.append((o, where[c], f"slots {slots[s]} and {slots[c]} overlap"))
    return out


def _conflict_map(sd) -> dict[int, set[int]]:
    cache = sd.__dict__.get("_conflicts")
    if cache is None:
        row_of = sd.slot_row
        cache = defaultdict(set)
        c = sd.index.conflicts
        for a, b in zip(c.slot_a, c.slot_b, strict=True):
            if a in row_of and b in row_of:
                cache[row_of[a]].add(row_of[b])
                cache[row_of[b]].add(row_of[a])
        sd.__dict__["_conflicts"] = cache
    return cache


def placement_legal(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "placement_legal")) is not None:
        return r
    j = _frame(inp)
    slots = true_slots(inp)
    details = []
    kept_of = {sid: set(sd.index.kept_receptacles()) for sid, sd in inp.scenes.items()}
    objects_of = {sid: {o["object_id"]: o for o in sd.profile["objects"]} for sid, sd in inp.scenes.items()}
    slot_rows = {sid: list(sd.index.slots.itertuples(index=False)) for sid, sd in inp.scenes.items()}
    for i, r in j.iterrows():
        s = int(slots[i])
        sd = inp.scenes.get(r.scene_id)
        if sd is None or s == -2:
            details.append("episode's world could not be replayed")
            continue
        if s == UNPLACED:
            details.append("target is carried at the query time (no placement)")
            continue
        srow = slot_rows[r.scene_id][s]
        kept = kept_of[r.scene_id]
        obj = objects_of[r.scene_id].get(r.object_id)
        problems = []
        if srow.receptacle_id not in kept:
            problems.append(f"slot {srow.slot_id} is on an excluded receptacle")
        if obj is not None and srow.receptacle_id not in obj["legal_receptacles"]:
            problems.append(f"receptacle {srow.receptacle_id} is not legal for the {obj['category']}")
        pose = r.target_pose
        if pose is None or len(pose) < 3 or not np.allclose(np.asarray(pose[:3], float),
                                                            [srow.x, srow.y, srow.z], atol=POSE_TOL):
            problems.append(f"target_pose {None if pose is None else list(pose[:3])} is not slot "
                            f"{srow.slot_id} at ({srow.x:.3f}, {srow.y:.3f}, {srow.z:.3f})")
        details.append("; ".join(problems) or None)
    return episode_rows(FAMILY, "placement_legal", j.episode_id.tolist(), [d is None for d in details],
                        details=details)


def placement_collision_free(inp: AuditInputs) -> list[dict[str, Any]]:
    """No two objects on the same or conflicting slots: at each query time and after every event."""
    if (r := _needs_private(inp, "placement_collision_free")) is not None:
        return r
    j = _frame(inp)
    summary, per_episode = [], {}
    for (scene, variant), grp in j.groupby(["scene_id", "world_variant"], sort=True):
        sd = inp.scenes.get(scene)
        if sd is None:
            continue
        tl = sd.timelines[variant]
        ids = tl.objects.object_ids
        obj_of = tl.objects.index_of()
        for i in grp.sort_values("query_time").index:
            st = tl.state_at(float(j.at[i, "query_time"]))
            o = obj_of.get(j.at[i, "object_id"])
            hits = [c for c in _occupancy_conflicts(sd, st) if o in (c[0], c[1])]
            if hits:
                a, b, why = hits[0]
                per_episode[j.at[i, "episode_id"]] = f"at the query time {ids[a]} and {ids[b]}: {why}"
    for scene, sd in sorted(inp.scenes.items()):
        for v in VARIANTS:
            tl = sd.timelines[v]
            n_bad, first = 0, ""
            for t in np.unique(tl.t):
                hits = _occupancy_conflicts(sd, tl.state_at(float(t)))
                if hits:
                    n_bad += 1
                    first = first or f"t={t:.1f}: {hits[0][2]}"
            summary.append(row(FAMILY, "placement_collision_free", n_bad == 0, value=n_bad, threshold=0,
                               detail=f"{scene} {v} world: {n_bad} event times with colliding placements {first}"))
    return broadcast(FAMILY, "placement_collision_free", j.episode_id.tolist(), per_episode, summary)


def _viewpoints(r) -> np.ndarray:
    v = np.asarray(r.valid_viewpoints if r.valid_viewpoints is not None else [], dtype=np.float64)
    return v.reshape(-1, 5) if v.size % 5 == 0 else np.zeros((0, 5))


def _geodesics(inp: AuditInputs) -> dict[int, np.ndarray]:
    """Per episode row: geodesic metres from the start to each valid viewpoint."""
    cache = inp.__dict__.get("_geo")
    if cache is not None:
        return cache
    j = _frame(inp)
    out: dict[int, np.ndarray] = {}
    memo: dict[tuple, np.ndarray] = {}
    # Episodes of one query share a start (and per world a goal): visit rows grouped by
    # start so the nav grid's per-start field cache is hit, and compute each pair once.
    rows = sorted(j.iterrows(), key=lambda ir: (ir[1].scene_id, tuple(ir[1].start_pose[:2])
                                                if ir[1].start_pose is not None else ()))
    for i, r in rows:
        sd = inp.scenes.get(r.scene_id)
        v = _viewpoints(r)
        if sd is None or len(v) == 0 or r.start_pose is None:
            out[i] = np.zeros(0)
            continue
        key = (r.scene_id, tuple(r.start_pose[:2]), v[:, :2].tobytes())
        if key not in memo:
            memo[key] = np.asarray(sd.index.nav.geodesic_many(np.asarray(r.start_pose[:2], float),
                                                             v[:, :2]), float)
        out[i] = memo[key]
    inp.__dict__["_geo"] = out
    return out


def _path_tol(sd) -> float:
    """Tolerance between a recorded and a recomputed geodesic: one nav-grid cell (queries.py
    reads oracle paths from a distance field, exact up to a cell), at least PATH_TOL_M."""
    return max(PATH_TOL_M, float(sd.index.nav.meta()["cell"]))


def viewpoints_reachable(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "viewpoints_reachable")) is not None:
        return r
    j = _frame(inp)
    geo = _geodesics(inp)
    details, values = [], []
    for i, r in j.iterrows():
        sd = inp.scenes.get(r.scene_id)
        v = _viewpoints(r)
        g = geo.get(i, np.zeros(0))
        if sd is None or len(v) == 0:
            details.append("no valid viewpoint")
            values.append(None)
            continue
        on_floor = np.asarray(sd.index.is_navigable(v[:, :2]), bool)
        best = float(g.min()) if len(g) else math.inf
        problems = []
        if not on_floor.any():
            problems.append("no valid viewpoint lies on the navigable floor")
        if not math.isfinite(best):
            problems.append("no valid viewpoint is reachable from the start")
        elif r.task_type == "N4":
            # N4's oracle is the dynamic one: it may lead to a later scheduled state (nearer
            # or farther than the query-time one), so only its presence is checked here; the
            # dynamic oracle itself is tested in tests/test_metrics.py.
            if r.oracle_path_m is None or not math.isfinite(float(r.oracle_path_m)):
                problems.append("N4 dynamic oracle is missing or infinite")
        elif abs(best - float(r.oracle_path_m)) > _path_tol(sd):
            problems.append(f"oracle_path_m {r.oracle_path_m} but the nearest valid viewpoint is {best:.3f} m away")
        details.append("; ".join(problems) or None)
        values.append(best)
    tol = max((_path_tol(sd) for sd in inp.scenes.values()), default=PATH_TOL_M)
    return episode_rows(FAMILY, "viewpoints_reachable", j.episode_id.tolist(), [d is None for d in details],
                        details=details, values=values, threshold=tol)


def _ids(value) -> list:
    """A list column's value as a list (pandas gives numpy arrays or None)."""
    return [] if value is None else list(value)


def _history_rows(inp: AuditInputs, r) -> list[int]:
    by_id = inp.history_by_id
    return [by_id.get(e, -1) for e in (r.history_evidence_ids if r.history_evidence_ids is not None else [])]


def observations_agree_with_world(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "observations_agree_with_world")) is not None:
        return r
    j = _frame(inp)
    hist = inp.history
    h_t = hist["t"].to_numpy(zero_copy_only=False)
    h_cols = {c: np.asarray(hist[c].to_pylist(), dtype=object) for c in ("object_id", "state_id", "outcome")}
    by_hist = inp.history_by_id
    details: dict[int, str | None] = {}
    for (scene, variant), grp in j.groupby(["scene_id", "world_variant"], sort=True):
        sd = inp.scenes.get(scene)
        if sd is None or variant not in VARIANTS:
            details.update({i: "episode's world has no private observation log" for i in grp.index})
            continue
        log = sd.private_log(variant)
        pos = {e: k for k, e in enumerate(log["evidence_id"].to_pylist())}
        l_t = log["t"].to_numpy(zero_copy_only=False)
        l_cols = {c: np.asarray(log[c].to_pylist(), dtype=object) for c in ("object_id", "state_id", "outcome")}
        l_vis = log["true_visible_fraction"].to_numpy(zero_copy_only=False)
        tl = sd.timelines[variant]
        obj_of = tl.objects.index_of()
        states_at: dict[float, np.ndarray] = {}
        needed = sorted({float(l_t[pos[e]]) for i in grp.index for e in _ids(j.at[i, "history_evidence_ids"])
                         if e in pos and l_cols["outcome"][pos[e]] == "seen"})
        for t in needed:  # ascending: the timeline's cursor only moves forward
            states_at[t] = tl.state_at(t)
        for i in grp.index:
            r = j.loc[i]
            o = obj_of.get(r.object_id)
            problems = []
            for e in r.history_evidence_ids if r.history_evidence_ids is not None else []:
                k = pos.get(e)
                if k is None:
                    problems.append(f"evidence {e} is not in the {variant} world's observation log")
                    continue
                h = by_hist.get(e)
                if h is not None:
                    for c in ("object_id", "state_id", "outcome"):
                        if h_cols[c][h] != l_cols[c][k]:
                            problems.append(f"evidence {e}: public {c}={h_cols[c][h]!r} but the world's log "
                                            f"says {l_cols[c][k]!r}")
                    if h_t[h] != l_t[k]:
                        problems.append(f"evidence {e}: public t={h_t[h]!r} but the world's log says {l_t[k]!r}")
                if l_cols["outcome"][k] != "seen" or o is None:
                    continue
                actual = _state_of_slot(inp, scene, int(states_at[float(l_t[k])][o]))
                said, vis = l_cols["state_id"][k], float(l_vis[k])
                if vis > 0 and actual != said:
                    problems.append(f"evidence {e} at t={l_t[k]:.1f} reports the target at {said} with visible "
                                    f"fraction {vis:.2f}, but the world has it at {actual}")
                elif vis <= 0 and actual == said:
                    problems.append(f"evidence {e}: a seen report at the true state with zero visible fraction")
                if len(problems) >= 3:
                    break
            details[i] = "; ".join(problems[:3]) or None
    d = [details.get(i, "not checked") for i in j.index]
    return episode_rows(FAMILY, "observations_agree_with_world", j.episode_id.tolist(), [x is None for x in d],
                        details=d)


def query_time_cutoff(inp: AuditInputs) -> list[dict[str, Any]]:
    """Rule (v) on the public history, and the history being the target's last K rows."""
    j = _frame(inp)
    t = inp.history["t"].to_numpy(zero_copy_only=False)
    k = int(manifest_params.value("build/default", "history_capacity_k"))
    details = []
    for _, r in j.iterrows():
        rows = _history_rows(inp, r)
        problems = []
        missing = sum(1 for x in rows if x < 0)
        if missing:
            problems.append(f"{missing} history evidence ids are not in the public history file")
        ts = np.array([t[x] for x in rows if x >= 0])
        late = ts > r.query_time
        if late.any():
            problems.append(f"{int(late.sum())} history rows after the query time (first t={ts[late][0]:.1f} > "
                            f"{r.query_time:.1f})")
        if len(rows) > k:
            problems.append(f"{len(rows)} history rows, more than K={k}")
        details.append("; ".join(problems) or None)
    return episode_rows(FAMILY, "query_time_cutoff", j.episode_id.tolist(), [d is None for d in details],
                        details=details)


def history_is_last_k(inp: AuditInputs) -> list[dict[str, Any]]:
    """The public history is exactly the target's last K rows of its world's log at the query."""
    if (r := _needs_private(inp, "history_is_last_k")) is not None:
        return r
    from evoworld_build.memory import HistoryIndex

    j = _frame(inp)
    k = int(manifest_params.value("build/default", "history_capacity_k"))
    idx: dict[tuple[str, str], HistoryIndex] = {}
    details = []
    for _, r in j.iterrows():
        sd = inp.scenes.get(r.scene_id)
        if sd is None:
            details.append("no private build products")
            continue
        key = (r.scene_id, r.world_variant)
        if key not in idx:
            idx[key] = HistoryIndex(sd.public_log(r.world_variant))
        h = idx[key]
        want = h.evidence[h.history(r.object_id, float(r.query_time), k)].tolist()
        got = list(r.history_evidence_ids) if r.history_evidence_ids is not None else []
        details.append(None if want == got else
                       f"history has {len(got)} ids; the world's last {k} rows at the query are {len(want)} ids "
                       f"({len(set(want) ^ set(got))} differ)")
    return episode_rows(FAMILY, "history_is_last_k", j.episode_id.tolist(), [d is None for d in details],
                        details=details)


def target_episode_correspondence(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "target_episode_correspondence")) is not None:
        return r
    j = _frame(inp)
    slots = true_slots(inp)
    obj_col = inp.history["object_id"].to_pylist()
    details = []
    for i, r in j.iterrows():
        problems = []
        if r.scene_id in inp.scenes:
            want = _state_of_slot(inp, r.scene_id, int(slots[i]))
            if want != r.current_state:
                problems.append(f"current_state {r.current_state} but the replayed world has {want}")
        cands = list(r.candidate_states) if r.candidate_states is not None else []
        if r.current_state not in cands:
            problems.append(f"current_state {r.current_state} is not among the candidate states")
        others = {obj_col[x] for x in _history_rows(inp, r) if x >= 0} - {r.object_id}
        if others:
            problems.append(f"history rows about other objects: {sorted(others)[:3]}")
        details.append("; ".join(problems) or None)
    return episode_rows(FAMILY, "target_episode_correspondence", j.episode_id.tolist(),
                        [d is None for d in details], details=details)


def positive_observation(inp: AuditInputs) -> list[dict[str, Any]]:
    """Rule (i): at least one positive pre-query sighting in the history the agent gets."""
    j = _frame(inp)
    outcome = inp.history["outcome"].to_pylist()
    t = inp.history["t"].to_numpy(zero_copy_only=False)
    values, ok = [], []
    for _, r in j.iterrows():
        n = sum(1 for x in _history_rows(inp, r) if x >= 0 and outcome[x] == "seen" and t[x] <= r.query_time)
        values.append(n)
        ok.append(n >= 1)
    details = [None if g else "no positive sighting of the target in its public history" for g in ok]
    return episode_rows(FAMILY, "positive_observation", j.episode_id.tolist(), ok, details=details,
                        values=values, threshold=1)


def start_valid(inp: AuditInputs) -> list[dict[str, Any]]:
    """Rule (iv), geometric part: the start is on the floor and >= 3 m geodesic from the target."""
    if (r := _needs_private(inp, "start_valid")) is not None:
        return r
    j = _frame(inp)
    min_d = float(manifest_params.value("build/default", "start_min_distance_m"))
    details, values = [], []
    for _, r in j.iterrows():
        sd = inp.scenes.get(r.scene_id)
        if sd is None or r.start_pose is None or r.target_pose is None:
            details.append("no start or target pose")
            values.append(None)
            continue
        xy = np.asarray(r.start_pose[:2], float)
        d = float(sd.index.nav.geodesic(xy, np.asarray(r.target_pose[:2], float)))
        problems = []
        if not bool(np.asarray(sd.index.is_navigable(xy[None]))[0]):
            problems.append("start is not on the navigable floor")
        if not d >= min_d - PATH_TOL_M:
            problems.append(f"start is {d:.2f} m geodesic from the target (< {min_d} m)")
        details.append("; ".join(problems) or None)
        values.append(d)
    return episode_rows(FAMILY, "start_valid", j.episode_id.tolist(), [d is None for d in details],
                        details=details, values=values, threshold=min_d)


def budget_permits_search(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "budget_permits_search")) is not None:
        return r
    j = _frame(inp)
    tasks = manifest_params.values("tasks/tasks")
    speed = float(tasks["agent_speed_m_s"])
    insp = float(tasks["inspection_time_s"])
    details, values = [], []
    for _, r in j.iterrows():
        oracle = float(r.oracle_path_m) if r.oracle_path_m is not None else math.inf
        problems = []
        if not oracle <= r.budget_path_m:
            problems.append(f"oracle path {oracle} m exceeds the path budget {r.budget_path_m} m")
        if r.budget_inspections < 1:
            problems.append("no inspection allowed")
        if not oracle / speed + insp <= r.budget_time_s + 1e-6:
            problems.append(f"time budget {r.budget_time_s} s is below the oracle's {oracle / speed + insp:.1f} s")
        details.append("; ".join(problems) or None)
        values.append(r.budget_path_m - oracle)
    return episode_rows(FAMILY, "budget_permits_search", j.episode_id.tolist(), [d is None for d in details],
                        details=details, values=values, threshold=0.0)


def goal_completeness(inp: AuditInputs) -> list[dict[str, Any]]:
    """Every success viewpoint of the true slot is a valid viewpoint, and no other."""
    if (r := _needs_private(inp, "goal_completeness")) is not None:
        return r
    j = _frame(inp)
    slots = true_slots(inp)
    details = []
    wanted: dict[tuple[str, int], list] = {}  # (scene, slot) -> sorted success viewpoints

    def key(a: np.ndarray) -> list:
        return sorted(map(tuple, np.round(a, 6)))

    for i, r in j.iterrows():
        sd = inp.scenes.get(r.scene_id)
        s = int(slots[i])
        if sd is None or s < 0:
            details.append("target slot unknown")
            continue
        if (r.scene_id, s) not in wanted:
            ids = sd.index.success_viewpoints(sd.index.slots.slot_id.iloc[s])
            vps = sd.index.viewpoints.set_index("viewpoint_id")
            want = vps.loc[ids, ["x", "y", "z", "yaw", "pitch"]].to_numpy(float) if ids else np.zeros((0, 5))
            wanted[(r.scene_id, s)] = key(want)
        want_key, got = wanted[(r.scene_id, s)], _viewpoints(r)
        details.append(None if want_key == key(got) else
                       f"{len(got)} valid viewpoints but the true slot has {len(want_key)} success viewpoints")
    return episode_rows(FAMILY, "goal_completeness", j.episode_id.tolist(), [d is None for d in details],
                        details=details)


def not_solved_at_start(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "not_solved_at_start")) is not None:
        return r
    j = _frame(inp)
    geo = _geodesics(inp)
    details, values = [], []
    for i, r in j.iterrows():
        g = geo.get(i, np.zeros(0))
        best = float(g.min()) if len(g) else math.inf
        values.append(best)
        details.append(None if best > r.success_radius_m else
                       f"a valid viewpoint is {best:.2f} m from the start, within the success radius "
                       f"{r.success_radius_m} m: the episode is solved at its start")
    return episode_rows(FAMILY, "not_solved_at_start", j.episode_id.tolist(), [d is None for d in details],
                        details=details, values=values)


def candidates_well_formed(inp: AuditInputs) -> list[dict[str, Any]]:
    j = _frame(inp)
    details = []
    for _, r in j.iterrows():
        c = list(r.candidate_states) if r.candidate_states is not None else []
        problems = []
        if not c or c[-1] != "unknown":
            problems.append("candidate states do not end with the 'unknown' (not found) state")
        if len(set(c)) != len(c):
            problems.append("duplicate candidate states")
        if len(c) < 3:
            problems.append(f"only {len(c)} candidates")
        details.append("; ".join(problems) or None)
    return episode_rows(FAMILY, "candidates_well_formed", j.episode_id.tolist(), [d is None for d in details],
                        details=details)


CHECKS = (
    Check("entity_identity", FAMILY, True, entity_identity, True),
    Check("world_id_matches", FAMILY, True, world_id_matches, True),
    Check("event_ordering", FAMILY, True, event_ordering, True),
    Check("placement_legal", FAMILY, True, placement_legal, True),
    Check("placement_collision_free", FAMILY, True, placement_collision_free, True),
    Check("viewpoints_reachable", FAMILY, True, viewpoints_reachable, True),
    Check("observations_agree_with_world", FAMILY, True, observations_agree_with_world, True),
    Check("query_time_cutoff", FAMILY, True, query_time_cutoff),
    Check("history_is_last_k", FAMILY, True, history_is_last_k, True),
    Check("target_episode_correspondence", FAMILY, True, target_episode_correspondence, True),
    Check("positive_observation", FAMILY, True, positive_observation),
    Check("start_valid", FAMILY, True, start_valid, True),
    Check("budget_permits_search", FAMILY, True, budget_permits_search, True),
    Check("goal_completeness", FAMILY, True, goal_completeness, True),
    Check("not_solved_at_start", FAMILY, True, not_solved_at_start, True),
    Check("candidates_well_formed", FAMILY, True, candidates_well_formed),
)
