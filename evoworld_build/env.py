"""The high-level navigation environment (paper appendix A.1): NAVIGATE_TO, INSPECT, EXPLORE,
STOP, NOT_FOUND over the scene index and the evolving world.

The environment is evaluator-side: it holds the private world (timeline, target slot,
visibility) and hands the agent public observations only. Actions (one per step):

- ``NAVIGATE_TO(state)``: travel one chunk (``chunk_m``, 2 m) along the geodesic shortest
  path toward the nearest inspection viewpoint of ``state``; ``arrived`` says when it is
  reached. One opportunistic view at the end of the chunk (looking along the travel
  direction; at arrival, the viewpoint's own view).
- ``INSPECT(state)``: travel (chunk by chunk, a view after each) to the nearest viewpoint
  of ``state`` unless already there, then look from it; costs one inspection and
  ``inspection_time_s``.
- ``EXPLORE``: travel to the nearest receptacle not yet seen that is outside the candidate
  set and look from its viewpoint; the observation lists the ``revealed_states``, which the
  agent may name afterwards.
- ``STOP(state?)``: end; success is judged by the evaluator (:mod:`evoworld_build.metrics`).
- ``NOT_FOUND``: end without a claim (a failure: every retained episode has a placed target).

Every view goes through the shared :class:`~evoworld_build.observation.ObservationModel`
(the patrol's detector, coverage and noise), with evidence ids keyed by the episode and view.
Travel advances the clock at ``agent_speed_m_s``; in N4 the world clock runs and the
target's scheduled transitions happen (the world timeline continues past the query time);
N1-N3 and N5 freeze the world at the query time. Budgets (path, time, inspections, steps,
explorations) end the episode when exhausted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import params as manifest_params
from . import parquet_io, schemas, seeding
from .errors import EvaluationError, describe
from .metrics import MetricParams
from .observation import UNPLACED, ObservationModel, WorldTimeline
from .queries import VARIANTS, GoalViewpoints, TaskParams
from .replay import SceneIndex

ACTIONS = ("NAVIGATE_TO", "INSPECT", "EXPLORE", "STOP", "NOT_FOUND")
STATE_ACTIONS = ("NAVIGATE_TO", "INSPECT")
UNKNOWN = "unknown"
#: id_secret purpose of the evidence ids of agent views (distinct from the patrol's ids).
AGENT_EVIDENCE_PURPOSE = "agent-evidence"


# ---------------------------------------------------------------------------------------
# The private world of one built scene
# ---------------------------------------------------------------------------------------


@dataclass
class SceneWorld:
    """Everything private the environment needs about one built scene (evaluator only).

    Loaded from a build's stage folders: ``stages/scene_index/index`` (SceneIndex),
    ``stages/worlds/household_profile.json`` and ``stages/worlds/worlds/<variant>.parquet``.
    """

    index: SceneIndex
    model: ObservationModel
    profile: dict[str, Any]
    timelines: dict[str, WorldTimeline]
    goals: GoalViewpoints
    root_seed: int
    state_ids: tuple[str, ...]  # per kept receptacle (model.rec_ids order)
    rec_of_state: dict[str, int] = field(default_factory=dict)
    recall: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vp_rows: dict[int, np.ndarray] = field(default_factory=dict)  # kept rec -> viewpoint rows
    vp_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    slot_of_id: dict[str, int] = field(default_factory=dict)

    @classmethod
    def load(cls, scene_dir: str | Path, root_seed: int) -> SceneWorld:
        scene_dir = Path(scene_dir)
        stages = scene_dir / "stages"
        for need in ("scene_index/index", "worlds/household_profile.json", "worlds/worlds"):
            if not (stages / need).exists():
                msg = describe("build folder lacks a stage output the evaluator needs", file=stages / need,
                               expected="a complete build (evoworld build-scene)", found="missing",
                               fix="rebuild the scene")
                raise EvaluationError(msg)
        index = SceneIndex.load(stages / "scene_index" / "index")
        profile = parquet_io.read_json(stages / "worlds" / "household_profile.json", schema="household_profile")
        timelines = {}
        for v in VARIANTS:
            events = parquet_io.read_table(stages / "worlds" / "worlds" / f"{v}.parquet", schema="world_event")
            timelines[v] = WorldTimeline.from_profile(index, profile, events, where=f"world {v}")
        return cls.from_parts(index, profile, timelines, root_seed)

    @classmethod
    def from_parts(cls, index: SceneIndex, profile: dict[str, Any], timelines: dict[str, WorldTimeline],
                   root_seed: int, model: ObservationModel | None = None) -> SceneWorld:
        model = model or ObservationModel(index)
        state_ids = model.state_ids(root_seed)
        w = cls(index, model, profile, timelines, GoalViewpoints(index), root_seed, state_ids)
        w.rec_of_state = {s: k for k, s in enumerate(state_ids)}
        objects = next(iter(timelines.values())).objects
        w.recall = objects.recall(model.detector)
        vp = index.viewpoints
        rec_rows: dict[int, list[int]] = {}
        for row, r in enumerate(vp.receptacle_id.tolist()):
            if r in model.rec_of:
                rec_rows.setdefault(model.rec_of[r], []).append(row)
        w.vp_rows = {k: np.asarray(v, dtype=np.int64) for k, v in rec_rows.items()}
        w.vp_xy = vp[["x", "y"]].to_numpy(dtype=np.float64)
        w.slot_of_id = {s: i for i, s in enumerate(index.slots.slot_id.tolist())}
        return w

    def object_index(self, object_id: str) -> int:
        idx = next(iter(self.timelines.values())).objects.index_of()
        if object_id not in idx:
            msg = describe("episode target is not an object of the household", field="object_id",
                           expected="an object of the household profile", found=object_id)
            raise EvaluationError(msg)
        return idx[object_id]

    def state_of_slot(self, slot: int) -> str | None:
        """Public state id of a slot index (None while carried)."""
        if slot == UNPLACED:
            return None
        return self.state_ids[int(self.model.slot_rec[slot])]


# ---------------------------------------------------------------------------------------
# The environment
# ---------------------------------------------------------------------------------------


@dataclass
class EpisodeTrace:
    """Private record of what happened (the evaluator scores it; the agent never sees it)."""

    success: bool = False
    claimed_state: str | None = None
    stop_checks: dict[str, Any] = field(default_factory=dict)
    first_inspection: bool | None = None
    found: bool = False
    success_time_s: float | None = None
    revisits: int = 0
    revisit_successes: int = 0
    end_reason: str = ""
    steps: list[dict[str, Any]] = field(default_factory=list)
    #: beliefs the agent reported with its actions: {step, t, probs, true_state}
    beliefs: list[dict[str, Any]] = field(default_factory=list)
    belief_problems: list[str] = field(default_factory=list)


class HighLevelEnv:
    """One episode of the high-level track (see the module docstring).

    Parameters
    ----------
    world : the scene's private :class:`SceneWorld`.
    public : the episode's ``episode_public`` row (dict).
    private : its ``episode_private`` row (dict): world variant and true state.
    params, task : evaluator and task parameters (speed, inspection time).
    """

    def __init__(self, world: SceneWorld, public: Mapping[str, Any], private: Mapping[str, Any],
                 params: MetricParams | None = None, task: TaskParams | None = None) -> None:
        self.w = world
        self.pub = dict(public)
        self.priv = dict(private)
        self.p = params or MetricParams.from_manifest()
        self.task = task or TaskParams.from_manifest()
        self.episode_id = str(self.pub["episode_id"])
        variant = str(self.priv["world_variant"])
        if variant not in world.timelines:
            msg = describe("episode names an unknown world variant", record=self.episode_id, field="world_variant",
                           expected=list(world.timelines), found=variant)
            raise EvaluationError(msg)
        self.timeline = world.timelines[variant]
        self.dynamic = self.pub["task_type"] == "N4"
        self.obj = world.object_index(str(self.pub["object_id"]))
        self.t0 = float(self.pub["query_time"])
        self.frozen = self.timeline.state_at(self.t0)
        truth = world.state_of_slot(int(self.frozen[self.obj]))
        if truth != self.priv["current_state"]:
            msg = describe("private true state disagrees with the world timeline at the query time",
                           record=self.episode_id, field="current_state", expected=truth,
                           found=self.priv["current_state"],
                           fix="pass the build's --seed-file (state ids depend on the root seed) or rebuild")
            raise EvaluationError(msg)
        self.candidates = [s for s in self.pub["candidate_states"] if s != UNKNOWN]
        unknown = [s for s in self.candidates if s not in world.rec_of_state]
        if unknown:
            msg = describe("candidate state is not a receptacle of the scene", record=self.episode_id,
                           field="candidate_states", expected="state ids of kept receptacles", found=unknown[0])
            raise EvaluationError(msg)
        self.secret = seeding.id_secret(world.root_seed, AGENT_EVIDENCE_PURPOSE)
        self.min_new_coverage = float(manifest_params.value("build/default", "negative_update_new_coverage"))
        self.reset()

    # -- state ----------------------------------------------------------------------------

    def reset(self) -> dict[str, Any]:
        """Start the episode; returns the public reset message (episode fields, no answers)."""
        sp = self.pub["start_pose"]
        self.xy = np.array([float(sp[0]), float(sp[1])])
        self.floor_z = float(sp[2])
        self.yaw = float(sp[3])
        self.elapsed = 0.0
        self.distance = 0.0
        self.inspections = 0
        self.explorations = 0
        self.step_no = 0
        self.done = False
        self.known = set(self.candidates)
        self.seen_recs = np.zeros(len(self.w.state_ids), dtype=bool)
        self.union_bits = np.zeros(len(self.w.index.sample_points), dtype=bool)
        self.at_vp: int | None = None  # viewpoint row the agent stands at (None: elsewhere)
        self.last_inspected: str | None = None
        self.looking_at: str | None = None  # state a NAVIGATE_TO / INSPECT of this step goes to look at
        self.inspected: set[str] = set()
        self.inspected_vps: set[int] = set()  # viewpoint rows INSPECT has looked from
        self.view_pose = self._camera_pose()
        self.trace = EpisodeTrace()
        self._views = 0
        return {"type": "reset", "episode": public_episode(self.pub), "pose": self.pose(),
                "actions": list(ACTIONS), "budgets": self.budgets_left()}

    def pose(self) -> list[float]:
        return [float(self.xy[0]), float(self.xy[1]), self.floor_z, float(self.yaw)]

    def _camera_pose(self) -> np.ndarray:
        return np.array([self.xy[0], self.xy[1], self.floor_z + self.w.index.params.camera_height_m, self.yaw, 0.0])

    def budgets_left(self) -> dict[str, float]:
        return {"path_m": max(float(self.pub["budget_path_m"]) - self.distance, 0.0),
                "time_s": max(float(self.pub["budget_time_s"]) - self.elapsed, 0.0),
                "inspections": int(self.pub["budget_inspections"]) - self.inspections,
                "steps": self.p.max_steps - self.step_no,
                "explorations": self.p.max_explorations - self.explorations}

    def world_slots(self) -> np.ndarray:
        """(n_objects,) slots now: the live world in N4, the query-time world otherwise."""
        return self.timeline.state_at(self.t0 + self.elapsed) if self.dynamic else self.frozen

    # -- views ----------------------------------------------------------------------------

    def _view(self, geom, kind: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
        """Observe from one view: public evidence rows and private facts about the target."""
        slots = self.world_slots()
        key = f"{self._views}"
        self._views += 1
        rep = self.w.model.reports(geom, slots, self.w.recall, np.array([self.obj]), root_seed=self.w.root_seed,
                                   stream_key=f"agent|{self.episode_id}", view_key=key)
        prev = self.union_bits
        self.union_bits = prev | geom.bits
        sample_rec = self.w.model.sample_rec
        rec_n = self.w.model.rec_n
        cov_now = np.bincount(sample_rec[self.union_bits], minlength=len(rec_n)) / np.maximum(rec_n, 1)
        new_bits = geom.bits & ~prev
        dcov = np.bincount(sample_rec[new_bits], minlength=len(rec_n)) / np.maximum(rec_n, 1)
        t = self.t0 + self.elapsed
        evidence = []
        for k in range(len(rep["obj"])):
            rec = int(rep["rec"][k])
            sid = self.w.state_ids[rec]
            evidence.append({
                "evidence_id": seeding.opaque_id(self.secret, self.episode_id, key, sid, prefix="ev_"),
                "t": t, "object_id": str(self.pub["object_id"]), "state_id": sid,
                "outcome": "seen" if rep["seen"][k] else "notseen",
                "confidence": float(rep["confidence"][k]), "coverage": float(rep["coverage"][k]),
                "new_coverage": float(dcov[rec]), "camera_pose": [float(x) for x in geom.pose],
                "source": "agent", "view": kind})
        looked = np.flatnonzero(geom.coverage >= self.w.model.detector.min_report_coverage)
        self.seen_recs[looked] = True
        true_slot = int(slots[self.obj])
        true_rec = -1 if true_slot == UNPLACED else int(self.w.model.slot_rec[true_slot])
        verified = bool((rep["true_vis"] >= self.p.success_visible_fraction).any())
        if verified:
            self.trace.found = True
        self._first_inspection(cov_now, true_rec, kind)
        self.view_pose = np.asarray(geom.pose, dtype=np.float64)
        return evidence, {"verified": verified, "true_rec": true_rec, "looked": looked}

    def covered_fraction(self, rec: int) -> float:
        """Cumulative coverage C of receptacle ``rec``: its share of samples seen by any view so far."""
        sample_rec = self.w.model.sample_rec
        return float((sample_rec[self.union_bits] == rec).sum() / max(int(self.w.model.rec_n[rec]), 1))

    def _first_inspection(self, cov_now: np.ndarray, true_rec: int, kind: str) -> None:
        """Record the first sufficiently covered inspection: the first look the agent went to
        take at a state (an INSPECT, or the arrival view of a NAVIGATE_TO, both from the
        state's viewpoint) after which that state's cumulative coverage is C >= 0.70 (the
        reference code's "first covered inspection"). Views on the way to somewhere else add
        coverage but are no inspection of what they pass: counting them let the start view
        or an en-route view decide, and Last Seen scored about 20% in static worlds, where
        its first inspection is right."""
        if self.trace.first_inspection is not None or kind not in ("inspect", "viewpoint"):
            return
        rec = self.w.rec_of_state.get(self.looking_at or "", -1)
        if rec >= 0 and cov_now[rec] >= self.p.sufficient_coverage:
            self.trace.first_inspection = rec == true_rec

    # -- travel ---------------------------------------------------------------------------

    def _goal_vp(self, rec: int) -> int | None:
        rows = self.w.vp_rows.get(rec)
        if rows is None or len(rows) == 0:
            return None
        d = self.w.index.nav.geodesic_many(self.xy, self.w.vp_xy[rows])
        k = int(np.argmin(d))
        return int(rows[k]) if np.isfinite(d[k]) else None

    def _inspect_vp(self, rec: int) -> int | None:
        """Viewpoint INSPECT(state) looks from: the nearest viewpoint of the state that adds
        new coverage dC > delta_C of its surface (paper: a new viewpoint reopens a candidate,
        multi-view reinspection), else the nearest not yet inspected from, else the nearest.
        On a first inspection this is usually the nearest; a repeated INSPECT of a large
        receptacle walks round it instead of looking from the same spot again."""
        rows = self.w.vp_rows.get(rec)
        if rows is None or len(rows) == 0:
            return None
        d = self.w.index.nav.geodesic_many(self.xy, self.w.vp_xy[rows])
        reach = np.isfinite(d)
        if not reach.any():
            return None
        mine = self.w.model.sample_rec == rec
        new = (self.w.index.viewpoint_cover[rows] & ~self.union_bits & mine).sum(axis=1) / max(int(mine.sum()), 1)
        ok = reach & (new > self.min_new_coverage)
        if ok.any():
            return int(rows[np.flatnonzero(ok)[int(np.argmin(d[ok]))]])
        fresh = reach & np.array([int(r) not in self.inspected_vps for r in rows])
        if not fresh.any():
            return int(rows[np.flatnonzero(reach)[int(np.argmin(d[reach]))]])
        if not self.inspected_vps:
            return int(rows[np.flatnonzero(fresh)[int(np.argmin(d[fresh]))]])
        # Everything of the state was covered and still no sighting: look from the fresh
        # viewpoint farthest from those already used (walk round it), ties the nearest.
        used = self.w.vp_xy[sorted(self.inspected_vps)]
        xy = self.w.vp_xy[rows]
        spread = np.min(np.linalg.norm(xy[:, None, :] - used[None, :, :], axis=2), axis=1)
        cand = np.flatnonzero(fresh)
        k = cand[np.lexsort((d[cand], -np.round(spread[cand], 6)))[0]]
        return int(rows[k])

    def _travel_chunk(self, vp_row: int) -> tuple[bool, str]:
        """Move up to one chunk toward a viewpoint; returns (arrived, end_reason)."""
        goal = self.w.vp_xy[vp_row]
        path = self.w.index.shortest_path(self.xy, goal)
        if len(path) == 0:
            return False, "unreachable"
        seg = np.diff(path, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        total = float(seg_len.sum())
        left = self.budgets_left()
        time_room = left["time_s"] * self.task.agent_speed_m_s
        step = min(self.p.chunk_m, total, left["path_m"], time_room)
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        k = int(np.clip(np.searchsorted(cum, step, side="right") - 1, 0, max(len(seg) - 1, 0)))
        if len(seg) and seg_len[k] > 1e-12:
            new_xy = path[k] + seg[k] * ((step - cum[k]) / seg_len[k])
            self.yaw = float(math.atan2(seg[k, 1], seg[k, 0]))
        else:
            new_xy = goal.copy()
        arrived = step >= total - 1e-9
        if arrived:
            new_xy = goal.copy()
        self.xy = np.asarray(new_xy, dtype=np.float64)
        self.floor_z = float(self.w.index.nav.floor_height(self.xy[None])[0])
        self.distance += step
        self.elapsed += step / self.task.agent_speed_m_s
        self.at_vp = vp_row if arrived else None
        if arrived:
            vp = self.w.index.viewpoints.iloc[vp_row]
            self.yaw = float(vp.yaw)
        reason = ""
        if not arrived:
            left = self.budgets_left()
            if left["path_m"] <= 1e-9:
                reason = "budget_path"
            elif left["time_s"] <= 1e-9:
                reason = "budget_time"
        return arrived, reason

    def _chunk_view(self, arrived: bool) -> tuple[list[dict[str, Any]], dict[str, Any]]:
        if arrived and self.at_vp is not None:
            geom = self.w.model.viewpoint_geometry([self.at_vp])[0]
            return self._view(geom, "viewpoint")
        pose = self._camera_pose()
        return self._view(self.w.model.pose_geometry(pose), "travel")

    def _travel_to(self, vp_row: int) -> tuple[list[dict[str, Any]], str]:
        """Travel chunk by chunk (a view after each) until arrival or a budget ends it."""
        evidence: list[dict[str, Any]] = []
        if self.at_vp == vp_row:
            return evidence, ""
        while True:
            arrived, reason = self._travel_chunk(vp_row)
            if reason == "unreachable":
                return evidence, reason
            ev, _ = self._chunk_view(arrived)
            evidence += ev
            if reason or arrived:
                return evidence, reason

    # -- actions --------------------------------------------------------------------------

    def step(self, action: Mapping[str, Any]) -> dict[str, Any]:
        """Apply one agent action (``{"action": ..., "state_id": ...}``); returns the public observation."""
        if self.done:
            msg = describe("step after the episode ended", record=self.episode_id, expected="a reset first",
                           found=action)
            raise EvaluationError(msg)
        name, state, problem = self._parse(action)
        if isinstance(action, Mapping) and "belief" in action:
            self._record_belief(action["belief"])
        obs: dict[str, Any] = {"type": "observation", "step": self.step_no, "action": name, "state_id": state,
                               "evidence": [], "revealed_states": [], "arrived": False}
        self.step_no += 1
        reason = problem
        self.looking_at = state if name in STATE_ACTIONS else None
        if not problem:
            reason = getattr(self, f"_do_{name.lower()}")(state, obs)
        if not reason and self.step_no >= self.p.max_steps and not self.done:
            reason = "budget_steps"
        if reason:
            self._end(reason)
        first_ev = obs["evidence"][0]["evidence_id"] if obs["evidence"] else None
        self.trace.steps.append({"episode_id": self.episode_id, "step": self.step_no - 1, "action": name,
                                 "state_id": state, "elapsed_s": self.elapsed, "distance_m": self.distance,
                                 "evidence_id": first_ev})
        obs.update({"elapsed_s": self.elapsed, "distance_m": self.distance, "pose": self.pose(),
                    "budgets": self.budgets_left(), "done": self.done,
                    "end_reason": self.trace.end_reason or None})
        return obs

    def _record_belief(self, belief: Any) -> None:
        """Keep an optional belief the agent sent with its action (scored for calibration
        after each update); a malformed one is counted with its reason, never used."""
        allowed = set(self.pub["candidate_states"])
        problem = ""
        if not isinstance(belief, Mapping) or not belief:
            problem = "not a non-empty object of state id -> probability"
        elif any(k not in allowed for k in belief):
            problem = f"state {next(k for k in belief if k not in allowed)!r} is not a candidate"
        elif any(isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0
                 for v in belief.values()):
            problem = "probabilities must be finite numbers >= 0"
        elif abs(sum(float(v) for v in belief.values()) - 1.0) > self.p.sum_tolerance:
            problem = f"probabilities sum to {sum(float(v) for v in belief.values()):.6g}, not 1"
        if problem:
            self.trace.belief_problems.append(f"step {self.step_no}: {problem}")
            return
        slot = int(self.world_slots()[self.obj])
        truth = self.w.state_of_slot(slot)
        self.trace.beliefs.append({"step": self.step_no, "t_s": self.elapsed,
                                   "probs": {str(k): float(v) for k, v in sorted(belief.items())},
                                   "true_state": truth if truth in allowed else UNKNOWN})

    def _parse(self, action: Mapping[str, Any]) -> tuple[str, str | None, str]:
        if not isinstance(action, Mapping):
            return "INVALID", None, "invalid_action: not a JSON object"
        name = action.get("action")
        if name not in ACTIONS:
            return str(name), None, f"invalid_action: unknown action {name!r} (expected one of {', '.join(ACTIONS)})"
        state = action.get("state_id")
        if name in STATE_ACTIONS or (name == "STOP" and state is not None):
            if not isinstance(state, str) or state not in self.known:
                return name, None, (f"invalid_action: {name} needs a candidate or revealed state id, "
                                    f"found {state!r}")
        return str(name), state, ""

    def _do_navigate_to(self, state: str, obs: dict[str, Any]) -> str:
        vp = self._goal_vp(self.w.rec_of_state[state])
        if vp is None:
            return "unreachable"
        if self.at_vp == vp:
            obs["arrived"] = True
            return ""
        arrived, reason = self._travel_chunk(vp)
        if reason == "unreachable":
            return reason
        ev, _ = self._chunk_view(arrived)
        obs["evidence"] += ev
        obs["arrived"] = arrived
        return reason

    def _do_inspect(self, state: str, obs: dict[str, Any]) -> str:
        if self.inspections >= int(self.pub["budget_inspections"]):
            return "budget_inspections"
        rec = self.w.rec_of_state[state]
        vp = self._inspect_vp(rec)
        if vp is None:
            return "unreachable"
        ev, reason = self._travel_to(vp)
        obs["evidence"] += ev
        if reason:
            return reason
        obs["arrived"] = True
        revisit = state in self.inspected
        self.inspected.add(state)
        self.inspected_vps.add(vp)
        self.inspections += 1
        self.last_inspected = state
        ev, facts = self._view(self.w.model.viewpoint_geometry([vp])[0], "inspect")
        self.elapsed += self.task.inspection_time_s
        obs["evidence"] += ev
        if revisit:
            self.trace.revisits += 1
            self.trace.revisit_successes += int(facts["verified"] and facts["true_rec"] == rec)
        if self.budgets_left()["time_s"] <= 1e-9:
            return "budget_time"
        return ""

    def _do_explore(self, state: str | None, obs: dict[str, Any]) -> str:
        if self.explorations >= self.p.max_explorations:
            return "budget_explorations"
        outside = [r for r in range(len(self.w.state_ids))
                   if not self.seen_recs[r] and self.w.state_ids[r] not in self.known and r in self.w.vp_rows]
        if not outside:
            obs["note"] = "nothing left to explore"
            return ""
        self.explorations += 1
        best, best_d = None, math.inf
        for r in outside:
            vp = self._goal_vp(r)
            if vp is None:
                continue
            d = self.w.index.nav.geodesic(self.xy, self.w.vp_xy[vp])
            if d < best_d:
                best, best_d = vp, d
        if best is None:
            obs["note"] = "nothing reachable left to explore"
            return ""
        before = set(self.known)
        ev, reason = self._travel_to(best)
        obs["evidence"] += ev
        revealed = sorted({self.w.state_ids[r] for r in np.flatnonzero(self.seen_recs)} - before)
        self.known.update(revealed)
        obs["revealed_states"] = revealed
        return reason

    def _do_stop(self, state: str | None, obs: dict[str, Any]) -> str:
        claimed = state or self.last_inspected
        self.trace.claimed_state = claimed
        slots = self.world_slots()
        slot = int(slots[self.obj])
        true_state = self.w.state_of_slot(slot)
        checks: dict[str, Any] = {"true_state": true_state, "claimed_state": claimed}
        if slot == UNPLACED:
            checks.update(within_radius=False, visible_fraction=0.0, correct=False, goal_distance_m=math.inf)
        else:
            vps = self.w.goals.of(self.w.index.slots.slot_id.iloc[slot])
            d = float(self.w.index.nav.geodesic_many(self.xy, vps[:, :2]).min()) if len(vps) else math.inf
            vis = self.w.index.object_visible_fraction(self.view_pose, self.w.index.slots.slot_id.iloc[slot])
            checks.update(goal_distance_m=d, within_radius=d <= self.p.success_radius_m + 1e-9,
                          visible_fraction=vis, correct=claimed == true_state)
        checks["visible_ok"] = checks["visible_fraction"] >= self.p.success_visible_fraction
        self.trace.stop_checks = checks
        self.trace.success = bool(checks["within_radius"] and checks["visible_ok"] and checks["correct"])
        if self.trace.success:
            self.trace.success_time_s = self.elapsed
            self.trace.found = True
        return "stop"

    def _do_not_found(self, state: str | None, obs: dict[str, Any]) -> str:
        return "not_found"

    def _end(self, reason: str) -> None:
        self.done = True
        self.trace.end_reason = reason

    def fail(self, reason: str) -> None:
        """End the episode as a failure from outside (agent crash, timeout, garbage)."""
        if not self.done:
            self.trace.success = False
            self._end(reason)


def public_episode(row: Mapping[str, Any]) -> dict[str, Any]:
    """Only the public columns of an episode row (what the agent receives)."""
    public = set(schemas.columns_with("episode_public", "public"))
    out = {}
    for k, v in row.items():
        if k in public:
            out[k] = list(v) if isinstance(v, tuple | np.ndarray) else v
    return out
