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

Speed (issue 10): a full-size scene has ~28k episodes and ~400k history references, so the
checks never loop over ``DataFrame.iterrows``. Per-episode values come from cached column
lists and flattened history references (:class:`audits.inputs.EpisodeHistory`); world
states at many times come from one ``searchsorted`` per object (:func:`slots_at`); occupancy
conflicts are computed once per distinct world state; and the start-to-goal geodesics
(:func:`geodesic_table`) come from Dijkstra fields run from the goal side, since a full-size
scene has ~4k distinct start cells but only ~200 target cells and ~200 valid-viewpoint sets:
one field per target cell (:func:`pair_geodesics`) and one per viewpoint set, seeded at a
virtual node joined to the set's cells (:func:`nearest_geodesics`). The navigation graph is
undirected, so the values are those of :meth:`evoworld_build.navgrid.NavGrid.geodesic_many`
up to floating-point summation order (< 1e-12 m observed; GEODESIC_EPS_M bounds it where a
check compares at a threshold).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from evoworld_build import params as manifest_params
from evoworld_build.observation import UNPLACED, receptacle_state_id

from .inputs import VARIANTS, AuditInputs, lookup
from .results import Check, broadcast, episode_rows, row

FAMILY = "validity"
#: Numerical tolerance (m) when comparing a stored geodesic or pose with a recomputed one:
#: oracle paths are rounded to 1 mm when written (tasks.py rounds to 3 decimals).
PATH_TOL_M = 0.01
POSE_TOL = 1e-6
#: Dijkstra sources per batched call (memory: this many float64 fields of the nav grid).
GEODESIC_BATCH = 64
#: Bound (m) on how far a recomputed geodesic may differ from ``NavGrid.geodesic_many``'s
#: (fields run from the goal side add the same edges in another order: < 1e-12 m observed).
#: It equals the slack of the environment's success test (env.py: ``d <= radius + 1e-9``),
#: so ``not_solved_at_start`` calls an episode solved exactly when the env would.
GEODESIC_EPS_M = 1e-9


# ---------------------------------------------------------------------------------------
# Shared derived data (computed once per inputs object)
# ---------------------------------------------------------------------------------------


def _frame(inp: AuditInputs):
    return inp.joined


def _cached(inp: AuditInputs, key: str, make: Callable[[], Any]) -> Any:
    if key not in inp.__dict__:
        inp.__dict__[key] = make()
    return inp.__dict__[key]


def _world_groups(inp: AuditInputs) -> list[tuple[str, str, np.ndarray]]:
    """(scene, variant, row numbers of ``joined``) per world, in sorted key order; episodes
    without a variant (no private row) belong to no group (as ``groupby`` drops null keys)."""
    def make() -> list[tuple[str, str, np.ndarray]]:
        j = _frame(inp)
        idx = j.groupby(["scene_id", "world_variant"], sort=True).indices
        return [(k[0], k[1], np.asarray(idx[k], dtype=np.int64)) for k in sorted(idx)]

    return _cached(inp, "_world_groups", make)


def _by_object(tl) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A timeline's events grouped by object, chronological within each: (bounds, t, slot)
    with object ``o``'s events at ``bounds[o]:bounds[o + 1]``."""
    cache = tl.__dict__.get("_audit_by_object")
    if cache is None:
        order = np.argsort(tl.obj, kind="stable")  # tl.t is sorted: stays chronological per object
        bounds = np.searchsorted(tl.obj[order], np.arange(len(tl.initial) + 1))
        cache = (bounds, tl.t[order], tl.slot[order])
        tl.__dict__["_audit_by_object"] = cache
    return cache


def slots_at(tl, objects: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(m,) slot row of object ``objects[k]`` at time ``times[k]``.

    Equal to ``tl.state_at(times[k])[objects[k]]`` (the object's last event at or before the
    time, its initial slot before any), for m lookups at once: one ``searchsorted`` per object.
    """
    objects = np.asarray(objects, dtype=np.int64)
    times = np.asarray(times, dtype=np.float64)
    out = tl.initial[objects].copy()
    if len(tl.t) == 0 or len(objects) == 0:
        return out
    bounds, ev_t, ev_slot = _by_object(tl)
    for o in np.unique(objects):
        a, b = int(bounds[o]), int(bounds[o + 1])
        if a == b:
            continue
        q = np.flatnonzero(objects == o)
        k = np.searchsorted(ev_t[a:b], times[q], side="right")
        has = k > 0
        out[q[has]] = ev_slot[a:b][k[has] - 1]
    return out


def true_slots(inp: AuditInputs) -> np.ndarray:
    """(n_episodes,) slot row of each episode's target at its query time, replayed (-1 carried,
    -2 when the scene or variant is unknown)."""
    cache = inp.__dict__.setdefault("_true_slots", None)
    if cache is not None:
        return cache
    j = _frame(inp)
    out = np.full(len(j), -2, dtype=np.int64)
    qt = j.query_time.to_numpy(dtype=np.float64)
    obj = inp.column("object_id")
    for scene, variant, rows in _world_groups(inp):
        sd = inp.scenes.get(scene)
        if sd is None or variant not in VARIANTS:
            continue
        tl = sd.timelines[variant]
        obj_of = tl.objects.index_of()
        o = np.array([obj_of.get(obj[i], -1) for i in rows], dtype=np.int64)
        known = o >= 0
        out[rows[known]] = slots_at(tl, o[known], qt[rows[known]])
    inp.__dict__["_true_slots"] = out
    return out


def slot_states(inp: AuditInputs, scene: str) -> np.ndarray:
    """(n_slots,) object array: the public state id of each slot row of ``scene``."""
    cache = inp.__dict__.setdefault("_slot_states", {})
    if scene not in cache:
        recs = inp.scenes[scene].index.slots.receptacle_id.tolist()
        ids = {r: receptacle_state_id(inp.root_seed, scene, r) for r in set(recs)}
        cache[scene] = np.array([ids[r] for r in recs], dtype=object)
    return cache[scene]


def _state_of_slot(inp: AuditInputs, scene: str, slot: int) -> str | None:
    return None if slot < 0 else slot_states(inp, scene)[slot]


def _states_of_slots(inp: AuditInputs, scene: str, slots: np.ndarray) -> np.ndarray:
    """(m,) object: state id of each slot row (None for a negative slot)."""
    table = slot_states(inp, scene)
    slots = np.asarray(slots, dtype=np.int64)
    out = np.full(len(slots), None, dtype=object)
    ok = slots >= 0
    out[ok] = table[slots[ok]]
    return out


def _needs_private(inp: AuditInputs, check: str) -> list[dict[str, Any]] | None:
    if inp.private.num_rows == 0 or not inp.scenes:
        return [row(FAMILY, check, False, detail="private bundle missing: cannot check (pass --private)")]
    return None


def _join(problems: list[str]) -> str | None:
    return "; ".join(problems) or None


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
    merged = (j["_merge"] == "both").to_numpy()
    objects_of = {sid: {o["object_id"]: o for o in sd.profile["objects"]} for sid, sd in inp.scenes.items()}
    details = []
    for m, scene, hh, oid, cat in zip(merged, inp.column("scene_id"), inp.column("household_id"),
                                      inp.column("object_id"), inp.column("target_category"), strict=True):
        problems = []
        if not m:
            problems.append("no private row for this public episode")
        sd = inp.scenes.get(scene)
        if sd is None:
            problems.append(f"scene {scene} has no private build products")
        else:
            if hh != sd.profile["household_id"]:
                problems.append(f"household_id {hh} is not the scene's household")
            o = objects_of[scene].get(oid)
            if o is None:
                problems.append(f"object_id {oid} is not an object of the household")
            elif o["category"] != cat:
                problems.append(f"target_category {cat} but the object is a {o['category']}")
        details.append(_join(problems))
    summary = [row(FAMILY, "entity_identity", not extra_private and not dup_private and not dup_public,
                   value=len(extra_private) + dup_private + dup_public,
                   detail=(f"{len(extra_private)} private rows without a public episode, "
                           f"{dup_private} duplicate private ids, {dup_public} duplicate public ids"))]
    return summary + episode_rows(FAMILY, "entity_identity", inp.column("episode_id"), [d is None for d in details],
                                  details=details)


def world_id_matches(inp: AuditInputs) -> list[dict[str, Any]]:
    """The private world id of each episode is the id its world was generated under."""
    if (r := _needs_private(inp, "world_id_matches")) is not None:
        return r
    details = []
    for scene, variant, wid in zip(inp.column("scene_id"), inp.column("world_variant"), inp.column("world_id"),
                                   strict=True):
        sd = inp.scenes.get(scene)
        want = sd.world_ids.get(variant) if sd else None
        details.append(None if want == wid else
                       f"world_id {wid} but world_ids.json names the {variant} world {want}")
    return episode_rows(FAMILY, "world_id_matches", inp.column("episode_id"), [d is None for d in details],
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
    seed = sd.__dict__.get("_root_seed")
    state_memo: dict[str, str] = {}

    def state_of(rec: str) -> str:  # one keyed hash per receptacle, not per event
        if rec not in state_memo:
            state_memo[rec] = receptacle_state_id(seed, scene, rec)
        return state_memo[rec]

    state = {}
    for o in objs.values():
        slot = o["initial_slot"]
        state[o["object_id"]] = state_of(rec_of_slot[slot]) if slot in rec_of_slot else "carried"
    for k, (o, fr, to, slot) in enumerate(zip(ev["object_id"].to_pylist(), ev["from_state"].to_pylist(),
                                              ev["to_state"].to_pylist(), ev["slot_id"].to_pylist(), strict=True)):
        if o not in objs:
            problems.append(f"event {k}: unknown object {o}")
            continue
        if state[o] != fr:
            problems.append(f"event {k}: from_state {fr} but the object was at {state[o]}")
            if len(problems) > 5:
                break
        if slot is not None and slot in rec_of_slot and to != state_of(rec_of_slot[slot]):
            problems.append(f"event {k}: to_state {to} is not the state of slot {slot}")
        state[o] = to
    return problems


def event_ordering(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "event_ordering")) is not None:
        return r
    summary, bad = [], {}
    for scene, sd in sorted(inp.scenes.items()):
        sd.__dict__["_root_seed"] = inp.root_seed
        for v in VARIANTS:
            problems = _event_chain_problems(sd, v)
            summary.append(row(FAMILY, "event_ordering", not problems, value=len(problems),
                               detail=f"{scene} {v} world: " + ("; ".join(problems[:5]) or "ok")))
            if problems:
                bad[(scene, v)] = problems[0]
    failures = {e: f"its world: {bad[(s, v)]}" for e, s, v in
                zip(inp.column("episode_id"), inp.column("scene_id"), inp.column("world_variant"), strict=True)
                if (s, v) in bad}
    return broadcast(FAMILY, "event_ordering", inp.column("episode_id"), failures, summary)


def _target_xyz(inp: AuditInputs) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) first three target pose values and (n,) whether the pose has them."""
    def make() -> tuple[np.ndarray, np.ndarray]:
        poses = inp.column("target_pose")
        xyz = np.full((len(poses), 3), np.nan)
        has = np.zeros(len(poses), dtype=bool)
        for i, pose in enumerate(poses):
            if pose is not None and len(pose) >= 3:
                xyz[i] = np.asarray(pose[:3], float)
                has[i] = True
        return xyz, has

    return _cached(inp, "_target_xyz", make)


def placement_legal(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "placement_legal")) is not None:
        return r
    slots = true_slots(inp)
    scenes = inp.column("scene_id")
    kept_of = {sid: set(sd.index.kept_receptacles()) for sid, sd in inp.scenes.items()}
    objects_of = {sid: {o["object_id"]: o for o in sd.profile["objects"]} for sid, sd in inp.scenes.items()}
    slot_rows = {sid: list(sd.index.slots.itertuples(index=False)) for sid, sd in inp.scenes.items()}
    # np.allclose(pose[:3], slot xyz, atol=POSE_TOL) for every placed episode at once.
    xyz, has_pose = _target_xyz(inp)
    pose_ok = np.zeros(len(slots), dtype=bool)
    scene_arr = np.asarray(scenes, dtype=object)
    for sid, sd in inp.scenes.items():
        sel = np.flatnonzero((scene_arr == sid) & (slots >= 0) & has_pose)
        want = sd.index.slots[["x", "y", "z"]].to_numpy(dtype=np.float64)[slots[sel]]
        pose_ok[sel] = np.isclose(xyz[sel], want, atol=POSE_TOL).all(axis=1)
    details = []
    for i, (scene, oid, pose) in enumerate(zip(scenes, inp.column("object_id"), inp.column("target_pose"),
                                               strict=True)):
        s = int(slots[i])
        sd = inp.scenes.get(scene)
        if sd is None or s == -2:
            details.append("episode's world could not be replayed")
            continue
        if s == UNPLACED:
            details.append("target is carried at the query time (no placement)")
            continue
        srow = slot_rows[scene][s]
        obj = objects_of[scene].get(oid)
        problems = []
        if srow.receptacle_id not in kept_of[scene]:
            problems.append(f"slot {srow.slot_id} is on an excluded receptacle")
        if obj is not None and srow.receptacle_id not in obj["legal_receptacles"]:
            problems.append(f"receptacle {srow.receptacle_id} is not legal for the {obj['category']}")
        if not has_pose[i] or not pose_ok[i]:
            problems.append(f"target_pose {None if pose is None else list(pose[:3])} is not slot "
                            f"{srow.slot_id} at ({srow.x:.3f}, {srow.y:.3f}, {srow.z:.3f})")
        details.append(_join(problems))
    return episode_rows(FAMILY, "placement_legal", inp.column("episode_id"), [d is None for d in details],
                        details=details)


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


def _conflict_pairs(sd) -> np.ndarray:
    """(k, 2) slot rows (a < b) of every conflicting pair of distinct slots."""
    cache = sd.__dict__.get("_conflict_pairs")
    if cache is None:
        pairs = [(s, c) for s, cs in _conflict_map(sd).items() for c in cs if c > s]
        cache = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        sd.__dict__["_conflict_pairs"] = cache
    return cache


def _conflicts_by_end(sd, tl) -> dict[int, list[tuple[int, int, str]]]:
    """World states with colliding placements: ``end -> _occupancy_conflicts`` of the state
    after the first ``end`` events (``tl.state_at(t)`` is the state at
    ``end = searchsorted(tl.t, t, 'right')``), for every end a query or event time can
    have (0 and the end of each distinct event time). States are built incrementally and
    screened with a vectorised test; only colliding ones get the exact, ordered list."""
    cache = tl.__dict__.get("_audit_conflicts")
    if cache is not None:
        return cache
    n_slots = len(sd.index.slots)
    pairs = _conflict_pairs(sd)
    _, counts = np.unique(tl.t, return_counts=True)
    ends = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    state = tl.initial.copy()
    cur = 0
    cache = {}
    occ = np.zeros(n_slots, dtype=bool)
    for e in ends:
        if e > cur:
            state[tl.obj[cur:e]] = tl.slot[cur:e]  # later events of an object win
            cur = int(e)
        placed = state[state >= 0]
        occ[:] = False
        occ[placed] = True
        if occ.sum() < len(placed) or (len(pairs) and (occ[pairs[:, 0]] & occ[pairs[:, 1]]).any()):
            cache[int(e)] = _occupancy_conflicts(sd, state.copy())
    tl.__dict__["_audit_conflicts"] = cache
    return cache


def placement_collision_free(inp: AuditInputs) -> list[dict[str, Any]]:
    """No two objects on the same or conflicting slots: at each query time and after every event."""
    if (r := _needs_private(inp, "placement_collision_free")) is not None:
        return r
    j = _frame(inp)
    qt = j.query_time.to_numpy(dtype=np.float64)
    eids, objs = inp.column("episode_id"), inp.column("object_id")
    summary, per_episode = [], {}
    for scene, variant, rows in _world_groups(inp):
        sd = inp.scenes.get(scene)
        if sd is None:
            continue
        tl = sd.timelines[variant]
        bad = _conflicts_by_end(sd, tl)
        if not bad:
            continue
        ids = tl.objects.object_ids
        obj_of = tl.objects.index_of()
        ends = np.searchsorted(tl.t, qt[rows], side="right")
        for i, e in zip(rows, ends, strict=True):
            hits = bad.get(int(e))
            if not hits:
                continue
            o = obj_of.get(objs[i])
            hits = [c for c in hits if o in (c[0], c[1])]
            if hits:
                a, b, why = hits[0]
                per_episode[eids[i]] = f"at the query time {ids[a]} and {ids[b]}: {why}"
    for scene, sd in sorted(inp.scenes.items()):
        for v in VARIANTS:
            tl = sd.timelines[v]
            bad = _conflicts_by_end(sd, tl)
            uniq, counts = np.unique(tl.t, return_counts=True)
            n_bad, first = 0, ""
            for t, e in zip(uniq, np.cumsum(counts), strict=True):
                hits = bad.get(int(e))
                if hits:
                    n_bad += 1
                    first = first or f"t={t:.1f}: {hits[0][2]}"
            summary.append(row(FAMILY, "placement_collision_free", n_bad == 0, value=n_bad, threshold=0,
                               detail=f"{scene} {v} world: {n_bad} event times with colliding placements {first}"))
    return broadcast(FAMILY, "placement_collision_free", inp.column("episode_id"), per_episode, summary)


def _viewpoints(r) -> np.ndarray:
    return _viewpoint_array(r.valid_viewpoints)


def _viewpoint_array(value) -> np.ndarray:
    v = np.asarray(value if value is not None else [], dtype=np.float64)
    return v.reshape(-1, 5) if v.size % 5 == 0 else np.zeros((0, 5))


def _snap_nodes(nav, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point: graph node of its snapped cell (-1 when it cannot snap) and the snapped
    cell centre (as ``NavGrid.geodesic_many`` snaps its end points)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    nodes = np.full(len(xy), -1, dtype=np.int64)
    centres = np.zeros((len(xy), 2))
    if len(xy):
        rc, ok = nav.snap(xy)
        if ok.any():
            nodes[ok] = nav._nodes(rc[ok])
            centres[ok] = nav.cell_to_world(rc[ok])
    return nodes, centres


def pair_geodesics(nav, a_xy: np.ndarray, b_xy: np.ndarray, b_start: np.ndarray, *,
                   sources: str = "auto") -> np.ndarray:
    """(p,) geodesic metres from start ``a_xy[b_start[q]]`` to point ``b_xy[q]``.

    The segment to the start's snapped cell, plus the Dijkstra distance between the cells,
    plus the segment to the point's snapped cell, added in that order (as
    ``NavGrid.geodesic_many`` adds them); inf when either end cannot snap or the cells are
    not connected. One Dijkstra field per distinct cell of one side, in batches of
    GEODESIC_BATCH sources, instead of one per call.

    Parameters
    ----------
    nav : NavGrid
        The scene's navigation grid (its graph is undirected, so cell distances are symmetric).
    a_xy : (s, 2) float
        Start points (m).
    b_xy : (p, 2) float
        Goal points (m): targets' floor anchors, valid viewpoints.
    b_start : (p,) int
        Row of ``a_xy`` each goal point is measured from.
    sources : {"auto", "start", "goal"}
        Side whose distinct cells seed the Dijkstra fields. ``"start"`` gives
        ``nav.geodesic_many(a_xy[b_start[q]], b_xy[q])`` bit for bit (tested); ``"goal"``
        runs the fields from the goal cells instead: a full-size scene's episodes have ~4k
        distinct start cells but only ~200 distinct target cells, so it runs ~20x fewer
        Dijkstras. Only the summation order inside Dijkstra differs (values agree within
        ~1e-13 m, tested within GEODESIC_EPS_M). ``"auto"`` picks the side with fewer
        distinct cells.
    """
    from scipy.sparse.csgraph import dijkstra

    if sources not in ("auto", "start", "goal"):
        raise ValueError(f"sources must be 'auto', 'start' or 'goal', not {sources!r}")
    a_xy = np.asarray(a_xy, dtype=np.float64).reshape(-1, 2)
    b_xy = np.asarray(b_xy, dtype=np.float64).reshape(-1, 2)
    b_start = np.asarray(b_start, dtype=np.int64)
    out = np.full(len(b_xy), np.inf)
    if not len(b_xy):
        return out
    a_node, a_centre = _snap_nodes(nav, a_xy)
    # geodesic_many takes np.linalg.norm of each 1-D start offset (a dot product) and of the
    # (m, 2) point offsets along axis 1: the same calls here give the same bits.
    a_seg = np.array([np.linalg.norm(a_xy[k] - a_centre[k]) for k in range(len(a_xy))])
    b_node, b_centre = _snap_nodes(nav, b_xy)
    b_seg = np.linalg.norm(b_xy - b_centre, axis=1)
    start_node = a_node[b_start]
    todo = np.flatnonzero((start_node >= 0) & (b_node >= 0))
    if not len(todo):
        return out
    if sources == "auto":
        n_goal, n_start = len(np.unique(b_node[todo])), len(np.unique(start_node[todo]))
        sources = "goal" if n_goal < n_start else "start"
    src, dst = (start_node, b_node) if sources == "start" else (b_node, start_node)
    todo = todo[np.argsort(src[todo], kind="stable")]
    seeds = np.unique(src[todo])
    for b0 in range(0, len(seeds), GEODESIC_BATCH):
        batch = seeds[b0:b0 + GEODESIC_BATCH]
        fields = np.atleast_2d(dijkstra(nav._graph, directed=False, indices=batch))
        lo = np.searchsorted(src[todo], batch[0], side="left")
        hi = np.searchsorted(src[todo], batch[-1], side="right")
        q = todo[lo:hi]
        row_of = np.searchsorted(batch, src[q])
        out[q] = a_seg[b_start[q]] + fields[row_of, dst[q]] + b_seg[q]
    return out


def geodesics_from_starts(nav, a_xy: np.ndarray, b_xy: np.ndarray, b_start: np.ndarray) -> np.ndarray:
    """:func:`pair_geodesics` with the fields run from the start cells: equal to
    ``nav.geodesic_many(a_xy[b_start[q]], b_xy[q])`` element for element (the reference)."""
    return pair_geodesics(nav, a_xy, b_xy, b_start, sources="start")


#: Added to the edges from a viewpoint set's virtual source (m) so none weighs 0 (a viewpoint
#: on its cell centre), then subtracted: it moves the result by ~1e-16 m, not a tolerance.
_SOURCE_EDGE_OFFSET_M = 1.0


def nearest_geodesics(nav, a_xy: np.ndarray, sets: list[np.ndarray], a_set: np.ndarray) -> np.ndarray:
    """(s,) geodesic metres from start ``a_xy[k]`` to the nearest point of ``sets[a_set[k]]``.

    Equal, within GEODESIC_EPS_M, to ``nav.geodesic_many(a_xy[k], sets[a_set[k]]).min()``
    (tested); inf when ``a_set[k] < 0``, the start cannot snap or no point is reachable.
    Episodes of one target slot share its valid viewpoints, so a scene has a few hundred
    viewpoint sets for ~28k episodes: each set gets a virtual source node joined to its
    points' snapped cells by their straight segments, and one Dijkstra per set (directed, on
    the symmetrised graph, so no path runs through a virtual node) gives
    ``min_v (segment_v + cells(v, x))`` at every cell ``x``.

    Parameters
    ----------
    nav : NavGrid
    a_xy : (s, 2) float
        Start points (m).
    sets : list of (m_j, 2) float
        Goal point sets (m), e.g. an episode's valid viewpoints.
    a_set : (s,) int
        Index into ``sets`` of each start's set, -1 for none.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    a_xy = np.asarray(a_xy, dtype=np.float64).reshape(-1, 2)
    a_set = np.asarray(a_set, dtype=np.int64)
    out = np.full(len(a_xy), np.inf)
    a_node, a_centre = _snap_nodes(nav, a_xy)
    a_seg = np.array([np.linalg.norm(a_xy[k] - a_centre[k]) for k in range(len(a_xy))])
    todo = np.flatnonzero((a_node >= 0) & (a_set >= 0))
    if not len(todo) or not sets:
        return out
    pts = np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1, 2) for v in sets])
    owner = np.repeat(np.arange(len(sets)), [len(np.asarray(v).reshape(-1, 2)) for v in sets])
    p_node, p_centre = _snap_nodes(nav, pts)
    p_seg = np.linalg.norm(pts - p_centre, axis=1)
    ok = p_node >= 0
    g = nav._graph  # built by _snap_nodes (a start snapped)
    n = g.shape[0]
    sym = g.maximum(g.T).tocoo()  # every edge both ways: directed Dijkstra = undirected
    # One edge per (set, cell): the shortest segment of the set's points in that cell.
    key = owner[ok] * n + p_node[ok]
    order = np.lexsort((p_seg[ok], key))
    first = np.unique(key[order], return_index=True)[1]
    pick = np.flatnonzero(ok)[order[first]]
    graph = coo_matrix((np.concatenate([sym.data, p_seg[pick] + _SOURCE_EDGE_OFFSET_M]),
                        (np.concatenate([sym.row, n + owner[pick]]), np.concatenate([sym.col, p_node[pick]]))),
                       shape=(n + len(sets), n + len(sets))).tocsr()
    todo = todo[np.argsort(a_set[todo], kind="stable")]
    seeds = np.unique(a_set[todo])
    for b0 in range(0, len(seeds), GEODESIC_BATCH):
        batch = seeds[b0:b0 + GEODESIC_BATCH]
        fields = np.atleast_2d(dijkstra(graph, directed=True, indices=n + batch))
        lo = np.searchsorted(a_set[todo], batch[0], side="left")
        hi = np.searchsorted(a_set[todo], batch[-1], side="right")
        q = todo[lo:hi]
        out[q] = a_seg[q] + (fields[np.searchsorted(batch, a_set[q]), a_node[q]] - _SOURCE_EDGE_OFFSET_M)
    return out


@dataclass(frozen=True)
class GeodesicTable:
    """Per episode: geodesic metres from the start to the nearest valid viewpoint and to the
    target, plus the valid viewpoints flattened (``vp_offsets`` delimit each episode's)."""

    nearest_goal: np.ndarray  # (n,) inf when no viewpoint, no start or none reachable
    to_target: np.ndarray  # (n,) nan where start_valid does not compute it
    start_on_floor: np.ndarray  # (n,) bool
    vp_offsets: np.ndarray  # (n + 1,)
    vp_on_floor: np.ndarray  # (m,) bool


def geodesic_table(inp: AuditInputs) -> GeodesicTable:
    """Start-to-goal and start-to-target geodesics of every episode (cached).

    ``nearest_goal`` is the minimum over the episode's valid viewpoints of
    ``nav.geodesic_many(start, viewpoints)`` (inf with no viewpoint or no start) and
    ``to_target`` is ``nav.geodesic(start, target)`` (from :func:`nearest_geodesics` and
    :func:`pair_geodesics`: equal to those within GEODESIC_EPS_M).
    """
    cache = inp.__dict__.get("_geo_table")
    if cache is not None:
        return cache
    n = inp.public.num_rows
    starts, targets = inp.column("start_pose"), inp.column("target_pose")
    arrays = [_viewpoint_array(v) for v in inp.column("valid_viewpoints")]
    lengths = np.array([len(a) for a in arrays], dtype=np.int64)
    vp_offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(lengths, out=vp_offsets[1:])
    vp_xy = (np.concatenate(arrays) if n else np.zeros((0, 5)))[:, :2]
    vp_episode = np.repeat(np.arange(n), lengths)
    nearest = np.full(n, np.inf)
    to_target = np.full(n, np.nan)
    start_on_floor = np.zeros(n, dtype=bool)
    vp_on_floor = np.zeros(len(vp_xy), dtype=bool)
    scene_arr = np.asarray(inp.column("scene_id"), dtype=object)
    for sid, sd in sorted(inp.scenes.items()):
        nav = sd.index.nav
        in_scene = scene_arr == sid
        vsel = np.flatnonzero(in_scene[vp_episode])
        if len(vsel):
            vp_on_floor[vsel] = np.asarray(sd.index.is_navigable(vp_xy[vsel]), bool)
        rows = np.array([i for i in np.flatnonzero(in_scene) if starts[i] is not None], dtype=np.int64)
        if not len(rows):
            continue
        a_xy = np.array([np.asarray(starts[i], dtype=np.float64).reshape(-1)[:2] for i in rows]).reshape(-1, 2)
        start_on_floor[rows] = np.asarray(sd.index.is_navigable(a_xy), bool)
        local = np.full(n, -1, dtype=np.int64)
        local[rows] = np.arange(len(rows))
        with_t = rows[[targets[i] is not None for i in rows]]
        t_xy = np.array([np.asarray(targets[i][:2], float) for i in with_t]).reshape(-1, 2)
        # Rule (iv) measures to the target's floor anchor plus the offset (NavGrid.geodesic_to_target).
        t_xy, t_off = nav.floor_anchor(t_xy)
        to_target[with_t] = pair_geodesics(nav, a_xy, t_xy, local[with_t]) + t_off
        # Episodes with the same valid viewpoints (one target slot) share one viewpoint set.
        set_of: dict[bytes, int] = {}
        sets: list[np.ndarray] = []
        a_set = np.full(len(rows), -1, dtype=np.int64)
        for k, i in enumerate(rows):
            if lengths[i]:
                v = vp_xy[vp_offsets[i]:vp_offsets[i + 1]]
                a_set[k] = set_of.setdefault(v.tobytes(), len(sets))
                if a_set[k] == len(sets):
                    sets.append(v)
        has = a_set >= 0
        nearest[rows[has]] = nearest_geodesics(nav, a_xy, sets, a_set)[has]
    table = GeodesicTable(nearest, to_target, start_on_floor, vp_offsets, vp_on_floor)
    inp.__dict__["_geo_table"] = table
    return table


def _path_tol(sd) -> float:
    """Tolerance between a recorded and a recomputed geodesic: one nav-grid cell (queries.py
    reads oracle paths from a distance field, exact up to a cell), at least PATH_TOL_M."""
    return max(PATH_TOL_M, float(sd.index.nav.meta()["cell"]))


def viewpoints_reachable(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "viewpoints_reachable")) is not None:
        return r
    geo = geodesic_table(inp)
    tol_of = {sid: _path_tol(sd) for sid, sd in inp.scenes.items()}
    details, values = [], []
    for i, (scene, task, oracle) in enumerate(zip(inp.column("scene_id"), inp.column("task_type"),
                                                  inp.column("oracle_path_m"), strict=True)):
        lo, hi = geo.vp_offsets[i], geo.vp_offsets[i + 1]
        if scene not in inp.scenes or hi == lo:
            details.append("no valid viewpoint")
            values.append(None)
            continue
        best = float(geo.nearest_goal[i])
        problems = []
        if not geo.vp_on_floor[lo:hi].any():
            problems.append("no valid viewpoint lies on the navigable floor")
        if not math.isfinite(best):
            problems.append("no valid viewpoint is reachable from the start")
        elif task == "N4":
            # N4's oracle is the dynamic one: it may lead to a later scheduled state (nearer
            # or farther than the query-time one), so only its presence is checked here; the
            # dynamic oracle itself is tested in tests/test_metrics.py.
            if oracle is None or not math.isfinite(float(oracle)):
                problems.append("N4 dynamic oracle is missing or infinite")
        elif abs(best - float(oracle)) > tol_of[scene]:
            problems.append(f"oracle_path_m {oracle} but the nearest valid viewpoint is {best:.3f} m away")
        details.append(_join(problems))
        values.append(best)
    tol = max((_path_tol(sd) for sd in inp.scenes.values()), default=PATH_TOL_M)
    return episode_rows(FAMILY, "viewpoints_reachable", inp.column("episode_id"), [d is None for d in details],
                        details=details, values=values, threshold=tol)


def _ids(value) -> list:
    """A list column's value as a list (pandas gives numpy arrays or None)."""
    return [] if value is None else list(value)


def _history_rows(inp: AuditInputs, r) -> list[int]:
    by_id = inp.history_by_id
    return [by_id.get(e, -1) for e in (r.history_evidence_ids if r.history_evidence_ids is not None else [])]


def _per_episode_count(mask: np.ndarray, episode: np.ndarray, n: int) -> np.ndarray:
    """(n,) number of flat history entries with ``mask`` per episode."""
    return np.bincount(episode[mask], minlength=n).astype(np.int64)


def _first_per_episode(mask: np.ndarray, episode: np.ndarray) -> dict[int, int]:
    """Episode -> first flat entry (in list order) with ``mask``."""
    hit = np.flatnonzero(mask)
    eps, first = np.unique(episode[hit], return_index=True)
    return dict(zip(eps.tolist(), hit[first].tolist(), strict=True))


def concat_ranges(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(sum(ends - starts),) int64: ``np.concatenate([np.arange(a, b) for a, b in zip(starts, ends)])``
    without the Python loop (empty ranges, ``b <= a``, contribute nothing)."""
    starts = np.asarray(starts, dtype=np.int64)
    lengths = np.maximum(np.asarray(ends, dtype=np.int64) - starts, 0)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    # Entry m of range r is starts[r] + (m - first entry of range r).
    first = np.cumsum(lengths) - lengths
    return np.repeat(starts - first, lengths) + np.arange(total, dtype=np.int64)


def objects_differ(a_col: Any, a_rows: np.ndarray, b_col: Any, b_rows: np.ndarray, a_obj: np.ndarray,
                   b_obj: np.ndarray) -> np.ndarray:
    """(m,) bool ``a_obj[a_rows] != b_obj[b_rows]`` (Python equality of the values; None equals None
    only), computed by Arrow on the columns ``a_col``/``b_col`` when their types compare, else on
    the object arrays."""
    import pyarrow as pa
    import pyarrow.compute as pc

    try:
        a = a_col.take(pa.array(a_rows, pa.int64()))
        b = b_col.take(pa.array(b_rows, pa.int64()))
        if a.type != b.type or not (pa.types.is_string(a.type) or pa.types.is_large_string(a.type)):
            raise TypeError(a.type)
        ne = pc.fill_null(pc.not_equal(a, b), False)
        one_null = pc.xor(pc.is_null(a), pc.is_null(b))
        return np.asarray(pc.or_(ne, one_null).to_numpy(zero_copy_only=False), dtype=bool)
    except (TypeError, pa.ArrowException):
        return a_obj[a_rows] != b_obj[b_rows]


def observations_agree_with_world(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "observations_agree_with_world")) is not None:
        return r
    j = _frame(inp)
    hist = inp.history
    eh = inp.episode_history
    h_t = hist["t"].to_numpy(zero_copy_only=False)
    cols = ("object_id", "state_id", "outcome")
    h_cols = {c: hist[c].to_numpy(zero_copy_only=False).astype(object) for c in cols}
    h_arrow = {c: hist[c].combine_chunks() for c in cols}  # one chunk: fast random takes
    objs = inp.column("object_id")
    details: dict[int, str | None] = {}
    for scene, variant, rows in _world_groups(inp):
        sd = inp.scenes.get(scene)
        if sd is None or variant not in VARIANTS:
            details.update({int(i): "episode's world has no private observation log" for i in rows})
            continue
        log = sd.private_log(variant)
        l_t = log["t"].to_numpy(zero_copy_only=False)
        l_cols = {c: log[c].to_numpy(zero_copy_only=False).astype(object) for c in cols}
        l_vis = log["true_visible_fraction"].to_numpy(zero_copy_only=False)
        tl = sd.timelines[variant]
        obj_of = tl.objects.index_of()
        # The group's flat history entries, in episode then list order.
        flat = concat_ranges(eh.offsets[rows], eh.offsets[rows + 1])
        ids, ep = eh.ids[flat], eh.episode[flat]
        k = lookup(log["evidence_id"].to_pylist(), ids)
        h = eh.rows[flat]
        problems: dict[int, list[str]] = defaultdict(list)  # flat entry -> its problems (few)
        missing = k < 0
        for m in np.flatnonzero(missing):
            problems[m].append(f"evidence {ids[m]} is not in the {variant} world's observation log")
        both = np.flatnonzero(~missing & (h >= 0))
        kb, hb = k[both], h[both]
        mism = {c: objects_differ(h_arrow[c], hb, log[c].combine_chunks(), kb, h_cols[c], l_cols[c]) for c in cols}
        t_mism = h_t[hb] != l_t[kb]
        for q in np.flatnonzero(np.logical_or.reduce([*mism.values(), t_mism])) if len(both) else []:
            m, hh, kk = both[q], hb[q], kb[q]
            for c in cols:
                if mism[c][q]:
                    problems[m].append(f"evidence {ids[m]}: public {c}={h_cols[c][hh]!r} but the world's log "
                                       f"says {l_cols[c][kk]!r}")
            if t_mism[q]:
                problems[m].append(f"evidence {ids[m]}: public t={h_t[hh]!r} but the world's log says {l_t[kk]!r}")
        o_row = np.full(len(objs), -1, dtype=np.int64)  # the target's object index, per episode
        o_row[rows] = [obj_of.get(objs[i], -1) for i in rows]
        o = o_row[ep]
        seen = np.flatnonzero(~missing & (o >= 0))
        seen = seen[l_cols["outcome"][k[seen]] == "seen"]
        if len(seen):
            ks = k[seen]
            actual = _states_of_slots(inp, scene, slots_at(tl, o[seen], l_t[ks].astype(np.float64)))
            said = l_cols["state_id"][ks]
            vis = l_vis[ks].astype(np.float64)
            same = actual == said
            for q in np.flatnonzero(((vis > 0) & ~same) | ((vis <= 0) & same)):
                m, kk = seen[q], ks[q]
                if vis[q] > 0:
                    problems[m].append(f"evidence {ids[m]} at t={l_t[kk]:.1f} reports the target at {said[q]} with "
                                       f"visible fraction {float(vis[q]):.2f}, but the world has it at {actual[q]}")
                else:
                    problems[m].append(f"evidence {ids[m]}: a seen report at the true state with zero visible "
                                       "fraction")
        bad_eps: dict[int, list[str]] = {}
        for m in sorted(problems):
            bad_eps.setdefault(int(ep[m]), []).extend(problems[m])
        for i in rows:
            p = bad_eps.get(int(i))
            details[int(i)] = "; ".join(p[:3]) if p else None
    d = [details.get(i, "not checked") for i in range(len(j))]
    return episode_rows(FAMILY, "observations_agree_with_world", inp.column("episode_id"), [x is None for x in d],
                        details=d)


ACTIVITY_KIND = "activity_association"  # the EQA kind whose history adds the room's activity rows


class _Rooms:
    """Public state id -> room term of one scene (what ``tasks._StateInfo.room`` gives)."""

    def __init__(self, inp: AuditInputs, scene: str) -> None:
        from evoworld_build.tasks import room_of

        rec = inp.scenes[scene].index.receptacles
        self._rooms = {receptacle_state_id(inp.root_seed, scene, r): room_of(g)
                       for r, g in zip(rec.receptacle_id, rec.region_id, strict=True)}

    def room(self, state_id: str) -> str:
        return self._rooms.get(state_id, "unknown")


def _activity_kind(inp: AuditInputs) -> np.ndarray:
    """(n,) bool: the episode is an activity association question (its history may hold
    the room's resident-activity rows and an older sighting beyond the target's last K)."""
    if "answer_type" not in inp.joined.columns:
        return np.zeros(len(inp.joined), dtype=bool)
    return np.asarray([a == ACTIVITY_KIND for a in inp.column("answer_type")], dtype=bool)


def _activity_room(inp: AuditInputs, lo: int, hi: int) -> str | None:
    """The room of an episode's activity rows (flat history entries lo:hi), None if none."""
    from evoworld_build.tasks import room_of

    eh = inp.episode_history
    regions, outcome = _cached(inp, "_history_region_outcome", lambda: (
        inp.history["region_id"].to_pylist() if "region_id" in inp.history.column_names else [],
        inp.history["outcome"].to_pylist()))
    for x in eh.rows[lo:hi]:
        if x >= 0 and outcome[x] == "activity":
            return room_of(regions[x])
    return None


def query_time_cutoff(inp: AuditInputs) -> list[dict[str, Any]]:
    """Rule (v) on the public history, and the history being the target's last K rows."""
    j = _frame(inp)
    eh = inp.episode_history
    t = inp.history["t"].to_numpy(zero_copy_only=False)
    qt = j.query_time.to_numpy()
    k = int(manifest_params.value("build/default", "history_capacity_k"))
    n = len(j)
    found = eh.rows >= 0
    missing = _per_episode_count(~found, eh.episode, n)
    ht = np.where(found, t[np.maximum(eh.rows, 0)] if len(t) else np.nan, np.nan)
    late_mask = found & (ht > qt[eh.episode])
    late = _per_episode_count(late_mask, eh.episode, n)
    first_late = _first_per_episode(late_mask, eh.episode)
    lengths = eh.lengths
    # An activity association history is the target's last K rows plus its room's region
    # history (tasks.eqa_region_history); history_is_last_k checks that list exactly.
    activity = _activity_kind(inp)
    details = []
    for i in range(n):
        problems = []
        if missing[i]:
            problems.append(f"{missing[i]} history evidence ids are not in the public history file")
        if late[i]:
            problems.append(f"{int(late[i])} history rows after the query time (first t={t[eh.rows[first_late[i]]]:.1f} "
                            f"> {qt[i]:.1f})")
        if lengths[i] > k and not activity[i]:
            problems.append(f"{lengths[i]} history rows, more than K={k}")
        details.append(_join(problems))
    return episode_rows(FAMILY, "query_time_cutoff", inp.column("episode_id"), [d is None for d in details],
                        details=details)


def history_is_last_k(inp: AuditInputs) -> list[dict[str, Any]]:
    """The public history is exactly the target's last K rows of its world's log at the query
    (for an activity association question, followed by its room's region history)."""
    if (r := _needs_private(inp, "history_is_last_k")) is not None:
        return r
    from evoworld_build.memory import HistoryIndex
    from evoworld_build.tasks import eqa_region_history

    activity = _activity_kind(inp)
    rooms: dict[str, _Rooms] = {}

    k = int(manifest_params.value("build/default", "history_capacity_k"))
    idx: dict[tuple[str, str], HistoryIndex] = {}
    eh = inp.episode_history
    details = []
    for i, (scene, variant, oid, qt) in enumerate(zip(inp.column("scene_id"), inp.column("world_variant"),
                                                      inp.column("object_id"), inp.column("query_time"),
                                                      strict=True)):
        sd = inp.scenes.get(scene)
        if sd is None:
            details.append("no private build products")
            continue
        key = (scene, variant)
        if key not in idx:
            idx[key] = HistoryIndex(sd.public_log(variant))
        h = idx[key]
        want = h.evidence[h.history(oid, float(qt), k)].tolist()
        got = eh.ids[eh.offsets[i]:eh.offsets[i + 1]].tolist()
        if activity[i]:
            room = _activity_room(inp, eh.offsets[i], eh.offsets[i + 1])
            if room is not None:
                info = rooms.setdefault(scene, _Rooms(inp, scene))
                want = list(dict.fromkeys(want + eqa_region_history(h, oid, float(qt), room, info, k)))
        details.append(None if want == got else
                       f"history has {len(got)} ids; the world's last {k} rows at the query are {len(want)} ids "
                       f"({len(set(want) ^ set(got))} differ)")
    return episode_rows(FAMILY, "history_is_last_k", inp.column("episode_id"), [d is None for d in details],
                        details=details)


def target_episode_correspondence(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "target_episode_correspondence")) is not None:
        return r
    slots = true_slots(inp)
    eh = inp.episode_history
    obj_col = np.asarray(inp.history["object_id"].to_pylist(), dtype=object)
    objs = inp.column("object_id")
    found = eh.rows >= 0
    h_obj = np.where(found, obj_col[np.maximum(eh.rows, 0)] if len(obj_col) else None, None)
    other = found & (h_obj != np.asarray(objs, dtype=object)[eh.episode] if len(eh.episode) else found)
    has_other = set(np.unique(eh.episode[other]).tolist())
    outcome = inp.history["outcome"].to_pylist()
    activity = _activity_kind(inp)
    details = []
    for i, (scene, cur, cands, oid) in enumerate(zip(inp.column("scene_id"), inp.column("current_state"),
                                                     inp.column("candidate_states"), objs, strict=True)):
        problems = []
        if scene in inp.scenes:
            want = _state_of_slot(inp, scene, int(slots[i]))
            if want != cur:
                problems.append(f"current_state {cur} but the replayed world has {want}")
        cands = list(cands) if cands is not None else []
        if cur not in cands:
            problems.append(f"current_state {cur} is not among the candidate states")
        if i in has_other:
            lo, hi = eh.offsets[i], eh.offsets[i + 1]
            # Resident-activity rows belong in an activity association history only.
            others = {obj_col[x] for x in eh.rows[lo:hi]
                      if x >= 0 and not (activity[i] and outcome[x] == "activity")} - {oid}
            if others:
                problems.append(f"history rows about other objects: {sorted(others)[:3]}")
        details.append(_join(problems))
    return episode_rows(FAMILY, "target_episode_correspondence", inp.column("episode_id"),
                        [d is None for d in details], details=details)


def positive_sightings(inp: AuditInputs) -> np.ndarray:
    """(n,) number of positive pre-query sightings in each episode's public history."""
    def make() -> np.ndarray:
        eh = inp.episode_history
        outcome = np.asarray(inp.history["outcome"].to_pylist(), dtype=object)
        t = inp.history["t"].to_numpy(zero_copy_only=False)
        qt = _frame(inp).query_time.to_numpy()
        found = eh.rows >= 0
        r = np.maximum(eh.rows, 0)
        seen = found & (outcome[r] == "seen" if len(outcome) else found) & (t[r] <= qt[eh.episode] if len(t) else found)
        return _per_episode_count(seen, eh.episode, len(qt))

    return _cached(inp, "_positive_sightings", make)


def positive_observation(inp: AuditInputs) -> list[dict[str, Any]]:
    """Rule (i): at least one positive pre-query sighting in the history the agent gets."""
    values = [int(v) for v in positive_sightings(inp)]
    ok = [v >= 1 for v in values]
    details = [None if g else "no positive sighting of the target in its public history" for g in ok]
    return episode_rows(FAMILY, "positive_observation", inp.column("episode_id"), ok, details=details,
                        values=values, threshold=1)


def start_valid(inp: AuditInputs) -> list[dict[str, Any]]:
    """Rule (iv), geometric part: the start is on the floor and >= 3 m geodesic from the target."""
    if (r := _needs_private(inp, "start_valid")) is not None:
        return r
    min_d = float(manifest_params.value("build/default", "start_min_distance_m"))
    geo = geodesic_table(inp)
    details, values = [], []
    for i, (scene, start, target) in enumerate(zip(inp.column("scene_id"), inp.column("start_pose"),
                                                   inp.column("target_pose"), strict=True)):
        if scene not in inp.scenes or start is None or target is None:
            details.append("no start or target pose")
            values.append(None)
            continue
        d = float(geo.to_target[i])
        problems = []
        if not geo.start_on_floor[i]:
            problems.append("start is not on the navigable floor")
        if not d >= min_d - PATH_TOL_M:
            problems.append(f"start is {d:.2f} m geodesic from the target (< {min_d} m)")
        details.append(_join(problems))
        values.append(d)
    return episode_rows(FAMILY, "start_valid", inp.column("episode_id"), [d is None for d in details],
                        details=details, values=values, threshold=min_d)


def budget_permits_search(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "budget_permits_search")) is not None:
        return r
    tasks = manifest_params.values("tasks/tasks")
    speed = float(tasks["agent_speed_m_s"])
    insp = float(tasks["inspection_time_s"])
    details, values = [], []
    for oracle_m, b_path, b_insp, b_time in zip(inp.column("oracle_path_m"), inp.column("budget_path_m"),
                                                inp.column("budget_inspections"), inp.column("budget_time_s"),
                                                strict=True):
        oracle = float(oracle_m) if oracle_m is not None else math.inf
        problems = []
        if not oracle <= b_path:
            problems.append(f"oracle path {oracle} m exceeds the path budget {b_path} m")
        if b_insp < 1:
            problems.append("no inspection allowed")
        if not oracle / speed + insp <= b_time + 1e-6:
            problems.append(f"time budget {b_time} s is below the oracle's {oracle / speed + insp:.1f} s")
        details.append(_join(problems))
        values.append(b_path - oracle)
    return episode_rows(FAMILY, "budget_permits_search", inp.column("episode_id"), [d is None for d in details],
                        details=details, values=values, threshold=0.0)


VP_COLS = ["x", "y", "z", "yaw", "pitch"]


def goal_completeness(inp: AuditInputs) -> list[dict[str, Any]]:
    """Every success viewpoint of the true slot is a valid viewpoint, and no other."""
    if (r := _needs_private(inp, "goal_completeness")) is not None:
        return r
    slots = true_slots(inp)
    details = []
    wanted: dict[tuple[str, int], list] = {}  # (scene, slot) -> sorted success viewpoints
    same: dict[tuple[str, int, int, bytes], bool] = {}  # memo: episodes share slots and viewpoint lists
    tables: dict[str, Any] = {}  # viewpoints indexed by id, per scene

    def key(a: np.ndarray) -> list:
        return sorted(map(tuple, np.round(a, 6)))

    for i, (scene, vps) in enumerate(zip(inp.column("scene_id"), inp.column("valid_viewpoints"), strict=True)):
        sd = inp.scenes.get(scene)
        s = int(slots[i])
        if sd is None or s < 0:
            details.append("target slot unknown")
            continue
        if (scene, s) not in wanted:
            ids = sd.index.success_viewpoints(sd.index.slots.slot_id.iloc[s])
            if scene not in tables:
                vt = sd.index.viewpoints.set_index("viewpoint_id")
                tables[scene] = (vt, vt[VP_COLS].to_numpy(float) if vt.index.is_unique else None)
            vt, poses = tables[scene]
            # Row positions instead of one .loc per slot (.loc, which raises on an unknown id, if any is).
            pos = vt.index.get_indexer(ids) if ids and poses is not None else None
            if not ids:
                want = np.zeros((0, 5))
            elif pos is not None and (pos >= 0).all():
                want = poses[pos]
            else:
                want = vt.loc[ids, VP_COLS].to_numpy(float)
            wanted[(scene, s)] = key(want)
        want_key, got = wanted[(scene, s)], _viewpoint_array(vps)
        memo = (scene, s, got.shape[0], got.tobytes())
        if memo not in same:
            same[memo] = want_key == key(got)
        details.append(None if same[memo] else
                       f"{len(got)} valid viewpoints but the true slot has {len(want_key)} success viewpoints")
    return episode_rows(FAMILY, "goal_completeness", inp.column("episode_id"), [d is None for d in details],
                        details=details)


def not_solved_at_start(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "not_solved_at_start")) is not None:
        return r
    geo = geodesic_table(inp)
    details, values = [], []
    for best, radius in zip(geo.nearest_goal.tolist(), inp.column("success_radius_m"), strict=True):
        values.append(best)
        details.append(None if best > radius + GEODESIC_EPS_M else
                       f"a valid viewpoint is {best:.2f} m from the start, within the success radius "
                       f"{radius} m: the episode is solved at its start")
    return episode_rows(FAMILY, "not_solved_at_start", inp.column("episode_id"), [d is None for d in details],
                        details=details, values=values)


def candidates_well_formed(inp: AuditInputs) -> list[dict[str, Any]]:
    details = []
    for cands in inp.column("candidate_states"):
        c = list(cands) if cands is not None else []
        problems = []
        if not c or c[-1] != "unknown":
            problems.append("candidate states do not end with the 'unknown' (not found) state")
        if len(set(c)) != len(c):
            problems.append("duplicate candidate states")
        if len(c) < 3:
            problems.append(f"only {len(c)} candidates")
        details.append(_join(problems))
    return episode_rows(FAMILY, "candidates_well_formed", inp.column("episode_id"), [d is None for d in details],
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
